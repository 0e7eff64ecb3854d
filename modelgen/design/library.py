"""A recovery stabilised by time-varying LQR at the loop's tick (issue 24, section 1): what one
entry of a trajectory library holds, and the Python reference of tracking it.

- the nominal: the recovery (design.recovery) re-integrated at the loop's tick dt by the problem's
  own RK4 (``step_function(dt)``), each node's torques held over its ticks;
- the law: design.tvlqr along the nominal in motor torques; Q the design's LQR weight sampled at
  the tick, R its virtual-input weight mapped to the motor torques at the equilibrium (J' R J,
  J the torques' map to (F, tau) from the two sampled B's), the DARE's S at the end, so that the
  law hands over to the upright LQR the header runs;
- the table a header would store: the gains and the nominal state every ``knot`` ticks in float32,
  linearly interpolated between; the nominal torques as planned (piecewise constant over the
  recovery's control intervals: kept exactly);
- ``track``: the plant (the problem's model at the tick, ideal state, the motors' clamp or the
  contact polygon of design.contact) from a start, the tracking law while the table lasts, then
  the upright LQR (clamped); caught if it ends in the LQR's certified set.

This is the design layer's model of the controller, not the flashed step: a library in the
header is measured through ``<prefix>_controller_step`` by the simulator (not yet emitted).
"""
from __future__ import annotations

import dataclasses
from concurrent.futures import ProcessPoolExecutor, as_completed
from dataclasses import dataclass, field

import numpy as np

from modelgen.design.contact import ContactLimits, admissible_rows, project
from modelgen.design.controller import design_controller
from modelgen.design.library_table import LibraryEntry, LibraryTable, f32, fingerprint
from modelgen.design.lqr import c2d_lqr, dlqr
from modelgen.design.mirror import problem_mirror
from modelgen.design.recovery import CONSERVATIVE, Method, RecoveryProblem
from modelgen.design.tvlqr import linearize_along, tvlqr
from modelgen.errors import InputError


@dataclass
class Tracking:
    """One recovery and its TVLQR at the tick: ``torques(k, x) = tau[k] - K[k] (x - x[k])``."""
    x0: np.ndarray                      # the recovery's start
    dt: float                           # the tick (s)
    x: np.ndarray = field(repr=False)   # nominal states at the ticks, (N + 1, nx)
    tau: np.ndarray = field(repr=False)  # nominal motor torques per tick, (N, 2)
    K: np.ndarray = field(repr=False)   # gains per tick, (N, 2, nx)
    S: np.ndarray = field(repr=False)   # cost-to-go per tick, (N + 1, nx, nx)
    knot: int = 1                       # ticks between the stored knots (1: every tick)

    @property
    def ticks(self) -> int:
        return len(self.tau)

    def torques(self, k: int, x) -> np.ndarray:
        return self.tau[k] - self.K[k] @ (np.asarray(x, float) - self.x[k])

    def words(self) -> int:
        """Numbers a header stores for this entry: gains and nominal state at every knot, the
        planned torques once per control interval (distinct consecutive rows)."""
        knots = len(range(0, self.ticks, self.knot)) + 1
        changes = 1 + int(np.count_nonzero(np.any(np.diff(self.tau, axis=0) != 0, axis=1)))
        return (self.K[0].size + self.x.shape[1]) * knots + changes * self.tau.shape[1]

    def stored(self, knot: int) -> "Tracking":
        """As a table would store it: gains and nominal state every ``knot`` ticks (and the last)
        in float32, linearly interpolated between; the torques as planned."""
        K = _fit(self.K, knot)
        x = np.vstack([_fit(self.x[:-1], knot), self.x[-1:].astype(np.float32).astype(float)])
        return Tracking(self.x0, self.dt, x, self.tau.astype(np.float32).astype(float), K, self.S, knot)


def _fit(M, knot: int) -> np.ndarray:
    M = np.asarray(M, float)
    idx = np.unique(np.r_[np.arange(0, len(M), knot), len(M) - 1])
    kept = M[idx].astype(np.float32).astype(float).reshape(len(idx), -1)
    out = np.array([np.interp(np.arange(len(M)), idx, kept[:, j]) for j in range(kept.shape[1])]).T
    return out.reshape(M.shape)


def tick_step(problem, dt: float):
    """The plant a tracking law runs on: the problem's RK4 at the tick (cached per problem)."""
    cache = problem.__dict__.setdefault("_tick_steps", {})
    if dt not in cache:
        cache[dt] = problem.step_function(dt, "tick")
    return cache[dt]


