"""Code generation: a ControllerDesign -> files.

Split as in SymForce: ``header`` gathers what to emit (kernels, constants, provenance);
``functions`` builds the C functions' kernels, which ``c_printer`` prints; jinja2 templates in
templates/ lay out the files; ``reference`` is the controller step in numpy and ``selftest``
its known answers in the header; ``firmware`` cross-builds and emulates it on the target.
Only the C backend exists so far.
"""
from modelgen.codegen.header import ABI_VERSION, c_header, model_hash  # noqa: F401
