"""The `modelgen` command line. Bad input: one line on stderr, exit status 2."""
from __future__ import annotations

import argparse
import contextlib
import ctypes
import dataclasses
import json
import math
import os
import shutil
import signal
import sys
import tempfile
import traceback
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import sympy as sp

from modelgen import studies
from modelgen.about import EXAMPLES, __version__
from modelgen.build import run_build
from modelgen.config import load_for
from modelgen.errors import InputError
from modelgen.output import check_out_dir
from modelgen.progress import Progress
from modelgen.sim import (HORIZON_RANGE, HORIZON_TIME_CONSTANTS, SUBSTEP_TOL, Sensors, SimSettings, auto_horizon,
                          choose_substeps, estimator_sensors, initial_state, paper_sensors, program, simulate,
                          with_horizon, with_substeps)
from modelgen.studies import StudyOptions
from modelgen.studies.plots import write_trajectory
from modelgen.symbolic import models
from modelgen.symbolic.linearization import linearize
from modelgen.symbolic.mechanics import derive
from modelgen.verify import run_checks


class _Parser(argparse.ArgumentParser):
    def error(self, message):  # one line, not argparse's usage block
        raise InputError(f"{message} (see '{self.prog} --help')")


def _parser() -> argparse.ArgumentParser:
    p = _Parser(prog="modelgen", description="From a Lagrangian to a verified controller header.")
    p.add_argument("--version", action="version", version=f"modelgen {__version__}")
    sub = p.add_subparsers(dest="command", required=True, parser_class=_Parser)

    v = sub.add_parser("verify", help="check derivations, the generated C, and the paper's equations where they apply")
    v.add_argument("config", nargs="?", help="TOML config for the numeric and C checks (default: the model's built-in)")
    v.add_argument("--model", default=None, help="built-in model name or model file (default: the config's model, "
                                                 "else minitaur)")

    d = sub.add_parser("derive", help="print the equations of motion and linearization")
    d.add_argument("--model", default="minitaur", help="built-in model name or model file (default minitaur)")
    fmt = d.add_mutually_exclusive_group()
    fmt.add_argument("--json", action="store_true", help="machine-readable, sympify-able strings")
    fmt.add_argument("--latex", action="store_true", help="LaTeX")

    b = sub.add_parser("build", help="design the LQR and write C headers and report.json")
    b.add_argument("config", nargs="?", help="TOML config (default: built-in Minitaur)")
    b.add_argument("--model", dest="model_file", help="a Python model file defining MODEL")
    b.add_argument("--out", default=None, help="output directory (default generated/)")
    b.add_argument("--check", action="store_true", help="write nothing; exit 1 if DIR is not current")
    b.add_argument("--mat", action="store_true",
                   help="also write PREFIX.mat: A, B, Q, R, K, K_discrete, Ad, Bd, x_eq, u_eq (and the Kalman "
                        "filter's matrices) for MATLAB (scipy.io, MAT 5)")
    b.add_argument("--report", action="store_true",
                   help="also write resources.json: Cortex-M4F flash/RAM, stack, instructions per call (emulated)")

    def sim_options(q):
        q.add_argument("config", nargs="?", help="TOML config (default: built-in Minitaur)")
        q.add_argument("--model", dest="model_file", help="a Python model file defining MODEL")
        q.add_argument("--t-final", type=float, default=None,
                       help="simulated time per run (s; default: the config's simulation.t_final, else 2)")
        q.add_argument("--sensors", choices=["ideal", "paper"], default="ideal",
                       help="ideal sensors, or the paper's (12-bit/9 useful encoders, IMU noise, filtered rates)")
        q.add_argument("--strict-contact", action="store_true", help="classify runs whose toe lifts off as lifted_off, or slips (|GRF_x| > mu GRF_y, mu = 0.8) as slipped")
        q.add_argument("--seed", type=_seed, default=2016, help="base seed, 0 <= SEED < 2^63 (default 2016)")

    s_ = sub.add_parser("simulate", help="simulate one closed-loop trajectory and plot it")
    sim_options(s_)
    s_.add_argument("--x0", action="append", default=[], metavar="NAME=VALUE",
                    help="initial offset of a state from the equilibrium, SI units or e.g. theta=5deg; repeatable "
                         "(default: the config's simulation.x0)")
    s_.add_argument("--gamma0", type=float, default=None, help="stance models: initial gamma error (deg), = --x0 gamma=Vdeg")
    s_.add_argument("--phi0", type=float, default=None, help="stance models: initial phi error from upright (deg)")
    s_.add_argument("--l0", type=float, default=None, help="stance models: initial leg-length error (m)")
    s_.add_argument("--mass-error", type=float, default=0.0, help="plant mass error (%%)")
    s_.add_argument("--leg-error", type=float, default=0.0, help="plant lower-link (L2) length error (%%)")
    s_.add_argument("--plant", action="append", default=[], metavar="NAME=VALUE",
                    help="a true plant parameter differing from the config (e.g. I_b=0.156); repeatable")
    s_.add_argument("--reduced-gains", action="store_true", help="cap the derivative gains (lqr.derivative_gain_cap)")
    s_.add_argument("--out", default="simulation", help="output path stem: writes STEM.png and STEM.csv (default ./simulation.png and ./simulation.csv in the current directory)")

    st = sub.add_parser("study", help="run one of the paper's robustness studies")
    st.add_argument("name", help="table1, table2, fig2, gains, fig7, sensors, legmass, recoverable or designs")
    sim_options(st)
    st.add_argument("more", nargs="*", metavar="DESIGN", help="designs only: more TOML configs to compare")
    scale_options(st)

    e = sub.add_parser("examples", help="copy the shipped example models, configs and firmware into DIR")
    e.add_argument("dir", nargs="?", default="examples", help="a directory that does not exist yet (default examples/)")
    r = sub.add_parser("reproduce", help="run all of the paper's studies into one report directory")
    sim_options(r)
    scale_options(r)
    return p


