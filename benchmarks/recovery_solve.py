"""One recovery solve (the physical limit's unit of work, issue 23), compiled against interpreted.

The same RecoveryProblem (1 s horizon, 20 ms torque intervals, RK4 at 5 ms with a node at each
step, every constraint at both ends of every step) solved by IPOPT from the straight-line start
at 6 deg along 45 deg, with CasADi's JIT-compiled NLP functions (the study's setting) and with
CasADi's virtual machines (compiled=False). Prints the compile time, the time per solve and the
ratio; IPOPT's iterations must agree (the same algorithm on the same functions). Then a second
problem of the same definition in this process: its first solve loads the compiled NLP from the
compile cache (a fresh one here, so the first compile is cold) instead of compiling it again.
"""
import os
import tempfile
import time

from modelgen.config import builtin
from modelgen.design.recovery import RecoveryProblem
from modelgen.symbolic import models


def main():
    os.environ["MODELGEN_CACHE"] = tempfile.mkdtemp(prefix="modelgen-bench-cache-")
    model, cfg = models.get("minitaur"), builtin("minitaur")
    out = {}
    for compiled in (False, True):
        t0 = time.perf_counter()
        pb = RecoveryProblem(model, cfg, compiled=compiled)
        x0 = pb.initial_state(6.0, 45.0)
        guess = pb.guess(x0, "straight")
        t1 = time.perf_counter()
        first = pb.solve_from(x0, *guess)           # the compiled problem compiles on its first solve
        t2 = time.perf_counter()
        again = pb.solve_from(x0, *guess)
        t3 = time.perf_counter()
        out[compiled] = (t1 - t0, (t2 - t1) - (t3 - t2), t3 - t2, again.iterations, again.status)
        assert first.iterations == again.iterations
    for compiled, (build, compile_s, solve, it, status) in out.items():
        print(f"{'compiled' if compiled else 'interpreted':12s} build {build:5.1f} s, compile {max(compile_s, 0):5.1f} s, "
              f"solve {solve:6.2f} s ({it} iterations, {status})")
    print(f"solve time ratio interpreted / compiled: {out[False][2] / out[True][2]:.1f}x")
    pb = RecoveryProblem(model, cfg)
    x0 = pb.initial_state(6.0, 45.0)
    guess = pb.guess(x0, "straight")
    t0 = time.perf_counter()
    pb.solve_from(x0, *guess)
    t1 = time.perf_counter()
    pb.solve_from(x0, *guess)
    t2 = time.perf_counter()
    print(f"same definition again: first solve {t1 - t0:.1f} s (solve {t2 - t1:.2f} s + loading from the cache "
          f"{max(t1 - t0 - (t2 - t1), 0):.1f} s) against {out[True][1]:.1f} s of compiling cold")


if __name__ == "__main__":
    main()
