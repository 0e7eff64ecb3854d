"""The commands on one model and config: verify, derive, build, simulate, and the files an
installed user asks for (examples, schema)."""
from __future__ import annotations

import dataclasses
import json
import math
import os
import shutil
import sys
import time
from pathlib import Path

import sympy as sp

from modelgen.about import EXAMPLES
from modelgen.build import run_build
from modelgen.config import load_for
from modelgen.config.schema import schema_text
from modelgen.design.controller import design_controller
from modelgen.design.library import make_library
from modelgen.errors import InputError
from modelgen.output import check_out_dir, write_file_atomically
from modelgen.sim import (HORIZON_RANGE, HORIZON_TIME_CONSTANTS, SUBSTEP_TOL, Sensors, SimSettings, auto_horizon,
                          choose_substeps, estimator_sensors, initial_state, paper_sensors, program, simulate,
                          with_horizon, with_substeps)
from modelgen.studies.plots import write_trajectory
from modelgen.symbolic import models
from modelgen.symbolic.linearization import linearize
from modelgen.symbolic.mechanics import derive
from modelgen.verify import run_checks


def out_path(text: str, what: str):
    """An output path: not empty, its directory writable, not an existing directory for a
    file stem (nor a file for a directory)."""

    if not text or not text.strip():
        raise InputError(f"--out: an empty path ({what})")
    p = Path(text)
    try:
        is_dir = p.is_dir()
    except OSError as exc:  # a name too long for the file system
        raise InputError(f"--out {text[:80]}: unusable output path: {exc.strerror or exc}") from None
    if what == "file stem":
        if is_dir:
            raise InputError(f"--out {text}: is a directory; give a path stem such as {text.rstrip('/')}/run")
        check_out_dir(p.parent)  # the stem's directory: a directory, writable (created if missing)
    else:
        check_out_dir(p)
    return p


def cmd_library(args) -> int:
    """Make the trajectory library of the config's [library] (slow: IPOPT and funnel simulations)
    and write its file, whole or not at all."""
    model, cfg = load_for(args.config, args.model_file)
    if cfg.library is None:
        raise InputError(f"{cfg.source}: no [library] table: no library to make")
    if not 1 <= args.workers <= 64:
        raise InputError(f"--workers must be in [1, 64], got {args.workers}")
    design = design_controller(model, dataclasses.replace(cfg, library=None))
    t0 = time.perf_counter()
    table = make_library(model, cfg, design, cfg.library.settings, workers=args.workers,
                         progress=lambda text: print(f"modelgen library: {text}", file=sys.stderr, flush=True))
    if not table.entries:   # a build would refuse the file: write none
        raise InputError(f"{cfg.source}: no recovery was planned for any of [library]'s directions and radii; "
                         "nothing written (try smaller 'library.radii')")
    path = Path(cfg.library.path)
    write_file_atomically(path, table.text())
    funnels = sum(e.rho > 0 for e in table.entries)
    print(f"wrote {path}: {len(table.entries)} entries ({funnels} with a funnel), {4 * table.floats} bytes of tables "
          f"as float, in {time.perf_counter() - t0:.0f} s")
    return 0


def cmd_verify(args) -> int:

    if args.config is not None:
        model_file = args.model if args.model and (args.model.endswith(".py") or "/" in args.model) else None
        model, cfg = load_for(args.config, model_file)
        if args.model and model_file is None and model.name != args.model:
            raise InputError(f"{args.config}: config is for model {model.name}, not {args.model}")
    else:
        model, cfg = models.resolve(args.model or "minitaur"), None
    failed = 0
    for name, ok, detail in run_checks(model, cfg=cfg):
        if ok is None:
            print(f"SKIP  {name}  ({detail})")
            continue
        print(f"{'PASS' if ok else 'FAIL'}  {name}" + (f"  ({detail})" if detail and ok else ""))
        if not ok:
            failed += 1
            for line in str(detail).splitlines():
                print(f"      {line}")
    return 1 if failed else 0


