"""Running a program: one trajectory, many runs across lanes and workers, the RK4 substeps
chosen by halving."""
from __future__ import annotations

import dataclasses
from concurrent.futures import as_completed
from dataclasses import dataclass

import numpy as np

from modelgen.errors import InputError
from modelgen.sim.program import SimProgram, settings_layout
from modelgen.sim.settings import OUTCOMES


@dataclass
class Trajectory:
    t: np.ndarray
    x: np.ndarray
    u: np.ndarray
    grf: np.ndarray
    x_est: np.ndarray
    outcome: str
    metrics: dict


def simulate(prog: SimProgram, x0, seed: int = 0) -> Trajectory:
    """One trajectory with its time series (cut where it fell)."""
    outcome, metrics, tr = prog.run(np.asarray(x0, float)[None, :], np.array([seed], np.uint64), trace=True)
    m = dict(zip(prog.metric_names, metrics[0]))
    n = int(round(m["t_end"] / prog.dt))
    tr = tr[0, :n]
    nx, nu = prog.nx, prog.nu
    return Trajectory(np.arange(n) * prog.dt, tr[:, :nx], tr[:, nx:nx + nu], tr[:, nx + nu:nx + nu + 2],
                      tr[:, nx + nu + 2:], OUTCOMES[outcome[0]], m)


def _chunk(prog: SimProgram, x0, seeds):
    outcome, metrics, _ = prog.run(x0, seeds)
    return outcome, metrics


def run_many(prog: SimProgram, x0: np.ndarray, seeds: np.ndarray, executor=None, chunk: int = 250,
             progress=None):
    """All trajectories, split into chunks over ``executor`` (any concurrent.futures
    executor; None runs in this process). Results are in input order."""
    x0 = np.asarray(x0, float).reshape(-1, prog.nx)
    seeds = np.asarray(seeds, np.uint64)
    parts = [(i, min(i + chunk, len(x0))) for i in range(0, len(x0), chunk)]
    outcome = np.zeros(len(x0), np.int32)
    metrics = np.zeros((len(x0), prog.n_metrics))
    if executor is None:
        for a, b in parts:
            outcome[a:b], metrics[a:b] = _chunk(prog, x0[a:b], seeds[a:b])
            if progress:
                progress(b - a)
        return outcome, metrics
    futures = {executor.submit(_chunk, prog, x0[a:b], seeds[a:b]): (a, b) for a, b in parts}
    for fut in as_completed(futures):
        a, b = futures[fut]
        outcome[a:b], metrics[a:b] = fut.result()
        if progress:
            progress(b - a)
    return outcome, metrics


SUBSTEP_TOL = 1e-6      # auto substeps: max |x_s - x_2s| over a run, relative to max(1, |x|) per state


SUBSTEP_CHOICES = (1, 2, 4, 8, 16, 32)


HORIZON_TIME_CONSTANTS = 5.0   # auto horizon: the slowest closed-loop mode decays to e^-5 (0.7 %)
HORIZON_RANGE = (2.0, 60.0)    # s


def auto_horizon(prog: SimProgram, settle_time: float) -> float:
    """A horizon from the closed loop: HORIZON_TIME_CONSTANTS of its slowest time constant plus
    the settle window, within HORIZON_RANGE."""
    t = HORIZON_TIME_CONSTANTS * prog.slowest_time_constant + settle_time
    return float(min(max(t, HORIZON_RANGE[0]), HORIZON_RANGE[1])) if np.isfinite(t) else HORIZON_RANGE[1]


def with_horizon(prog: SimProgram, t_final: float) -> SimProgram:
    """The same program run for ``t_final`` s (a runtime setting: no recompile)."""
    layout, _ = settings_layout(prog.nx // 2, prog.nu)
    steps = int(round(t_final / prog.dt))
    s = list(prog.settings)
    s[dict(layout)["steps"]] = float(steps)
    return dataclasses.replace(prog, settings=tuple(s), steps=steps)


def with_substeps(prog: SimProgram, substeps: int) -> SimProgram:
    """The same program with another RK4 substep count (a runtime setting: no recompile)."""
    layout, _ = settings_layout(prog.nx // 2, prog.nu)
    idx = dict(layout)["substeps"]
    s = list(prog.settings)
    s[idx] = float(substeps)
    return dataclasses.replace(prog, settings=tuple(s))


def choose_substeps(prog: SimProgram, x0, tol: float = SUBSTEP_TOL, seed: int = 0) -> tuple[int, float]:
    """The smallest RK4 substep count s whose run from ``x0`` differs from the run with 2s by at
    most ``tol`` (max over time and states of |x_s - x_2s| / max(1, |x_2s|)): Richardson's
    estimate of the error of s, since RK4's error falls 16x when the step halves. Returns
    (s, estimated error); InputError if even the largest choice misses ``tol``."""
    if not (isinstance(tol, float) and 0 < tol < 1):
        raise InputError(f"substep tolerance must be in (0, 1), got {tol!r}")
    runs = {}

    def traj(s):
        if s not in runs:
            runs[s] = simulate(with_substeps(prog, s), x0, seed).x
        return runs[s]
    for s in SUBSTEP_CHOICES[:-1]:
        a, b = traj(s), traj(2 * s)
        n = min(len(a), len(b))
        if n == 0:
            continue
        err = float(np.max(np.abs(a[:n] - b[:n]) / np.maximum(1.0, np.abs(b[:n]))))
        if len(a) == len(b) and err <= tol:
            return s, err
    raise InputError(f"no RK4 substep count up to {SUBSTEP_CHOICES[-1]} meets the tolerance {tol:g} from this start")
