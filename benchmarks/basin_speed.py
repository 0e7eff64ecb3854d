"""Basin map speed, per core, against the best plain-Python alternative.

Two maps of 10^4 trajectories of 2 s at 1 kHz: the paper's +-20 deg map (most cells fall
early) and an all-converging +-1 deg map (every run lasts until it is decided). For each:

- modelgen's simulation (the generated float controller and double plant in C) on one worker
  process, and on all cores;
- a batch-vectorised numpy RK4: all trajectories in one array, the same plant equations
  (lambdified from the same sympy source), the same discrete LQR law with the input clamp,
  the same 2 RK4 substeps, ideal sensors, runs dropped from the batch once they leave the fall
  limits or the leg's reach; 2 s for every run still in the batch (no convergence test: a
  generous baseline, it skips our per-step sensor, estimator and certificate work);
- the same as a numba loop (@njit, one run after another, np.linalg.solve), if numba is
  installed (optional: pip install numba);
- the forward-dynamics bound: forward-dynamics calls per control step (8: 2 substeps x 4
  stages, the ground force sharing the first) x the measured ns per dependent call of the
  generated double forward dynamics, x the steps simulated; modelgen's per-core time over it.

Targets (issue 13): the all-converging map at most 2 s per core, and at least 20x per core
against the batched numpy baseline.
"""
import os
import statistics
import subprocess
import tempfile
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import numpy as np
import sympy as sp

from modelgen.symbolic import models
from modelgen.build import build_outputs
from modelgen.config import builtin
from modelgen.symbolic.mechanics import derive
from modelgen.sim import SimSettings, program, run_many
from modelgen.studies.basin import seeds_for, x0_grid

GRID = 100
CALLS_PER_STEP = 8


def numpy_batched(model, cfg, X, settings):
    """All runs in one array; returns (seconds, control steps simulated)."""
    eom = derive(model)
    values = {model.symbol(k): v for k, v in cfg.parameters.items()}
    args = list(model.states) + list(model.inputs)
    M = sp.lambdify(args, list(eom.M.subs(values)), "numpy")        # flat lists: entries may be
    rhs = sp.lambdify(args, list((eom.Q - eom.h).subs(values)), "numpy")  # constants or arrays
    rep = build_outputs(model, cfg)[1]
    K = np.array(rep["K_discrete"])
    x_eq, u_eq = np.array(rep["equilibrium"]["x_eq"]), np.array(rep["equilibrium"]["u_eq"])
    n = len(model.coordinates)
    _, fall_q = settings.criteria(model, cfg)
    L1, L2 = cfg.parameters["L1"], cfg.parameters["L2"]
    h = cfg.dt / settings.substeps

    def f(x, u):  # x: (b, nx), u: (b, nu)
        cols = [x[:, i] for i in range(x.shape[1])] + [u[:, j] for j in range(u.shape[1])]
        b = x.shape[0]
        Mb = np.stack([np.broadcast_to(np.asarray(e, float), (b,)) for e in M(*cols)], axis=-1).reshape(b, n, n)
        rb = np.stack([np.broadcast_to(np.asarray(e, float), (b,)) for e in rhs(*cols)], axis=-1)
        return np.concatenate([x[:, n:], np.linalg.solve(Mb, rb[..., None])[..., 0]], axis=1)

    x = np.array(X, float)
    steps = 0
    t = time.perf_counter()
    for _ in range(int(round(settings.t_final / cfg.dt))):
        if len(x) == 0:
            break
        u = np.clip(u_eq - (x - x_eq) @ K.T, cfg.u_min, cfg.u_max)
        for _ in range(settings.substeps):
            k1 = f(x, u); k2 = f(x + h / 2 * k1, u); k3 = f(x + h / 2 * k2, u); k4 = f(x + h * k3, u)
            x = x + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
        steps += len(x)
        keep = np.all(np.abs(x[:, :n] - x_eq[:n]) <= fall_q, axis=1) & (x[:, 0] > L2 - L1) & (x[:, 0] < L1 + L2)
        x = x[keep]
    return time.perf_counter() - t, steps