def _seed(text: str) -> int:
    try:
        v = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not an integer") from None
    if not 0 <= v < 2**63:
        raise argparse.ArgumentTypeError(f"{v} is outside [0, 2^63)")
    return v


MAX_WORKERS_PER_CORE = 4   # more processes than this only queue: each study task is CPU-bound


def _out_path(text: str, what: str):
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


def scale_options(q):
    q.add_argument("--grid", type=int, default=31, help="basin map cells per axis (default 31)")
    q.add_argument("--span", type=float, default=20.0, help="basin map half-width (deg, default 20)")
    q.add_argument("--out", default="reports", help="report directory (default reports/)")
    g = q.add_mutually_exclusive_group()
    g.add_argument("--workers", type=int, default=None, help="local worker processes (default: all cores)")
    g.add_argument("--scheduler", help="Dask distributed scheduler address, e.g. tcp://127.0.0.1:8786")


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
    out = None if args.out is None else _out_path(args.out, "directory")
    return run_build(args.config, args.model_file, out, args.check, args.report, args.mat)


def _settings(args, config):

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
    _out_path(args.out, "file stem")
    x0 = initial_state(model, config, _x0_items(args.x0), {"gamma0": args.gamma0, "phi0": args.phi0, "l0": args.l0})
    settings = _settings(args, config)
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


def _executor(args):
    if args.scheduler:
        try:
            from distributed import Client
        except ImportError:
            raise InputError("--scheduler needs dask distributed: pip install -e '.[dask]'") from None
        try:
            client = Client(args.scheduler, timeout=10)
        except Exception as exc:  # connection problems are the user's input
            raise InputError(f"--scheduler {args.scheduler}: cannot connect: {exc}") from None
        return contextlib.closing(client), client.get_executor()
    if args.workers is not None and args.workers < 1:
        raise InputError(f"--workers must be at least 1, got {args.workers}")
    most = MAX_WORKERS_PER_CORE * (os.cpu_count() or 1)
    if args.workers is not None and args.workers > most:
        raise InputError(f"--workers {args.workers}: at most {most} ({MAX_WORKERS_PER_CORE} per core of this machine)")
    ex = ProcessPoolExecutor(max_workers=args.workers, initializer=_die_with_parent)
    return ex, ex


