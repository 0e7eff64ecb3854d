"""The `modelgen` command line. Bad input: one line on stderr, exit status 2."""
from __future__ import annotations

import argparse
import json
import sys

from modelgen.errors import InputError


class _Parser(argparse.ArgumentParser):
    def error(self, message):  # one line, not argparse's usage block
        raise InputError(f"{message} (see '{self.prog} --help')")


def _parser() -> argparse.ArgumentParser:
    p = _Parser(prog="modelgen", description="From a Lagrangian to a verified controller header.")
    sub = p.add_subparsers(dest="command", required=True, parser_class=_Parser)

    v = sub.add_parser("verify", help="check derivations against the paper, the lemma, CasADi")
    v.add_argument("--model", default="minitaur", help="built-in model name or model file (default minitaur)")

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
    return p


def cmd_verify(args) -> int:
    from modelgen import models
    from modelgen.verify import checks

    model = models.resolve(args.model)
    failed = 0
    for check in checks(model):
        name, ok, detail = check()
        print(f"{'PASS' if ok else 'FAIL'}  {name}" + (f"  ({detail})" if detail and ok else ""))
        if not ok:
            failed += 1
            for line in str(detail).splitlines():
                print(f"      {line}")
    return 1 if failed else 0


def derivation_dict(model) -> dict:
    import sympy as sp

    from modelgen.linearization import linearize
    from modelgen.mechanics import derive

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
    import sympy as sp

    from modelgen import models
    from modelgen.linearization import linearize
    from modelgen.mechanics import derive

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
    from modelgen.build import run_build
    return run_build(args.config, args.model_file, args.out, args.check)


COMMANDS = {"verify": cmd_verify, "derive": cmd_derive, "build": cmd_build}


def main(argv=None) -> int:
    try:
        args = _parser().parse_args(argv)
        return COMMANDS[args.command](args)
    except InputError as exc:
        print(f"modelgen: error: {exc}", file=sys.stderr)
        return 2
    except BrokenPipeError:  # output piped into head & co.
        return 0
    except KeyboardInterrupt:
        print("modelgen: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
