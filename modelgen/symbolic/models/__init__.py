"""Built-in models and loading of user model files."""
from __future__ import annotations

import importlib
import importlib.util
import re
from pathlib import Path

from modelgen.errors import InputError
from modelgen.symbolic.model import Model
from modelgen.symbolic.models import cart_pendulum

BUILTIN = ("minitaur", "minitaur_legs", "acrobot", "lemma_acrobot")
FAMILY = re.compile(r"cart_pendulum_([1-9][0-9]?)")  # cart_pendulum_N: N links on a cart (scale)


def is_builtin(name: str) -> bool:
    m = FAMILY.fullmatch(name)
    return name in BUILTIN or bool(m and int(m.group(1)) <= cart_pendulum.MAX_LINKS)


def get(name: str) -> Model:
    """A built-in model by name (or cart_pendulum_N, N = 1 ... 20)."""
    if not is_builtin(name):
        raise InputError(f"unknown model {name!r} (built-in models: {', '.join(BUILTIN)}, "
                         f"cart_pendulum_N for N = 1 ... {cart_pendulum.MAX_LINKS})")
    m = FAMILY.fullmatch(name)
    if m:
        return cart_pendulum.model(int(m.group(1)))
    return importlib.import_module(f"modelgen.symbolic.models.{name}").MODEL


def module(name: str):
    """The module of a built-in model (its named symbols beside MODEL), loaded on first use as
    get() loads it: minitaur_legs works out its 5-bar at import (0.2 s)."""
    if name not in BUILTIN:
        raise InputError(f"unknown model {name!r} (built-in models: {', '.join(BUILTIN)})")
    return importlib.import_module(f"modelgen.symbolic.models.{name}")


def load_file(path: str | Path) -> Model:
    """A user model: a Python file defining ``MODEL = Model(...)``."""
    path = Path(path)
    if not path.is_file():
        raise InputError(f"{path}: model file not found or not readable")
    if path.suffix != ".py":
        raise InputError(f"{path}: a model file is Python source ending in .py")
    spec = importlib.util.spec_from_file_location(f"modelgen_user_{path.stem}", path)
    module = importlib.util.module_from_spec(spec)
    try:
        spec.loader.exec_module(module)
    except SystemExit as exc:  # the file ended the program: nothing was declared
        raise InputError(f"{path}: the model file called sys.exit({exc.code!r}) while loading") from None
    except Exception as exc:  # a user's file: any failure is bad input, reported in one line
        msg = str(exc).splitlines()[0] if str(exc) else ""
        raise InputError(f"{path}: cannot load model file: {type(exc).__name__}: {msg}") from None
    model = getattr(module, "MODEL", None)
    if not isinstance(model, Model):
        raise InputError(f"{path}: model file must define MODEL = modelgen.symbolic.model.Model(...)")
    return model


def resolve(name_or_path: str) -> Model:
    """A built-in name, or a path to a model file (anything ending in .py)."""
    if name_or_path.endswith(".py") or "/" in name_or_path:
        return load_file(name_or_path)
    return get(name_or_path)
