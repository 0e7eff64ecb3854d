"""The physical limit (issue 12, section 1): from how far off upright can *any* admissible input
bring the stance model back to where the LQR holds it?

A direct multiple-shooting problem in CasADi, solved by its bundled IPOPT, on the forward
dynamics from the one sympy source (numerics.casadi_model):

- decision: the hip motor torques (tau1, tau2) of one leg (both legs equal), piecewise constant
  over ``intervals`` intervals of the horizon, and the state at every node; each interval
  integrated by RK4 with ``substeps`` steps, the virtual inputs (F, tau) = legs x eq. 5-6 of the
  true 5-bar at the current leg length inside each stage;
- constraints at every node (the ground model): |tau_i| <= the motor limit; the toe's normal
  force GRF_y = m (y_cm'' + g) >= 0 (no liftoff) and |GRF_x| <= mu GRF_y (no slip); the leg
  length inside the 5-bar's reach by a margin; the hip and the front end of the body at height
  >= 0 (without this an optimiser flips the body through the floor);
- start: the given initial state; end: inside the set where the simulator calls a run
  converged, V(x) = (x - x_ss)' P (x - x_ss) <= level (simulation.certificate), from which the
  LQR takes over;
- cost: the integral of the squared motor torques (a regulariser: the question is feasibility).

Along each ray in (gamma0, phi0 - 90) the largest feasible error is found by doubling, then
bisection, each answer with IPOPT's status. IPOPT is a local solver: a failure to find a
recovery is not a proof that none exists, so the radius is the largest error at which a
recovery was *found*; within the model, the horizon, the node-wise constraints and that
caveat, no controller with these actuators recovers from farther out.
"""
from __future__ import annotations

import hashlib
import pickle
from dataclasses import dataclass, field

import numpy as np
import sympy as sp

from modelgen.design.controller import design_controller
from modelgen.errors import InputError
from modelgen.sim import SimSettings, certificate, program, simulate
from modelgen.symbolic.kinematics import FiveBarLeg
from modelgen.symbolic.model import ddot, time_derivative
from modelgen.symbolic.numerics import casadi_model, to_casadi

SUCCESS = ("Solve_Succeeded", "Solved_To_Acceptable_Level")
# a solve counts only if its adaptive replay stays within this of every node (m, rad, m/s, rad/s):
# measured 2e-7 at 2 deg and 1.6e-3 at 8 deg; a solve whose true dynamics left the leg's reach
# inside an interval had 9.2 (issue 23)
REPLAY_TOL = 1e-2


@dataclass(frozen=True)
class GroundModel:
    mu: float = 0.8                 # friction coefficient at the toe (minitaur.md: assumed)
    reach_margin: float = 0.005     # m inside the 5-bar's reach (|L2 - L1|, L1 + L2)
    body_clearance: float = 0.0     # m: hip and front end of the body at least this high

    def text(self, cfg) -> str:
        L1, L2 = cfg.parameters["L1"], cfg.parameters["L2"]
        return (f"point toe pinned at the origin while GRF_y >= 0 and |GRF_x| <= {self.mu:g} GRF_y (no liftoff, "
                f"no slip), leg length in [{abs(L2 - L1) + self.reach_margin:g}, {L1 + L2 - self.reach_margin:g}] m "
                f"(reach minus {self.reach_margin * 1000:g} mm), hip and body front end at height >= "
                f"{self.body_clearance:g} m, |tau_i| <= {cfg.motor_torque_limit:g} N m per hip motor; constraints "
                "imposed at the nodes of the discretisation (between nodes: measured, see the check)")


@dataclass
class Recovery:
    x0: np.ndarray
    feasible: bool
    status: str
    iterations: int
    t: np.ndarray = field(repr=False)
    x: np.ndarray = field(repr=False)         # (intervals + 1, nx)
    torques: np.ndarray = field(repr=False)   # (intervals, 2): tau1, tau2 of each leg
    terminal_V: float = float("nan")


