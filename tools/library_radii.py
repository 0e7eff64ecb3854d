"""Measurement for issue 24 (not a test): the worst-direction radius through the flashed step
(studies.basin.radii: 16 directions, 0.1 deg, the first failure along each ray bounds it) of
the [contact] design and of the same design with its trajectory library
(examples/minitaur_recovery.toml), with ideal sensors, the toe pinned and with strict contact,
and under the paper's conditions (studies.search.score: 9-bit encoders, IMU error, 5 % mass,
1.2 mm l error); the cases ideal_true_pinned and ideal_true_strict: ideal sensors on the paper's
true plant (its 5 % mass and 1.2 mm l error, no sensor error), which separate the model's error
from the sensors', and paper_sensors_pinned: the paper's sensors on the nominal plant (no mass
or l error).

Run: .venv/bin/python tools/library_radii.py [CONFIG ...]   (default: the two examples; 2 workers)
Knobs (environment): T_FINAL (s, default 3), SCAN_STEP and RESOLUTION (deg, basin's 1.0 and 0.1), DIRECTIONS
(default 16, the plans' directions and their mirrors; 32 adds those halfway between), CASES,
WARMUP (s at rest before the release; default the step's own, SimSettings.warmup), SEED (the noise
seeds' base, default StudyOptions'; another base is another sample of the noisy runs).
"""
import os
import sys
import time
from concurrent.futures import ProcessPoolExecutor

from modelgen import ROOT
from modelgen.config import load, read_text
from modelgen.sim import SimSettings
from modelgen.studies import basin
from modelgen.studies.basin import StudyOptions, radii
from modelgen.studies.search import Conditions, score
from modelgen.symbolic import models

T_FINAL = float(os.environ.get("T_FINAL", "3.0"))   # s per run (the library's entries last 1.5 s)
WARMUP = float(os.environ["WARMUP"]) if "WARMUP" in os.environ else None   # the rest before the release
SEED = int(os.environ["SEED"]) if "SEED" in os.environ else StudyOptions.seed
CASES = os.environ.get("CASES", "ideal_pinned ideal_strict paper_pinned paper_strict").split()
# the method's knobs, to show the radii do not move when they do (halve, double)
basin.SCAN_STEP_DEG = float(os.environ.get("SCAN_STEP", basin.SCAN_STEP_DEG))
basin.RESOLUTION_DEG = float(os.environ.get("RESOLUTION", basin.RESOLUTION_DEG))
basin.N_DIRECTIONS = int(os.environ.get("DIRECTIONS", basin.N_DIRECTIONS))   # 32: between the plans too


def main():
    paths = sys.argv[1:] or [ROOT / "examples" / "minitaur_contact.toml", ROOT / "examples" / "minitaur_recovery.toml"]
    model = models.get("minitaur")
    with ProcessPoolExecutor(2) as ex:
        for p in paths:
            cfg = load(model, read_text(p), str(p))
            for case in CASES:
                t0 = time.time()
                opts = StudyOptions(executor=ex, seed=SEED, settings=SimSettings(t_final=T_FINAL, strict_contact=case.endswith("strict"),
                                                                          warmup=WARMUP))
                cond = Conditions()
                if case.startswith("ideal_true"):
                    r = radii(model, cfg, opts, plant=cond.plant(cfg), l0_error=cond.l0_error)
                elif case.startswith("ideal"):
                    r = radii(model, cfg, opts)
                elif case.startswith("paper_sensors"):   # the sensors alone: no mass or l(0) error
                    r = score(model, cfg, opts, Conditions(mass_error=0.0, l0_error=0.0))
                else:
                    r = score(model, cfg, opts, cond)
                by = ", ".join(f"{a:g}: {v:.1f}" for a, v in zip(r.directions_deg, r.radius_deg))
                print(f"{p.name if hasattr(p, 'name') else p} {case}: worst {r.radius_min:.2f} deg; {by} ({time.time() - t0:.0f} s)",
                      flush=True)


if __name__ == "__main__":
    main()
