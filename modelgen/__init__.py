"""modelgen: from a Lagrangian to a verified controller header.

The package is the pipeline, one folder a layer, every import pointing down (README,
"Architecture"): symbolic -> config -> design -> codegen -> sim -> studies -> build -> cli/api.
"""
from modelgen.about import EXAMPLES, ROOT, TEMPLATES, __version__, in_checkout, resource  # noqa: F401

# API names never shadow a submodule (build, verify, sim, ... are modules)
_API = ("InputError", "Model", "build_files", "checks", "derive", "header", "initial_state", "linearize",
        "linearize_numeric", "load_config", "load_model", "simulate", "write")
__all__ = list(_API) + ["__version__"]


def __getattr__(name):
    # PEP 562: `import modelgen` stays light; the API (and sympy with it) loads on first use.
    # The package root is not a layer; this is its one function-level import.
    if name in _API:
        from modelgen import api
        return getattr(api, name)
    raise AttributeError(f"module 'modelgen' has no attribute {name!r}")
