"""A trajectory library as the header stores it (issue 24): the file `modelgen library` writes
(design.library.make_library, IPOPT and simulations: slow, made once) and a build reads and
emits. The build does not plan again: the file is the design, handed down; it carries the
fingerprint of the design it was made for, and a build of another design refuses it.

Per entry (a recovery tracked by TVLQR at the loop's tick dt, ``ticks`` long):
- ``x[j]``, ``K[j]``: the nominal state and the gain at tick j * knot_ticks (j = 0 .. ticks /
  knot_ticks; the gain at the last knot is the last tick's), linear between knots;
- ``tau[i]``: the planned motor torques of control interval i (tau_ticks ticks each), exact;
- ``S0``, ``rho``: the funnel at the start, (x - x[0])' S0 (x - x[0]) <= rho (by simulation).
The law at tick k < ticks: tau = tau[k / tau_ticks] - K(k) (x - x(k)). The LQR's own funnel
(the root of an LQR-tree) is V(x) <= lqr_rho in the metric of its certified set: the step
selects an entry only outside it. With a proven mirror
(design.mirror) every entry is also used mirrored: x -> s x + c, torques -> P torques.
Every number is float32 (the firmware's scalar), so a double header holds the same values.
"""
from __future__ import annotations

import hashlib
import json
import math
from dataclasses import dataclass, field
from functools import cached_property
from pathlib import Path

import numpy as np

from modelgen.design.estimator import fixed_matmul, transient_gain
from modelgen.errors import InputError
from modelgen.symbolic.model import model_hash

FORMAT = "modelgen-library/1"


def f32(a) -> np.ndarray:
    """Rounded to float32, held as float64 (what the header's literals hold)."""
    return np.asarray(a, float).astype(np.float32).astype(float)


@dataclass(frozen=True)
class LibraryEntry:
    source: tuple            # (r_deg, direction_deg) of the planned start
    rho: float               # funnel level (0: no funnel found; the entry is never selected)
    samples: int             # starts simulated to estimate rho
    x: np.ndarray = field(repr=False)     # (knots, nx)
    K: np.ndarray = field(repr=False)     # (knots, 2, nx)
    tau: np.ndarray = field(repr=False)   # (intervals, 2)
    S0: np.ndarray = field(repr=False)    # (nx, nx)


