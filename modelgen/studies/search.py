"""Designs under the paper's conditions (issue 12, sections 2-3): the basin radius a design keeps
with the paper's sensors, a mass error and an initial leg-length error, and a search over the LQR
weights that maximises it.

A design is a config (its [lqr] weights) plus an estimator choice for the simulation (rates by
filtered differences, as the header's controller step does, or the pitch rate from a gyro). Its
score is the worst-direction basin radius of studies.radii (same rays, scan and bisection as
issue 7) where a run counts if it converged or holds (with noise the state never settles into the
certified set), on the true plant with the mass error, from the leg-length error, one seed per
run. The simulations go through the generated C law and run on the study's executor.
"""
from __future__ import annotations

import dataclasses
import re
from dataclasses import dataclass

import numpy as np

from modelgen.config import Estimator
from modelgen.errors import InputError, LQRRefusedError, UnstableLoopError
from modelgen.sim import GYRO_BIAS, GYRO_NOISE_DENSITY, OUTCOMES, estimator_sensors, paper_sensors, run_many
from modelgen.studies.basin import radii, seeds_for, x0_grid


@dataclass(frozen=True)
class Conditions:
    """Section 3's conditions: the paper's sensors (9 useful encoder bits, IMU pitch error RMS
    0.0723 rad), read through each design's estimator, 5 % mass error, 1.2 mm error of l(0), the
    torque limits."""
    mass_error: float = 0.05      # true m = (1 + mass_error) m_nominal
    l0_error: float = 0.0012      # m
    useful_bits: int = 9
    imu_tau: float = 0.0          # s: 0 white IMU error at the loop rate, > 0 Gauss-Markov

    def text(self) -> str:
        imu = "white at the loop rate" if self.imu_tau == 0 else f"Gauss-Markov, correlation {self.imu_tau:g} s"
        return (f"paper's sensors ({self.useful_bits} useful encoder bits, IMU pitch error 0.0723 rad RMS {imu}; "
                f"a rate gyro (MPU-6000 noise, 0.1 deg/s bias) for the designs that read one), true mass "
                f"{100 * self.mass_error:+g} %, l(0) error "
                f"{1000 * self.l0_error:g} mm, motor limits through the true 5-bar")

    def sensors(self, cfg):
        """The paper's sensors, read through ``cfg``'s [estimator]."""
        return estimator_sensors(dataclasses.replace(paper_sensors(self.useful_bits), imu_tau=self.imu_tau),
                                 cfg.estimator)

    def settings(self, cfg, opts):
        """``opts``' simulation settings with these sensors."""
        return dataclasses.replace(opts.settings, sensors=self.sensors(cfg))

    def plant(self, cfg) -> dict:
        """The true plant's parameters: the mass off by mass_error."""
        return {"m": cfg.parameters["m"] * (1 + self.mass_error)}


def score(model, cfg, opts, cond: Conditions = Conditions()):
    """studies.Radii of the design ``cfg`` (its LQR and its [estimator]) under ``cond`` (worst
    direction: .radius_min)."""
    plant, settings = cond.plant(cfg), cond.settings(cfg, opts)
    return radii(model, cfg, opts, plant=plant, settings=settings, l0_error=cond.l0_error,
                 accept=("converged", "holds"))


def outcome_counts(model, cfg, opts, radius_deg: float, runs: int = 256, seed: int = 7000,
                   cond: Conditions = Conditions()) -> dict:
    """How ``runs`` runs of the design ``cfg`` end under ``cond`` from errors of ``radius_deg``
    along evenly spaced directions, one noise seed per run as the radii use: {outcome: count}.
    "not_converged" runs stand but neither enter the certified set nor stay within tol_q over
    the settle window; "fell" ones fall. A radius's verdict is one such run: this is its spread."""
    prog = opts.program(model, cfg, cond.plant(cfg), None, cond.settings(cfg, opts))
    a = np.arange(runs) * 2 * np.pi / runs
    X = x0_grid(model, cfg, radius_deg * np.cos(a), radius_deg * np.sin(a), cond.l0_error)
    out, _ = run_many(prog, X, seeds_for(seed, runs), opts.executor)
    return {name: int(np.sum(out == k)) for k, name in enumerate(OUTCOMES)}


