"""design.solver_process: the recovery solver's process setting takes effect on this host and
leaves the iterates the same bit for bit (it may only move where memory comes from)."""
import json
import subprocess
import sys

import pytest

CHILD = r"""
import hashlib, json, sys
import numpy as np
from modelgen.design import solver_process
if sys.argv[1] == "untuned":
    solver_process._applied = {"untuned": True}   # tune() then leaves the process as it is
from modelgen.config import builtin
from modelgen.design.admissible import CONSERVATIVE, Method
from modelgen.design.recovery import RecoveryProblem
from modelgen.symbolic import models
pb = RecoveryProblem(models.get("minitaur"), builtin("minitaur"), Method(1.0, 0.02, 0.005), CONSERVATIVE)
x0 = pb.initial_state(6.25, 45.0)
rec = pb.solve_from(x0, *pb.guess(x0, "straight"))
print(json.dumps({"applied": solver_process._applied, "status": rec.status, "iterations": rec.iterations,
                  "digest": hashlib.sha256(np.r_[rec.x.ravel(), rec.torques.ravel()].tobytes()).hexdigest()}))
"""


def run(arm):
    out = subprocess.run([sys.executable, "-c", CHILD, arm], capture_output=True, text=True, check=True)
    return json.loads(out.stdout.strip().splitlines()[-1])


def test_the_process_setting_applies_and_leaves_the_iterates_bit_for_bit():
    tuned, untuned = run("tuned"), run("untuned")
    # a recovery problem's first compile tuned its process: glibc's malloc keeps memory
    assert tuned["applied"] == {"malloc_keeps_memory": True}
    assert untuned["applied"] == {"untuned": True}
    assert tuned["status"] == "Solve_Succeeded" and tuned["iterations"] == untuned["iterations"]
    assert tuned["digest"] == untuned["digest"]


FAULTS = r"""
import json, resource, sys
from modelgen.design import solver_process
if sys.argv[1] == "untuned":
    solver_process._applied = {"untuned": True}
from modelgen.config import builtin
from modelgen.design.admissible import CONSERVATIVE, Method
from modelgen.design.recovery import RecoveryProblem
from modelgen.symbolic import models
# stop 40's conservative final setting (800 nodes, as many as the largest problem since stop 41:
# MUMPS' work space above glibc's largest dynamic mmap threshold), 20 iterations
pb = RecoveryProblem(models.get("minitaur"), builtin("minitaur"), Method(2.0, 0.005, 0.0025), CONSERVATIVE,
                     ipopt={"max_iter": 20})
x0 = pb.initial_state(6.25, 45.0)
pb.solve_from(x0, *pb.guess(x0, "straight"))   # compiled and loaded: the next solve's faults are its own
f0 = resource.getrusage(resource.RUSAGE_SELF).ru_minflt
rec = pb.solve_from(x0, *pb.guess(x0, "straight"))
print(json.dumps({"faults": resource.getrusage(resource.RUSAGE_SELF).ru_minflt - f0, "iterations": rec.iterations}))
"""


@pytest.mark.slow
def test_the_setting_stops_the_solver_faulting_its_work_space_in_again():
    """What the setting is for, on a problem as large as the study's: the same 20 iterations,
    measured 3 minor page faults tuned against 30,890 untuned (the criterion: 10x fewer)."""
    out = {arm: json.loads(subprocess.run([sys.executable, "-c", FAULTS, arm], capture_output=True, text=True,
                                          check=True).stdout.strip().splitlines()[-1]) for arm in ("tuned", "untuned")}
    assert out["tuned"]["iterations"] == out["untuned"]["iterations"] == 20
    assert out["tuned"]["faults"] * 10 <= out["untuned"]["faults"], out
