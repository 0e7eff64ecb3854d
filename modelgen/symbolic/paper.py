"""Reference equations transcribed from Topping et al., SPIE 2016 (corrected form of
../shared/spec/paper.md). Written by hand, independently of the derivation, so the
tool can check what it derives against what the paper states."""
import sympy as sp

l, gamma, phi = sp.symbols("l gamma phi", real=True)
l_dot, gamma_dot, phi_dot = sp.symbols("l_dot gamma_dot phi_dot", real=True)
l_ddot, gamma_ddot, phi_ddot = sp.symbols("l_ddot gamma_ddot phi_ddot", real=True)
m, I_b, L, g, L1, L2, delta = sp.symbols("m I_b L g L1 L2 delta", positive=True)
F, tau = sp.symbols("F tau", real=True)
c, s = sp.cos(gamma - phi), sp.sin(gamma - phi)

# Eq. 14-16, each as (left-hand side, right-hand side).
EQUATIONS_OF_MOTION = (
    (m * l_ddot + m * L / 2 * c * phi_ddot - m * l * gamma_dot**2 + m * L / 2 * s * phi_dot**2
     + m * g * sp.cos(gamma), F),
    (m * l**2 * gamma_ddot - m * L * l / 2 * s * phi_ddot + 2 * m * l * l_dot * gamma_dot
     + m * L * l / 2 * c * phi_dot**2 - m * g * l * sp.sin(gamma), tau),
    (m * L / 2 * c * l_ddot - m * L * l / 2 * s * gamma_ddot + (I_b + m * L**2 / 4) * phi_ddot
     - m * L * l / 2 * c * gamma_dot**2 - m * L * l_dot * s * gamma_dot + m * L * g / 2 * sp.cos(phi), -tau),
)


def linearization():
    """A, B of eq. 29-30 in the deviation coordinates of eq. 28."""
    A = sp.zeros(6, 6)
    A[0, 3] = A[1, 4] = A[2, 5] = 1
    A[4, 1] = (I_b * g + m * g * L**2 / 4) / (I_b * delta)
    A[4, 2] = -(m * g * L**2 / 4) / (I_b * delta)
    A[5, 1] = -(m * g * L / 2) / I_b
    A[5, 2] = (m * g * L / 2) / I_b
    B = sp.zeros(6, 2)
    B[3, 0] = 1 / m
    B[4, 1] = (I_b + m * L * delta / 2 + m * L**2 / 4) / (I_b * m * delta**2)
    B[5, 1] = -(delta + L / 2) / (I_b * delta)
    return A, B


# Eq. 1 (leg length from the motor-angle difference).
theta1, theta2 = sp.symbols("theta1 theta2", real=True)
LEG_LENGTH = L1 * sp.cos((theta2 - theta1) / 2) + sp.sqrt(L2**2 - L1**2 * sp.sin((theta2 - theta1) / 2) ** 2)
# Eq. 3-4 (motor angles from leg length and angle).
MOTOR_ANGLES = (
    sp.pi / 2 - (gamma - phi) - sp.acos((l**2 + L1**2 - L2**2) / (2 * L1 * l)),
    sp.pi / 2 - (gamma - phi) + sp.acos((l**2 + L1**2 - L2**2) / (2 * L1 * l)),
)
