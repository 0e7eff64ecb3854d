"""Basins of attraction: the options of a study, basin maps on a grid and basin radii along rays
found by bisection, each run the simulated controller step (sim).
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from modelgen.design.admissible import ADMISSIBLE_SETS
from modelgen.errors import InputError
from modelgen.sim import OUTCOMES, SimSettings, program, run_many
from modelgen.symbolic.linearization import equilibrium_values


@dataclass
class StudyOptions:
    grid: int = 31               # cells per axis of a basin map
    span: float = 20.0           # deg: the map covers [-span, span]^2 of (gamma0, phi0 - pi/2)
    diagonal_max: float = 30.0   # deg: the paper's test line gamma0 = e, phi0 = 90 - e
    seed: int = 2016
    settings: SimSettings = field(default_factory=SimSettings)
    t_final_given: bool = False  # settings.t_final was asked for (--t-final): the designs study keeps it
    limit_sets: tuple = ("conservative", "permissive")   # the physical limit's admissible sets (recoverable)
    executor: object = None
    progress: object = None
    programs: dict = field(default_factory=dict, repr=False)  # built simulations, reused across a study

    def program(self, model, cfg, plant=None, gains=None, settings=None, plant_model=None):
        settings = settings or self.settings
        key = (id(model), id(cfg), tuple(sorted((plant or {}).items())), gains, settings, id(plant_model))
        if key not in self.programs:  # the value keeps the models and cfg alive, so their ids stay theirs
            self.programs[key] = (model, cfg, plant_model, program(model, cfg, plant, settings, gains, plant_model))
        return self.programs[key][3]

    def check(self):
        if not isinstance(self.grid, int) or self.grid < 2:
            raise InputError(f"study: grid size must be an integer >= 2, got {self.grid!r}")
        if self.grid > 1000:
            raise InputError(f"study: grid size {self.grid} is too large (at most 1000)")
        if not (0 < self.span < 90):
            raise InputError(f"study: span must be in (0, 90) degrees, got {self.span!r}")
        if not (0 < self.diagonal_max < 90):
            raise InputError("study: diagonal_max must be in (0, 90) degrees")
        sets = list(self.limit_sets)
        bad = [s for s in sets if s not in ADMISSIBLE_SETS]
        if not sets or bad or len(set(sets)) != len(sets):
            raise InputError(f"study: --sets must name each of {', '.join(ADMISSIBLE_SETS)} at most once "
                             f"(got {','.join(sets)!r})")


def seeds_for(base: int, n: int) -> np.ndarray:
    return np.random.SeedSequence(base).generate_state(n, dtype=np.uint64)


@dataclass
class Basin:
    gamma0: np.ndarray     # deg, axis
    dphi0: np.ndarray      # deg, axis (phi0 - 90)
    outcome: np.ndarray    # (len(dphi0), len(gamma0)) int
    metrics: np.ndarray

    @property
    def converged(self):
        return self.outcome == 0

    def radius(self) -> float:
        """Largest r (deg) such that every cell within distance r of the origin converged."""
        G, P = np.meshgrid(self.gamma0, self.dphi0)
        r = np.hypot(G, P)
        bad = r[~self.converged]
        return float(bad.min()) if bad.size else float(r.max())

    def fraction(self) -> float:
        return float(self.converged.mean())


CONVERGED_TEXT = ("converged = the state stays for the settle window inside the level set V = dx' P dx <= "
                  "0.25 c around the closed loop's equilibrium on the true plant (P: Lyapunov matrix of the "
                  "sampled linear loop; c: the largest level where the linear law is inside the input and motor "
                  "limits); a linearly unstable loop never converges")
N_DIRECTIONS = 16          # rays in the (gamma0, phi0 - 90) plane, every 22.5 deg
RESOLUTION_DEG = 0.1       # bisection stops when the bracket is this narrow
SCAN_STEP_DEG = 1.0        # the coarse scan that brackets the first failure along each ray
PAPER_LINE_DEG = 315.0     # direction of the paper's test line (gamma0, phi0) = (e, 90 - e)


@dataclass
class Radii:
    """Basin radius along rays from upright, found by bisection (grid-free). Along each ray,
    ``radius_deg`` is the largest tested r with every scanned r' <= r converging; the first
    failure lies within ``resolution_deg`` above it (failures thinner than SCAN_STEP_DEG
    between scan points can be missed). A linearly unstable closed loop has radius 0."""
    directions_deg: list
    radius_deg: list
    resolution_deg: float
    r_max_deg: float
    linearly_stable: bool
    spectral_radius: float

    @property
    def radius_min(self) -> float:
        return float(min(self.radius_deg))

    @property
    def radius_paper_line(self) -> float:
        return float(self.radius_deg[self.directions_deg.index(PAPER_LINE_DEG)])

    def as_dict(self) -> dict:
        return {"radius_min_deg": round(self.radius_min, 3), "radius_paper_line_deg": round(self.radius_paper_line, 3),
                "radius_by_direction_deg": {f"{a:g}": round(r, 3) for a, r in zip(self.directions_deg, self.radius_deg)},
                "resolution_deg": self.resolution_deg, "r_max_deg": self.r_max_deg,
                "linearly_stable": self.linearly_stable, "spectral_radius": round(self.spectral_radius, 9)}


def closed_loop_spectral_radius(model, cfg, plant=None, gains=None, opts: "StudyOptions | None" = None) -> float:
    """Spectral radius of the sampled loop as the simulation closes it: the true plant
    (``plant`` parameters) linearized at the closed loop's equilibrium, zero-order hold, the
    gains in use (or the capped ones), the firmware's view through the nominal 5-bar
    (simulation.certificate, computed once per simulation program). >= 1 (or no equilibrium):
    linearly unstable, no basin."""
    prog = (opts or StudyOptions()).program(model, cfg, plant, gains)
    rho = prog.spectral_radius
    return float(rho) if np.isfinite(rho) else float("inf")


def radii(model, cfg, opts: "StudyOptions", plant=None, gains=None, settings=None, l0_error=0.0,
          r_max: float = 45.0, accept=("converged",), plant_model=None) -> Radii:
    """Basin radius along N_DIRECTIONS rays (the paper's line among them) to RESOLUTION_DEG;
    a run succeeds if its outcome is in ``accept`` (with noisy sensors: also "holds")."""
    codes = [OUTCOMES.index(a) for a in accept]
    angles = [float(a) for a in np.arange(N_DIRECTIONS) * 360.0 / N_DIRECTIONS]
    prog = opts.program(model, cfg, plant, gains, settings, plant_model)
    rho = float(prog.spectral_radius) if np.isfinite(prog.spectral_radius) else float("inf")
    if not rho < 1.0 and "holds" not in accept:
        return Radii(angles, [0.0] * len(angles), RESOLUTION_DEG, r_max, False, rho)
    c, s_ = np.cos(np.radians(angles)), np.sin(np.radians(angles))

    def converges(r):  # r: one radius per direction
        X = x0_grid(model, cfg, r * c, r * s_, l0_error)
        out, _ = run_many(prog, X, seeds_for(opts.seed + 2, len(X)), opts.executor, progress=opts.progress)
        return np.isin(out, codes)

    # coarse scan: the first failing scan point along each ray brackets the boundary
    scan = np.arange(SCAN_STEP_DEG, r_max + SCAN_STEP_DEG / 2, SCAN_STEP_DEG)
    ok = np.array([converges(np.full(len(angles), r)) for r in scan])      # (len(scan), directions)
    lo, hi = np.zeros(len(angles)), np.full(len(angles), np.inf)
    for j in range(len(angles)):
        fails = np.flatnonzero(~ok[:, j])
        if fails.size:
            hi[j] = scan[fails[0]]
            lo[j] = scan[fails[0] - 1] if fails[0] > 0 else 0.0
        else:
            lo[j] = hi[j] = r_max
    active = hi - lo > RESOLUTION_DEG
    while np.any(active):
        mid = np.where(active, (lo + hi) / 2, lo)
        good = converges(np.maximum(mid, 1e-9))
        lo = np.where(active & good, mid, lo)
        hi = np.where(active & ~good, mid, hi)
        active = hi - lo > RESOLUTION_DEG
    return Radii(angles, [float(v) for v in lo], RESOLUTION_DEG, r_max, bool(rho < 1.0), rho)


def x0_grid(model, cfg, gamma0_deg, dphi0_deg, l0_error=0.0):
    """Initial states of the stance model: leg at delta (+ error), zero velocities, leg
    angle and pitch errors in degrees (coordinates named by the model's extras)."""
    x_eq, _ = equilibrium_values(model, cfg.parameters)
    names = [q.name for q in model.coordinates]
    X = np.tile(x_eq, (len(gamma0_deg), 1))
    X[:, names.index(model.extras["leg_length"])] += l0_error
    X[:, names.index(model.extras["leg_angle"])] += np.radians(gamma0_deg)
    X[:, names.index(model.extras["pitch"])] += np.radians(dphi0_deg)
    return X


def basin_map(model, cfg, opts: StudyOptions, plant=None, gains=None, l0_error=0.0, settings=None) -> Basin:
    prog = opts.program(model, cfg, plant, gains, settings)
    axis = np.linspace(-opts.span, opts.span, opts.grid)
    G, P = np.meshgrid(axis, axis)
    X = x0_grid(model, cfg, G.ravel(), P.ravel(), l0_error)
    out, met = run_many(prog, X, seeds_for(opts.seed, len(X)), opts.executor, progress=opts.progress)
    return Basin(axis, axis, out.reshape(G.shape), met.reshape(G.shape + (-1,)))


def diagonal(model, cfg, opts: StudyOptions, plant=None, gains=None, settings=None, step=1.0):
    """The paper's test line (gamma0, phi0) = (e, 90 - e): the largest e (deg) with every
    e' <= e converging, or None if even the smallest fails."""
    prog = opts.program(model, cfg, plant, gains, settings)
    es = np.arange(step, opts.diagonal_max + step / 2, step)
    X = x0_grid(model, cfg, es, -es)
    out, _ = run_many(prog, X, seeds_for(opts.seed + 1, len(X)), opts.executor, progress=opts.progress)
    ok = out == 0
    if not ok[0]:
        return None
    last = np.argmin(ok) - 1 if not ok.all() else len(es) - 1
    return float(es[last])


# ---------------------------------------------------------------- outputs