def tracking(problem, rec, dt: float | None = None) -> Tracking:
    """TVLQR along the recovery ``rec`` of ``problem`` at the tick ``dt`` (default the config's)."""
    dt = problem.cfg.dt if dt is None else dt
    per = round(problem.method.step / dt)
    if per < 1 or abs(per * dt - problem.method.step) > 1e-9 * problem.method.step:
        raise ValueError(f"the recovery's step {problem.method.step:g} s is not a whole number of ticks of {dt:g} s")
    step = tick_step(problem, dt)
    xs, us = [], []
    for j in range(len(rec.t) - 1):
        tq = rec.torques[j // problem.substeps]
        x = rec.x[j]
        for _ in range(per):   # re-integrated at the tick from each node: the nominal the law tracks
            xs.append(x)
            us.append(tq)
            x = np.array(step(x, tq)).ravel()
    xs.append(rec.x[-1])
    xn, un = np.array(xs), np.array(us)
    A, B = linearize_along(step, xn, un)
    d = problem.design.lqr
    Ad, Bd, Qd, Rd, Nd = c2d_lqr(d.A, d.B, d.Q, d.R, dt)
    _, S_N, _ = dlqr(Ad, Bd, Qd, Rd, Nd)
    # the motor torques' map to the virtual inputs at the equilibrium, from the two sampled B's
    _, Bu = linearize_along(step, np.array([problem.certificate.x_ss] * 2), np.array([problem.torque_eq]))
    J = np.linalg.lstsq(Bd, Bu[0], rcond=None)[0]
    law = tvlqr(A, B, Qd, J.T @ Rd @ J, S_N)
    return Tracking(np.asarray(rec.x0, float), dt, xn, un, law.K, law.S)


@dataclass
class Run:
    caught: bool              # ended inside the LQR's certified set
    strict: bool              # caught, and the toe's force kept in the cone and above zero throughout
    least_normal_N: float
    least_friction_margin_N: float   # min of mu GRF_y - |GRF_x| over the run (negative: it slipped)


def applied_torques(problem, x, tq, contact: ContactLimits | None = None) -> np.ndarray:
    """The motor torques ``tq`` as the step applies them at x: projected onto the ``contact``
    polygon (the toe's force inside mu - margin and above the floor), clamped to the motors
    without one or where none exists."""
    lim = problem.cfg.motor_torque_limit
    if contact is not None:
        g0 = np.array(problem.grf(x, np.zeros(2))).ravel()
        G = np.array([np.array(problem.grf(x, e)).ravel() - g0 for e in np.eye(2)]).T
        out, ok = project(tq, *admissible_rows(G, g0, contact))
        if ok:
            return out
    return np.clip(tq, -lim, lim)


def track(problem, tr: Tracking | None, x0, t_total: float, contact: ContactLimits | None = None,
          mu: float | None = None) -> Run:
    """The plant from ``x0`` under ``tr``'s law while its table lasts, then the upright LQR
    (``tr`` None: the LQR alone); each tick's torque clamped to the motors or, with ``contact``,
    projected onto the polygon keeping the toe's force inside mu - margin and above the floor
    (unless none exists: then clamped). ``mu``: the friction the run is judged at (default the
    problem's admissible set's)."""
    dt = problem.cfg.dt if tr is None else tr.dt
    step = tick_step(problem, dt)
    mu = problem.admissible.mu if mu is None else mu
    il, lo, hi = problem.index[0], *problem.reach
    x = np.array(x0, float)
    worst_n = worst_f = np.inf
    for k in range(round(t_total / dt)):
        tq = applied_torques(problem, x, tr.torques(k, x) if tr is not None and k < tr.ticks else problem.lqr_torques(x),
                             contact)
        g = np.array(problem.grf(x, tq)).ravel()
        worst_n, worst_f = min(worst_n, g[1]), min(worst_f, mu * g[1] - abs(g[0]))
        if not lo < x[il] < hi:
            return Run(False, False, worst_n, worst_f)
        with np.errstate(all="ignore"):
            x = np.array(step(x, tq)).ravel()
        if not np.all(np.isfinite(x)):
            return Run(False, False, worst_n, worst_f)
    caught = problem.V(x) <= problem.certificate.level
    return Run(caught, caught and worst_n >= 0 and worst_f >= 0, worst_n, worst_f)


def cost_to_go(tr: Tracking, x, k: int = 0) -> float:
    """The TVLQR's cost-to-go of x at tick k: (x - x_k)' S_k (x - x_k)."""
    d = np.asarray(x, float) - tr.x[k]
    return float(d @ tr.S[k] @ d)


@dataclass
class Entry:
    """A library entry: a tracked recovery and its funnel, the starts x with cost_to_go(x) <= rho
    (estimated by simulation: every sampled start below rho was caught)."""
    tracking: Tracking
    rho: float
    samples: int = 0           # starts simulated to estimate rho
    source: tuple = ()         # (r_deg, direction_deg) of the recovery


def funnel_level(problem, tr: Tracking, starts, t_total: float, contact: ContactLimits | None = None,
                 strict: bool = True) -> float:
    """The largest level below which every sampled start (``starts``) is caught (strictly, by
    default): the starts sorted by cost-to-go, rho the cost of the last one before the first
    failure (0: the nearest fails; the largest sampled cost if none fails)."""
    costs = sorted((cost_to_go(tr, x), i) for i, x in enumerate(starts))
    rho = 0.0
    for c, i in costs:
        run = track(problem, tr, starts[i], t_total, contact)
        if not (run.strict if strict else run.caught):
            break
        rho = c
    return rho


def select(entries, x) -> int | None:
    """The entry whose funnel holds x most deeply (least cost-to-go over rho), or None."""
    best, best_q = None, 1.0
    for i, e in enumerate(entries):
        if e.rho > 0:
            q = cost_to_go(e.tracking, x) / e.rho
            if q <= best_q:
                best, best_q = i, q
    return best


# the plan settings of [library] and their defaults (config.types.Library)
FUNNEL_OFFSETS = ((-1.5, -1.0, -0.5, 0.0, 0.5, 1.0, 1.5), (-10.0, -5.0, 0.0, 5.0, 10.0))  # (deg along, deg across)
FUNNEL_RUN = 3.0   # s: a funnel start's run (the plan's horizon, then the LQR)
# the LQR's own funnel: starts every LQR_FUNNEL_STEP deg up to LQR_FUNNEL_MAX in 16 directions
LQR_FUNNEL_STEP, LQR_FUNNEL_MAX = 0.25, 4.0


def lqr_funnel(problem, contact: ContactLimits, progress=lambda text: None) -> float:
    """The LQR's funnel level in the metric of its certified set, V <= rho (by simulation: the
    largest V below which every sampled start is caught strictly; the starts sorted by V, the
    first failure ends it). The root of the tree: a library acts outside it."""
    starts = [problem.initial_state(r, d) for r in np.arange(LQR_FUNNEL_STEP, LQR_FUNNEL_MAX + 1e-9, LQR_FUNNEL_STEP)
              for d in np.arange(0.0, 360.0, 22.5)]
    rho = problem.certificate.level
    for v, i in sorted((problem.V(x), i) for i, x in enumerate(starts)):
        if not track(problem, None, starts[i], FUNNEL_RUN, contact).strict:
            break
        rho = max(rho, v)
    progress(f"the LQR's funnel: V <= {rho:.4g} (its certified set: {problem.certificate.level:.4g})")
    return rho


def table_tracking(table, e: int, mirrored: bool = False) -> Tracking:
    """The law the header runs for entry e of ``table`` (design.library_table), tick by tick,
    as a Tracking (its S only at the start: the funnel's)."""
    rows = [table.nominal(e, k) for k in range(table.ticks)]
    x = np.array([r[0] for r in rows] + [table.entries[e].x[-1]])
    K, tau = np.array([r[1] for r in rows]), np.array([r[2] for r in rows])
    S = np.array([table.entries[e].S0])
    if mirrored:
        s, c, P = table.mirror
        x, K, tau = x * s + c, np.einsum("ij,kjl->kil", P, K) * s, tau @ P.T
        S = S * np.outer(s, s)
    return Tracking(x[0], table.dt, x, tau, K, S, table.knot_ticks)


def make_library(model, cfg, design, settings: dict, progress=lambda text: None, workers: int = 1,
                 with_lqr_funnel: bool = True):
    """The library of ``settings`` (config [library]): per direction (deg in (gamma0, phi0 - 90))
    and radius, a recovery of the conservative problem planned with headroom (the plan's motor
    limit, mu, normal-force floor and reach margin), tracked by TVLQR at the tick, stored as the header stores
    it (design.library_table), its funnel level from FUNNEL_OFFSETS' starts run on the problem's
    plant with the config's [contact] polygon, judged strictly. With a proven mirror
    (design.mirror) the mirrored directions are the stored entries used mirrored."""

    if workers > 1 and len(settings["directions"]) > 1:  # one direction per task, merged in the settings' order
        with ProcessPoolExecutor(min(workers, len(settings["directions"]))) as ex:
            # each task designs again (a design may hold functions that do not pickle); the same numbers
            futures = [ex.submit(_library_part, model, cfg, dict(settings, directions=[d]))
                       for d in settings["directions"]]
            root = ex.submit(_library_root, model, cfg, settings, design.contact)
            for f in as_completed(futures):   # progress as each direction ends; the merge in order
                for line in f.result()[1]:
                    progress(line)
            parts = [f.result() for f in futures]
            lqr_rho, line = root.result()
            progress(line)
        return dataclasses.replace(parts[0][0], entries=tuple(e for p in parts for e in p[0].entries), settings=settings,
                                   fingerprint=fingerprint(design, settings), lqr_rho=lqr_rho)

    s = settings
    cfg = dataclasses.replace(cfg, library=None)   # the plans' problems design the LQR, not the library
    method = Method(horizon=s["horizon"])
    plan = plan_problem(model, cfg, s, method)
    judge = RecoveryProblem(model, cfg, method, CONSERVATIVE)
    polygon = design.contact   # the [contact] polygon the step keeps (design.contact.contact_limits)
    pm, _ = problem_mirror(plan)
    dt, kt = cfg.dt, int(s["knot_ticks"])
    tt = round(method.control_interval / dt)
    ticks = round(method.horizon / dt)
    if abs(ticks * dt - method.horizon) > 1e-9 or ticks % kt or ticks % tt:
        raise InputError(f"{cfg.source}: 'library.horizon' = {method.horizon:g} s is not a whole number of "
                         f"'library.knot_ticks' = {kt} ticks and of the plans' {tt}-tick control intervals")
    cert = judge.certificate
    mirror = None if pm is None else (pm.model.state_sign, pm.model.state_offset, pm.P)
    entries = []
    for d in s["directions"]:
        prev, plans = None, {}
        for r in s["radii"]:
            rec = plan.solve(plan.initial_state(r, d), prev, kinds=("continuation", "straight", "lqr"))
            if rec.feasible:
                plans[r] = prev = rec
        for r in s["radii"]:   # a radius that failed: from the direction's other plans (IPOPT is local)
            if r not in plans:
                rec = plan.solve(plan.initial_state(r, d), neighbours=list(plans.values()), kinds=("neighbour",))
                if rec.feasible:
                    plans[r] = rec
                else:
                    progress(f"no plan from {r:g} deg along {d:g} deg ({rec.attempts})")
        for r, rec in sorted(plans.items()):
            tr = tracking(plan, rec, dt)
            K = np.vstack([tr.K[::kt], tr.K[-1:]])
            entry = LibraryEntry((float(r), float(d)), 0.0, 0, f32(tr.x[::kt]), f32(K), f32(rec.torques), f32(tr.S[0]))
            one = LibraryTable("", dt, ticks, kt, tt, cert.x_ss, cert.P, cert.level, cert.level, mirror, (entry,), s)
            starts = [judge.initial_state(r + a, d + b) for a in FUNNEL_OFFSETS[0] for b in FUNNEL_OFFSETS[1]]
            rho = funnel_level(judge, table_tracking(one, 0), starts, FUNNEL_RUN, polygon)
            entries.append(dataclasses.replace(entry, rho=float(f32([rho])[0]), samples=len(starts)))
            progress(f"entry {r:g} deg along {d:g} deg: funnel level {rho:.4g}")
    lqr_rho = lqr_funnel(judge, polygon, progress) if with_lqr_funnel else cert.level
    return LibraryTable(fingerprint(design, s), dt, ticks, kt, tt, f32(cert.x_ss), f32(cert.P), float(f32([cert.level])[0]),
                        float(f32([lqr_rho])[0]), None if mirror is None else tuple(f32(m) for m in mirror),
                        tuple(entries), s)


def plan_problem(model, cfg, s: dict, method: Method) -> RecoveryProblem:
    """The plans' problem: the conservative one with the settings' headroom (motor limit, mu, normal
    floor, reach margin, pitch bound) and the body's mass m x plan_mass_factor."""
    params = {**cfg.parameters, **({"m": cfg.parameters["m"] * s["plan_mass_factor"]} if "plan_mass_factor" in s else {})}
    return RecoveryProblem(model, dataclasses.replace(cfg, motor_torque_limit=s["plan_torque_limit"], parameters=params,
                                                      library=None),
                           method, dataclasses.replace(CONSERVATIVE, mu=s["plan_mu"], normal_floor=s["plan_normal_floor"],
                                                       reach_margin=max(CONSERVATIVE.reach_margin, s["plan_reach_margin"]),
                                                       max_pitch_deg=s.get("plan_max_pitch", CONSERVATIVE.max_pitch_deg)))


def _library_part(model, cfg, settings):
    lines = []
    design = design_controller(model, dataclasses.replace(cfg, library=None))
    return make_library(model, cfg, design, settings, lines.append, with_lqr_funnel=False), lines


def _library_root(model, cfg, settings, polygon: ContactLimits):
    lines = []
    rho = lqr_funnel(RecoveryProblem(model, dataclasses.replace(cfg, library=None), Method(horizon=settings["horizon"]),
                                     CONSERVATIVE), polygon, lines.append)
    return float(f32([rho])[0]), lines[0]