def numba_loop(model, cfg, X, settings):
    """The same plant, law and stopping rule as numpy_batched, written as the loop a numba user
    would write (one run after another, each step compiled by @njit; np.linalg.solve for M).
    Returns (seconds, control steps simulated), or None if numba is not installed (pip install
    numba: optional, for this benchmark only). Compilation is outside the timing."""
    try:
        import numba
    except ImportError:
        return None
    eom = derive(model)
    values = {model.symbol(k): v for k, v in cfg.parameters.items()}
    args = list(model.states) + list(model.inputs)
    floats = lambda es: tuple(sp.Float(e, 17) if e.is_Number else e for e in es)  # a homogeneous tuple
    M = numba.njit(sp.lambdify(args, floats(eom.M.subs(values)), "math"))
    rhs = numba.njit(sp.lambdify(args, floats((eom.Q - eom.h).subs(values)), "math"))
    rep = build_outputs(model, cfg)[1]
    K = np.array(rep["K_discrete"])
    x_eq, u_eq = np.array(rep["equilibrium"]["x_eq"]), np.array(rep["equilibrium"]["u_eq"])
    n = len(model.coordinates)
    _, fall_q = settings.criteria(model, cfg)
    fall_q = np.array(fall_q, float)
    L1, L2 = cfg.parameters["L1"], cfg.parameters["L2"]
    h = cfg.dt / settings.substeps
    n_steps, substeps = int(round(settings.t_final / cfg.dt)), settings.substeps
    u_min, u_max = np.asarray(cfg.u_min, float), np.asarray(cfg.u_max, float)

    @numba.njit(cache=False)
    def f(x, u):
        m = M(x[0], x[1], x[2], x[3], x[4], x[5], u[0], u[1])
        r = rhs(x[0], x[1], x[2], x[3], x[4], x[5], u[0], u[1])
        Mm = np.empty((n, n))
        for i in range(n * n):
            Mm[i // n, i % n] = m[i]
        rr = np.empty(n)
        for i in range(n):
            rr[i] = r[i]
        qdd = np.linalg.solve(Mm, rr)
        out = np.empty(2 * n)
        out[:n] = x[n:]
        out[n:] = qdd
        return out

    @numba.njit(cache=False)
    def run_all(X):
        steps = 0
        for r in range(X.shape[0]):
            x = X[r].copy()
            for _ in range(n_steps):
                u = np.minimum(np.maximum(u_eq - K @ (x - x_eq), u_min), u_max)
                for _ in range(substeps):
                    k1 = f(x, u)
                    k2 = f(x + h / 2 * k1, u)
                    k3 = f(x + h / 2 * k2, u)
                    k4 = f(x + h * k3, u)
                    x = x + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
                steps += 1
                if np.any(np.abs(x[:n] - x_eq[:n]) > fall_q) or not (L2 - L1 < x[0] < L1 + L2):
                    break
        return steps

    run_all(np.ascontiguousarray(X[:1], dtype=np.float64))  # compile
    t = time.perf_counter()
    steps = run_all(np.ascontiguousarray(X, dtype=np.float64))
    return time.perf_counter() - t, steps


def ns_per_dependent_call(model, cfg):
    """The generated double forward dynamics, each output feeding the next input."""
    import dataclasses
    plant = dataclasses.replace(cfg.with_scalar("double"), prefix="mg_plant")
    with tempfile.TemporaryDirectory() as tmp:
        d = Path(tmp)
        (d / "mg_plant.h").write_text(build_outputs(model, plant)[0]["mg_plant.h"])
        (d / "b.c").write_text(r"""
#include <stdio.h>
#include <stdlib.h>
#include <time.h>
#include "mg_plant.h"
int main(int argc, char **argv) {
    int n = atoi(argv[1]), i, k; double x[6] = {0.2, 0.01, 1.56, 0, 0, 0}, u[2] = {49.05, 0.0}, xd[6];
    struct timespec t0, t1; clock_gettime(CLOCK_MONOTONIC, &t0);
    for (i = 0; i < n; ++i) { mg_plant_forward_dynamics(x, u, xd); for (k = 0; k < 6; ++k) x[k] += 1e-9 * xd[k]; }
    clock_gettime(CLOCK_MONOTONIC, &t1);
    printf("%.3f %g\n", ((t1.tv_sec - t0.tv_sec) * 1e9 + (t1.tv_nsec - t0.tv_nsec)) / n, x[1]);
    return 0;
}
""")
        subprocess.run(["gcc", "-O2", "-I", str(d), str(d / "b.c"), "-o", str(d / "b"), "-lm"], check=True)
        return min(float(subprocess.run([str(d / "b"), "2000000"], capture_output=True, text=True,
                                        check=True).stdout.split()[0]) for _ in range(5))


def modelgen_time(prog, X, seeds, workers):
    t = time.perf_counter()
    if workers == 1:
        outcome, metrics = run_many(prog, X, seeds, None, chunk=250)
    else:
        with ProcessPoolExecutor(workers) as ex:
            outcome, metrics = run_many(prog, X, seeds, ex, chunk=250)
    return time.perf_counter() - t, outcome, metrics


if __name__ == "__main__":
    model, cfg = models.get("minitaur"), builtin("minitaur")
    settings = SimSettings(t_final=2.0)
    prog = program(model, cfg, settings=settings)
    ns_call = ns_per_dependent_call(model, cfg)
    workers = os.cpu_count() or 2
    print(f"generated double forward dynamics: {ns_call:.1f} ns per dependent call (min of 5)")
    for span in (20.0, 1.0):
        axis = np.linspace(-span, span, GRID)
        G, P = np.meshgrid(axis, axis)
        X = x0_grid(model, cfg, G.ravel(), P.ravel())
        seeds = seeds_for(0, len(X))
        prog.run(X[:1], seeds[:1])  # compile once, outside the timing
        one, two = [], []
        for _ in range(3):  # interleaved
            t1, outcome, metrics = modelgen_time(prog, X, seeds, 1)
            t2, _, _ = modelgen_time(prog, X, seeds, workers)
            one.append(t1)
            two.append(t2)
        steps = int(np.round(metrics[:, 0] / cfg.dt).sum())
        t_np, steps_np = numpy_batched(model, cfg, X, settings)
        bound = steps * CALLS_PER_STEP * ns_call * 1e-9
        counts = {["converged", "fell", "lifted_off", "not_converged", "slipped", "holds"][k]: int(v)
                  for k, v in zip(*np.unique(outcome, return_counts=True))}
        print(f"\n{GRID} x {GRID} map over +-{span:g} deg: {steps} control steps simulated; outcomes {counts}")
        print(f"  modelgen, 1 worker:          min {min(one):6.2f} s, median {statistics.median(one):6.2f} s "
              f"({1e9 * min(one) / steps:.0f} ns per control step)")
        print(f"  modelgen, {workers} workers:         min {min(two):6.2f} s, median {statistics.median(two):6.2f} s")
        print(f"  batched numpy RK4, 1 core:   {t_np:6.2f} s for {steps_np} steps "
              f"({1e9 * t_np / steps_np:.0f} ns per step); per-step ratio numpy / modelgen "
              f"{(t_np / steps_np) / (min(one) / steps):.1f}x (target >= 20x)")
        nb = numba_loop(model, cfg, X, settings)
        if nb is None:
            print("  numba loop:                  not measured (numba not installed; pip install numba)")
        else:
            t_nb, steps_nb = nb
            print(f"  numba loop, 1 core:          {t_nb:6.2f} s for {steps_nb} steps ({1e9 * t_nb / steps_nb:.0f} ns per "
                  f"step); per-step ratio numba / modelgen {(t_nb / steps_nb) / (min(one) / steps):.1f}x")
        print(f"  forward-dynamics bound:      {bound:6.2f} s ({CALLS_PER_STEP} calls x {ns_call:.1f} ns per step); "
              f"modelgen per core / bound {min(one) / bound:.2f}")
        if span == 1.0:
            print(f"  target: the all-converging map at most 2 s per core: {min(one):.2f} s")
