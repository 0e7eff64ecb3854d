"""The model API under its documented name (``from modelgen.model import Model, Parameter, dot``):
user model files written against it keep working. It lives in modelgen.symbolic.model."""
from modelgen.symbolic.model import Model, Parameter, ddot, dot, explicit, time_derivative  # noqa: F401
