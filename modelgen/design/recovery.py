"""The physical limit (issues 12 and 23): from how far off upright can *any* admissible input
bring the stance model back to where the LQR holds it?

A direct multiple-shooting problem in CasADi, solved by its bundled IPOPT (exact Hessians), on
the forward dynamics from the one sympy source (numerics.casadi_model):

- decision: the hip motor torques (tau1, tau2) of one leg (both legs equal), piecewise constant
  over control intervals of ``method.control_interval``, and the state at *every* RK4 step
  (``method.step``), so that every constraint is imposed where the dynamics are evaluated;
- constraints (the admissible set, ``AdmissibleSet``): |tau_i| <= the motor limit; at both ends
  of every RK4 step under its held torque, the toe's normal force GRF_y = m (y_cm'' + g) >= a
  floor and |GRF_x| <= mu GRF_y (no liftoff, no slip); at every node the leg length inside the
  5-bar's reach by a margin, the hip and the front end of the body at least a clearance above
  the ground, optionally the pitch within a range of upright;
- start: the given initial state; end: inside the set where the simulator calls a run
  converged, V(x) = (x - x_ss)' P (x - x_ss) <= level (design.certificate), where the LQR takes over;
- cost: the integral of the squared motor torques (a regulariser: the question is feasibility).

A solve counts only if its adaptive replay (design.replay) lands on every node and keeps every
constraint between the nodes within ``replay.TOLERANCES``, whatever IPOPT's status. IPOPT is a
local solver: several starts are tried before an error counts as not recoverable
(``RecoveryProblem.solve``); the radius search is in studies.limit.
"""
from __future__ import annotations

import contextlib
import hashlib
import logging
import shutil
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import sympy as sp

from modelgen.design.controller import design_controller
from modelgen.errors import InputError
from modelgen.cache import compile_sources
from modelgen.design.admissible import (ADMISSIBLE_SETS, CONSERVATIVE, PERMISSIVE, AdmissibleSet,  # noqa: F401
                                        Method)
from modelgen.design import replay, solver_process
from modelgen.design.certificate import certificate
from modelgen.design.warmstart import Duals, Rows
from modelgen.symbolic.kinematics import FiveBarLeg
from modelgen.symbolic.model import ddot, time_derivative
from modelgen.symbolic.numerics import casadi_model, to_casadi

log = logging.getLogger(__name__)
SUCCESS = ("Solve_Succeeded", "Solved_To_Acceptable_Level")
START_KINDS = ("continuation", "neighbour", "straight", "lqr")
# the status of a start not solved again: the same problem from the same guess failed before
# (IPOPT is deterministic: a retried ray would spend the same iterations for the same answer)
REPEATED = "Same_start_failed_before"
SOLVED_BEFORE = "Same_start_solved_before"   # (the farthest search: its answer is kept from before)


def start_key(x0, xs, ts) -> str:
    """A start's identity: its initial state and its guess, bit for bit."""
    h = hashlib.sha256()
    for a in (x0, xs, ts):
        h.update(np.ascontiguousarray(a, dtype=float).tobytes())
    return h.hexdigest()


# IPOPT's effort per start, a knob of the search (converged_limit doubles it): successes take
# 30-250 iterations; a start that stalls in the restoration phase is stopped after 30 successive
# restoration iterations (there an iteration cost ~1 s against ~0.02 s: one start took 268 s and
# failed anyway; five directions' conservative rays at 1 s took 313 s with the cap against 647 s
# without, 1.0-5.6x per ray, with the same radii)
IPOPT_EFFORT = {"max_iter": 300, "max_resto_iter": 30}


@dataclass
class Recovery:
    x0: np.ndarray
    feasible: bool
    status: str                               # IPOPT's, or why the replay rejected it
    iterations: int
    t: np.ndarray = field(repr=False)         # node times: (intervals * substeps + 1,)
    x: np.ndarray = field(repr=False)         # states at the nodes
    torques: np.ndarray = field(repr=False)   # (intervals, 2): tau1, tau2 of each leg
    terminal_V: float = float("nan")
    attempts: list = field(default_factory=list)   # [(start, status, iterations)] in the order tried
    margins: dict | None = None               # the replay's worst margins (design.replay)
    r_deg: float = float("nan")               # the error along its direction (farthest starts: the one found)
    duals: Duals | None = field(default=None, repr=False)   # its constraint multipliers (a warm start's)