def derivation_dict(model) -> dict:


    eom = derive(model)
    lin = linearize(model)
    rows = lambda mat: [[sp.sstr(e) for e in mat.row(i)] for i in range(mat.rows)]
    return {
        "model": model.name,
        "coordinates": [q.name for q in model.coordinates],
        "velocities": [v.name for v in model.velocities],
        "parameters": [p.name for p in model.parameters],
        "inputs": [u.name for u in model.inputs],
        "M": rows(eom.M), "h": [sp.sstr(e) for e in eom.h], "Q": [sp.sstr(e) for e in eom.Q],
        "A": rows(lin.A), "B": rows(lin.B),
        "equilibrium": {s.name: sp.sstr(v) for s, v in model.equilibrium},
    }


def cmd_derive(args) -> int:


    model = models.resolve(args.model)
    if args.json:
        print(json.dumps(derivation_dict(model), indent=2))
        return 0
    eom, lin = derive(model), linearize(model)
    qdd = sp.Matrix(model.accelerations)
    lhs = eom.M * qdd + eom.h
    if args.latex:
        names = {}
        for q in model.coordinates:
            base = sp.latex(q)
            names[sp.Symbol(f"{q.name}_dot", real=True)] = rf"\dot{{{base}}}"
            names[sp.Symbol(f"{q.name}_ddot", real=True)] = rf"\ddot{{{base}}}"
        tex = lambda e: sp.latex(e, symbol_names=names)
        for i, q in enumerate(model.coordinates):
            print(f"{tex(lhs[i])} = {tex(eom.Q[i])} \\\\  % {q.name}")
        print(f"A = {tex(lin.A)}")
        print(f"B = {tex(lin.B)}")
        return 0
    print(f"{model.name}: {model.description}")
    print("Euler-Lagrange equations  M(q) q'' + h(q, q') = Q(q, u):")
    for i, q in enumerate(model.coordinates):
        print(f"  [{q.name}]  {sp.sstr(lhs[i])} = {sp.sstr(eom.Q[i])}")
    eq = ", ".join(f"{s.name} = {sp.sstr(v)}" for s, v in model.equilibrium)
    print(f"Linearization at {eq}, x = ({', '.join(s.name for s in model.states)}):")
    print(sp.pretty(lin.A, use_unicode=False))
    print(sp.pretty(lin.B, use_unicode=False))
    return 0


def cmd_build(args) -> int:
    out = None if args.out is None else out_path(args.out, "directory")
    return run_build(args.config, args.model_file, out, args.check, args.report, args.mat)


def sim_settings(args, config):

    st = SimSettings.from_config(config, t_final=args.t_final,
                                 sensors=paper_sensors() if args.sensors == "paper" else Sensors(),
                                 strict_contact=args.strict_contact)
    if not (math.isfinite(st.t_final) and st.t_final > st.settle_time):
        raise InputError(f"--t-final must exceed the {st.settle_time:g} s settle window, got {st.t_final:g}")
    return st


def _x0_items(items) -> dict:
    """--x0 NAME=VALUE items as {name: number or "N deg" string}; later items win."""
    given = {}
    for item in items:
        name, eq, value = item.partition("=")
        if not eq:
            raise InputError(f"--x0 {item!r}: expected NAME=VALUE")
        value = value.strip()
        try:
            value = float(value)
        except ValueError:
            pass
        given[name.strip()] = (value, f"--x0 {item!r}")
    return given


