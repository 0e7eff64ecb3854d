"""A steady-state discrete Kalman filter for the stance model (issue 12, section 2: LQG).

Designed from the same linear model as the LQR, at the loop rate: x_{k+1} = Ad x_k + Bd u_k + w_k,
y_k = C x_k + v_k, in deviations from upright. The measurements are what the sensors give
independently of each other:

    y = (l, beta = gamma - phi, phi, phi' + b)

l and beta from the two motor encoders alone (through the 5-bar), phi from the IMU, phi' from the
rate gyro. Their noise R_n is the sensors' (encoder quantisation and noisy counts through the
5-bar's Jacobian, the IMU's RMS pitch error, the gyro's noise density over the loop rate); the
process noise W = G diag(sigma_a^2) G' dt enters as white accelerations sigma_a per coordinate
(G = d x_{k+1} / d q'' over one period), the filter's tuning knob.

The filter is the predictor-corrector form the firmware runs each tick:
    x+ = x- + L (y - C x-),   u = -K x+,   x-_next = Ad x+ + Bd u,
with L = P C' (C P C' + R_n)^-1 from the DARE of (Ad', C'). By the separation principle the
closed loop's eigenvalues are those of Ad - Bd K and of the estimator error, (I - L C) Ad.
With a gyro the filter's state carries the gyro's bias b as well (a random walk), which the IMU
pitch makes observable; an unestimated bias walks the stance along the LQR's weak direction.
"""
from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from types import SimpleNamespace

import numpy as np
from scipy.linalg import solve_discrete_are, solve_discrete_lyapunov

from modelgen.config import PITCH_FILTER_TAU
from modelgen.design import precise
from modelgen.design.gains import round_sig
from modelgen.errors import InputError
from modelgen.spec import paper_sensors
from modelgen.symbolic.kinematics import FiveBarLeg
from modelgen.symbolic.linearization import equilibrium_values

MEASUREMENTS = ("l", "beta = gamma - phi", "phi (IMU)", "phi' (gyro)")


@dataclass(frozen=True)
class KalmanDesign:
    Ad: np.ndarray
    Bd: np.ndarray
    C: np.ndarray
    W: np.ndarray           # process noise covariance per period
    V: np.ndarray           # measurement noise covariance
    L: np.ndarray           # corrector gain (nx, ny)
    P_prior: np.ndarray     # stationary a-priori error covariance
    P_post: np.ndarray      # stationary a-posteriori error covariance (I - L C) P_prior
    eig_estimator: np.ndarray   # eig((I - L C) Ad)
    eig_controller: np.ndarray  # eig(Ad - Bd K)
    # the transient after a seed (transient_gains): the time-varying gain at the knots
    # L_ticks (corrections since the seed, from 1), linear between, L from L_ticks[-1] on
    L_ticks: np.ndarray = field(default_factory=lambda: np.zeros(0, int))
    L_table: np.ndarray = field(default_factory=lambda: np.zeros((0, 0, 0)))
    P_seed: np.ndarray | None = None   # the seeded estimate's error covariance the transient starts from

    @property
    def spectral_radius(self) -> float:
        return float(max(np.abs(self.eig_estimator).max(), np.abs(self.eig_controller).max()))


def stance_measurement_matrix(model) -> np.ndarray:
    names = [q.name for q in model.coordinates]
    il, ig, ip = (names.index(model.extras[k]) for k in ("leg_length", "leg_angle", "pitch"))
    n = len(names)
    C = np.zeros((4, 2 * n))
    C[0, il] = 1.0
    C[1, ig], C[1, ip] = 1.0, -1.0
    C[2, ip] = 1.0
    C[3, n + ip] = 1.0
    return C


def encoder_noise_std(sensors) -> float:
    """RMS error of one motor angle: quantisation (uniform over one count) plus the noisy low
    counts (uniform over +-k counts, k = 2^(bits - useful) / 2, as the simulator draws them)."""
    if not sensors.encoder_bits:
        return 0.0
    lsb = 2 * np.pi / 2 ** sensors.encoder_bits
    k = (2 ** (sensors.encoder_bits - sensors.encoder_useful_bits)) // 2
    return float(lsb * np.sqrt(1 / 12 + ((2 * k + 1) ** 2 - 1) / 12))