def with_weights(cfg, x_max, u_max, source: str):
    """``cfg`` with Bryson weights Q = diag(1/x_max^2), R = diag(1/u_max^2)."""
    x_max, u_max = np.asarray(x_max, float), np.asarray(u_max, float)
    return dataclasses.replace(cfg, Q=np.diag(1 / x_max**2), R=np.diag(1 / u_max**2), source=source,
                               weights_rule=f"Q: Bryson x_max {list(map(float, x_max))}, "
                                            f"R: Bryson u_max {list(map(float, u_max))}")


def bryson_scales(cfg):
    """x_max, u_max of a config with diagonal Q and R (Bryson's rule read back)."""
    if np.count_nonzero(cfg.Q - np.diag(np.diag(cfg.Q))) or np.count_nonzero(cfg.R - np.diag(np.diag(cfg.R))):
        raise InputError(f"{cfg.source}: the weight search starts from diagonal Q and R")
    q, r = np.diag(cfg.Q), np.diag(cfg.R)
    if np.any(q <= 0) or np.any(r <= 0):
        raise InputError(f"{cfg.source}: the weight search needs every diagonal entry of Q and R > 0")
    return 1 / np.sqrt(q), 1 / np.sqrt(r)


# the searched factors on the default's Bryson scales, by group (log10 range): the angles, their
# rates, the leg length and its rate, the hip torque; F's scale stays (it holds the weight)
GROUPS = {"angles": ([1, 2], []), "angle_rates": ([4, 5], []), "leg": ([0, 3], []), "hip_torque": ([], [1])}
LOG10_RANGE = (-1.5, 1.5)


PROCESS_NOISE_LOG10 = (-1.0, 1.5)   # kalman: the white accelerations, 0.1 ... 30 (SI) per coordinate


def _apply(x0, u0, f):
    x, u = x0.copy(), u0.copy()
    for g, (xi, ui) in GROUPS.items():
        x[xi] *= f[g]
        u[ui] *= f[g]
    return x, u


def candidates(cfg, n: int, seed: int, kalman: bool = False):
    """``n`` designs as factor dicts: the default first (process noise 1 for a Kalman filter),
    then a scrambled Sobol sequence (n - 1 rounded up to a power of two, then cut) over the
    group factors in LOG10_RANGE and, with ``kalman``, the process noise in PROCESS_NOISE_LOG10;
    reproducible from ``seed``."""
    bryson_scales(cfg)  # refuses non-diagonal weights before any work
    dims = list(GROUPS) + (["process_noise"] if kalman else [])
    out = [{**{g: 1.0 for g in dims}}]
    if n <= 1:
        return out[:n]
    m = int(np.ceil(np.log2(n - 1))) if n > 2 else 0
    from scipy.stats import qmc  # 0.3 s to import; only the search samples

    pts = qmc.Sobol(len(dims), scramble=True, seed=seed).random_base2(m)[: n - 1]
    for p in pts:
        f = {}
        for g, v in zip(dims, p):
            lo, hi = PROCESS_NOISE_LOG10 if g == "process_noise" else LOG10_RANGE
            f[g] = float(10 ** (lo + (hi - lo) * v))
        out.append(f)
    return out


def design_from(cfg, f: dict, kind: str, name: str):
    """``cfg`` with its Bryson scales times the factors ``f`` and the estimator ``kind`` (kalman:
    process noise f["process_noise"] for every coordinate)."""
    x0, u0 = bryson_scales(cfg)
    x, u = _apply(x0, u0, f)
    n = len(x) // 2
    e = cfg.estimator
    density = e.gyro_noise_density if e.kind != "differences" else GYRO_NOISE_DENSITY
    bias = e.gyro_bias if e.kind != "differences" else GYRO_BIAS
    est = {"differences": Estimator(),
           "gyro": Estimator("gyro", None, e.pitch_filter_tau or 1.0, density, bias),
           "kalman": dataclasses.replace(e if e.kind == "kalman" else Estimator(), kind="kalman",
                                         process_noise=(f.get("process_noise", 1.0),) * n, pitch_filter_tau=0.0,
                                         gyro_noise_density=density, gyro_bias=bias)}
    if kind not in est:
        raise InputError(f"unknown estimator {kind!r} (differences, gyro or kalman)")
    return dataclasses.replace(with_weights(cfg, x, u, f"{cfg.source} ({name})"), estimator=est[kind])


