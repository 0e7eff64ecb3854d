"""fatrop (CasADi's bundled structure-exploiting OCP solver) against IPOPT on the recovery NLP
(issue 23, section 4: a lever named by the issue, measured before it is adopted).

fatrop needs the NLP stage by stage (x_k, u_k, then x_{k+1} = F(x_k, u_k), path constraints on
stage k alone). The study's NLP holds each torque over the RK4 steps of its control interval,
which couples steps; here the stage is one RK4 step, its state z = [x, the torque held], its
input the step's torque, equal to the held one inside an interval: the same feasible set and
cost as design.recovery's NLP (its constraints restated here from the problem's own
functions: rk4, grf, reach, clearances, pitch range, certificate). Both solvers get this same
stage-wise NLP through Opti (CasADi's interpreted functions, expanded to SX), from the same starts;
the study's own solve (IPOPT on the compiled NLP) is printed beside them.

Run: .venv/bin/python benchmarks/recovery_fatrop.py   (~15-25 min on one core)
"""
import multiprocessing as mp
import time

import casadi as ca
import numpy as np

from modelgen.config import builtin
from modelgen.design.recovery import CONSERVATIVE, IPOPT_EFFORT, RecoveryProblem
from modelgen.symbolic import models

TIMEOUT = 120.0   # s per solve: 10x the longest failing IPOPT start measured here
CASES = [(4.0, 45.0), (6.0, 45.0), (6.5, 45.0)]   # deg, deg: inside, at and just beyond the 1 s radius


def stagewise(pb, solver):
    ad = pb.admissible
    N, s, nx = pb.intervals * pb.substeps, pb.substeps, len(pb.x_eq)
    lim = pb.cfg.motor_torque_limit
    opti = ca.Opti()
    X0 = opti.parameter(nx)
    Z, U = [], []
    for j in range(N + 1):   # declared in stage order: fatrop's structure detection needs it
        Z.append(opti.variable(nx + 2))
        if j < N:
            U.append(opti.variable(2))

    def node(x):
        pb.keep_admissible(opti, x)

    cost = 0
    for j in range(N):
        x, u = Z[j][:nx], U[j]
        opti.subject_to(Z[j + 1] == ca.vertcat(pb.rk4(x, u), u))
        if j == 0:
            opti.subject_to(x == X0)
        if j % s:
            opti.subject_to(u == Z[j][nx:])
        else:
            opti.subject_to(opti.bounded(-lim, u, lim))
            cost += ca.sumsqr(u)
        node(x)
        for xe in (x, pb.rk4(x, u)):
            G = pb.grf(xe, u)
            opti.subject_to(G[1] >= ad.normal_floor)
            opti.subject_to(opti.bounded(-ad.mu * G[1], G[0], ad.mu * G[1]))
    node(Z[N][:nx])
    dx = Z[N][:nx] - pb.certificate.x_ss
    opti.subject_to(ca.bilin(ca.DM(pb.certificate.P), dx, dx) <= pb.certificate.level)
    opti.minimize(cost * pb.method.control_interval / lim**2)
    common = {"expand": True, "print_time": False, "show_eval_warnings": False}
    if solver == "fatrop":
        # fatrop takes no acceptable_* or restoration options; its iteration limit as IPOPT's
        opti.solver("fatrop", {**common, "structure_detection": "auto",
                               "fatrop": {"print_level": 0, "max_iter": IPOPT_EFFORT["max_iter"], "tol": 1e-8}})
    else:
        opti.solver("ipopt", {**common, "ipopt": {"print_level": 0, "sb": "yes", **IPOPT_EFFORT, "tol": 1e-8,
                                                   "acceptable_tol": 1e-6, "constr_viol_tol": 1e-8,
                                                   "acceptable_constr_viol_tol": 1e-6}})
    return opti, Z, U, X0


def solve(pb, built, x0, xs, ts, timeout=TIMEOUT):
    """One solve in a forked child, stopped after ``timeout`` s (fatrop has no wall-time cap: one
    start ran over 15 minutes in a first try)."""
    ctx = mp.get_context("fork")
    recv, send = ctx.Pipe(duplex=False)
    child = ctx.Process(target=lambda: send.send(_solve(pb, built, x0, xs, ts)))
    t0 = time.perf_counter()
    child.start()
    ready = recv.poll(timeout)
    out = recv.recv() if ready else (False, f"no return in {timeout:g} s", -1, time.perf_counter() - t0, None)
    child.kill()
    child.join()
    return out


def _solve(pb, built, x0, xs, ts):
    opti, Z, U, X0 = built
    N, s = pb.intervals * pb.substeps, pb.substeps
    opti.set_value(X0, x0)
    for j in range(N + 1):
        opti.set_initial(Z[j], np.r_[xs[j], ts[max(j - 1, 0) // s]])
        if j < N:
            opti.set_initial(U[j], ts[j // s])
    t0 = time.perf_counter()
    try:
        opti.solve()
    except RuntimeError:
        pass   # a failed solve: its status is in the stats
    dt = time.perf_counter() - t0
    st = opti.debug.stats()
    tq = np.array([opti.debug.value(U[j]) for j in range(0, N, s)])
    return bool(st.get("success")), str(st.get("return_status")), int(st.get("iter_count", -1)), dt, tq


def main():
    pb = RecoveryProblem(models.get("minitaur"), builtin("minitaur"), admissible=CONSERVATIVE)
    built = {k: stagewise(pb, k) for k in ("fatrop", "ipopt")}
    pb.solve_from(*((x0 := pb.initial_state(1.0, 0.0)),), *pb.guess(x0, "straight"))   # compile outside the timing
    total = {"fatrop": 0.0, "ipopt": 0.0}
    print("conservative set, 1 s, 20 ms intervals, 5 ms RK4; solves from the study's straight and LQR starts")
    for r, d in CASES:
        x0 = pb.initial_state(r, d)
        for kind in ("straight", "lqr"):
            xs, ts = pb.guess(x0, kind)
            t0 = time.perf_counter()
            ref = pb.solve_from(x0, xs, ts)
            line = [f"{r:4.1f} deg along {d:g}, {kind:8s}: study (IPOPT, compiled) {ref.status} "
                    f"{ref.iterations} it {time.perf_counter() - t0:5.1f} s"]
            for k, b in built.items():
                ok, status, it, dt, tq = solve(pb, b, x0, xs, ts)
                total[k] += dt
                same = f", max |tau - study's| {np.max(np.abs(tq - ref.torques)):.1e}" if ok and ref.feasible else ""
                line.append(f"{k} (stage-wise, interpreted) {'success' if ok else 'failed'} ({status}) {it} it "
                            f"{dt:5.1f} s{same}")
            print(" | ".join(line), flush=True)
    print(f"total, stage-wise interpreted: fatrop {total['fatrop']:.0f} s, IPOPT {total['ipopt']:.0f} s: "
          f"ratio fatrop / IPOPT {total['fatrop'] / total['ipopt']:.2f}")


if __name__ == "__main__":
    main()
