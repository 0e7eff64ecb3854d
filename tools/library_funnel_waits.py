"""Measurement for issue 24 (not a test; tried in stop 34, not adopted): the shipped library's
funnel levels estimated again from its own plans, with the funnel's zero-velocity starts and the
same starts advanced by the upright LQR for the seed's wait (the true state, the [contact]
polygon), as the step meets them when it first may select under the paper's IMU noise. Writes
OUT/minitaur_recovery.library.json (the shipped file with the new levels) beside a copy of the
example's config, so that tools/library_radii.py and tools/fall_rate.py measure it.

Run: .venv/bin/python tools/library_funnel_waits.py OUT [DELAYS [MASS_ERRORS]]   (DELAYS: ticks,
default "0,61"; MASS_ERRORS: the judging plant's relative mass errors, default "0", the level
the least over them, e.g. "0,0.05,-0.05" for funnels that hold on a plant 5 % off; 2 workers,
about 13 minutes per delay and mass)
"""
import dataclasses
import functools
import json
import shutil
import sys
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import numpy as np

from modelgen import ROOT
from modelgen.config import load, read_text
from modelgen.design.controller import design_controller
from modelgen.design.library import (FUNNEL_OFFSETS, FUNNEL_RUN, applied_torques, funnel_level, table_tracking,
                                     tick_step)
from modelgen.design.recovery import CONSERVATIVE, Method, RecoveryProblem
from modelgen.symbolic import models

OUT = Path(sys.argv[1]) if len(sys.argv) > 1 else Path("funnel_waits")
DELAYS = [int(v) for v in sys.argv[2].split(",")] if len(sys.argv) > 2 else [0, 61]
MASS_ERRORS = [float(v) for v in sys.argv[3].split(",")] if len(sys.argv) > 3 else [0.0]
model = models.get("minitaur")
EXAMPLE = ROOT / "examples" / "minitaur_recovery.toml"
cfg = load(model, read_text(EXAMPLE), str(EXAMPLE))
des = design_controller(model, cfg); t = des.library
judge = RecoveryProblem(model, dataclasses.replace(cfg, library=None), Method(horizon=t.settings["horizon"]), CONSERVATIVE)


@functools.lru_cache(maxsize=None)
def judge_for(mass_error):
    """The judging problem on a plant whose mass is off by ``mass_error`` (the plans and their
    laws stay the nominal design's)."""
    if mass_error == 0:
        return judge
    heavy = dataclasses.replace(cfg, library=None, parameters={**cfg.parameters, "m": cfg.parameters["m"] * (1 + mass_error)})
    pb = RecoveryProblem(model, heavy, Method(horizon=t.settings["horizon"]), CONSERVATIVE)
    # after the entry the header's LQR acts (the nominal design's torques); caught is judged in
    # the heavy problem's own certified set, an approximation of the nominal LQR's on that plant
    pb.lqr_torques = judge.lqr_torques
    return pb
polygon = des.contact

def advance(x, ticks):
    """x after ``ticks`` of the upright LQR on the true state, the torques kept in the polygon."""
    step = tick_step(judge, cfg.dt)
    x = np.array(x, float)
    for _ in range(ticks):
        x = np.array(step(x, applied_torques(judge, x, judge.lqr_torques(x), polygon))).ravel()
    return x

def level(e):
    r, d = t.entries[e].source
    base = [judge.initial_state(r + a, d + b) for a in FUNNEL_OFFSETS[0] for b in FUNNEL_OFFSETS[1]]
    starts = [advance(x, k) if k else x for k in DELAYS for x in base]
    rho = min(funnel_level(judge_for(me), table_tracking(t, e), starts, FUNNEL_RUN, polygon) for me in MASS_ERRORS)
    return e, rho, len(starts)

if __name__ == "__main__":
    t0 = time.time()
    doc = json.loads((ROOT / "examples" / "minitaur_recovery.library.json").read_text())
    with ProcessPoolExecutor(2) as ex:
        for e, rho, n in ex.map(level, range(len(t.entries))):
            old = doc["entries"][e]["rho"]
            doc["entries"][e]["rho"] = float(np.float32(rho)); doc["entries"][e]["samples"] = n
            print(e, t.entries[e].source, "rho", old, "->", doc["entries"][e]["rho"], f"{time.time() - t0:.0f} s", flush=True)
    OUT.mkdir(parents=True, exist_ok=True)
    shutil.copy(EXAMPLE, OUT / EXAMPLE.name)
    (OUT / "minitaur_recovery.library.json").write_text(json.dumps(doc))
    print(f"-> {OUT / EXAMPLE.name}")
