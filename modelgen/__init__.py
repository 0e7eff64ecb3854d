"""modelgen: from a Lagrangian to a verified controller header.

Pipeline, one stage a module: model -> mechanics -> reduction -> linearization
-> lqr -> codegen -> simulation -> cli.
"""
__version__ = "0.1.0"

from pathlib import Path

# The checkout's root: templates/ and examples/ (the built-in configs) live beside the
# package, so modelgen runs from a checkout (pip install -e .), as its README says.
ROOT = Path(__file__).resolve().parent.parent
