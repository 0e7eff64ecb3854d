"""Derivation speed: modelgen's route vs sympy.physics.mechanics on the Minitaur model.

Each route runs in a fresh Python process (no caches shared), after imports, and
is timed over the same work: Euler-Lagrange equations, Lemma 2.1 (modelgen only;
the baseline gets it for free) and A, B at the upright equilibrium.
Five interleaved runs of each; prints min and median and the median paired ratio (target <= 0.25).
"""
import subprocess
import sys

MODELGEN = r"""
import time
import sympy as sp
import modelgen.symbolic.models.minitaur as mt, modelgen.symbolic.models.lemma_acrobot
from modelgen.symbolic.mechanics import derive
from modelgen.symbolic.reduction import lemma_2_1
from modelgen.symbolic.linearization import linearize
t = time.perf_counter()
derive(mt.MODEL); assert lemma_2_1().passed; lin = linearize(mt.MODEL)
print(time.perf_counter() - t)
"""

BASELINE = r"""
import time
import sympy as sp
import sympy.physics.mechanics as me
t = time.perf_counter()
l, gamma, phi = me.dynamicsymbols("l gamma phi")
ld, gd, pd = me.dynamicsymbols("l gamma phi", 1)
F, tau = me.dynamicsymbols("F tau")
m, I_b, L, g, delta = sp.symbols("m I_b L g delta", positive=True)
N = me.ReferenceFrame("N")
A = N.orientnew("A", "Axis", [gamma, N.z])   # massless leg
B = N.orientnew("B", "Axis", [phi, N.z])     # body, phi from the horizontal
O = me.Point("O"); O.set_vel(N, 0)           # pinned toe
P = O.locatenew("P", l * A.y)                # hip: (-l sin gamma, l cos gamma)
C = P.locatenew("C", L / 2 * B.x)            # body COM
C.set_vel(N, C.pos_from(O).dt(N))
P.set_vel(N, P.pos_from(O).dt(N))
B.set_ang_vel(N, pd * N.z)
body = me.RigidBody("body", C, B, m, (me.inertia(B, 0, 0, I_b), C))
body.potential_energy = m * g * C.pos_from(O).dot(N.y)
Lag = me.Lagrangian(N, body)
forces = [(P, F * A.y), (A, tau * N.z), (B, -tau * N.z)]
lm = me.LagrangesMethod(Lag, [l, gamma, phi], forcelist=forces, frame=N)
lm.form_lagranges_equations()
lin = lm.to_linearizer(q_ind=[l, gamma, phi], qd_ind=[ld, gd, pd])
op = {l: delta, gamma: 0, phi: sp.pi / 2, ld: 0, gd: 0, pd: 0, ld.diff(): 0, gd.diff(): 0, pd.diff(): 0,
      F: m * g, tau: 0}
Amat, Bmat = lin.linearize(op_point=op, A_and_B=True)
Amat, Bmat = sp.simplify(Amat), sp.simplify(Bmat)
print(Amat[4, 1], Bmat[5, 1])
print(time.perf_counter() - t)
"""


def run(code: str) -> float:
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    return float(out.stdout.strip().splitlines()[-1])


if __name__ == "__main__":
    import statistics
    repeats = 5
    ours, base, ratios = [], [], []
    for _ in range(repeats):  # interleaved, so load drifts hit both routes alike
        ours.append(run(MODELGEN))
        base.append(run(BASELINE))
        ratios.append(ours[-1] / base[-1])
    print(f"sympy.physics.mechanics LagrangesMethod + Linearizer: min {min(base):.3f} s, median "
          f"{statistics.median(base):.3f} s")
    print(f"modelgen derive + Lemma 2.1 + linearize:             min {min(ours):.3f} s, median "
          f"{statistics.median(ours):.3f} s")
    print(f"ratio modelgen / baseline: min {min(ours) / min(base):.3f}, median of the paired ratios "
          f"{statistics.median(ratios):.3f} (target <= 0.25 median)")