def cmd_simulate(args) -> int:

    model, config = load_for(args.config, args.model_file)
    plant = {}
    if args.mass_error and "m" not in config.parameters:
        raise InputError(f"--mass-error perturbs parameter 'm'; model {model.name} has none "
                         f"(use --plant NAME=VALUE with one of {', '.join(config.parameters)})")
    if args.mass_error:
        plant["m"] = config.parameters["m"] * (1 + args.mass_error / 100)
    if args.leg_error:
        if "L2" not in config.parameters:
            raise InputError(f"--leg-error needs a model with a 5-bar leg (model {model.name} has none)")
        plant["L2"] = config.parameters["L2"] * (1 + args.leg_error / 100)
    for item in args.plant:
        name, eq, value = item.partition("=")
        if not eq or name not in config.parameters:
            raise InputError(f"--plant {item!r}: expected NAME=VALUE with NAME one of {', '.join(config.parameters)}")
        try:
            plant[name] = float(value)
        except ValueError:
            raise InputError(f"--plant {item!r}: {value!r} is not a number") from None
        if not plant[name] > 0 and model.parameter(name).symbol.is_positive:
            raise InputError(f"--plant {item!r}: {name} must be positive")
    out_path(args.out, "file stem")
    x0 = initial_state(model, config, _x0_items(args.x0), {"gamma0": args.gamma0, "phi0": args.phi0, "l0": args.l0})
    settings = sim_settings(args, config)
    if config.estimator.kind != "differences":  # the config's firmware estimator reads the sensors

        settings = dataclasses.replace(settings, sensors=estimator_sensors(settings.sensors, config.estimator))
    n_trace = 4 * len(model.states) + len(model.inputs) + 2
    trace_bytes = settings.t_final * config.rate_hz * n_trace * 8
    if trace_bytes > 2e9:
        raise InputError(f"--t-final {settings.t_final:g} s: the trajectory would take {trace_bytes / 1e9:.3g} GB "
                         "(at most 2 GB); shorten it")
    prog = program(model, config, plant, settings, "reduced" if args.reduced_gains else None)
    note = ""
    if args.t_final is None and (config.simulation is None or config.simulation.t_final is None):
        t = auto_horizon(prog, settings.settle_time)
        if abs(t - settings.t_final) > 1e-12:
            prog = with_horizon(prog, t)
        note = (f", horizon {t:g} s ({HORIZON_TIME_CONSTANTS:g} x the slowest closed-loop time constant "
                f"{prog.slowest_time_constant:.3g} s + the settle window, within {HORIZON_RANGE[0]:g}-"
                f"{HORIZON_RANGE[1]:g} s; --t-final sets it)")
    if config.simulation.substeps == "auto":
        tol = config.simulation.substep_tol or SUBSTEP_TOL
        s, err = choose_substeps(prog, x0, tol, args.seed)
        prog = with_substeps(prog, s)
        note += f", RK4 substeps {s} (estimated error {err:.2g} <= {tol:g})"
    tr = simulate(prog, x0, args.seed)
    png, csv_path = write_trajectory(tr, model, args.out)
    m = tr.metrics
    contact = ""
    if model.com is not None:
        liftoff = "none" if m["liftoff_time"] < 0 else f"at {m['liftoff_time']:.3f} s"
        contact = f"min normal force {m['min_normal_force']:.3g} N, liftoff {liftoff}, "
    print(f"{model.name}: {tr.outcome} (t_end {m['t_end']:.3f} s, {contact}"
          f"saturated steps {int(m['saturated_steps'])}{note}) -> {png}, {csv_path}")
    return 0


def cmd_examples(args) -> int:
    """The README's `examples/...` paths for an installed modelgen: the shipped models, configs
    and example firmware, copied into a new directory (renamed into place when complete)."""
    out = out_path(args.dir, "directory")
    if out.exists():
        raise InputError(f"{out}: exists; `modelgen examples` writes a new directory and never overwrites")
    tmp = out.parent / f".{out.name}.modelgen-tmp"
    try:
        shutil.copytree(EXAMPLES, tmp, ignore=shutil.ignore_patterns("__pycache__", "*.pyc", "build"))
        os.replace(tmp, out)
    except OSError as exc:
        shutil.rmtree(tmp, ignore_errors=True)
        raise InputError(f"{out}: cannot write the examples: {exc.strerror or exc}") from None
    names = sorted(p.name for p in out.iterdir())
    print(f"modelgen examples: {len(names)} entries -> {out}/ ({', '.join(names)})")
    return 0


def cmd_schema(args) -> int:
    text = schema_text()
    if args.out is None:
        sys.stdout.write(text)
        return 0
    out = Path(args.out)
    if out.is_dir():
        raise InputError(f"--out {out}: is a directory; give the schema's file name")
    write_file_atomically(out, text)
    print(f"modelgen schema -> {out}")
    return 0
