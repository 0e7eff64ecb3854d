"""The Python API: what the CLI does, for notebooks and scripts.

    import modelgen as mg
    model = mg.load_model("minitaur")                 # a built-in name or a model file path
    cfg = mg.load_config(model)                       # its built-in config, a TOML path/text, or a dict
    eom = mg.derive(model)                            # M(q) q'' + h = Q(q, u)
    lin = mg.linearize(model)                         # symbolic A, B at the declared equilibrium
    A, B, x_eq, u_eq = mg.linearize_numeric(model, cfg.parameters)   # floats, as a build makes them
    K, S, E = mg.lqr.lqr(A, B, Q, R)                  # MATLAB's convention (module modelgen.design.lqr)
    files, report = mg.build_files(model, cfg)        # {filename: text} of a build, and report.json's dict
    tr = mg.simulate(model, cfg, x0={"gamma": "3 deg"})   # the generated C in the loop

Every function raises ``modelgen.InputError`` (one line, what and where) on bad input.
"""
from __future__ import annotations

import json
from pathlib import Path
from typing import Any, Mapping

import numpy as np

from modelgen import config
from modelgen import sim as simulation
from modelgen.build import build_outputs
from modelgen.errors import InputError
from modelgen.output import write_atomically
from modelgen.sim import initial_state as _initial
from modelgen.symbolic import models
from modelgen.symbolic.linearization import linearize as _linearize
from modelgen.symbolic.linearization import linearize_numeric as _linearize_numeric
from modelgen.symbolic.mechanics import derive as _derive
from modelgen.symbolic.model import Model
from modelgen.verify import run_checks


def load_model(name_or_path: str | Path) -> Model:
    """A built-in model by name (``minitaur``, ``minitaur_legs``, ``acrobot``, ``lemma_acrobot``)
    or a model file (a ``.py`` defining ``MODEL = Model(...)``)."""
    return models.resolve(str(name_or_path))


def load_config(model: Model, source: str | Path | Mapping[str, Any] | None = None):
    """The config for ``model``: None (its built-in config), a path to a TOML file, TOML text,
    or a dict with the TOML's tables (``{"parameters": {...}, "lqr": {...}, "firmware": {...}}``)."""
    if source is None:
        path = config.builtin_path(model.name)
        if not path.is_file():
            raise InputError(f"model {model.name} has no built-in config: give a TOML path, text or dict")
        return config.load(model, path.read_text(encoding="utf-8"), str(path))
    if isinstance(source, Mapping):
        text = json.dumps(source, sort_keys=True, default=str)  # the provenance hash covers the dict's content
        return config.load_data(model, dict(source), "config dict", text)
    if isinstance(source, Path) or (isinstance(source, str) and "\n" not in source
                                    and (source.endswith(".toml") or Path(source).is_file())):
        return config.load(model, config.read_text(source), str(source))
    return config.load(model, str(source), "config text")


def derive(model: Model):
    """The Euler-Lagrange equations: ``.M``, ``.h``, ``.Q`` (sympy), ``.residual``."""
    return _derive(model)


def linearize(model: Model):
    """Symbolic ``.A``, ``.B`` at the declared equilibrium; ``.numeric(values)`` gives floats.
    For A, B as numbers use linearize_numeric: the symbolic form costs 1.2 s at 3 links and
    minutes beyond 5 (every entry is factored)."""
    return _linearize(model)


def linearize_numeric(model: Model, values: Mapping[str, float]):
    """(A, B, x_eq, u_eq) as floats at the parameter ``values``, the way a build makes them:
    exact (from the symbolic form) up to 3 coordinates, numerically (M^-1 of the derivatives
    at the equilibrium) beyond: milliseconds at any size."""
    return _linearize_numeric(model, dict(values))


def build_files(model: Model, config) -> tuple[dict, dict]:
    """What ``modelgen build`` writes, without writing: ({filename: text}, the report dict)."""
    return build_outputs(model, config)


def header(model: Model, config) -> str:
    """The generated C header's text."""
    return build_files(model, config)[0][f"{config.prefix}.h"]


def write(model: Model, config, out: str | Path) -> list[str]:
    """Build and write the header and report.json into ``out`` atomically; the file names."""
    files, _ = build_files(model, config)
    write_atomically(Path(out), files)
    return sorted(files)


def initial_state(model: Model, config, x0: Mapping[str, float | str] | None = None) -> np.ndarray:
    """Equilibrium + the config's simulation.x0 + ``x0`` offsets by state name (SI, or "5 deg")."""
    return _initial(model, config, dict(x0 or {}))


def simulate(model: Model, config, x0: Mapping[str, float | str] | None = None, t_final: float | None = None,
             plant: Mapping[str, float] | None = None, seed: int = 0, sensors=None):
    """One closed-loop run with the generated C controller in the loop; a ``Trajectory`` with
    ``.t``, ``.x``, ``.u``, ``.outcome`` ("converged", "fell", ...) and ``.metrics``.
    ``plant``: true parameter values differing from the config's; ``sensors``: a
    ``modelgen.sim.Sensors`` (default ideal)."""
    st = simulation.SimSettings.from_config(config, t_final=t_final, sensors=sensors)
    prog = simulation.program(model, config, dict(plant or {}), st)
    return simulation.simulate(prog, initial_state(model, config, x0), seed)


def checks(model: Model, config=None) -> list[tuple[str, bool | None, str]]:
    """The checks of ``modelgen verify``: (name, passed, detail) each; passed is None for a
    check that does not apply (detail says why). ``config``: for the numeric and C checks
    (default: the model's built-in config, if it has one)."""
    return run_checks(model, cfg=config)


# Not named build, verify or lqr: those are modules of the package (modelgen.design.lqr.lqr is the LQR).
__all__ = ["InputError", "Model", "build_files", "checks", "derive", "header", "initial_state", "linearize",
           "load_config", "load_model", "simulate", "write"]