class RecoveryProblem:
    """The recovery problem of ``model`` (a stance model with a 5-bar leg) under ``cfg``'s design
    and limits, built once; ``solve(x0)`` reuses it for every initial state."""

    def __init__(self, model, cfg, method: Method = Method(), admissible: AdmissibleSet = PERMISSIVE,
                 ipopt: dict | None = None, compiled: bool = True):
        import casadi as ca

        if not model.extras.get("leg") or cfg.motor_torque_limit is None:
            raise InputError(f"the recovery problem needs a stance model with a 5-bar leg and "
                             f"'firmware.motor_torque_limit' (model {model.name})")
        self.model, self.cfg, self.method, self.admissible = model, cfg, method, admissible
        self.horizon, self.intervals, self.substeps = method.horizon, method.intervals, method.substeps
        n, nx = len(model.coordinates), len(model.states)
        values = dict(cfg.parameters)
        cm = casadi_model(model)
        p = [values[k] for k in cm.parameter_names]
        leg = FiveBarLeg(*(sp.Float(values[k], 17) for k in model.extras["leg"]))
        legs = self.legs = cfg.legs or 1
        names = [q.name for q in model.coordinates]
        il, ig, ip = (names.index(model.extras[k]) for k in ("leg_length", "leg_angle", "pitch"))
        self.index = (il, ig, ip)
        t1, t2 = sp.symbols("tau1 tau2", real=True)
        F_tau = [legs * e for e in leg.virtual_inputs(t1, t2, model.coordinates[il])]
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
        self.reach = (abs(L2 - L1), L1 + L2)
        self.body_length = L
        # the certified neighbourhood of the LQR (the simulator's "converged" set)
        design = self.design = design_controller(model, cfg)
        cert = certificate(model, design, values)
        if cert.level <= 0:
            raise InputError(f"{cfg.source}: the design's sampled loop is not linearly stable: no neighbourhood "
                             "the LQR holds, no recovery target")
        self.certificate = cert
        self.V = lambda xe: float((xe - cert.x_ss) @ cert.P @ (xe - cert.x_ss))
        h = method.step
        self.rk4 = self.step_function(h, "rk4", x, tq)
        self.t = np.arange(self.intervals * self.substeps + 1) * h
        self.x_eq, self.u_eq = design.x_eq, design.u_eq
        self.torque_eq = np.ravel(FiveBarLeg(L1, L2).motor_torques_numeric(self.u_eq[0], self.u_eq[1],
                                                                           self.x_eq[il], legs=legs))
        self._leg = FiveBarLeg(L1, L2)
        # CasADi's shell compiler calls gcc; without it the same problem runs interpreted (~7x slower)
        self._ipopt, self.compiled = dict(ipopt or {}), compiled and shutil.which("gcc") is not None
        self._build(ca, nx)

    def step_function(self, h: float, name: str = "step", x=None, tq=None):
        """x(t + h) from x(t) under a held motor torque (tau1, tau2), by one RK4 step of the
        problem's forward dynamics: its nodes use h = method.step; a tracking controller at the
        loop's tick uses h = dt. (x, tq: the SX symbols to build it on; new ones by default.)"""
        import casadi as ca

        if x is None:
            x, tq = ca.SX.sym("x", len(self.model.states)), ca.SX.sym("tq", 2)
        k1 = self.f(x, tq)
        k2 = self.f(x + h / 2 * k1, tq)
        k3 = self.f(x + h / 2 * k2, tq)
        k4 = self.f(x + h * k3, tq)
        return ca.Function(name, [x, tq], [x + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)])

    def keep_admissible(self, rows, X, times):
        """The admissible set's state constraints on the nodes ``X`` (columns, at ``times``) into
        ``rows`` (warmstart.Rows): the leg inside its reach by the margin, hip and body front end
        above the clearance, the pitch in its range."""
        import casadi as ca

        ad, (il, ig, ip), opti = self.admissible, self.index, rows.opti
        l, g, p = X[il, :], X[ig, :], X[ip, :]
        w = np.radians(ad.max_pitch_deg) if ad.max_pitch_deg is not None else None
        for name, c in (("reach", opti.bounded(self.reach[0] + ad.reach_margin, l, self.reach[1] - ad.reach_margin)),
                        ("hip clearance", l * ca.cos(g) >= ad.body_clearance),
                        ("front clearance", l * ca.cos(g) + self.body_length * ca.sin(p) >= ad.body_clearance),
                        ("pitch", opti.bounded(np.pi / 2 - w, p, np.pi / 2 + w) if w is not None else None)):
            if c is not None:
                rows.add(c, name, times, density="step")

    def _ocp(self, ca, nx, start):
        """The recovery OCP's decisions and constraints on a new Opti: ``start(rows, X)`` adds the
        start's constraint (the NLP's first rows) and returns what it made; (rows, X, T, that),
        rows the warmstart.Rows of its constraint blocks (rows.opti the Opti)."""
        ad = self.admissible
        N, s = self.intervals * self.substeps, self.substeps
        opti = (rows := Rows(ca.Opti())).opti
        X = opti.variable(nx, N + 1)
        T = opti.variable(2, self.intervals)
        made = start(rows, X)
        lim = self.cfg.motor_torque_limit
        # each step's torque is its interval's (sparse: a dense map would couple every step to every torque)
        hold = ca.sparsify(ca.DM(np.kron(np.eye(self.intervals), np.ones((1, s)))))
        Ts = ca.mtimes(T, hold)
        # all steps in one mapped call each (one node of the expression graph, not one per step:
        # IPOPT's derivative evaluations stay cheap)
        rows.add(X[:, 1:] == self.rk4.map(N)(X[:, :-1], Ts), "dynamics", self.t[1:])
        rows.add(opti.bounded(-lim, ca.vec(T), lim), "torque", self.t[:-1:s], density="interval")
        # the ground force at both ends of every step under its held torque: each step's start and
        # each interval's end (a torque switch changes the force at a node: both sides count; inside an
        # interval a step's end is the next one's start, a duplicate row: a degenerate active set)
        for end, Xe, Te, te in (("start", X[:, :-1], Ts, self.t[:-1]), ("end", X[:, s::s], T, self.t[s::s])):
            G = self.grf.map(Xe.shape[1])(Xe, Te)
            rows.add(G[1, :] >= ad.normal_floor, f"normal@{end}", te, density="step")
            rows.add(opti.bounded(-ad.mu * G[1, :], G[0, :], ad.mu * G[1, :]), f"friction@{end}", te,
                     point_major=False, density="step")
        self.keep_admissible(rows, X, self.t)
        dx = X[:, -1] - self.certificate.x_ss
        rows.add(ca.bilin(ca.DM(self.certificate.P), dx, dx) <= self.certificate.level, "terminal", self.t[-1:])
        return rows, X, T, made

    def _effort(self, ca, T):
        """The squared motor torques' integral, in units of the limit (the recovery's regulariser)."""
        return ca.sumsqr(T) * self.method.control_interval / self.cfg.motor_torque_limit**2

    @staticmethod
    def _nlp_of(opti):   # (NaN at trial points, the 5-bar's acos outside its reach, is IPOPT's to back off from)
        import casadi as ca
        return {"x": opti.x, "p": opti.p, "f": opti.f, "g": opti.g}, \
            ca.Function("bounds", [opti.p], [opti.lbg, opti.ubg])

    def _build(self, ca, nx):
        def fixed(rows, X):
            X0 = rows.opti.parameter(nx)
            rows.add(X[:, 0] == X0, "start", [0.0])
            return X0

        rows, X, T, _ = self._ocp(ca, nx, fixed)
        opti = rows.opti
        opti.minimize(self._effort(ca, T))
        # the iteration limit decides (deterministic); the wall-time cap is only a safety net
        opts = {"print_level": 0, **IPOPT_EFFORT, "max_wall_time": 300.0, "tol": 1e-8, "acceptable_tol": 1e-6,
                "constr_viol_tol": 1e-8, "acceptable_constr_viol_tol": 1e-6, **self._ipopt}
        self._nlp, self._bounds = self._nlp_of(opti)   # X[:, 0] == X0 bounds by x0
        self._blocks = tuple(rows.blocks)
        self._solver_opts = {"print_time": False, "ipopt.sb": "yes", "show_eval_warnings": False,
                             **{f"ipopt.{k}": v for k, v in opts.items()}}
        self._solver = None   # made at the first solve (a problem built only to replay or mirror never compiles)
        self._far = None      # the farthest-start NLP (design.farthest), built at its first solve
        self._far_warm = None  # ... and IPOPT on it warm-started (farthest.WARM_START)
        self._libs = {}       # compiled NLP libraries by name

    def _compile(self, nlp, name, options: dict | None = None):
        """IPOPT on ``nlp`` (``options`` over the problem's). Compiled: CasADi's C of the NLP functions
        (they do not depend on IPOPT's options) by the system's C compiler at -O1 into the compile
        cache (modelgen.cache), once per problem definition and host; a 1 s problem at 2.5 ms steps
        solved in 2.7 s instead of 19 s interpreted after 15 s of compiling; -O2 compiles 9 s
        longer for no faster solve (measured). Without gcc: interpreted (CasADi's VMs)."""
        import casadi as ca

        solver_process.tune()
        opts = {**self._solver_opts, **{f"ipopt.{k}": v for k, v in (options or {}).items()}}
        if not self.compiled:
            return ca.nlpsol(name, "ipopt", nlp, opts)
        if name not in self._libs:
            with tempfile.TemporaryDirectory(prefix="modelgen-recovery-") as tmp, contextlib.chdir(tmp):
                ca.nlpsol(name, "ipopt", nlp).generate_dependencies(f"{name}_nlp.c")
                source = Path(f"{name}_nlp.c").read_text()
            self._libs[name] = compile_sources({f"{name}_nlp.c": source}, main=f"{name}_nlp.c", prefix=name,
                                               flags=("-O1", "-fPIC", "-shared"), libs=("-lm",))
        return ca.nlpsol(name, "ipopt", str(self._libs[name]), opts)

    def _nlpsol(self):
        """IPOPT on the fixed-start NLP (_compile), made once."""
        if self._solver is None:
            self._solver = self._compile(self._nlp, "recovery")
        return self._solver

    # --- starts -------------------------------------------------------------------------------
    def lqr_torques(self, x) -> np.ndarray:
        """The default design's law at x as hip torques per leg, clamped to the motor limit (the
        LQR start's rollout; the leg length held inside the reach for the 5-bar's map)."""
        il = self.index[0]
        u = self.u_eq - self.design.gains @ (x - self.x_eq)
        lo, hi = self.reach
        l = float(np.clip(x[il], lo + 1e-4, hi - 1e-4))
        tq = np.ravel(self._leg.motor_torques_numeric(u[0], u[1], l, legs=self.legs))
        return np.clip(tq, -self.cfg.motor_torque_limit, self.cfg.motor_torque_limit)

    def rollout(self, x0, x_init=None, torques=None):
        """Nodes and torques from x0: the given (states, torques) where given, then the clamped
        LQR on the problem's RK4 (each control interval's torque from its first node); where the
        rollout would leave the leg's reach (the dynamics undefined) a straight line to the steady
        state at the equilibrium torque instead."""
        il, (lo, hi) = self.index[0], self.reach
        N, s = self.intervals * self.substeps, self.substeps
        xs, ts = np.empty((N + 1, len(x0))), np.tile(self.torque_eq, (self.intervals, 1))
        xs[0], last = x0, N
        with np.errstate(all="ignore"):
            for j in range(N):
                k = j // s
                if j % s == 0:
                    ts[k] = torques[k] if torques is not None and k < len(torques) else self.lqr_torques(xs[j])
                nxt = x_init[j + 1] if x_init is not None and j + 1 < len(x_init) else \
                    np.array(self.rk4(xs[j], ts[k])).ravel()
                if not (np.all(np.isfinite(nxt)) and lo + 1e-3 <= nxt[il] <= hi - 1e-3):
                    last = j
                    break
                xs[j + 1] = nxt
        if last < N:
            w = np.linspace(0.0, 1.0, N - last + 1)[1:, None]
            xs[last + 1:] = (1 - w) * xs[last] + w * self.certificate.x_ss
            ts[(last + s - 1) // s:] = self.torque_eq
        n = len(x0) // 2
        for j in range(N):  # a node the RK4 cannot leave (NaN) is given zero velocities
            with np.errstate(all="ignore"):
                if not np.all(np.isfinite(np.array(self.rk4(xs[j], ts[j // s])).ravel())):
                    xs[j, n:] = 0.0
        return xs, ts

    def guess(self, x0, kind: str, rec: Recovery | None = None):
        """(states, torques) to start IPOPT from. straight: a straight line to the steady state at
        the equilibrium torque; lqr: the clamped LQR's rollout from x0; continuation/neighbour:
        ``rec`` (from another error, or another discretisation) resampled onto this problem's
        nodes, continued past its horizon straight to the steady state, and shifted to start at x0."""
        x0 = np.asarray(x0, float)
        if kind == "straight":
            s = np.linspace(0.0, 1.0, len(self.t))[:, None]
            return (1 - s) * x0 + s * self.certificate.x_ss, np.tile(self.torque_eq, (self.intervals, 1))
        if kind == "lqr":
            return self.rollout(x0)
        t_rec = rec.t
        inside = self.t <= t_rec[-1] + 1e-12
        xs = np.array([np.interp(self.t[inside], t_rec, rec.x[:, i]) for i in range(rec.x.shape[1])]).T
        dt_rec = t_rec[-1] / len(rec.torques)
        mid = (np.arange(self.intervals) + 0.5) * self.method.control_interval
        k = np.floor(mid / dt_rec).astype(int)
        tq = rec.torques[k[k < len(rec.torques)]]
        if not inside.all():
            # a longer horizon: on from the recovery's end straight to the steady state at the
            # equilibrium torque (the clamped LQR held over a control interval can diverge there:
            # from its rollout a 1 s recovery continued to 1.5 s failed along 22.5, 90, 112.5 deg)
            w = np.linspace(0.0, 1.0, int((~inside).sum()) + 1)[1:, None]
            xs = np.vstack([xs, (1 - w) * xs[-1] + w * self.certificate.x_ss])
            tq = np.vstack([tq, np.tile(self.torque_eq, (self.intervals - len(tq), 1))])
        xs, tq = self.rollout(xs[0], x_init=xs, torques=tq)
        shift = np.clip(1.0 - self.t / max(t_rec[-1], 1e-9), 0.0, 1.0)[:, None] * (x0 - rec.x0)
        return xs + shift, tq

    # --- solves -------------------------------------------------------------------------------
    def solve(self, x0, continuation: Recovery | None = None, neighbours=(), kinds=START_KINDS) -> Recovery:
        """A recovery from x0, trying the starts in order until one is verified: continuation from
        ``continuation`` (the last success along the ray), each of ``neighbours`` (recoveries of
        other directions or discretisations), the straight line, the clamped LQR's rollout. The
        answer keeps every start's status; infeasible only when every start failed."""
        attempts, last = [], None
        for kind in kinds:
            recs = ([continuation] if continuation is not None else []) if kind == "continuation" else \
                list(neighbours) if kind == "neighbour" else [None]
            for r in recs:
                xs, ts = self.guess(x0, kind, r)
                t0 = time.perf_counter()
                rec = self.solve_from(x0, xs, ts)
                log.debug("%s x0=%s from %s: %s after %d iterations, %.1f s", self.method.text(), np.round(x0, 4),
                          kind, rec.status, rec.iterations, time.perf_counter() - t0)
                attempts.append((kind, rec.status, rec.iterations))
                last = rec
                if rec.feasible:
                    rec.attempts = attempts
                    return rec
        if last is None:  # no start to try (no neighbours given): infeasible, with the status it always had
            xs, ts = self.guess(x0, "straight")
            last = Recovery(np.asarray(x0, float), False, REPEATED, 0, self.t.copy(), xs, ts, self.V(xs[-1]))
        last.attempts = attempts
        return last

    def solve_from(self, x0, xs, ts) -> Recovery:
        """One IPOPT solve from the initial guess (xs, ts), verified by its adaptive replay."""
        x0 = np.asarray(x0, float)
        xs, ts = np.asarray(xs, float), np.asarray(ts, float)
        solver = self._nlpsol()
        lbg, ubg = self._bounds(x0)
        # the NLP's unknowns are vec(X) then vec(T): node after node, interval after interval
        sol = solver(x0=np.r_[xs.ravel(), ts.ravel()], p=x0, lbg=lbg, ubg=ubg)
        stats, w = solver.stats(), np.array(sol["x"]).ravel()
        status = str(stats.get("return_status", "unknown"))
        xs, ts = w[:xs.size].reshape(xs.shape), w[xs.size:].reshape(ts.shape)
        rec = Recovery(x0, status in SUCCESS, status, int(stats.get("iter_count", -1)), self.t.copy(), xs, ts,
                       self.V(xs[-1]), duals=Duals.of(self._blocks, sol, self.method, self.admissible))
        return self.verify(rec)

    def verify(self, rec: Recovery) -> Recovery:
        """``rec`` judged by its adaptive replay: the optimiser's RK4 is a model of the dynamics,
        the true ones must agree (its margins kept; infeasible if any is beyond its tolerance)."""
        if rec.feasible:
            rec.margins = replay.margins(self, rec)
            bad = replay.violations(rec.margins)
            if bad:
                rec.feasible, rec.status = False, "Replay_" + "_".join(bad)
        return rec

    def initial_state(self, r_deg: float, direction_deg: float) -> np.ndarray:
        il, ig, ip = self.index
        x0 = np.array(self.x_eq, float)
        a = np.radians(direction_deg)
        x0[ig] += np.radians(r_deg * np.cos(a))
        x0[ip] += np.radians(r_deg * np.sin(a))
        return x0
