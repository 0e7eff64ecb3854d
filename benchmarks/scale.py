"""Scale: the N-link cart pendulum (built-in family cart_pendulum_N), side by side with
sympy.physics.mechanics and CasADi on the same models.

Per N: cold `modelgen build` wall time (min / median of interleaved repeats, separate
processes) and its peak RSS; in-process derivation + linearization time of modelgen, of
sympy.physics.mechanics (LagrangesMethod + linearize, A and B at the upright) and of CasADi
(the Lagrangian written in SX, M and the right-hand side by AD, C generated); ns per call of
the generated forward dynamics, modelgen's header against CasADi's CodeGenerator output,
dependent calls (each output perturbs the next input, as RK4 stages do), gcc -O2, double.
Targets (issue 10): cold build <= 10 s at N = 6, <= 60 s at N = 12, peak memory < 2 GB,
forward dynamics at most CasADi's time per call, derivation growing at most as N^3.
Usage: python benchmarks/scale.py [N ...]   (default 1 2 3 4 6 8 10 12)
"""
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

REPEATS = 3
MECHANICS_TIMEOUT = 120.0   # s: sympy.physics.mechanics above this is reported as "> 120 s"

DRIVER = r"""
#include <stdio.h>
#include <stdlib.h>
#include <time.h>
#include "casadi_fd.h"
#include "mg.h"
#define NX %(nx)d
__attribute__((noinline)) void casadi_call(const double *x, const double *u, double *xdot) {
    const double *arg[2] = {x, u}; double *res[1] = {xdot}; casadi_int iw[CASADI_SZ_IW]; double w[CASADI_SZ_W];
    casadi_fd(arg, res, iw, w, 0);
}
__attribute__((noinline)) void mg_call(const double *x, const double *u, double *xdot) {
    cart_pendulum_%(n)d_forward_dynamics(x, u, xdot);
}
int main(int argc, char **argv) {
    int which = argv[1][0] - '0', calls = atoi(argv[2]), i, k;
    double x[NX], xdot[NX], u[1] = {1.0};
    void (*f)(const double *, const double *, double *) = which == 0 ? casadi_call : mg_call;
    for (k = 0; k < NX; ++k) x[k] = 0.01 * (k %% 5) - 0.02;
    struct timespec t0, t1;
    clock_gettime(CLOCK_MONOTONIC, &t0);
    for (i = 0; i < calls; ++i) {  /* dependent: the next state is this one nudged by its derivative */
        f(x, u, xdot);
        for (k = 0; k < NX; ++k) x[k] += 1e-9 * xdot[k];
    }
    clock_gettime(CLOCK_MONOTONIC, &t1);
    printf("%%.3f %%g\n", ((t1.tv_sec - t0.tv_sec) * 1e9 + (t1.tv_nsec - t0.tv_nsec)) / calls, x[1]);
    return 0;
}
"""


def cold_build(n, out):
    """Wall time and peak RSS (MB) of one cold `modelgen build` process."""
    t = time.perf_counter()
    p = subprocess.Popen([sys.executable, "-m", "modelgen.cli", "build", "--model", f"cart_pendulum_{n}", "--out",
                          out], stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    _, status, usage = os.wait4(p.pid, 0)
    wall = time.perf_counter() - t
    if status != 0:
        raise RuntimeError(f"build of cart_pendulum_{n} failed")
    return wall, usage.ru_maxrss / 1024


def modelgen_derivation(n):
    code = f"""
import time
t = time.perf_counter()
from modelgen.symbolic import models
from modelgen.config import builtin
from modelgen.symbolic.linearization import linearize_numeric
from modelgen.symbolic.mechanics import derive
m = models.get("cart_pendulum_{n}")
t0 = time.perf_counter()
derive(m)
linearize_numeric(m, builtin(m.name).parameters)
print(time.perf_counter() - t0)
"""
    return float(subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout)


def mechanics_derivation(n):
    """sympy.physics.mechanics on the same model: LagrangesMethod, then A, B at the upright."""
    code = f"""
import time
import sympy as sp
import sympy.physics.mechanics as me
n = {n}
t0 = time.perf_counter()
x = me.dynamicsymbols("x"); th = me.dynamicsymbols(f"theta1:{{n + 1}}")
xd = me.dynamicsymbols("x", 1); thd = [me.dynamicsymbols(f"theta{{i + 1}}", 1) for i in range(n)]
M_c, m, l, g, F = sp.symbols("M_c m l g F")
px, py, T, U = x, 0, M_c / 2 * xd**2, 0
for t in th:
    px, py = px + l * sp.sin(t), py + l * sp.cos(t)
    T += m / 2 * (sp.diff(px, me.dynamicsymbols._t) ** 2 + sp.diff(py, me.dynamicsymbols._t) ** 2)
    U += m * g * py
N = me.ReferenceFrame("N")
lm = me.LagrangesMethod(T - U, [x, *th], forcelist=[(me.Point("P"), F * N.x)], frame=N)
P = me.Point("P")
P.set_vel(N, xd * N.x)
lm = me.LagrangesMethod(T - U, [x, *th], forcelist=[(P, F * N.x)], frame=N)
lm.form_lagranges_equations()
op = {{s: 0 for s in [x, *th, xd, *thd]}}
op.update({{sp.diff(s, me.dynamicsymbols._t): 0 for s in [xd, *thd]}})
A, B, _ = lm.linearize(q_ind=[x, *th], qd_ind=[xd, *thd], A_and_B=True, op_point=op)
print(time.perf_counter() - t0)
"""
    try:
        r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=MECHANICS_TIMEOUT)
    except subprocess.TimeoutExpired:
        return float("inf")
    if r.returncode != 0:
        raise RuntimeError(r.stderr[-2000:])
    return float(r.stdout)


