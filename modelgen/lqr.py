"""LQR under its documented name (``from modelgen.lqr import lqr``: MATLAB's K, S, E = lqr(A, B, Q, R)).
It lives in modelgen.design.lqr."""
from modelgen.design.lqr import (Design, DesignError, c2d, c2d_lqr, cap_derivative_gains, check_problem,  # noqa: F401
                                 controllability_matrix, design, dlqr, is_controllable, is_detectable, is_stabilizable,
                                 kalman_rank, lqr, pbh_uncontrollable_modes)