@dataclass(frozen=True)
class LibraryTable:
    fingerprint: str
    dt: float
    ticks: int
    knot_ticks: int
    tau_ticks: int
    x_ss: np.ndarray          # the LQR's certified set: V(x) = (x - x_ss)' P (x - x_ss) <= level
    P: np.ndarray
    level: float
    lqr_rho: float            # the LQR's funnel, V <= lqr_rho (by simulation): the library acts outside it
    mirror: tuple | None      # (state_sign, state_offset, motor map P) or None
    entries: tuple
    settings: dict            # the [library] plan settings it was made with
    # the step's order of preference ([library] select; not in the file): per entry, lower first;
    # among the entries whose funnels hold x, the least rank, then the deepest. () : all equal
    ranks: tuple = ()

    @property
    def knots(self) -> int:
        return self.ticks // self.knot_ticks + 1

    @property
    def floats(self) -> int:
        """Numbers the header's tables hold (x, K, tau, S0, rho per entry)."""
        e = self.entries[0]
        return len(self.entries) * (e.x.size + e.K.size + e.tau.size + e.S0.size + 1)   # U in S0's place

    def nominal(self, e: int, k: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(x(k), K(k), tau(k)) of entry e at tick k < ticks, as the header interpolates them."""
        en = self.entries[e]
        j, r = divmod(k, self.knot_ticks)
        w = r / self.knot_ticks
        x = en.x[j] + w * (en.x[j + 1] - en.x[j])
        K = en.K[j] + w * (en.K[j + 1] - en.K[j])
        return x, K, en.tau[k // self.tau_ticks]

    def mirror_state(self, x) -> np.ndarray:
        s, c, _ = self.mirror
        return s * np.asarray(x, float) + c

    def torques(self, code: int, k: int, x) -> np.ndarray:
        """The law of the selected entry (code = e + 1, or -(e + 1) mirrored) at tick k."""
        e = abs(code) - 1
        xm = self.mirror_state(x) if code < 0 else np.asarray(x, float)
        xk, K, tau = self.nominal(e, k)
        out = tau - K @ (xm - xk)
        return self.mirror[2] @ out if code < 0 else out

    @cached_property
    def factors(self) -> tuple:
        """Per entry U with U' U = S0 (upper triangular, float32), as the header stores it."""
        return tuple(f32(cholesky_upper(e.S0)) for e in self.entries)

    def depth(self, e: int, x) -> float:
        """(x - x0)' S0 (x - x0) / rho of entry e, as the header computes it: |U (x - x0)|^2 / rho."""
        d = np.asarray(x, float) - self.entries[e].x[0]
        return float(np.sum((self.factors[e] @ d) ** 2)) / self.entries[e].rho

    def V(self, x) -> float:
        d = np.asarray(x, float) - self.x_ss
        return float(d @ self.P @ d)

    def rank(self, e: int) -> int:
        return self.ranks[e] if self.ranks else 0

    def select(self, x) -> int:
        """Of the entries whose funnels hold x, the one of least rank (``ranks``) and, of those,
        the deepest: e + 1, -(e + 1) mirrored, 0 none (the first of equal depths, stored before
        mirrored)."""
        best, best_q, best_r = 0, 1.0, 0
        for mirrored in ((False, True) if self.mirror is not None else (False,)):
            xm = self.mirror_state(x) if mirrored else np.asarray(x, float)
            for e, en in enumerate(self.entries):
                if en.rho > 0:
                    q, r = self.depth(e, xm), self.rank(e)
                    if q <= 1.0 and (best == 0 or r < best_r or (r == best_r and q < best_q)):
                        best, best_q, best_r = (-(e + 1) if mirrored else e + 1), q, r
        return best


    # the document ------------------------------------------------------------------------
    def document(self) -> dict:
        num = lambda a: [float(f"{v:.9g}") for v in np.ravel(np.asarray(a, np.float32))]
        return {
            "format": FORMAT, "fingerprint": self.fingerprint, "settings": self.settings,
            "dt": self.dt, "ticks": self.ticks, "knot_ticks": self.knot_ticks, "tau_ticks": self.tau_ticks,
            "lqr_set": {"x_ss": num(self.x_ss), "P": num(self.P), "level": num([self.level])[0],
                        "rho": num([self.lqr_rho])[0]},
            "mirror": None if self.mirror is None else {"state_sign": [int(v) for v in self.mirror[0]],
                                                        "state_offset": num(self.mirror[1]), "P": num(self.mirror[2])},
            "entries": [{"source": [float(v) for v in e.source], "rho": num([e.rho])[0], "samples": e.samples,
                         "x": num(e.x), "K": num(e.K), "tau": num(e.tau), "S0": num(e.S0)} for e in self.entries],
        }

    def text(self) -> str:
        return json.dumps(self.document(), indent=None, separators=(",", ":")) + "\n"


def select_ranks(table: LibraryTable, rule: str) -> tuple:
    """The entries' ranks for [library] select: "deepest", all equal (the deepest funnel holding
    x); "gentlest", the entry's planned radius' place among the table's (the smallest planned
    error whose funnel holds x: a recovery that asks least of the motors and the contact)."""
    if rule == "deepest":
        return ()
    radii = sorted({e.source[0] for e in table.entries})
    return tuple(radii.index(e.source[0]) for e in table.entries)


def fingerprint(design, settings: dict) -> str:
    """What a library was made for: the model, its parameter values, the tick, the motors, the
    header's LQR (its gains as emitted, which the tracking hands over to) and the plan settings."""
    cfg = design.config
    parts = {"model": model_hash(design.model), "parameters": {k: repr(float(v)) for k, v in sorted(cfg.parameters.items())},
             "rate_hz": repr(float(cfg.rate_hz)), "legs": cfg.legs, "motor": repr(float(cfg.motor_torque_limit)),
             "gains": [repr(float(v)) for v in np.ravel(design.gains)], "x_eq": [repr(float(v)) for v in design.x_eq],
             "settings": settings}
    return hashlib.sha256(json.dumps(parts, sort_keys=True).encode()).hexdigest()[:16]


def read_table(path: Path, design, settings: dict) -> LibraryTable:
    """The library file at ``path`` for ``design``, checked: its format, that it was made for
    this design (fingerprint), shapes and finite numbers. Errors name the file and the fault."""
    where = str(path)
    try:
        doc = json.loads(Path(path).read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise InputError(f"{where}: [library] file not found (make it: modelgen library {design.config.source})") from None
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise InputError(f"{where}: not a library file: {exc}") from None
    if not isinstance(doc, dict) or doc.get("format") != FORMAT:
        raise InputError(f"{where}: not a library file (format must be {FORMAT!r})")
    want = fingerprint(design, settings)
    if doc.get("fingerprint") != want:
        raise InputError(f"{where}: made for another design (fingerprint {doc.get('fingerprint')!r}, this config's "
                         f"{want!r}): make it again with modelgen library {design.config.source}")
    nx = len(design.x_eq)
    try:
        dt, ticks, kt, tt = float(doc["dt"]), int(doc["ticks"]), int(doc["knot_ticks"]), int(doc["tau_ticks"])
        if abs(dt - design.config.dt) > 1e-12 or ticks <= 0 or kt <= 0 or tt <= 0 or ticks % kt or ticks % tt:
            raise ValueError("dt, ticks, knot_ticks or tau_ticks inconsistent")
        knots, intervals = ticks // kt + 1, ticks // tt
        arr = lambda v, shape: _finite(np.asarray(v, float).reshape(shape))
        s = doc["lqr_set"]
        x_ss, P, level, lqr_rho = arr(s["x_ss"], (nx,)), arr(s["P"], (nx, nx)), float(s["level"]), float(s["rho"])
        m = doc["mirror"]
        mirror = None if m is None else (arr(m["state_sign"], (nx,)), arr(m["state_offset"], (nx,)), arr(m["P"], (2, 2)))
        entries = tuple(LibraryEntry(tuple(float(v) for v in e["source"]), float(e["rho"]), int(e["samples"]),
                                     arr(e["x"], (knots, nx)), arr(e["K"], (knots, 2, nx)), arr(e["tau"], (intervals, 2)),
                                     arr(e["S0"], (nx, nx))) for e in doc["entries"])
        for e in entries:
            cholesky_upper(e.S0)
        if (not entries or not (np.isfinite(level) and level > 0) or not (np.isfinite(lqr_rho) and lqr_rho >= level)
                or any(not (e.rho >= 0) for e in entries)):
            raise ValueError("no entries, a level that is not a positive number, an LQR funnel not around its "
                             "certified set (rho < level), or a negative rho")
    except (KeyError, TypeError, ValueError) as exc:
        raise InputError(f"{where}: malformed library file: {exc}") from None
    return LibraryTable(doc["fingerprint"], dt, ticks, kt, tt, x_ss, P, level, lqr_rho, mirror, entries, doc["settings"])


def keep_level(table: LibraryTable, keep: float) -> float:
    """The LQR's band ([library] lqr_keep): once the LQR has acted with the estimate inside its
    funnel, the step selects no entry while V <= this (keep x lqr_rho, in float32 as emitted)."""
    return float(f32([keep * table.lqr_rho])[0])


SEED_FRACTION = 0.25      # the library waits until the seeded estimate's expected V error is this of lqr_rho
SEED_TICKS_MAX = 5000
# The seed's test: the wait exists for the IMU's designed noise (one reading seeds the pitch). When
# the IMU's squared innovations since the seed are too small for an IMU whose variance is at
# least SEED_QUIET of the designed (false pass at most SEED_ALPHA per test), the wait is the one
# for an IMU with SEED_QUIET of its variance (a tenth of its rms error).
SEED_QUIET = 0.01
SEED_ALPHA = 1e-6
IMU_ROW = 2               # y = (l, beta, phi (IMU), phi' (gyro)): design.estimator.MEASUREMENTS
# the test starts at 2 innovations: one's threshold (9e-9 rad at the paper's IMU) is below a float
# pitch reading's resolution near pi/2 (1.2e-7 rad), where float and double would disagree
SEED_TEST_FROM = 2
# The rest seed: held still before the release, the robot's readings are averaged (the header's
# estimator_rest); a seed from that mean goes on with the filter's transient as if its readings had
# been corrections. Its least length is the fewest readings whose mean is as good as the filter's
# own (rest_seed_ticks); the mean is over at most this many (5 s at 1 kHz; exponential beyond).
REST_TICKS_MAX = 5000


@dataclass(frozen=True)
class SeedWait:
    """How long after a seed the step waits before it may select a library entry (predictions):
    ``ticks`` at the designed IMU noise, ``quiet_ticks`` once the seed's test has shown the IMU
    quiet. quiet_ss[k - SEED_TEST_FROM]: the test passes after k innovations (SEED_TEST_FROM <= k
    <= ticks) when the sum of the IMU's squared innovations since the seed is at most this."""
    ticks: int
    quiet_ticks: int
    quiet_ss: tuple
    rest_ticks: int = 0     # readings averaged at rest that seed with no wait (rest_seed_ticks); 0: none

    def wait(self, n: int, ss: float) -> int:
        """The wait after ``n`` IMU innovations since the seed whose squares sum to ``ss``."""
        quiet = SEED_TEST_FROM <= n <= self.ticks and ss <= self.quiet_ss[n - SEED_TEST_FROM]
        return self.quiet_ticks if quiet else self.ticks


def seed_ticks(kf, table: LibraryTable, imu_scale: float = 1.0) -> int:
    """Predictions after a seed before the step may select a library entry: the first k at
    which E[V(e_k)] = trace(P_V P_k) <= SEED_FRACTION lqr_rho, P_k the a-posteriori error
    covariance from the seed's (kf.P_seed) under the header's gains (the transient's, then L;
    Joseph form), P_V the LQR set's metric; in a fixed order without BLAS. 0 without a filter.
    ``imu_scale``: the IMU's variance as a fraction of the designed, in the seed and in every
    correction (the rest of the seed's covariance, the stationary posterior of the designed
    noise, is kept: with the same gains and less noise the true one is smaller)."""
    if kf is None:
        return 0
    n = len(table.x_ss)
    A, W, C, V = (np.array(m, float) for m in (kf.Ad, kf.W, kf.C, kf.V))
    V[IMU_ROW, IMU_ROW] *= imu_scale
    I = np.eye(len(A))
    P = np.asarray(kf.P_seed, float)
    if imu_scale != 1.0:
        P = np.asarray(kf.P_post, float) + imu_scale * (P - np.asarray(kf.P_post, float))
    limit = SEED_FRACTION * table.lqr_rho
    # the header's kf_ticks stops at the transient's end: a wait beyond it would never end
    for k in range(min(SEED_TICKS_MAX, int(kf.L_ticks[-1]) + 1)):
        if float(np.sum(table.P * P[:n, :n])) <= limit:
            return k
        M = fixed_matmul(fixed_matmul(A, P), A.T) + W
        L = transient_gain(kf, k + 1)
        J = I - fixed_matmul(L, C)
        P = fixed_matmul(fixed_matmul(J, M), J.T) + fixed_matmul(fixed_matmul(L, V), L.T)
    raise InputError(f"the Kalman filter's error keeps the estimate's expected V above a quarter of the LQR's funnel "
                     f"({limit:g}) through its transient ({int(kf.L_ticks[-1])} ticks): the library would act on noise "
                     "(lower estimator.process_noise)")


def seed_wait(kf, table: LibraryTable) -> SeedWait | None:
    """The step's wait after a seed and the seed's test (SeedWait); None without a filter.

    The test's thresholds bound a small ball's probability. The IMU innovation after j readings
    is nu_j = n_j + e_j, n_j the newest reading's noise (white, Gaussian, variance s V_imu) and
    e_j a function of everything before it (the state, earlier readings, the other sensors, the
    filter's rounding aside). So n -> nu is triangular with a unit diagonal: it keeps volume, and
    nu's density is nowhere above n's peak, (2 pi s V_imu)^(-k/2). The k innovations fall in
    the ball sum nu^2 <= c with probability at most that peak times the ball's volume,
    (c / (2 s V_imu))^(k/2) / Gamma(k/2 + 1); c_k makes it SEED_ALPHA at s = SEED_QUIET (a
    larger s only lowers it). Each c_k rounded to 10 digits on its own (the same bytes on
    every host)."""
    if kf is None:
        return None
    ticks = seed_ticks(kf, table)
    v_imu = float(np.asarray(kf.V, float)[IMU_ROW, IMU_ROW])
    ss = tuple(float(f"{small_ball_radius2(SEED_ALPHA, k, SEED_QUIET * v_imu):.9e}") for k in range(SEED_TEST_FROM, ticks + 1))
    return SeedWait(ticks, seed_ticks(kf, table, SEED_QUIET), ss, rest_seed_ticks(kf, table))


def rest_seed_ticks(kf, table: LibraryTable) -> int:
    """The fewest readings N whose mean, taken while the robot is held still, seeds an estimate as
    good as the filter's own, so that the library may act on it at once. The mean's error
    covariance is the stationary posterior plus 1/N of the IMU's share of one reading's
    (D = kf.P_seed - kf.P_post; the IMU error white), and N is the least with both
    - that share within the stationary posterior on every coordinate the IMU seeds (D_ii / N <=
      P_post_ii: the mean as good as the running filter there), and
    - the seed's rule at its first tick: E[V] = trace(P_V P) <= SEED_FRACTION lqr_rho.
    The rule alone asks far fewer (57 for the example, against 3385), and measured under the
    paper's conditions that is not enough (README, "Beyond LQR"). The header then goes on with the
    transient's gain at the readings' count (at rest the filter's correction is the running mean). 0 (no rest
    seed) when the stationary error alone breaks the rule or N would exceed REST_TICKS_MAX."""
    n = len(table.x_ss)
    post = np.asarray(kf.P_post, float)
    D = np.asarray(kf.P_seed, float) - post
    limit = SEED_FRACTION * table.lqr_rho
    if not float(np.sum(table.P * post[:n, :n])) < limit:
        return 0
    d, p = np.diag(D), np.diag(post)
    N = max([1] + [math.ceil(d[i] / p[i]) for i in range(len(d)) if d[i] > 0])
    while N > 1 and all(d[i] <= (N - 1) * p[i] for i in range(len(d))):   # the division above rounds
        N -= 1
    while not all(d[i] <= N * p[i] for i in range(len(d))) or \
            float(np.sum(table.P * (post + D / N)[:n, :n])) > limit:
        N += 1
        if N > REST_TICKS_MAX:
            return 0
    return N


def small_ball_radius2(alpha: float, k: int, variance: float) -> float:
    """c with P(|n|^2 <= c) bounded by ``alpha`` for any k-vector whose density is at most that
    of N(0, variance I) at its peak: (c / (2 variance))^(k/2) / Gamma(k/2 + 1) = alpha."""
    return 2 * variance * math.exp((2 / k) * (math.log(alpha) + math.lgamma(k / 2 + 1)))


def cholesky_upper(S) -> np.ndarray:
    """U upper triangular with U' U = S, in a fixed order without BLAS (the header's numbers
    are the same on every host). ValueError if S is not positive definite."""
    S = np.asarray(S, float)
    n = len(S)
    U = np.zeros((n, n))
    for i in range(n):
        acc = float(S[i, i])
        for k in range(i):
            acc -= U[k, i] * U[k, i]
        if not acc > 0:
            raise ValueError("a funnel's S0 that is not positive definite")
        U[i, i] = acc ** 0.5
        for j in range(i + 1, n):
            acc = float(S[i, j])
            for k in range(i):
                acc -= U[k, i] * U[k, j]
            U[i, j] = acc / U[i, i]
    return U


def _finite(a: np.ndarray) -> np.ndarray:
    if not np.all(np.isfinite(a)):
        raise ValueError("a number that is not finite")
    return a
