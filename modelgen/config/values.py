"""Reading a config's text and its numbers, vectors and weights: each problem one InputError line
naming the file and key."""
from __future__ import annotations

import math
import os
import re
import stat
import tomllib
from pathlib import Path

import numpy as np

from modelgen.about import EXAMPLES
from modelgen.errors import InputError
from modelgen.symbolic.model import Model


def builtin_path(name: str) -> Path:
    """The built-in config of a model: examples/NAME.toml (in the checkout or the package)."""
    return EXAMPLES / f"{name}.toml"


def read_text(path: str | Path) -> str:
    try:
        st = os.stat(path)
    except FileNotFoundError:
        raise InputError(f"{path}: config file not found") from None
    except OSError as exc:
        raise InputError(f"{path}: cannot read config: {exc.strerror}") from None
    if not stat.S_ISREG(st.st_mode):  # a FIFO or device would block or never end
        raise InputError(f"{path}: not a regular file")
    if st.st_size > 1 << 20:
        raise InputError(f"{path}: config is {st.st_size} bytes (at most 1 MiB)")
    try:
        return Path(path).read_text(encoding="utf-8")
    except FileNotFoundError:
        raise InputError(f"{path}: config file not found") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise InputError(f"{path}: cannot read config: {exc}") from None


def parse_toml(text: str, where: str) -> dict:
    try:
        return tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise InputError(f"{where}: malformed TOML: {exc}") from None
    except RecursionError:
        raise InputError(f"{where}: malformed TOML: nested too deeply") from None
    except ValueError as exc:  # e.g. an integer of thousands of digits
        raise InputError(f"{where}: malformed TOML: {str(exc).splitlines()[0][:120]}") from None


def check_keys(table: dict, schema: dict, where: str, prefix: str = "") -> None:
    for key, value in table.items():
        full = f"{prefix}{key}"
        if key not in schema:
            raise InputError(f"{where}: unknown key '{full}' (expected one of: {', '.join(schema)})")
        expected = schema[key]
        if isinstance(expected, dict):
            if not isinstance(value, dict):
                raise InputError(f"{where}: '{full}' must be a table")
            check_keys(value, expected, where, full + ".")
        elif expected is float:
            if isinstance(value, bool) or not isinstance(value, (int, float)):
                raise InputError(f"{where}: '{full}' must be a number, got {type(value).__name__}")
        elif expected is int:
            if isinstance(value, bool) or not isinstance(value, int):
                raise InputError(f"{where}: '{full}' must be an integer, got {type(value).__name__}")
        elif expected is bool:
            if not isinstance(value, bool):
                raise InputError(f"{where}: '{full}' must be true or false, got {value!r}")
        elif expected is object:
            pass  # checked where it is read
        elif not isinstance(value, expected):
            raise InputError(f"{where}: '{full}' must be a {expected.__name__}, got {type(value).__name__}")


NUMBER_RANGE = (1e-100, 1e100)   # |value| of any config number (or exactly 0): beyond, LAPACK and float fail


def number(value, where, key) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise InputError(f"{where}: '{key}' must be a number, got {str(value)[:40]!r}")
    try:
        v = float(value)
    except OverflowError:
        raise InputError(f"{where}: '{key}' is too large to be a number") from None
    if not math.isfinite(v):
        raise InputError(f"{where}: '{key}' must be finite, got {value!r}")
    if v != 0 and not (NUMBER_RANGE[0] <= abs(v) <= NUMBER_RANGE[1]):
        raise InputError(f"{where}: '{key}' = {v:g} is outside the supported magnitudes "
                         f"[{NUMBER_RANGE[0]:g}, {NUMBER_RANGE[1]:g}] (or 0)")
    return v


def vector(value, n, where, key) -> np.ndarray:
    if not isinstance(value, list) or len(value) != n:
        raise InputError(f"{where}: '{key}' must be a list of {n} numbers")
    return np.array([number(v, where, f"{key}[{i}]") for i, v in enumerate(value)])


def _matrix(value, n, where, key) -> np.ndarray:
    if not isinstance(value, list) or len(value) != n or not all(isinstance(r, list) for r in value):
        raise InputError(f"{where}: '{key}' must be a {n}x{n} matrix (list of {n} rows)")
    return np.array([vector(r, n, where, f"{key}[{i}]") for i, r in enumerate(value)])


def weight(lqr: dict, full: str, diag: str, bryson: str, n: int, where: str):
    given = [k for k in (full, diag, bryson) if k in lqr]
    if len(given) != 1:
        raise InputError(f"{where}: give exactly one of 'lqr.{full}', 'lqr.{diag}', 'lqr.{bryson}'"
                         + (f" (got {', '.join(given)})" if given else ""))
    key = given[0]
    if key == full:
        return _matrix(lqr[key], n, where, f"lqr.{key}"), "matrix"
    v = vector(lqr[key], n, where, f"lqr.{key}")
    if key == diag:
        return np.diag(v), "diagonal"
    if np.any(v <= 0):
        raise InputError(f"{where}: 'lqr.{key}' entries must be positive (Bryson's rule divides by them)")
    return np.diag(1.0 / v**2), "Bryson"


def quoted(text) -> str:
    """A user's string quoted for a one-line message (control characters escaped)."""
    return repr(str(text)[:80])


def state_value(model: Model, name: str, value, where: str, offset: bool = False) -> float:
    """A state value: a number (SI), or for an angle (unit rad, or rad/s for its rate) a
    string like "5 deg" ("5 deg/s"). ``offset``: an initial offset, at most a full turn for an
    angle (a tolerance, such as a wheel's, may be any size)."""
    states = [s.name for s in model.states]
    if name not in states:
        raise InputError(f"{where}: {name!r} is not a state of {model.name} (states: {', '.join(states)})")
    i = states.index(name)
    n = len(model.coordinates)
    unit = (model.coordinate_units or ("",) * n)[i % n]
    if isinstance(value, str):
        m = re.fullmatch(r"\s*([-+0-9.eE]+)\s*(deg|deg/s)\s*", value)
        want = "deg" if i < n else "deg/s"
        if not m or m.group(2) != want or unit != "rad":
            if unit == "rad":
                hint = f" or a string like \"5 {want}\""
            elif unit:
                hint = f" ({unit})"
            else:  # the fix is in the model file
                hint = (f"; model {model.name} declares no unit for {model.coordinates[i % n].name}: give its "
                        "coordinate_units ('rad' for an angle) to write degrees")
            raise InputError(f"{where}: {name} = {value!r}: give a number in SI units{hint}")
        try:
            v = math.radians(number(float(m.group(1)), where, name))
        except ValueError:
            raise InputError(f"{where}: {name} = {value!r} is not a number of degrees") from None
    else:
        v = number(value, where, name)
    if offset and unit == "rad" and i < n and abs(v) > 2 * math.pi:
        raise InputError(f"{where}: {name} = {value!r} is more than a full turn from the equilibrium "
                         "(|offset| <= 360 deg)")
    return v