class RecoveryProblem:
    """The recovery problem of ``model`` (a stance model with a 5-bar leg) under ``cfg``'s design
    and limits, built once; ``solve(x0)`` reuses it for every initial state."""

    def __init__(self, model, cfg, horizon: float = 1.0, intervals: int = 100, substeps: int = 4,
                 ground: GroundModel = GroundModel(), ipopt: dict | None = None, strict: bool = True):
        import casadi as ca


        if not model.extras.get("leg") or cfg.motor_torque_limit is None:
            raise InputError(f"the recovery problem needs a stance model with a 5-bar leg and "
                             f"'firmware.motor_torque_limit' (model {model.name})")
        self.model, self.cfg, self.ground = model, cfg, ground
        self.horizon, self.intervals, self.substeps = horizon, intervals, substeps
        n, nx = len(model.coordinates), len(model.states)
        values = dict(cfg.parameters)
        cm = casadi_model(model)
        p = [values[k] for k in cm.parameter_names]
        leg = FiveBarLeg(*(sp.Float(values[k], 17) for k in model.extras["leg"]))
        legs = cfg.legs or 1
        names = [q.name for q in model.coordinates]
        il, ig, ip = (names.index(model.extras[k]) for k in ("leg_length", "leg_angle", "pitch"))
        self.index = (il, ig, ip)
        l_sym = model.coordinates[il]
        t1, t2 = sp.symbols("tau1 tau2", real=True)
        F_tau = [legs * e for e in leg.virtual_inputs(t1, t2, l_sym)]
        x, tq = ca.SX.sym("x", nx), ca.SX.sym("tq", 2)
        syms = list(model.states)
        vi = ca.vertcat(*to_casadi(F_tau, syms + [t1, t2], [x[i] for i in range(nx)] + [tq[0], tq[1]]))
        xdot = cm.forward_dynamics(x, vi, p)
        self.f = ca.Function("f", [x, tq], [xdot])
        # ground reaction force from the COM acceleration (Newton on the whole system)
        acc = [time_derivative(c, model.coordinates, order=2) for c in model.com]
        mass, g = values[model.total_mass.name], values[model.gravity.name]
        qdd = [ddot(q) for q in model.coordinates]
        sub = {model.symbol(k): v for k, v in values.items()}
        grf_e = [sp.sympify(model.explicit(e)).subs(sub) for e in acc]
        a_sx = ca.SX.sym("a", n)
        acc_c = to_casadi(grf_e, syms + qdd, [x[i] for i in range(nx)] + [a_sx[i] for i in range(n)])
        grf = ca.vertcat(mass * acc_c[0], mass * (acc_c[1] + g))
        self.grf = ca.Function("grf", [x, tq], [ca.substitute(grf, a_sx, xdot[n:])])
        L1, L2, L = values["L1"], values["L2"], values["L"]
        # certified neighbourhood of the LQR (the simulator's "converged" set)
        design = design_controller(model, cfg)
        cert = certificate(model, design, values)
        if cert.level <= 0:
            raise InputError(f"{cfg.source}: the design's sampled loop is not linearly stable: no neighbourhood "
                             "the LQR holds, no recovery target")
        self.certificate = cert
        # one RK4 interval
        h = horizon / intervals / substeps
        # (the reach is imposed at the nodes only: imposing it at the RK4 substeps as well made IPOPT
        # fail from starts it solved before, even with 20x the motor torque; check_recovery
        # measures the leg length between nodes instead)
        xk = x
        for _ in range(substeps):
            k1 = self.f(xk, tq)
            k2 = self.f(xk + h / 2 * k1, tq)
            k3 = self.f(xk + h / 2 * k2, tq)
            k4 = self.f(xk + h * k3, tq)
            xk = xk + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
        step = ca.Function("step", [x, tq], [xk])

        def build(interval_ends: bool):
            opti = ca.Opti()
            X = opti.variable(nx, intervals + 1)
            T = opti.variable(2, intervals)
            X0 = opti.parameter(nx)
            lim = cfg.motor_torque_limit
            opti.subject_to(X[:, 0] == X0)
            # all intervals in one mapped call each (one node of the expression graph, not one per
            # interval: IPOPT's derivative evaluations stay cheap)
            opti.subject_to(X[:, 1:] == step.map(intervals)(X[:, :-1], T))
            opti.subject_to(opti.bounded(-lim, ca.vec(T), lim))
            # the ground force at the start of every interval, and with interval_ends at its end too
            # (at the start only, the cone was exceeded inside intervals: issue 23)
            ends = [X[:, :-1]] + ([X[:, 1:]] if interval_ends else [])
            for Xe in ends:
                G = self.grf.map(intervals)(Xe, T)
                opti.subject_to(G[1, :] >= 0)
                opti.subject_to(opti.bounded(-ground.mu * G[1, :], G[0, :], ground.mu * G[1, :]))
            lk, gk, pk = X[il, :], X[ig, :], X[ip, :]
            reach = (abs(L2 - L1) + ground.reach_margin, L1 + L2 - ground.reach_margin)
            opti.subject_to(opti.bounded(reach[0], lk, reach[1]))
            opti.subject_to(lk * ca.cos(gk) >= ground.body_clearance)
            opti.subject_to(lk * ca.cos(gk) + L * ca.sin(pk) >= ground.body_clearance)
            dx = X[:, -1] - cert.x_ss
            P = ca.DM(cert.P)
            self.V = lambda xe: float((xe - cert.x_ss) @ cert.P @ (xe - cert.x_ss))
            opti.subject_to(ca.bilin(P, dx, dx) <= cert.level)
            opti.minimize(ca.sumsqr(T) * (horizon / intervals) / lim**2)
            # the iteration limit decides (deterministic); the wall-time cap is only a safety net: at 30 s
            # a loaded machine timed out solves that converge in a few seconds otherwise
            opts = {"print_level": 0, "max_iter": 500, "max_wall_time": 300.0, "tol": 1e-8, "acceptable_tol": 1e-6,
                    "constr_viol_tol": 1e-8, **(ipopt or {})}
            # NaN at trial points (the 5-bar's acos outside its reach) is IPOPT's to back off from
            opti.solver("ipopt", {"print_time": False, "ipopt.sb": "yes", "show_eval_warnings": False}, opts)
            return opti, X, T, X0

        # loose: ground constraints at the start of each interval; strict: at both ends, solved
        # from the loose problem's answer (from the straight-line start IPOPT ran out of
        # iterations at 4 deg of pitch; from the loose answer it converges: issue 23)
        self.loose = build(False)
        self.strict = build(True) if strict else None
        opti, X, T, X0 = self.strict or self.loose
        self.opti, self.X, self.T, self.X0 = opti, X, T, X0
        self.x_eq, self.u_eq = design.x_eq, design.u_eq
        th_eq = np.ravel(FiveBarLeg(L1, L2).motor_torques_numeric(self.u_eq[0], self.u_eq[1], self.x_eq[il], legs=legs))
        self.torque_eq = th_eq

    def solve(self, x0, warm: Recovery | None = None) -> Recovery:
        """A recovery from x0; from ``warm``'s trajectory shifted to x0 first, and if that fails,
        again from a straight line to the equilibrium (a warm start can begin outside the 5-bar's
        reach, or in a poor basin of the solver)."""
        rec = self._solve(x0, warm)
        if warm is not None and not rec.feasible:
            cold = self._solve(x0, None)
            if cold.feasible:
                return cold
        return rec

    def _solve(self, x0, warm: Recovery | None) -> Recovery:
        """The loose problem, then (strict) the strict one from its answer."""
        rec = self._solve_in(self.loose, x0, warm)
        if self.strict is None or not rec.feasible:
            return rec
        return self._solve_in(self.strict, x0, rec)

    def _solve_in(self, problem, x0, warm: Recovery | None) -> Recovery:
        opti, X, T, X0 = problem
        x0 = np.asarray(x0, float)
        opti.set_value(X0, x0)
        if warm is not None and warm.x.shape[1] == len(x0):
            shift = np.linspace(1.0, 0.0, self.intervals + 1)[:, None] * (x0 - warm.x0)
            opti.set_initial(X, (warm.x + shift).T)
            opti.set_initial(T, warm.torques.T)
        else:
            s = np.linspace(0.0, 1.0, self.intervals + 1)[:, None]
            opti.set_initial(X, ((1 - s) * x0 + s * self.certificate.x_ss).T)
            opti.set_initial(T, np.tile(self.torque_eq, (self.intervals, 1)).T)
        try:
            sol = opti.solve()
            stats, xs, ts = sol.stats(), sol.value(X), sol.value(T)
        except RuntimeError:
            stats, xs, ts = opti.stats(), opti.debug.value(X), opti.debug.value(T)
        status = str(stats.get("return_status", "unknown"))
        xs, ts = np.atleast_2d(np.asarray(xs)).T, np.atleast_2d(np.asarray(ts)).T
        feasible = status in SUCCESS
        if feasible:  # the optimiser's RK4 is a model of the dynamics: the true ones must agree
            defect = self.replay_defect(xs, ts)
            if not defect <= REPLAY_TOL:
                feasible, status = False, f"Replay_Defect_{defect:.3g}"
        return Recovery(x0, feasible, status, int(stats.get("iter_count", -1)),
                        np.linspace(0, self.horizon, self.intervals + 1), xs, ts, self.V(xs[-1]))

    def replay_defect(self, xs: np.ndarray, ts: np.ndarray, rtol: float = 1e-8) -> float:
        """Largest gap between each node and its interval replayed from the previous node by an
        adaptive integrator (scipy's RK45) through the same dynamics; inf if a replay fails (the
        true dynamics leave the leg's reach inside an interval)."""
        from scipy.integrate import solve_ivp  # 0.1 s to import; only replays integrate adaptively
        dt = self.horizon / self.intervals
        worst = 0.0
        with np.errstate(all="ignore"):
            for k in range(self.intervals):
                tq = ts[k]
                sol = solve_ivp(lambda t, y: np.array(self.f(y, tq)).ravel(), (0.0, dt), xs[k], rtol=rtol, atol=1e-10)
                if not sol.success or not np.all(np.isfinite(sol.y[:, -1])):
                    return float("inf")
                worst = max(worst, float(np.max(np.abs(sol.y[:, -1] - xs[k + 1]))))
        return worst

    def initial_state(self, r_deg: float, direction_deg: float) -> np.ndarray:
        il, ig, ip = self.index
        x0 = np.array(self.x_eq, float)
        a = np.radians(direction_deg)
        x0[ig] += np.radians(r_deg * np.cos(a))
        x0[ip] += np.radians(r_deg * np.sin(a))
        return x0


