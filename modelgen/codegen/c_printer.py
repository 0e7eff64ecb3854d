"""C99 expression printer for float or double, with exact round-tripping literals.

float: every literal has an f suffix and is the shortest decimal that reads back to
the same float32; every math call is the float variant (sinf, cosf, sqrtf, acosf).
double: shortest round-trip double literals (Python's repr).
Small integer powers become multiplications; x^(1/2) becomes sqrt.
"""
from __future__ import annotations

import numpy as np
import sympy as sp
from sympy.printing.c import C99CodePrinter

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
            from modelgen.errors import InputError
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


class CPrinter(C99CodePrinter):
    def __init__(self, scalar: str, names: dict):
        super().__init__({"strict": False, "math_macros": {}})
        self.scalar = scalar
        self.names = names  # sympy Symbol -> C expression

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

    def _print_Mul(self, expr):
        # A fractional coefficient prints as a plain literal (0.5f*x), not as (0.5f)*x.
        coeff, rest = expr.as_coeff_Mul()
        if coeff.is_Rational and not coeff.is_Integer:
            return super()._print_Mul(sp.Mul(sp.Float(float(coeff), precision=53), rest, evaluate=False))
        return super()._print_Mul(expr)
