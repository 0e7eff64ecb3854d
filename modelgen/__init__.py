"""modelgen: from a Lagrangian to a verified controller header.

Pipeline, one stage a module: model -> mechanics -> reduction -> linearization
-> lqr -> codegen -> simulation -> cli.
"""
__version__ = "0.1.0"

from pathlib import Path

# The checkout's root. templates/ and examples/ (the built-in configs, the example firmware)
# live beside the package in a checkout; a wheel maps them into the package as data
# (pyproject: package-dir), so an installed modelgen finds them inside itself.
ROOT = Path(__file__).resolve().parent.parent
_PACKAGE = Path(__file__).resolve().parent


def resource(name: str) -> Path:
    """``templates`` or ``examples``: inside the installed package, else in the checkout."""
    inside = _PACKAGE / name
    return inside if inside.is_dir() else ROOT / name


def in_checkout() -> bool:
    return (ROOT / "pyproject.toml").is_file() and (ROOT / "modelgen").is_dir()


TEMPLATES = resource("templates")
EXAMPLES = resource("examples")

# API names never shadow a submodule (build, verify, lqr, ... are modules)
_API = ("InputError", "Model", "build_files", "checks", "derive", "header", "initial_state", "linearize",
        "load_config", "load_model", "simulate", "write")
__all__ = list(_API) + ["__version__"]


def __getattr__(name):  # the API loads sympy & co. on first use, not on `import modelgen`
    if name in _API:
        from modelgen import api
        return getattr(api, name)
    raise AttributeError(f"module 'modelgen' has no attribute {name!r}")