@dataclass
class RayLimit:
    direction_deg: float
    radius_deg: float            # largest error (deg) with a recovery found
    first_failure_deg: float     # smallest error tried without one (inf: none up to r_max)
    resolution_deg: float
    solves: list                 # [(r_deg, status, iterations)]
    recovery: Recovery | None    # the recovery at radius_deg


def ray_limit(problem: RecoveryProblem, direction_deg: float, r_start: float = 2.0, r_max: float = 45.0,
              resolution: float = 0.25) -> RayLimit:
    """Largest error along one ray with a recovery found: doubling from r_start, then bisection
    to ``resolution``, warm-starting each solve from the nearest recovery found."""
    solves, best, lo, hi = [], None, 0.0, float("inf")
    r = r_start
    while r <= r_max:
        rec = problem.solve(problem.initial_state(r, direction_deg), best)
        solves.append((r, rec.status, rec.iterations))
        if not rec.feasible:
            hi = r
            break
        lo, best = r, rec
        r = min(2 * r, r_max) if r < r_max else r_max + 1
    while hi - lo > resolution and np.isfinite(hi):
        mid = (lo + hi) / 2
        rec = problem.solve(problem.initial_state(mid, direction_deg), best)
        solves.append((mid, rec.status, rec.iterations))
        if rec.feasible:
            lo, best = mid, rec
        else:
            hi = mid
    return RayLimit(direction_deg, lo, hi, resolution, solves, best)


