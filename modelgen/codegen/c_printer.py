"""C99 expression printer for float or double, with exact round-tripping literals.

float: every literal has an f suffix and is the shortest decimal that reads back to
the same float32; every math call is the float variant (sinf, cosf, sqrtf, acosf).
double: shortest round-trip double literals (Python's repr).
Small integer powers become multiplications; x^(1/2) becomes sqrt.

With a latency table (``CPrinter.ready``: symbol -> cycles at which it is available), sums and
products are printed as left-to-right chains with their operands in order of availability, so
the last operation waits only for the last operand: C compilers may not reassociate floating
point, so the order printed is the order executed, and on an out-of-order core the critical
path of a kernel shortens (the Minitaur forward dynamics: see benchmarks/dynamics_codegen.py).
"""
from __future__ import annotations

import numpy as np
import sympy as sp
from sympy.printing.c import C99CodePrinter

from modelgen.errors import InputError

MATH_FUNCTIONS = {"sin": "sin", "cos": "cos", "tan": "tan", "asin": "asin", "acos": "acos",
                  "atan": "atan", "atan2": "atan2", "exp": "exp", "log": "log", "sqrt": "sqrt",
                  "Abs": "fabs", "sinh": "sinh", "cosh": "cosh", "tanh": "tanh"}


def c_literal(value: float, scalar: str) -> str:
    """Shortest literal that reads back exactly as ``value`` rounded to ``scalar``."""
    v = float(value)
    if not np.isfinite(v):
        raise ValueError(f"cannot print non-finite constant {v!r} as C")
    if scalar == "float":
        with np.errstate(over="ignore"):
            f = np.float32(v)
        if not np.isfinite(f):
            raise InputError(f"a constant of the design, {v:g}, overflows float: use firmware.scalar = \"double\" "
                             "or smaller values")
        if f == 0:
            return "0.0f"
        a = abs(float(f))
        text = (np.format_float_positional(f, unique=True, trim="0") if 1e-4 <= a < 1e7
                else np.format_float_scientific(f, unique=True, trim="0"))
        assert np.float32(text) == f
        return text + "f"
    text = repr(v)
    if "." not in text and "e" not in text and "inf" not in text:
        text += ".0"
    assert float(text) == v
    return text


# Rough result latencies (cycles) of a current x86-64 or AArch64 core; only their order matters.
LATENCY = {"add": 4, "mul": 4, "div": 15, "sqrt": 18, "call": 40}


