"""design.solver_process: the recovery solver's process setting takes effect on this host and
leaves the iterates the same bit for bit (it may only move where memory comes from)."""
import json
import subprocess
import sys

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