def casadi_source(n, d: Path):
    """The Lagrangian written directly in CasADi SX (not from modelgen's expressions), M and
    the right-hand side by AD, x' = (q', M \\ rhs) by CasADi's symbolic solve; C generated."""
    import casadi as ca
    t0 = time.perf_counter()
    M_c, m, l, g = 1.0, 0.1, 0.2, 9.81
    q, qd, u = ca.SX.sym("q", n + 1), ca.SX.sym("qd", n + 1), ca.SX.sym("u", 1)
    px, py, T, U = q[0], 0, M_c / 2 * qd[0] ** 2, 0
    for i in range(1, n + 1):
        px, py = px + l * ca.sin(q[i]), py + l * ca.cos(q[i])
        vx, vy = ca.jtimes(px, q, qd), ca.jtimes(py, q, qd)
        T += m / 2 * (vx**2 + vy**2)
        U += m * g * py
    Lag = T - U
    dL_dqd = ca.gradient(Lag, qd)
    M = ca.jacobian(dL_dqd, qd)
    rhs = ca.gradient(Lag, q) - ca.jacobian(dL_dqd, q) @ qd + ca.vertcat(u, ca.SX.zeros(n, 1))
    qdd = ca.solve(M, rhs)
    f = ca.Function("casadi_fd", [ca.vertcat(q, qd), u], [ca.vertcat(qd, qdd)])
    cg = ca.CodeGenerator("casadi_fd.c", {"with_header": True})
    cg.add(f)
    cg.generate(str(d) + "/")
    elapsed = time.perf_counter() - t0
    h = (d / "casadi_fd.h").read_text()
    (d / "casadi_fd.h").write_text(h + f"\n#define CASADI_SZ_W {max(f.sz_w(), 1)}\n#define CASADI_SZ_IW {max(f.sz_iw(), 1)}\n")
    return elapsed


def ns_per_call(n, d: Path):
    from modelgen.symbolic import models
    from modelgen.build import build_outputs
    from modelgen.config import builtin
    model = models.get(f"cart_pendulum_{n}")
    cfg = builtin(model.name).with_scalar("double")
    (d / "mg.h").write_text(build_outputs(model, cfg)[0][f"{cfg.prefix}.h"])
    (d / "driver.c").write_text(DRIVER % {"nx": 2 * (n + 1), "n": n})
    r = subprocess.run(["gcc", "-O2", "-std=gnu99", "-I", str(d), str(d / "driver.c"), str(d / "casadi_fd.c"), "-o",
                        str(d / "bench"), "-lm"], capture_output=True, text=True)
    if r.returncode != 0:
        raise RuntimeError(r.stderr[-3000:])
    calls = max(20000, 2_000_000 // (n + 1) ** 2)
    times = {0: [], 1: []}
    for _ in range(5):  # interleaved
        for which in (0, 1):
            out = subprocess.run([str(d / "bench"), str(which), str(calls)], capture_output=True, text=True,
                                 check=True).stdout
            times[which].append(float(out.split()[0]))
    return min(times[1]), statistics.median(times[1]), min(times[0]), statistics.median(times[0])


def main(ns):
    rows = []
    print("N  build min/med (s)  peak MB  derive+lin: modelgen / mechanics / CasADi (s)   "
          "fwd dyn ns/call min/med: modelgen | CasADi   ratio")
    for n in ns:
        with tempfile.TemporaryDirectory() as out:
            walls, mem = [], 0.0
            for _ in range(REPEATS):
                w, r = cold_build(n, out)
                walls.append(w)
                mem = max(mem, r)
        t_mg = modelgen_derivation(n)
        t_me = mechanics_derivation(n)
        with tempfile.TemporaryDirectory() as d:
            t_ca = casadi_source(n, Path(d))
            mg_min, mg_med, ca_min, ca_med = ns_per_call(n, Path(d))
        rows.append((n, min(walls), t_mg))
        me = f"{t_me:.2f}" if np.isfinite(t_me) else f"> {MECHANICS_TIMEOUT:g}"
        print(f"{n:<2} {min(walls):6.2f} / {statistics.median(walls):6.2f}   {mem:7.0f}  "
              f"{t_mg:8.2f} / {me:>8} / {t_ca:6.3f}              "
              f"{mg_min:8.1f}/{mg_med:8.1f} | {ca_min:8.1f}/{ca_med:8.1f}   {mg_min / ca_min:.2f}")
    if len(rows) >= 3:
        a = np.polyfit(np.log([r[0] for r in rows]), np.log([r[2] for r in rows]), 1)[0]
        print(f"derivation time grows as N^{a:.2f} over N = {rows[0][0]} ... {rows[-1][0]} (target <= 3)")


if __name__ == "__main__":
    main([int(a) for a in sys.argv[1:]] or [1, 2, 3, 4, 6, 8, 10, 12])