_PROBLEMS: dict = {}  # per process: problems built by ray tasks, keyed by what defines them


def problem_for(model, cfg, problem_kw: dict) -> RecoveryProblem:
    key = hashlib.sha256(pickle.dumps((model, cfg, sorted(problem_kw.items())))).hexdigest()
    if key not in _PROBLEMS:
        _PROBLEMS[key] = RecoveryProblem(model, cfg, **problem_kw)
    return _PROBLEMS[key]


def _ray_task(model, cfg, problem_kw: dict, direction_deg: float, ray_kw: dict) -> RayLimit:
    return ray_limit(problem_for(model, cfg, problem_kw), direction_deg, **ray_kw)


def ray_limits(model, cfg, directions_deg, executor=None, problem_kw: dict | None = None,
               progress=None, **ray_kw) -> list[RayLimit]:
    """ray_limit along every direction, one task per direction over ``executor`` (any
    concurrent.futures executor: processes or Dask; None runs here). Each worker process builds
    the problem once and reuses it for every ray it gets. Results in the order of directions."""
    problem_kw = dict(problem_kw or {})
    if executor is None:
        out = []
        for a in directions_deg:
            out.append(_ray_task(model, cfg, problem_kw, a, ray_kw))
            if progress:
                progress(1)
        return out
    futures = [executor.submit(_ray_task, model, cfg, problem_kw, float(a), ray_kw) for a in directions_deg]
    out = []
    for f in futures:
        out.append(f.result())
        if progress:
            progress(1)
    return out