@dataclass
class SearchResult:
    best: object           # config.Config
    best_radius: float
    rows: list             # per candidate: (label, factors, radius_min, radius_paper_line, linearly_stable)


def weight_search(model, cfg, opts, cond: Conditions = Conditions(), n: int = 16, seed: int = 0,
                  estimator: str = "differences", refine: int = 2) -> SearchResult:
    """The design with the largest worst-direction radius under ``cond``: ``n`` Sobol candidates
    (candidates()), then ``refine`` rounds of a coordinate search around the best (each factor
    times and over 2; ties keep the earlier design). Every simulation runs on ``opts.executor``;
    the result depends only on the seed and the inputs."""
    rows, best, best_f, best_r = [], None, None, -1.0

    def try_one(f, label):
        nonlocal best, best_f, best_r
        d = design_from(cfg, f, estimator, label)
        try:  # designed once, by the simulation program of its first run
            r = score(model, d, opts, cond)
        except (LQRRefusedError, UnstableLoopError):  # no LQR, or its header's loop is unstable: no basin
            rows.append((label, f, 0.0, 0.0, False))
            return
        rows.append((label, f, r.radius_min, r.radius_paper_line, r.linearly_stable))
        if r.radius_min > best_r:
            best, best_f, best_r = d, f, r.radius_min

    for k, f in enumerate(candidates(cfg, n, seed, kalman=estimator == "kalman")):
        try_one(f, f"{estimator} {seed}:{k}")
    if best is None:
        raise InputError(f"{cfg.source}: no candidate of the design search has an LQR whose header's loop is stable "
                         f"({len(rows)} tried, estimator {estimator})")
    for rnd in range(refine):
        center = dict(best_f)
        for g in center:
            for step in (2.0, 0.5):
                try_one({**center, g: center[g] * step}, f"{estimator} {seed}:r{rnd}:{g}x{step:g}")
    return SearchResult(best, best_r, rows)


def config_text(base_text: str, x_max, u_max, comment: str, where: str = "config") -> str:
    """The base config's TOML with its [lqr] weights replaced by Bryson x_max / u_max and its
    [estimator] table dropped (the rest, comments included, kept)."""
    lines = base_text.splitlines()
    out, in_lqr, done, dropped, open_brackets = [], False, False, False, 0
    fmt = lambda v: "[" + ", ".join(f"{float(a):.6g}" for a in v) + "]"
    for line in lines:
        if open_brackets > 0:  # a replaced weight's array continues over this line
            open_brackets += line.split("#")[0].count("[") - line.split("#")[0].count("]")
            continue
        head = re.match(r"\s*\[([^\]]+)\]", line)
        if head:
            in_lqr = head.group(1).strip() == "lqr"
            dropped = head.group(1).strip() == "estimator"  # the caller writes its own
        if dropped:
            continue
        if in_lqr and re.match(r"\s*(x_max|u_max|Q|Q_diag|R|R_diag)\s*=", line):
            value = line.split("=", 1)[1].split("#")[0]
            open_brackets = value.count("[") - value.count("]")
            if not done:
                out += [f"# {c}" for c in comment.splitlines()]
                out += [f"x_max = {fmt(x_max)}", f"u_max = {fmt(u_max)}"]
                done = True
            continue
        out.append(line)
    if not done:
        raise InputError(f"{where}: no [lqr] weights (x_max/u_max, Q/R or Q_diag/R_diag) for the design search "
                         "to replace")
    return "\n".join(out) + "\n"