class CPrinter(C99CodePrinter):
    def __init__(self, scalar: str, names: dict):
        super().__init__({"strict": False, "math_macros": {}})
        self.scalar = scalar
        self.names = names  # sympy Symbol -> C expression
        self.ready = None   # symbol -> cycles, when printing latency-ordered chains

    @property
    def ready(self):
        return self._ready

    @ready.setter
    def ready(self, table):
        self._ready = table
        self._latency = {}  # expr -> cycles; valid while this table only grows (one kernel)

    def latency(self, expr) -> int:
        """Cycle at which ``expr`` is available, operands chained as _print_Add/_print_Mul print them."""
        if expr not in self._latency:
            self._latency[expr] = self._latency_of(expr)
        return self._latency[expr]

    def _latency_of(self, expr) -> int:
        if expr.is_Number or not expr.free_symbols:
            return -1
        if expr.is_Symbol:
            return self.ready.get(expr, 0)
        if expr.is_Add or expr.is_Mul:
            times = sorted(self.latency(a) for a in expr.args)
            t = times[0]
            for u in times[1:]:
                t = max(t, u) + LATENCY["add" if expr.is_Add else "mul"]
            return t
        if expr.is_Pow:
            base, e = expr.args
            tb = self.latency(base)
            if e.is_Integer and 2 <= int(e) <= 4:
                return tb + LATENCY["mul"] * (int(e) - 1)
            if e.is_Integer and int(e) < 0:
                return tb + LATENCY["div"] + LATENCY["mul"] * (-int(e) - 1)
            if e == sp.S.Half:
                return tb + LATENCY["sqrt"]
            return tb + LATENCY["call"]
        return max(self.latency(a) for a in expr.args) + LATENCY["call"]

    def _ordered(self, args):
        return sorted(args, key=lambda a: (self.latency(a), sp.default_sort_key(a)))

    def _lit(self, value) -> str:
        return c_literal(float(value), self.scalar)

    def _print_Symbol(self, expr):
        if expr in self.names:
            return self.names[expr]
        return expr.name

    def _print_Float(self, expr):
        return self._lit(expr)

    def _print_Integer(self, expr):
        return self._lit(expr)

    def _print_Rational(self, expr):
        return self._lit(expr)

    def _print_NegativeOne(self, expr):
        return self._lit(-1)

    def _print_One(self, expr):
        return self._lit(1)

    def _print_Zero(self, expr):
        return self._lit(0)

    def _print_Half(self, expr):
        return self._lit(0.5)

    def _print_Pi(self, expr):
        return self._lit(np.pi)

    def _call(self, name: str, *args) -> str:
        suffix = "f" if self.scalar == "float" else ""
        return f"{name}{suffix}({', '.join(self._print(a) for a in args)})"

    def _print_Function(self, expr):
        name = type(expr).__name__
        if name not in MATH_FUNCTIONS:
            raise ValueError(f"no C translation for function {name}")
        return self._call(MATH_FUNCTIONS[name], *expr.args)

    _print_sin = _print_cos = _print_tan = _print_asin = _print_acos = _print_atan = _print_Function
    _print_exp = _print_log = _print_sinh = _print_cosh = _print_tanh = _print_atan2 = _print_Function

    def _print_Abs(self, expr):
        return self._call("fabs", expr.args[0])

    def _print_Pow(self, expr):
        base, e = expr.args
        b = self.parenthesize(base, sp.printing.precedence.PRECEDENCE["Mul"] + 1)
        if e.is_Integer and 2 <= int(e) <= 4:
            return "(" + "*".join([b] * int(e)) + ")"
        if e == -1:
            return f"{self._lit(1)}/{b}"
        if e.is_Integer and -4 <= int(e) <= -2:
            return f"{self._lit(1)}/({'*'.join([b] * -int(e))})"
        if e == sp.S.Half:
            return self._call("sqrt", base)
        if e == -sp.S.Half:
            return f"{self._lit(1)}/{self._call('sqrt', base)}"
        return self._call("pow", base, e)

    def _print_Add(self, expr, order=None):
        if self.ready is None:
            return super()._print_Add(expr, order)
        out = ""
        for i, term in enumerate(self._ordered(expr.args)):
            coeff, _ = term.as_coeff_Mul()
            neg = coeff.is_Number and coeff < 0
            text = self.parenthesize(-term if neg else term, sp.printing.precedence.PRECEDENCE["Add"] + 1)
            out = (("-" if neg else "") + text) if i == 0 else out + (" - " if neg else " + ") + text
        return out

    def _print_Mul(self, expr):
        if self.ready is not None and not any(a.is_Pow and a.exp.is_negative for a in expr.args):
            coeff, rest = expr.as_coeff_Mul()
            factors = self._ordered(sp.Mul.make_args(rest))
            prec = sp.printing.precedence.PRECEDENCE["Mul"] + 1
            text = "*".join(self.parenthesize(f, prec) if not f.is_Pow else self._print(f) for f in factors)
            if coeff == 1:
                return text
            if coeff == -1:
                return "-" + text
            return f"{self._lit(coeff)}*{text}"
        # A fractional coefficient prints as a plain literal (0.5f*x), not as (0.5f)*x.
        coeff, rest = expr.as_coeff_Mul()
        if coeff.is_Rational and not coeff.is_Integer:
            return super()._print_Mul(sp.Mul(sp.Float(float(coeff), precision=53), rest, evaluate=False))
        return super()._print_Mul(expr)
