"""Basin map speed: a 100 x 100 grid (10^4 trajectories of 2 s at 1 kHz), target <= 10 s.

Side by side in this script: the same trajectories as a plain numpy RK4 loop in Python
(ideal sensors, the same LQR law, saturation and RK4 substeps), run on a sample and
extrapolated by simulated steps (runs that fall stop early in both).
"""
import os
import time
from concurrent.futures import ProcessPoolExecutor

import numpy as np
import sympy as sp

from modelgen import models
from modelgen.build import build_outputs
from modelgen.config import builtin
from modelgen.mechanics import derive
from modelgen.simulation import SimSettings, program, run_many
from modelgen.studies import seeds_for, x0_grid

GRID, SPAN = 100, 20.0


def numpy_baseline(model, cfg, X, settings):
    eom = derive(model)
    values = {model.symbol(k): v for k, v in cfg.parameters.items()}
    args = list(model.states) + list(model.inputs)
    M = sp.lambdify(args, eom.M.subs(values), "numpy")
    rhs = sp.lambdify(args, (eom.Q - eom.h).subs(values), "numpy")
    rep = build_outputs(model, cfg)[1]
    K = np.array(rep["K_discrete"])
    x_eq, u_eq = np.array(rep["equilibrium"]["x_eq"]), np.array(rep["equilibrium"]["u_eq"])
    tol_q, fall_q = settings.criteria(model, cfg)
    n = len(model.coordinates)

    def f(x, u):
        qdd = np.linalg.solve(np.array(M(*x, *u), float), np.array(rhs(*x, *u), float).ravel())
        return np.concatenate([x[n:], qdd])

    steps_done = 0
    h = cfg.dt / settings.substeps
    for x0 in X:
        x = x0.copy()
        for _ in range(int(round(settings.t_final / cfg.dt))):
            u = np.clip(u_eq - K @ (x - x_eq), cfg.u_min, cfg.u_max)
            for _ in range(settings.substeps):
                k1 = f(x, u); k2 = f(x + h / 2 * k1, u); k3 = f(x + h / 2 * k2, u); k4 = f(x + h * k3, u)
                x = x + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
            steps_done += 1
            if np.any(np.abs(x[:n] - x_eq[:n]) > fall_q):
                break
    return steps_done


if __name__ == "__main__":
    model, cfg = models.get("minitaur"), builtin("minitaur")
    settings = SimSettings(t_final=2.0)
    prog = program(model, cfg, settings=settings)
    axis = np.linspace(-SPAN, SPAN, GRID)
    G, P = np.meshgrid(axis, axis)
    X = x0_grid(model, cfg, G.ravel(), P.ravel())
    seeds = seeds_for(0, len(X))
    prog.run(X[:1], seeds[:1])  # compile once, outside the timing
    workers = os.cpu_count() or 2
    t = time.perf_counter()
    with ProcessPoolExecutor(workers) as ex:
        outcome, metrics = run_many(prog, X, seeds, ex, chunk=250)
    ours = time.perf_counter() - t
    total_steps = int(np.round(metrics[:, 0] / cfg.dt).sum())
    rng = np.random.default_rng(1)
    sample = rng.choice(len(X), 20, replace=False)
    t = time.perf_counter()
    sample_steps = numpy_baseline(model, cfg, X[sample], settings)
    base_sample = time.perf_counter() - t
    base = base_sample / sample_steps * total_steps
    print(f"{GRID} x {GRID} basin map, {total_steps} control steps simulated, {workers} worker processes")
    print(f"  outcomes: {dict(zip(*np.unique(outcome, return_counts=True)))}")
    print(f"modelgen (generated C controller + plant, RK4): {ours:.2f} s (target <= 10 s)")
    print(f"numpy RK4 loop in Python, extrapolated from {len(sample)} runs ({sample_steps} steps): {base:.1f} s")
    print(f"speed-up: {base / ours:.0f}x (aim >= 100x)")
