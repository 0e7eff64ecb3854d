"""Errors the CLI reports as one line with exit status 2."""


class InputError(Exception):
    """Bad user input: a config, a model file, an option. The message says what and where."""


class ModelError(InputError, ValueError):
    """A model declaration that cannot work (a model file's mistake), said in one line."""


class UnstableLoopError(InputError):
    """The sampled loop a header would run (its estimator and gains) is unstable: a build refuses
    it unless [lqr] allow_unstable; a design search scores such a candidate as no basin."""


class VerificationError(Exception):
    """A check that the tool performs on a model failed (e.g. not an equilibrium)."""


class LQRRefusedError(InputError):
    """The LQR problem of a config has no solution (not stabilizable, Q or R not definite, ...);
    a design search scores such a candidate as no basin."""
