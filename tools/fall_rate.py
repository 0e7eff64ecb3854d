"""Measurement for issue 24 (not a test): under the paper's conditions (studies.search.Conditions:
9-bit encoders, white IMU error, gyro, 5 % mass, 1.2 mm l(0) error), how the runs from a given
error end, over many directions and noise seeds (one seed per run, as the radii use), through
the flashed step. The radii's criterion is "converges or holds"; this counts what else happens:
``fell`` (beyond fall_q) against ``not_converged`` (standing, but neither entering the certified
set nor staying within tol_q over the settle window).

Run: .venv/bin/python tools/fall_rate.py [CONFIG ...]   (default: the searched LQG and the library)
Knobs (environment): RUNS (per error, default 256, directions evenly spaced), RADII (deg, default
"0 1 2 3"), SEED (default 7000), WARMUP (s at rest before the release, default the step's own:
SimSettings.warmup), T_FINAL (s per run, default the study's).
"""
import dataclasses
import os
import sys

from modelgen import ROOT
from modelgen.config import load, read_text
from modelgen.studies.basin import StudyOptions
from modelgen.studies.search import outcome_counts
from modelgen.symbolic import models

RUNS = int(os.environ.get("RUNS", "256"))
RADII = [float(r) for r in os.environ.get("RADII", "0 1 2 3").split()]
SEED = int(os.environ.get("SEED", "7000"))
WARMUP = float(os.environ["WARMUP"]) if "WARMUP" in os.environ else None
T_FINAL = float(os.environ["T_FINAL"]) if "T_FINAL" in os.environ else None


def main():
    paths = sys.argv[1:] or [ROOT / "examples" / "minitaur_robust.toml", ROOT / "examples" / "minitaur_recovery.toml"]
    model = models.get("minitaur")
    for p in paths:
        cfg = load(model, read_text(p), str(p))
        for k, r in enumerate(RADII):
            opts = StudyOptions()
            run = {"warmup": WARMUP} | ({} if T_FINAL is None else {"t_final": T_FINAL})
            opts = dataclasses.replace(opts, settings=dataclasses.replace(opts.settings, **run))
            n = outcome_counts(model, cfg, opts, r, RUNS, SEED + k)
            print(f"{p}: {r:g} deg, {RUNS} runs: " + ", ".join(f"{name} {c}" for name, c in n.items() if c), flush=True)


if __name__ == "__main__":
    main()
