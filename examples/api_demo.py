"""The Python API end to end, on a model written here: a reaction-wheel pendulum's config as a
dict, its design, the generated header, a closed-loop run with the C controller in the loop.
Run: python examples/api_demo.py [OUT_DIR]"""
import sys
from pathlib import Path

import numpy as np

import modelgen as mg
from modelgen.design.lqr import lqr  # K, S, E = lqr(A, B, Q, R), as MATLAB's

here = Path(__file__).resolve().parent
model = mg.load_model(here / "reaction_wheel.py")
cfg = mg.load_config(model, {
    "model": "reaction_wheel",
    "parameters": {"m_p": 0.5, "l_p": 0.10, "I_p": 0.002, "m_w": 0.2, "l_w": 0.15, "I_w": 0.0005, "g": 9.81},
    "lqr": {"x_max": [0.2, 50.0, 2.0, 200.0], "u_max": [0.5], "gains": "discrete"},
    "firmware": {"rate_hz": 1000.0, "scalar": "float", "prefix": "rw", "u_min": [-0.5], "u_max": [0.5]},
    "simulation": {"t_final": 3.0, "x0": {"theta": "5 deg"}, "tol_q": {"psi": 1e6}, "fall_q": {"psi": 1e9}},
})

eom = mg.derive(model)
print("M =", eom.M.tolist())
A, B, x_eq, u_eq = mg.linearize_numeric(model, cfg.parameters)
K, S, E = lqr(A, B, cfg.Q, cfg.R)
print("continuous LQR gain K =", np.round(K, 4).tolist())
print("closed-loop eigenvalues:", np.round(np.sort_complex(E), 3).tolist())
files, report = mg.build_files(model, cfg)
print("header:", len(files["rw.h"].splitlines()), "lines; discrete K =", report["K_discrete"])
tr = mg.simulate(model, cfg)
print(f"from theta = 5 deg: {tr.outcome} at t = {tr.metrics['t_end']:.3f} s, final theta {tr.x[-1, 0]:.2e} rad")
if len(sys.argv) > 1:
    print("wrote", ", ".join(mg.write(model, cfg, sys.argv[1])))