def _die_with_parent() -> None:
    """A worker ends when the command does, even when the command is killed (a timeout's
    SIGKILL): Linux's PR_SET_PDEATHSIG; elsewhere the pool's own shutdown."""
    try:
        libc = ctypes.CDLL(None, use_errno=True)
        libc.prctl(1, signal.SIGTERM, 0, 0, 0)  # PR_SET_PDEATHSIG = 1
        if os.getppid() == 1:  # the parent was gone before the call
            os._exit(1)
    except (OSError, AttributeError):
        pass


def _study_options(args, progress, config):
    return StudyOptions(grid=args.grid, span=args.span, seed=args.seed, settings=_settings(args, config),
                        progress=progress)


def cmd_study(args, names=None) -> int:

    if names is None and args.name not in studies.STUDIES:
        raise InputError(f"unknown study {args.name!r} (studies: {', '.join(studies.STUDIES)})")
    model, config = load_for(args.config, args.model_file)
    more = getattr(args, "more", None) or []
    if more and (names is not None or args.name != "designs"):
        raise InputError(f"only the designs study compares several configs (got {len(more) + 1})")
    extra = []
    for path in more:
        m2, c2 = load_for(path, args.model_file)
        if m2.name != model.name:
            raise InputError(f"{path}: model {m2.name} differs from the base config's {model.name}")
        extra.append(c2)
    progress = Progress()
    opts = _study_options(args, progress, config)
    opts.check()
    opts.settings.criteria(model, config)
    owner, executor = _executor(args)
    with owner:
        opts.executor = executor
        out = _out_path(args.out, "directory")
        if names is None:
            results = [studies.run_study(args.name, model, config, opts, out, extra)]
        else:
            results = studies.reproduce(model, config, opts, out)
    progress.done()
    for r in results:
        print(f"{r.title}: {', '.join(str(out / f) for f in r.files)}")
    if names is not None:
        print(f"index: {out / 'index.md'}")
    return 0


def cmd_reproduce(args) -> int:
    return cmd_study(args, names="all")


def cmd_examples(args) -> int:
    """The README's `examples/...` paths for an installed modelgen: the shipped models, configs
    and example firmware, copied into a new directory (renamed into place when complete)."""
    out = _out_path(args.dir, "directory")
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


COMMANDS = {"verify": cmd_verify, "derive": cmd_derive, "build": cmd_build, "simulate": cmd_simulate,
            "study": cmd_study, "reproduce": cmd_reproduce, "examples": cmd_examples}


def _one_line(text: str) -> str:
    return "".join(ch if ch.isprintable() else repr(ch)[1:-1] for ch in text)


def main(argv=None) -> int:
    try:
        args = _parser().parse_args(argv)
        return COMMANDS[args.command](args)
    except InputError as exc:
        # one line whatever the message quotes (a key or path holding a newline)
        print(f"modelgen: error: {_one_line(str(exc))}", file=sys.stderr)
        return 2
    except SystemExit:
        raise
    except BrokenPipeError:  # output piped into head & co.: end quietly (and let the exit flush go nowhere)
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        return 0
    except Exception as exc:  # a bug of ours: one line, the full traceback in a log, exit 3
        fd, log = tempfile.mkstemp(prefix="modelgen-crash-", suffix=".log")
        with open(fd, "w") as fh:
            fh.write(traceback.format_exc())
        print(f"modelgen: internal error: {type(exc).__name__}: {str(exc).splitlines()[0][:200] if str(exc) else ''} "
              f"(full traceback: {log}; please report it)", file=sys.stderr)
        return 3
    except KeyboardInterrupt:
        print("modelgen: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
