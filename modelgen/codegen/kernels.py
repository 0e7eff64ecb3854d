"""Straight-line kernels: sympy outputs -> CSE'd assignments, with operation counts.

A kernel is what one generated C function computes: local temporaries (from common
subexpression elimination across all outputs) and output assignments. Numeric
parameter values are folded in before CSE, so constant subexpressions cost nothing.
"""
from __future__ import annotations

from collections import Counter
from dataclasses import dataclass, field

import sympy as sp

OP_NAMES = {"ADD": "add", "SUB": "add", "MUL": "mul", "DIV": "div", "NEG": "neg", "POW": "pow",
            "SIN": "sin", "COS": "cos", "TAN": "tan", "SQRT": "sqrt", "ACOS": "acos", "ASIN": "asin",
            "ATAN": "atan", "ATAN2": "atan2", "EXP": "exp", "LOG": "log", "ABS": "fabs"}


def count_ops(exprs) -> Counter:
    """Floating-point operations as the C printer emits them (x^2 as one mul, sqrt as a call)."""
    total = Counter()
    for e in exprs:
        _count(sp.sympify(e), total)
    return total


def _count(e, c: Counter):
    if e.is_Atom:
        return
    if e.is_Add:
        c["add"] += len(e.args) - 1
    elif e.is_Mul:
        num = [a for a in e.args if not (a.is_Pow and a.exp.is_negative)]
        den = [a for a in e.args if a.is_Pow and a.exp.is_negative]
        if num and num[0] == -1:
            num = num[1:]
            c["neg"] += 1 if len(num) <= 1 else 0
        c["mul"] += max(len(num) - 1, 0)
        c["div"] += 1 if den else 0
        c["mul"] += max(len(den) - 1, 0)
        for a in den:
            _count(sp.Pow(a.base, -a.exp), c)
        for a in num:
            _count(a, c)
        return
    elif e.is_Pow:
        n = e.exp
        if n.is_Integer and 2 <= abs(int(n)) <= 4:
            c["mul"] += abs(int(n)) - 1
            c["div"] += 1 if n < 0 else 0
        elif abs(n) == sp.S.Half:
            c["sqrt"] += 1
            c["div"] += 1 if n < 0 else 0
        elif n == -1:
            c["div"] += 1
        else:
            c["pow"] += 1
        _count(e.base, c)
        return
    elif isinstance(e, sp.Function):
        c[type(e).__name__.lower().replace("abs", "fabs")] += 1
    for a in e.args:
        _count(a, c)


@dataclass
class Kernel:
    temporaries: list = field(default_factory=list)  # [(Symbol, expr)]
    outputs: list = field(default_factory=list)      # [(C lvalue, expr)]

    @property
    def ops(self) -> Counter:
        return count_ops([e for _, e in self.temporaries] + [e for _, e in self.outputs])


def fold(expr, values: dict):
    """Substitute numeric parameter values (as exact binary Floats) into ``expr``."""
    subs = {s: sp.Float(float(v), precision=53) if not float(v).is_integer() else sp.Integer(int(v))
            for s, v in values.items()}
    return sp.sympify(expr).xreplace(subs)


def normalize_numbers(expr):
    """pi becomes a number (so pi/2 folds); integral Floats become Integers (1.0*x is x)."""
    expr = sp.sympify(expr).xreplace({sp.pi: sp.Float(float(sp.pi), precision=53)})
    subs = {a: sp.Integer(int(float(a))) for a in expr.atoms(sp.Float) if float(a).is_integer()}
    return expr.xreplace(subs) if subs else expr


def share_trig(expr):
    """Rewrite sin/cos of sums and differences of symbols (sin(gamma - phi)) by the
    angle-sum identities, so every angle needs one sin and one cos call, shared by CSE."""
    expr = sp.sympify(expr)
    repl = {}
    for f in expr.atoms(sp.sin, sp.cos):
        arg = f.args[0]
        if arg.is_Add and all(a.is_Symbol or (a.is_Mul and len(a.args) == 2 and a.args[0] == -1 and a.args[1].is_Symbol)
                              for a in arg.args):
            repl[f] = sp.expand_trig(f)
    return expr.xreplace(repl) if repl else expr


def cse_kernel(targets, exprs, prefix: str = "t", trig_identities: bool = True) -> Kernel:
    """Common subexpressions across all outputs, in a deterministic canonical order.

    Bases of small integer powers that are not symbols (sin(x)^2) become temporaries too,
    since the printer writes x^2 as x*x."""
    exprs = [normalize_numbers(e) for e in exprs]
    if trig_identities:
        exprs = [share_trig(e) for e in exprs]
    names = sp.numbered_symbols(prefix, real=True)
    replacements, reduced = sp.cse(exprs, symbols=names, order="canonical")
    replacements, reduced = _hoist_power_bases(list(replacements), list(reduced), names)
    return Kernel(replacements, list(zip(targets, reduced)))


def _hoist_power_bases(replacements, reduced, names):
    found = set()
    for e in [e for _, e in replacements] + list(reduced):
        found |= {p.base for p in e.atoms(sp.Pow)
                  if p.exp.is_Integer and 2 <= abs(int(p.exp)) <= 4 and not p.base.is_Symbol}
    if not found:
        return replacements, reduced
    # inner bases first, so a base that contains another refers to its temporary
    order = sorted(found, key=lambda b: (sp.count_ops(b), sp.default_sort_key(b)))
    subs = {b: next(names) for b in order}
    defs = [(subs[b], b.xreplace({k: v for k, v in subs.items() if k != b})) for b in order]
    out, pending = [], list(defs)
    for sym, e in replacements:
        e = e.xreplace(subs)
        for item in [d for d in pending if d[0] in e.free_symbols]:
            out.append(item)  # defined right before its first use; its inputs precede it
            pending.remove(item)
        out.append((sym, e))
    return out + pending, [e.xreplace(subs) for e in reduced]


def ldl_solve(M: sp.Matrix, rhs: sp.Matrix, prefix: str = "s"):
    """Straight-line LDL^T solve of M a = rhs for symmetric positive definite M.

    Returns (assignments, solution symbols). Structural zeros of M are kept out of
    the arithmetic; one division per pivot.
    """
    n = M.rows
    names = iter(sp.numbered_symbols(prefix, real=True))
    steps = []

    def let(expr):
        expr = sp.expand(expr) if expr.is_Add else expr
        if expr.is_Atom or expr.is_Symbol:
            return expr
        s = next(names)
        steps.append((s, expr))
        return s

    Lm = [[sp.Integer(0)] * n for _ in range(n)]
    D, invD = [None] * n, [None] * n
    for j in range(n):
        D[j] = let(M[j, j] - sum((Lm[j][k] ** 2 * D[k] for k in range(j)), sp.Integer(0)))
        invD[j] = let(1 / D[j])
        for i in range(j + 1, n):
            Lm[i][j] = let((M[i, j] - sum((Lm[i][k] * Lm[j][k] * D[k] for k in range(j)), sp.Integer(0)))
                           * invD[j])
    z = [None] * n
    for i in range(n):
        z[i] = let(rhs[i] - sum((Lm[i][k] * z[k] for k in range(i)), sp.Integer(0)))
    a = [None] * n
    for i in reversed(range(n)):
        a[i] = let(z[i] * invD[i] - sum((Lm[k][i] * a[k] for k in range(i + 1, n)), sp.Integer(0)))
    return steps, a