def check_recovery(problem: RecoveryProblem, rec: Recovery, rtol: float = 1e-10) -> dict:
    """Independent checks of one recovery. (1) Every shooting interval replayed from its node by
    scipy's adaptive RK45 (not the optimiser's fixed-step RK4), through the same forward
    dynamics and the true 5-bar: the largest defect, and the smallest normal force and friction
    margin along the replays. (2) The closed-loop simulator (the generated C controller, ideal
    sensors) started where the recovery ends: it must converge. (3) The whole input replayed
    open loop from the start: on this open-loop unstable plant the replay leaves the plan
    (reported, with its end error; a plan is followed only under feedback)."""
    from scipy.integrate import solve_ivp  # 0.1 s to import; only this replay integrates adaptively

    f, grf = problem.f, problem.grf
    dt = problem.horizon / problem.intervals
    rhs = lambda tq: (lambda t, y: np.array(f(y, tq)).ravel())
    defect, min_normal, min_friction = 0.0, np.inf, np.inf
    il = problem.index[0]
    L1, L2 = (problem.cfg.parameters[k] for k in problem.model.extras["leg"])
    reach_margin = np.inf  # smallest distance of the leg length from the ends of its reach
    for k in range(problem.intervals):
        tq = rec.torques[k]
        sol = solve_ivp(rhs(tq), (0.0, dt), rec.x[k], rtol=rtol, atol=1e-12, method="RK45", dense_output=True)
        defect = max(defect, float(np.max(np.abs(sol.y[:, -1] - rec.x[k + 1]))))
        for y in sol.sol(np.linspace(0.0, dt, 5)).T:
            reach_margin = min(reach_margin, float(y[il] - abs(L2 - L1)), float(L1 + L2 - y[il]))
            g = np.array(grf(y, tq)).ravel()
            min_normal = min(min_normal, float(g[1]))
            min_friction = min(min_friction, float(problem.ground.mu * g[1] - abs(g[0])))
    prog = program(problem.model, problem.cfg, settings=SimSettings(t_final=3.0))
    handover = simulate(prog, rec.x[-1], 0).outcome
    # open loop from the start: fixed-step RK4 at 1/20 of an interval (an adaptive integrator
    # would crawl once the replay diverges); stopped where it leaves any physical range
    x, h = np.array(rec.x0, float), dt / 20
    with np.errstate(all="ignore"):
        for k in range(problem.intervals):
            tq = rec.torques[k]
            ev = lambda y: np.array(f(y, tq)).ravel()
            for _ in range(20):
                k1 = ev(x)
                k2 = ev(x + h / 2 * k1)
                k3 = ev(x + h / 2 * k2)
                x = x + h / 6 * (k1 + 2 * k2 + 2 * k3 + ev(x + h * k3))
            if not np.all(np.isfinite(x)) or np.max(np.abs(x)) > 1e3:
                break
    return {"max_interval_defect": defect, "min_normal_force_N": min_normal, "min_friction_margin_N": min_friction,
            "min_reach_margin_m": reach_margin,
            "handover_outcome": handover, "open_loop_replay_end_error": float(np.max(np.abs(x - rec.x[-1])))
            if np.all(np.isfinite(x)) else float("inf")}