def measurement_noise(model, cfg, sensors, gyro_noise_density: float) -> np.ndarray:
    """R_n of y = (l, beta, phi, phi') at the loop rate (a floor of 1e-12 in each unit keeps it
    positive definite for ideal sensors)."""
    L1, L2 = (cfg.parameters[k] for k in model.extras["leg"])
    leg = FiveBarLeg(L1, L2)
    x_eq, _ = equilibrium_values(model, cfg.parameters)
    names = [q.name for q in model.coordinates]
    l0 = float(x_eq[names.index(model.extras["leg_length"])])
    s_th = encoder_noise_std(sensors)
    # l depends on (theta2 - theta1)/2 and beta on (theta1 + theta2)/2: each on the mean or the
    # half-difference of two independent angles, std s_th / sqrt(2)
    h = 1e-6
    th = np.ravel(leg.inverse_numeric(l0, 0.0, 0.0))
    l_of = lambda half: L1 * np.cos(half) + np.sqrt(L2**2 - L1**2 * np.sin(half) ** 2)
    half = (th[1] - th[0]) / 2
    dl = abs(l_of(half + h) - l_of(half - h)) / (2 * h)
    var = [(dl * s_th) ** 2 / 2, s_th**2 / 2, sensors.imu_noise_rms**2,
           (gyro_noise_density**2 / cfg.dt) if gyro_noise_density > 0 else 0.0]
    return np.diag(np.maximum(var, 1e-12))


def process_noise(model, cfg, Ad, Bd, sigma_a) -> np.ndarray:
    n = len(model.coordinates)
    sigma_a = np.asarray(sigma_a, float)
    if sigma_a.shape != (n,) or np.any(~np.isfinite(sigma_a)) or np.any(sigma_a <= 0):
        raise InputError(f"{cfg.source}: estimator process noise needs {n} positive accelerations "
                         f"(one per coordinate), got {sigma_a.tolist()}")
    dt = cfg.dt
    # a constant acceleration a over one period moves (q, q') by (a dt^2 / 2, a dt)
    G = np.vstack([np.eye(n) * dt**2 / 2, np.eye(n) * dt])
    return precise.product(G, np.diag(sigma_a**2), G.T) / dt


# the gyro's bias as a random walk (rad/s per sqrt(s)): our assumption, of the order of the
# MPU-6000's bias drift over minutes; the filter estimates the bias (an unmodelled bias walks the
# stance along the LQR's weakly held direction)
GYRO_BIAS_WALK = 1e-4


def kalman(model, cfg, design, sensors, gyro_noise_density: float | None, sigma_a,
           bias_walk: float = GYRO_BIAS_WALK) -> KalmanDesign:
    """The steady-state filter for ``design`` (lqr.design's result) and these sensors; without a
    gyro (``gyro_noise_density`` None) the measurements are (l, gamma - phi, phi). With a gyro the
    state is augmented by the gyro's bias b (y_4 = phi' + b, b a random walk); the controller uses
    the first 2n entries."""
    if not model.extras.get("leg"):
        raise InputError(f"{cfg.source}: the Kalman filter is defined for the stance model's sensors "
                         f"(model {model.name} has no 5-bar leg)")
    Ad, Bd = np.asarray(design.Ad, float), np.asarray(design.Bd, float)
    nx0 = Ad.shape[0]
    ny = 3 if gyro_noise_density is None else 4
    C = stance_measurement_matrix(model)[:ny]
    V = measurement_noise(model, cfg, sensors, gyro_noise_density or 0.0)[:ny, :ny]
    W = process_noise(model, cfg, Ad, Bd, sigma_a)
    if ny == 4:
        Ad = np.block([[Ad, np.zeros((nx0, 1))], [np.zeros((1, nx0)), np.ones((1, 1))]])
        Bd = np.vstack([Bd, np.zeros((1, Bd.shape[1]))])
        C = np.hstack([C, np.array([[0.0], [0.0], [0.0], [1.0]])])
        W = np.block([[W, np.zeros((nx0, 1))], [np.zeros((1, nx0)), np.full((1, 1), bias_walk**2 * cfg.dt)]])
    _check_detectable(Ad, C, cfg)
    try:
        P = solve_discrete_are(Ad.T, C.T, W, V)
    except (np.linalg.LinAlgError, ValueError) as exc:
        raise InputError(f"{cfg.source}: Kalman filter design failed: {exc}") from None
    # refined so that the header and report.json do not depend on the host (design.precise)
    P, _ = precise.refine_dare(Ad.T, C.T, W, V, np.zeros((len(Ad), len(C))), P)
    L, P_post = precise.filter_gain(P, C, V)
    nx = Ad.shape[0]
    eig_e = precise.eigvals(precise.product(np.eye(nx) - precise.product(L, C), Ad))
    K = np.asarray(design.K_discrete, float)
    eig_c = precise.eigvals(Ad[:nx0, :nx0] - precise.product(Bd[:nx0], K))
    return KalmanDesign(Ad, Bd, C, W, V, L, P, P_post, eig_e, eig_c)


