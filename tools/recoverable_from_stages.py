"""Finish `modelgen study recoverable` from stages run elsewhere (issue 23): the study's stages
take hours, and a run cut off (or run in pieces, as the shipped conservative limit was, in
sessions of 3 hours) kept as one pickle of rays per stage plus a line of stages.jsonl per stage
(knob, method, effort, elapsed_min) is resumed from them (studies.limit.converged_limit(resume=)),
so no stage is solved again; the study then runs what is missing and writes its pages,
recoverable.json and its own saved stages (OUT/recoverable.stages/, from which the CLI goes on).

Run: .venv/bin/python tools/recoverable_from_stages.py OUT SET=STAGE_DIR [SET=STAGE_DIR]
(SET: conservative or permissive; the sets given are the sets run; the built-in Minitaur config;
2 workers. The stages must be those the study would run, in order, or it refuses in one line.)
The pickles are trusted input: use only your own.
"""
import json
import pickle
import sys
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

from modelgen.config import builtin
from modelgen.design import recovery
from modelgen.design.admissible import Method
from modelgen.studies import StudyOptions, limit
from modelgen.studies.physical_limit import BASE, study_recoverable
from modelgen.symbolic import models


class _Unpickler(pickle.Unpickler):
    """Rays pickled before the search moved to studies.limit and design.recovery (stop 31)."""
    def find_class(self, module, name):
        for m in (limit, recovery):
            if module.startswith("modelgen.") and hasattr(m, name):
                return getattr(m, name)
        return super().find_class(module, name)


def method_of(text: str) -> Method:
    """The Method a stage line names ('horizon 2 s, torques piecewise constant over 5 ms, RK4 at 2.5 ms ...')."""
    parts = text.replace(",", "").split()
    h, ci, st = float(parts[1]), float(parts[7]) / 1000, float(parts[11]) / 1000
    m = Method(h, ci, st)
    if m.text() != text:
        raise SystemExit(f"stage line {text!r} is not a method this study runs")
    return m


def stages_of(stage_dir: str) -> list:
    d = Path(stage_dir)
    rows = [json.loads(line) for line in (d / "stages.jsonl").read_text().splitlines() if line.strip()]
    stages, before = [], 0.0
    for i, r in enumerate(rows):
        with open(d / f"stage{i + 1}.pkl", "rb") as f:
            rays = _Unpickler(f).load()
        # elapsed_min counts from the start of the run that made the stage (a resumed run starts again)
        t = r.get("elapsed_min", float("nan"))
        wall = 60 * (t - before if t >= before else t)
        before = t
        stages.append(limit.Stage(r["knob"], method_of(r["method"]), rays, float(r["change"]), r["effort"], wall))
    if stages and stages[0].method != BASE:
        raise SystemExit(f"{stage_dir}: the first stage is not the study's base method")
    return stages


def main(out: str, *given: str) -> None:
    resume = {}
    for g in given:
        name, _, stage_dir = g.partition("=")
        resume[name] = stages_of(stage_dir)
    model, cfg = models.get("minitaur"), builtin("minitaur")
    Path(out).mkdir(parents=True, exist_ok=True)
    with ProcessPoolExecutor(2) as ex:
        opts = StudyOptions(limit_sets=tuple(resume), executor=ex)
        opts.check()
        res = study_recoverable(model, cfg, opts, Path(out), resume=resume)
    print(", ".join(str(Path(out) / f) for f in res.files))


if __name__ == "__main__":
    main(*sys.argv[1:])
