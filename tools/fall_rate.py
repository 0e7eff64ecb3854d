"""Measurement for issue 24 (not a test): under the paper's conditions (studies.search.Conditions:
9-bit encoders, white IMU error, gyro, 5 % mass, 1.2 mm l(0) error), how the runs from a given
error end, over many directions and noise seeds (one seed per run, as the radii use), through
the flashed step. The radii's criterion is "converges or holds"; this counts what else happens:
``fell`` (beyond fall_q) against ``not_converged`` (standing, but neither entering the certified
set nor staying within tol_q over the settle window).

Run: .venv/bin/python tools/fall_rate.py [CONFIG ...]   (default: the searched LQG and the library)
Knobs (environment): RUNS (per error, default 256, directions evenly spaced), RADII (deg, default
"0 1 2 3"), SEED (default 7000).
"""
import collections
import dataclasses
import os
import sys

import numpy as np

from modelgen import ROOT
from modelgen.config import load, read_text
from modelgen.sim import OUTCOMES, run_many
from modelgen.studies.basin import StudyOptions, seeds_for, x0_grid
from modelgen.studies.search import Conditions
from modelgen.symbolic import models

RUNS = int(os.environ.get("RUNS", "256"))
RADII = [float(r) for r in os.environ.get("RADII", "0 1 2 3").split()]
SEED = int(os.environ.get("SEED", "7000"))


def main():
    paths = sys.argv[1:] or [ROOT / "examples" / "minitaur_robust.toml", ROOT / "examples" / "minitaur_recovery.toml"]
    model, cond = models.get("minitaur"), Conditions()
    for p in paths:
        cfg = load(model, read_text(p), str(p))
        opts = StudyOptions()
        settings = dataclasses.replace(opts.settings, sensors=cond.sensors(cfg))
        prog = opts.program(model, cfg, {"m": cfg.parameters["m"] * (1 + cond.mass_error)}, None, settings)
        a = np.arange(RUNS) * 2 * np.pi / RUNS
        for k, r in enumerate(RADII):
            X = x0_grid(model, cfg, r * np.cos(a), r * np.sin(a), cond.l0_error)
            out, _ = run_many(prog, X, seeds_for(SEED + k, RUNS))
            n = collections.Counter(OUTCOMES[int(o)] for o in out)
            print(f"{p}: {r:g} deg, {RUNS} runs: " + ", ".join(f"{name} {n[name]}" for name in OUTCOMES if n[name]),
                  flush=True)


if __name__ == "__main__":
    main()