def _check_detectable(Ad, C, cfg):
    """PBH: every eigenvalue of Ad with |z| >= 1 must be seen by C (detectability)."""
    nx = Ad.shape[0]
    for z in np.linalg.eigvals(Ad):
        if abs(z) >= 1 - 1e-9:
            M = np.vstack([Ad - z * np.eye(nx), C])
            if np.linalg.matrix_rank(M, tol=1e-9 * max(1.0, np.abs(M).max())) < nx:
                raise InputError(f"{cfg.source}: the measurements ({', '.join(MEASUREMENTS[:C.shape[0]])}) do not observe the "
                                 f"mode at z = {z:.6g} of the sampled model: no stable estimator")


def noise_sensors(cfg):
    """The sensors the config's [estimator] assumes (simulation.Sensors): the encoders'
    counts_per_rev bits ([encoder], else 12) with estimator.encoder_useful_bits useful, the IMU
    pitch error estimator.imu_noise_rms."""
    bits = int(round(np.log2(cfg.encoder.counts_per_rev))) if cfg.encoder is not None else 12
    est = cfg.estimator
    return dataclasses.replace(paper_sensors(est.encoder_useful_bits), encoder_bits=bits,
                               imu_noise_rms=est.imu_noise_rms)


def header_filter(model, cfg, Ad, Bd, gains) -> KalmanDesign:
    """The filter the header runs for ``cfg``'s [estimator] kind = "kalman": designed from the
    sampled model (Ad, Bd as report.json rounds them) for the config's sensor noise (IMU pitch
    error, encoders' useful bits, gyro density; defaults the paper's), its matrices rounded like
    the gains (so the header's bytes do not depend on LAPACK's last bits); C is exact."""
    est = cfg.estimator
    d = SimpleNamespace(Ad=round_sig(Ad), Bd=round_sig(Bd), K_discrete=np.asarray(gains, float))
    kf = kalman(model, cfg, d, noise_sensors(cfg), est.gyro_noise_density, est.process_noise)
    kf = dataclasses.replace(kf, Ad=round_sig(kf.Ad), Bd=round_sig(kf.Bd), L=round_sig(kf.L))
    P_seed = seed_covariance(model, cfg, kf)
    ticks, table = transient_gains(kf, P_seed)
    return dataclasses.replace(kf, L_ticks=ticks, L_table=np.array([round_sig(g) for g in table]), P_seed=P_seed)


# the transient ends where every column of the time-varying gain is within this of L's
TRANSIENT_TOL = 1e-2
TRANSIENT_MAX_TICKS = 100_000
TRANSIENT_GROWTH = 1.25   # knots: every tick up to 8, then each at most 1.25 times the one before


