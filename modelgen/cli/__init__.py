"""The `modelgen` command line. Bad input: one line on stderr, exit status 2."""
from __future__ import annotations

import argparse
import os
import sys
import tempfile
import traceback

from modelgen.about import __version__
from modelgen.cli.commands import cmd_build, cmd_derive, cmd_examples, cmd_library, cmd_schema, cmd_simulate, cmd_verify
from modelgen.cli.studies import cmd_reproduce, cmd_study, parse_seed, scale_options
from modelgen.errors import InputError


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

    lb = sub.add_parser("library", help="make the config's [library] file: recoveries planned, tracked and their funnels (slow)")
    lb.add_argument("config", help="TOML config with a [library] table")
    lb.add_argument("--model", dest="model_file", help="a Python model file defining MODEL")
    lb.add_argument("--workers", type=int, default=1, help="processes, one direction each (default 1)")

    def sim_options(q):
        q.add_argument("config", nargs="?", help="TOML config (default: built-in Minitaur)")
        q.add_argument("--model", dest="model_file", help="a Python model file defining MODEL")
        q.add_argument("--t-final", type=float, default=None,
                       help="simulated time per run (s; default: the config's simulation.t_final, else 2)")
        q.add_argument("--sensors", choices=["ideal", "paper"], default="ideal",
                       help="ideal sensors, or the paper's (12-bit/9 useful encoders, IMU noise, filtered rates)")
        q.add_argument("--strict-contact", action="store_true", help="classify runs whose toe lifts off as lifted_off, or slips (|GRF_x| > mu GRF_y, mu = 0.8) as slipped")
        q.add_argument("--seed", type=parse_seed, default=2016, help="base seed, 0 <= SEED < 2^63 (default 2016)")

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

    sc = sub.add_parser("schema", help="print the config's JSON Schema (for editors: taplo, Even Better TOML)")
    sc.add_argument("--out", default=None, help="write it to this file instead of printing it")
    e = sub.add_parser("examples", help="copy the shipped example models, configs and firmware into DIR")
    e.add_argument("dir", nargs="?", default="examples", help="a directory that does not exist yet (default examples/)")
    r = sub.add_parser("reproduce", help="run all of the paper's studies into one report directory")
    sim_options(r)
    scale_options(r)
    return p


COMMANDS = {"schema": cmd_schema, "verify": cmd_verify, "derive": cmd_derive, "build": cmd_build, "simulate": cmd_simulate,
            "study": cmd_study, "library": cmd_library, "reproduce": cmd_reproduce, "examples": cmd_examples}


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
