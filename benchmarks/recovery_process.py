"""The recovery solver's process settings (issue 23, section 4): glibc's malloc keeping freed
memory (design.solver_process, the one kept), CasADi's bundled OpenBLAS on one thread (tried,
not kept: it costs on the small problems, see design/solver_process.py), both, against
neither. Each arm is two processes side by side on stop 40's largest problem (permissive,
3 s, 10 ms, 2.5 ms: 1200 nodes), each solving the straight-line starts at 12 and 6 deg along 45 deg (159 and 64
iterations at IPOPT's cap), the clocks started together once both have compiled and warmed up;
the arms alternate over the rounds. Prints each process's time, the ratio of each arm to neither
in this run, and whether the iterates agree bit for bit (they must).

`--first-stage`: the same arms on the study's first stage instead (conservative, 1 s, 20 ms,
5 ms; 16 directions with the mirror, then the sweep; 2 worker processes per arm, each arm's
setting made by the pool's initializer, the NLP compiled into the cache in another process
first so that this one stays untuned).

Run: .venv/bin/python benchmarks/recovery_process.py [--first-stage] [rounds]
     (default 2 rounds: ~8 min on 2 cores; --first-stage ~12 min)
"""
import ctypes
import glob
import hashlib
import json
import os
import subprocess
import sys
import time

ARMS = ("neither", "one BLAS thread", "malloc keeps memory", "both")


def one_blas_thread():
    import casadi

    for path in sorted(glob.glob(os.path.join(os.path.dirname(casadi.__file__), "libcasadi-tp-openblas.*"))):
        lib = ctypes.CDLL(path)
        lib.openblas_set_num_threads(1)
        return int(lib.openblas_get_num_threads())
    raise RuntimeError("no OpenBLAS in CasADi's package")


def child(arm):
    import numpy as np

    from modelgen.config import builtin
    from modelgen.design.admissible import PERMISSIVE, Method
    from modelgen.design.recovery import RecoveryProblem
    from modelgen.symbolic import models

    set_arm(arm)   # what this arm sets, not what tune() would
    model, cfg = models.get("minitaur"), builtin("minitaur")
    pb = RecoveryProblem(model, cfg, Method(3.0, 0.01, 0.0025), PERMISSIVE)
    x0 = pb.initial_state(1.0, 45.0)
    pb.solve_from(x0, *pb.guess(x0, "straight"))   # compiled and loaded before the clock
    print("ready", flush=True)
    sys.stdin.readline()
    h, t0 = hashlib.sha256(), time.perf_counter()
    for r in (12.0, 6.0):
        x0 = pb.initial_state(r, 45.0)
        rec = pb.solve_from(x0, *pb.guess(x0, "straight"))
        h.update(np.r_[rec.x.ravel(), rec.torques.ravel()].tobytes())
    print(json.dumps([time.perf_counter() - t0, h.hexdigest()]), flush=True)


def set_arm(arm):
    """A pool worker's initializer: ``arm``'s settings in this process, and no others."""
    from modelgen.design import solver_process

    solver_process._applied = {"arm": arm}
    if arm in ("one BLAS thread", "both"):
        one_blas_thread()
    if arm in ("malloc keeps memory", "both"):
        solver_process._keep_memory()


def first_stage(rounds):
    from concurrent.futures import ProcessPoolExecutor

    from modelgen.config import builtin
    from modelgen.design.recovery import CONSERVATIVE, IPOPT_EFFORT, Method
    from modelgen.studies.limit import ray_limits
    from modelgen.symbolic import models

    model, cfg = models.get("minitaur"), builtin("minitaur")
    kw = {"admissible": CONSERVATIVE, "ipopt": dict(IPOPT_EFFORT), "method": Method(1.0, 0.02, 0.005)}
    with ProcessPoolExecutor(1) as ex:   # compiled into the cache elsewhere: this process stays untuned
        ex.submit(_compile_first_stage, kw).result()
    dirs = [22.5 * k for k in range(16)]
    times, radii = {a: [] for a in ARMS}, set()
    for k in range(rounds):
        for arm in (ARMS if k % 2 == 0 else ARMS[::-1]):
            t0 = time.perf_counter()
            with ProcessPoolExecutor(2, initializer=set_arm, initargs=(arm,)) as ex:
                rays = ray_limits(model, cfg, dirs, ex, kw, symmetric=True, r_start=2.0, r_max=45.0, resolution=0.25)
            times[arm].append(time.perf_counter() - t0)
            radii.add(tuple(r.radius_deg for r in rays))
            print(f"round {k + 1}, {arm:20s}: {times[arm][-1]:.1f} s", flush=True)
    report(times, len(radii) == 1, "the radii")


def _compile_first_stage(kw):
    from modelgen.config import builtin
    from modelgen.design import farthest
    from modelgen.studies.limit import problem_for
    from modelgen.symbolic import models

    farthest.nlp(problem_for(models.get("minitaur"), builtin("minitaur"), kw))


def report(times, same, what):
    base = sum(times["neither"]) / len(times["neither"])
    for arm in ARMS:
        mean = sum(times[arm]) / len(times[arm])
        print(f"{arm:20s} mean {mean:5.1f} s, {base / mean:.2f}x against neither")
    print(f"{what} agree bit for bit across every arm" if same else f"{what.upper()} DIFFER")


def main(rounds):
    times, digests = {a: [] for a in ARMS}, set()
    for k in range(rounds):
        for arm in ARMS:
            ps = [subprocess.Popen([sys.executable, __file__, "--child", arm], stdin=subprocess.PIPE,
                                   stdout=subprocess.PIPE, text=True) for _ in range(2)]
            for p in ps:
                assert p.stdout.readline().strip() == "ready"
            for p in ps:
                p.stdin.write("go\n")
                p.stdin.flush()
            out = [json.loads(p.stdout.readline()) for p in ps]
            for p in ps:
                p.wait()
            times[arm] += [o[0] for o in out]
            digests |= {o[1] for o in out}
            print(f"round {k + 1}, {arm:20s}: " + ", ".join(f"{o[0]:.1f} s" for o in out), flush=True)
    report(times, len(digests) == 1, "the iterates")


if __name__ == "__main__":
    args = sys.argv[1:]
    if args[:1] == ["--child"]:
        child(args[1])
    elif args[:1] == ["--first-stage"]:
        first_stage(int(args[1]) if len(args) > 1 else 2)
    else:
        main(int(args[0]) if args else 2)
