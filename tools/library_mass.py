"""Measurement for issue 24 (not a test): where the library loses to the paper's 5 % mass error.
With exact readings on the paper's true plant (m x 1.05, the 1.2 mm l(0) error), the worst of
16 directions (studies.basin.radii, 3 s runs) of examples/minitaur_recovery.toml as shipped, and
of the same design whose header is told the true mass (its LQR, u_eq and Kalman predictor made
for m x 1.05) while its plans, gains along them and funnels stay the shipped file's (made for
the nominal plant before stop 38; since then for m x plan_mass_factor): for this
measurement only the library file's fingerprint check is bypassed (a build refuses that file for
that config, rightly: it was made for another design). Given CONFIG, a copy of the example with
m = 5.25 whose own library was made by `modelgen library CONFIG` (10 minutes on 2 cores), also
that design on the same plant: the mass known to everything, plans too.

Run: .venv/bin/python tools/library_mass.py [CONFIG]   (~20 s, and as much for CONFIG)
"""
import json
import re
import sys
import tempfile
from pathlib import Path

import modelgen.design.library_table as library_table
from modelgen import ROOT
from modelgen.config import load, read_text
from modelgen.sim import SimSettings
from modelgen.studies.basin import StudyOptions, radii
from modelgen.studies.search import Conditions
from modelgen.symbolic import models


def main():
    model, cond = models.get("minitaur"), Conditions()
    src = ROOT / "examples" / "minitaur_recovery.toml"
    text = read_text(src)
    shipped = load(model, text, str(src))
    plant = cond.plant(shipped)
    library = Path(shipped.library.path)
    # the told config outside the checkout (an install's examples/ may be read-only), naming the
    # shipped library file by its absolute path
    told_text = re.sub(r"(?m)^m = [0-9.]+", f"m = {plant['m']!r}", text)
    told_text = told_text.replace(f'file = "{shipped.library.file}"', f"file = {json.dumps(str(library))}")
    assert told_text.count(str(library)) == 1 and f"m = {plant['m']!r}" in told_text
    made_for = json.loads(library.read_text())["fingerprint"]
    opts = StudyOptions(settings=SimSettings(t_final=3.0))
    with tempfile.TemporaryDirectory(prefix="library-mass-") as tmpdir:
        tmp = Path(tmpdir) / "told.toml"
        tmp.write_text(told_text)
        told = load(model, read_text(tmp), str(tmp))
        own_fingerprint = library_table.fingerprint
        library_table.fingerprint = lambda design, settings: (made_for if design.config.source == str(tmp) else
                                                              own_fingerprint(design, settings))
        designs = [("as shipped (told the nominal mass)", shipped), ("told the true mass", told)]
        for path in sys.argv[1:]:
            own = load(model, read_text(path), path)
            if own.parameters != {**shipped.parameters, **plant}:
                sys.exit(f"{path}: its parameters are not the true plant's ({plant})")
            designs.append((f"{path}, library made for the true mass", own))
        for name, cfg in designs:
            r = radii(model, cfg, opts, plant=plant, l0_error=cond.l0_error)
            by = ", ".join(f"{a:g}: {v:.2f}" for a, v in zip(r.directions_deg[:8], r.radius_deg[:8]))
            print(f"header {name}, true plant, exact readings: worst {r.radius_min:.2f} deg; {by}", flush=True)


if __name__ == "__main__":
    main()
