"""Straight-line kernels: sympy outputs -> CSE'd assignments, with operation counts.

A kernel is what one generated C function computes: local temporaries (from common
subexpression elimination across all outputs) and output assignments. Numeric
parameter values are folded in before CSE, so constant subexpressions cost nothing.
"""
from __future__ import annotations

from collections import Counter
from dataclasses import dataclass, field

import sympy as sp

from modelgen.symbolic.mechanics import tidy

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


def cse_kernel(targets, exprs, prefix: str = "t", trig_identities: bool = True) -> Kernel:
    """Common subexpressions across all outputs, in a deterministic canonical order.

    Before CSE, as temporaries: sin/cos of sums of angles rewritten by the angle-sum
    identities (so every angle needs one sin and one cos); sin(a) and cos(a) of every
    angle that has both (the printer pairs them into one sincos call); one reciprocal per
    denominator (one division each). After CSE: bases of small integer powers that are
    not symbols, since the printer writes x^2 as x*x."""
    exprs = [normalize_numbers(e) for e in exprs]
    names = sp.numbered_symbols(prefix, real=True)
    defs = []
    for stage in ((_trig_sums,) if trig_identities else ()) + (_trig_pairs, _reciprocals):
        n = len(exprs)
        allx, more = stage(exprs + [d for _, d in defs], names)
        exprs, defs = allx[:n], [(s, d) for (s, _), d in zip(defs, allx[n:])] + more
    nd = len(defs)
    replacements, reduced = sp.cse([d for _, d in defs] + exprs, symbols=names, order="canonical")
    assignments = list(replacements) + [(s, e) for (s, _), e in zip(defs, reduced[:nd])]
    assignments, outs = _hoist_power_bases(assignments, list(reduced[nd:]), names)
    assignments, outs = _prune(assignments, outs)
    return Kernel(_topological(assignments), list(zip(targets, outs)))


def _prune(assignments, outs):
    """Drop aliases (t1 := t4) and temporaries no output needs."""
    assignments = list(assignments)
    while True:
        alias = next(((s, e) for s, e in assignments if e.is_Atom), None)
        if alias is None:
            break
        s, e = alias
        assignments = [(a, b.xreplace({s: e})) for a, b in assignments if a != s]
        outs = [o.xreplace({s: e}) for o in outs]
    needed = set().union(*(o.free_symbols for o in outs)) if outs else set()
    for sym, e in reversed(_topological(assignments)):
        if sym in needed:
            needed |= e.free_symbols
    return [(a, b) for a, b in assignments if a in needed], outs


def _is_angle_sum(arg) -> bool:
    return arg.is_Add and all(a.is_Symbol or (a.is_Mul and len(a.args) == 2 and a.args[0] == -1 and a.args[1].is_Symbol)
                              for a in arg.args)


def _trig_sums(exprs, names):
    """sin(a - b) -> t := sin a cos b - cos a sin b (and cos likewise)."""
    found = sorted({f for e in exprs for f in e.atoms(sp.sin, sp.cos) if _is_angle_sum(f.args[0])},
                   key=sp.default_sort_key)
    subs = {f: next(names) for f in found}
    return [e.xreplace(subs) for e in exprs], [(subs[f], sp.expand_trig(f)) for f in found]


def _trig_pairs(exprs, names):
    """sin(a) and cos(a), where both occur, become temporaries (printed as one sincos)."""
    sins = {f.args[0] for e in exprs for f in e.atoms(sp.sin)}
    coss = {f.args[0] for e in exprs for f in e.atoms(sp.cos)}
    subs = {}
    for a in sorted(sins & coss, key=sp.default_sort_key):
        subs[sp.sin(a)] = next(names)
        subs[sp.cos(a)] = next(names)
    return [e.xreplace(subs) for e in exprs], [(v, k) for k, v in subs.items()]


def _reciprocals(exprs, names):
    """b^-k -> r^k with one temporary r := 1/b per (non-numeric) base b."""
    bases = {p.base for e in exprs for p in e.atoms(sp.Pow) if p.exp.is_Integer and p.exp < 0}
    bases = sorted((b for b in bases if not b.is_Number), key=lambda b: (sp.count_ops(b), sp.default_sort_key(b)))
    recips = {b: next(names) for b in bases}

    def swap(e):
        return e.replace(lambda x: x.is_Pow and x.exp.is_Integer and x.exp < 0 and x.base in recips,
                         lambda x: recips[x.base] ** (-x.exp))
    return [swap(e) for e in exprs], [(recips[b], 1 / swap(b)) for b in bases]


def _hoist_power_bases(assignments, reduced, names):
    found = set()
    for e in [e for _, e in assignments] + list(reduced):
        found |= {p.base for p in e.atoms(sp.Pow)
                  if p.exp.is_Integer and 2 <= abs(int(p.exp)) <= 4 and not p.base.is_Symbol}
    order = sorted(found, key=lambda b: (sp.count_ops(b), sp.default_sort_key(b)))
    subs = {b: next(names) for b in order}
    defs = [(subs[b], b.xreplace({k: v for k, v in subs.items() if k != b})) for b in order]
    return [(s, e.xreplace(subs)) for s, e in assignments] + defs, [e.xreplace(subs) for e in reduced]


def _topological(assignments):
    """Order assignments so each follows the ones it uses (stable otherwise)."""
    defined = {s for s, _ in assignments}
    done, out, pending = set(), [], list(assignments)
    while pending:
        ready = [item for item in pending if (item[1].free_symbols & defined) <= done]
        if not ready:
            raise ValueError("cyclic temporaries in kernel")
        for item in ready:
            out.append(item)
            done.add(item[0])
            pending.remove(item)
    return out


def symbolic_ldl(M: sp.Matrix, simplify=None):
    """M = L D L^T with unit lower-triangular L, each entry simplified as it is formed.

    Done on the symbolic mass matrix before numbers are folded in, so identities such as
    cos^2 + sin^2 = 1 can make pivots constant (for the Minitaur the last pivot is I_b):
    a structured closed-form solve instead of a generic one."""

    simplify = simplify or (lambda e: sp.factor_terms(sp.cancel(tidy(sp.together(e)))))
    n = M.rows
    L = sp.eye(n)
    D = [sp.Integer(0)] * n
    for j in range(n):
        D[j] = simplify(M[j, j] - sum((L[j, k] ** 2 * D[k] for k in range(j)), sp.Integer(0)))
        for i in range(j + 1, n):
            L[i, j] = simplify((M[i, j] - sum((L[i, k] * L[j, k] * D[k] for k in range(j)), sp.Integer(0))) / D[j])
    return L, D


def ldl_substitution(L: sp.Matrix, invD, rhs, prefix: str = "s"):
    """Straight-line forward/back substitution with given L and 1/D (symbols or numbers)."""
    n = L.rows
    names = iter(sp.numbered_symbols(prefix, real=True))
    steps = []

    def let(expr):
        if expr.is_Atom:
            return expr
        sym = next(names)
        steps.append((sym, expr))
        return sym

    z = [None] * n
    for i in range(n):
        z[i] = let(rhs[i] - sum((L[i, k] * z[k] for k in range(i)), sp.Integer(0)))
    a = [None] * n
    for i in reversed(range(n)):
        a[i] = let(z[i] * invD[i] - sum((L[k, i] * a[k] for k in range(i + 1, n)), sp.Integer(0)))
    return steps, a