def fixed_matmul(A, B) -> np.ndarray:
    """A B by elementwise products summed in a fixed order (no BLAS: the same bits on every
    host, as the header's bytes need)."""
    out = A[:, :1] * B[:1, :]
    for k in range(1, A.shape[1]):
        out = out + A[:, k:k + 1] * B[k:k + 1, :]
    return out


def _spd_solve_right(M, S) -> np.ndarray:
    """M S^-1 for a symmetric positive definite S, by Cholesky (S = Lc Lc'), substituting column
    by column with elementwise operations (the same bits on every host)."""
    n = S.shape[0]
    Lc = [[0.0] * n for _ in range(n)]
    for i in range(n):
        for j in range(i + 1):
            acc = float(S[i, j])
            for k in range(j):
                acc -= Lc[i][k] * Lc[j][k]
            Lc[i][j] = float(np.sqrt(acc)) if i == j else acc / Lc[j][j]
    Z = np.empty_like(M)
    for i in range(n):      # Z Lc' = M
        acc = M[:, i].copy()
        for k in range(i):
            acc = acc - Lc[i][k] * Z[:, k]
        Z[:, i] = acc / Lc[i][i]
    X = np.empty_like(M)
    for i in reversed(range(n)):   # X Lc = Z
        acc = Z[:, i].copy()
        for k in range(i + 1, n):
            acc = acc - Lc[k][i] * X[:, k]
        X[:, i] = acc / Lc[i][i]
    return X


def seed_covariance(model, cfg, kf) -> np.ndarray:
    """The error covariance of the estimate a seed makes (the measured coordinates, zero rates and
    bias): the filter's stationary posterior, plus the IMU's variance on the pitch and on gamma
    (gamma = beta + phi: it inherits the pitch's error, fully correlated)."""
    names = [q.name for q in model.coordinates]
    ig, ip = (names.index(model.extras[k]) for k in ("leg_angle", "pitch"))
    P = np.array(kf.P_post, float)
    s2 = cfg.estimator.imu_noise_rms ** 2
    for i in (ig, ip):
        for j in (ig, ip):
            P[i, j] += s2
    return P


def transient_gains(kf, P_seed) -> tuple[np.ndarray, np.ndarray]:
    """The Kalman filter's time-varying gains after a seed with error covariance P_seed: the
    a-priori P_k = Ad P_post Ad' + W, L_k = P_k C' (C P_k C' + V)^-1, Joseph's posterior, for
    k = 1, 2, ... until every column of L_k is within TRANSIENT_TOL of the steady-state L's
    (relative); returned at the knots (every tick to 8, then geometric) with the last tick."""
    Ad, C, V, W = (np.asarray(a, float) for a in (kf.Ad, kf.C, kf.V, kf.W))
    L_ss = np.asarray(kf.L, float)
    I = np.eye(len(Ad))
    P = fixed_matmul(fixed_matmul(Ad, np.asarray(P_seed, float)), Ad.T) + W
    gains, end = [], None
    for k in range(1, TRANSIENT_MAX_TICKS + 1):
        S = fixed_matmul(fixed_matmul(C, P), C.T) + V
        L = _spd_solve_right(fixed_matmul(P, C.T), (S + S.T) / 2)
        gains.append(L)
        col = np.sqrt(np.sum((L - L_ss) ** 2, axis=0)) / np.sqrt(np.sum(L_ss**2, axis=0))
        if np.all(col <= TRANSIENT_TOL):
            end = k
            break
        IKC = I - fixed_matmul(L, C)
        Pp = fixed_matmul(fixed_matmul(IKC, P), IKC.T) + fixed_matmul(fixed_matmul(L, V), L.T)
        P = fixed_matmul(fixed_matmul(Ad, (Pp + Pp.T) / 2), Ad.T) + W
    if end is None:
        raise InputError(f"the Kalman filter's gain has not settled within {TRANSIENT_MAX_TICKS} ticks of a seed")
    knots, k = [], 1
    while k < end:
        knots.append(k)
        k = k + 1 if k < 8 else max(k + 1, int(np.ceil(k * TRANSIENT_GROWTH)))
    knots.append(end)
    return np.array(knots, int), np.array([gains[k - 1] for k in knots])


