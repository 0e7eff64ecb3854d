"""Where the package finds its data, and its version: the one module every layer may import."""
from pathlib import Path

__version__ = "0.1.0"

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
