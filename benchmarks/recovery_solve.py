"""One recovery solve (the physical limit's unit of work, issue 23), compiled against interpreted.

The same RecoveryProblem (1 s horizon, 20 ms torque intervals, RK4 at 5 ms with a node at each
step, every constraint at both ends of every step) solved by IPOPT from the straight-line start
at 6 deg along 45 deg, with CasADi's JIT-compiled NLP functions (the study's setting) and with
CasADi's virtual machines (compiled=False). Prints the compile time, the time per solve and the
ratio; IPOPT's iterations must agree (the same algorithm on the same functions).
"""
import time

from modelgen.config import builtin
from modelgen.studies.recoverable import RecoveryProblem
from modelgen.symbolic import models


def main():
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


if __name__ == "__main__":
    main()