def differenced_rate_noise(sigma: float, tau: float, dt: float) -> float:
    """RMS of a rate estimated by filtered differences v += a ((q - q_prev) / dt - v),
    a = dt / (tau + dt), of an angle with white noise sigma per sample: the filter's impulse
    response on (1 - z^-1) / dt has energy 2 / (1 + b), b = 1 - a, so
    std = sigma a / dt sqrt(2 / (2 - a))."""
    a = dt / (tau + dt)
    return float(sigma * a / dt * np.sqrt(2 / (2 - a)))


def pitch_rate_noise(imu_sigma: float, gyro_sigma: float, pitch_b: float, tau: float, dt: float) -> float:
    """RMS of phi' as the gyro kind estimates it at rest: the filtered difference of the
    complementary filter's pitch phi_est <- b (phi_est + (g + g_prev) dt / 2) + (1 - b) phi_imu,
    with white IMU error imu_sigma and white gyro noise gyro_sigma per sample: the stationary
    covariance of the linear recursion (a discrete Lyapunov equation), exact for white inputs."""
    a, b = dt / (tau + dt), pitch_b

    def step(s, w):  # state (phi_est, g_prev, v), inputs (imu error, gyro noise)
        pe, g_prev, v = s
        e, g = w
        pe1 = b * (pe + (g + g_prev) * (0.5 * dt)) + (1 - b) * e
        return np.array([pe1, g, v + a * ((pe1 - pe) / dt - v)])
    A = np.column_stack([step(c, np.zeros(2)) for c in np.eye(3)])
    B = np.column_stack([step(np.zeros(3), c) for c in np.eye(2)])
    P = solve_discrete_lyapunov(A, B @ np.diag([imu_sigma**2, gyro_sigma**2]) @ B.T)
    return float(np.sqrt(max(P[2, 2], 0.0)))


def rate_noise(model, cfg, sensors, tau: float, gyro_noise_density: float | None,
               pitch_filter_tau: float | None = None) -> dict:
    """RMS noise of the rate estimates phi' and gamma' (rad/s) at rest: by filtered differences
    of the IMU pitch and the encoders (gyro None), or, with the gyro kind's step, the filtered
    differences of its complementary-filtered pitch (pitch_rate_noise; ``pitch_filter_tau`` the
    filter's, default the config's) and of gamma_est = beta + phi_est, beta = gamma - phi the
    encoders' alone. White noise assumed (the IMU's at the loop rate, the encoders' counts)."""
    dt = cfg.dt
    s_beta = encoder_noise_std(sensors) / np.sqrt(2)    # beta: the mean of two motor angles
    beta_dot = differenced_rate_noise(s_beta, tau, dt)
    if gyro_noise_density is None:
        phi_dot = differenced_rate_noise(sensors.imu_noise_rms, tau, dt)
        return {"phi_dot": phi_dot, "gamma_dot": float(np.hypot(phi_dot, beta_dot))}
    ptau = cfg.estimator.pitch_filter_tau if pitch_filter_tau is None else pitch_filter_tau
    ptau = ptau if ptau > 0 else PITCH_FILTER_TAU  # a config without the gyro kind: its default filter
    phi_dot = pitch_rate_noise(sensors.imu_noise_rms, gyro_noise_density / np.sqrt(dt), ptau / (ptau + dt), tau, dt)
    return {"phi_dot": phi_dot, "gamma_dot": float(np.hypot(beta_dot, phi_dot))}


def transient_gain(kf, k: int) -> np.ndarray:
    """The header's corrector gain at correction k after a seed: linear between the transient's
    knots for 1 <= k < its last tick, else the steady state's L."""
    ticks = kf.L_ticks
    if not (len(ticks) and 1 <= k < ticks[-1]):
        return kf.L
    j = 0
    while j + 2 < len(ticks) and ticks[j + 1] <= k:
        j += 1
    w = (k - ticks[j]) / (ticks[j + 1] - ticks[j])
    return kf.L_table[j] + w * (kf.L_table[j + 1] - kf.L_table[j])
