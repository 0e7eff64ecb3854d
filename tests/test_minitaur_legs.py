"""minitaur_legs (the stance model with massive 5-bar links) and the legmass study.

References independent of the model file: the 5-bar's own kinematics (modelgen.symbolic.kinematics,
eq. 3-4), the massless model minitaur.py, energy conservation of the derived equations, and
virtual work by finite differences of the link heights."""
import dataclasses
import json
import subprocess
import sys

import numpy as np
import pytest
import sympy as sp

from modelgen import ROOT, verify
from modelgen.config import builtin
from modelgen.errors import InputError
from modelgen.symbolic import models
from modelgen.symbolic.kinematics import FiveBarLeg
from modelgen.symbolic.models import minitaur_legs as ml

VALUES = builtin("minitaur_legs").parameters


@pytest.mark.slow
def test_verify_passes_every_check():
    r = subprocess.run([sys.executable, "-m", "modelgen.cli", "verify", "--model", "minitaur_legs"],
                       capture_output=True, text=True, cwd=ROOT)
    assert r.returncode == 0, r.stdout + r.stderr
    lines = r.stdout.splitlines()
    assert len(lines) == 10 and sum(line.startswith("PASS") for line in lines) == 9
    assert [line for line in lines if not line.startswith("PASS")][0].startswith("SKIP  Euler-Lagrange equations = paper")
    assert any("massless minitaur model's (symbolic)" in line for line in lines)
    assert any("link middles = 5-bar kinematics" in line for line in lines)


def test_massless_limit_check_has_power():
    """A body COM moved from L/2 to L/3 in the potential survives m_u = m_l = 0: caught."""
    bad = dataclasses.replace(ml.MODEL, potential=ml.potential + ml.m * ml.g * (ml.L / 3 - ml.L / 2) * sp.sin(ml.phi))
    assert not verify.massless_limit(bad)[1]
    assert verify.massless_limit(ml.MODEL)[1]


@pytest.mark.parametrize("which", ["upper", "lower"])
def test_link_geometry_check_has_power(monkeypatch, which):
    """The knee on the wrong side of the leg (sign of a or b flipped) is caught."""
    a, b = ml.a, ml.b
    flipped = {"upper": [ml.hip + ml.L1 / 2 * sp.Matrix([sp.sin(ml.gamma - k * a), -sp.cos(ml.gamma - k * a)])
                         for k in (1, -1)],
               "lower": [ml.L2 / 2 * sp.Matrix([-sp.sin(ml.gamma + k * b), sp.cos(ml.gamma + k * b)])
                         for k in (1, -1)]}
    # one side flipped: the pair of links is no longer the pair the kinematics gives
    monkeypatch.setattr(ml, which, [flipped[which][0], getattr(ml, which)[1]])
    assert not verify.link_geometry(ml.MODEL, VALUES, samples=50)[1]


def _rk4_energy_drift(model, energy_model, values, x0, dt=2e-4, t=0.1):
    from modelgen.symbolic.numerics import casadi_model
    cm, ce = casadi_model(model), casadi_model(energy_model)
    p = [values[k] for k in cm.parameter_names]
    u = np.zeros(2)
    f = lambda x: np.array(cm.forward_dynamics(x, u, p)).ravel()
    E = lambda x: float(ce.energy(x, [values[k] for k in ce.parameter_names]))
    x, e0, worst = np.array(x0, float), E(x0), 0.0
    for _ in range(int(round(t / dt))):
        k1 = f(x)
        k2 = f(x + dt / 2 * k1)
        k3 = f(x + dt / 2 * k2)
        k4 = f(x + dt * k3)
        x = x + dt / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
        worst = max(worst, abs(E(x) - e0))
    return worst / abs(e0)


def test_equations_conserve_the_lagrangians_energy():
    """With zero input the derived equations conserve T + U (heavy links, 0.4 kg each, a
    moving state, 0.1 s: the unpowered leg stays well inside its reach). Measured relative
    drift 5e-15 at dt = 0.2 ms (6e-14 at 0.4 ms: RK4's dt^4); bound 1e-11. Equations from a
    model whose upper links lack their rod inertia drift by 6e-4 in the full energy."""
    values = {**VALUES, "m_u": 0.4, "m_l": 0.4}
    x0 = [0.2, 0.15, 1.4, 0.4, -0.6, 0.9]
    assert _rk4_energy_drift(ml.MODEL, ml.MODEL, values, x0) < 1e-11
    no_rod = ml.kinetic - ml.LEGS * sum(ml.m_u / 2 * ml.L1**2 / 12 * w**2 for w in ml.w_upper)
    bad = dataclasses.replace(ml.MODEL, kinetic=no_rod)
    assert _rk4_energy_drift(bad, ml.MODEL, values, x0) > 1e-5


def test_upright_force_is_the_virtual_work_of_the_link_weights():
    """F_eq = dU/dl at upright, U from link heights placed by the 5-bar's kinematics (central
    difference, h = 1e-6 m: truncation ~1e-12 N, measured agreement 1e-8 N; bound 1e-6 N)."""
    v = {**VALUES, "m_u": 0.07, "m_l": 0.03}
    leg = FiveBarLeg(v["L1"], v["L2"])

    def U(l):
        th = np.ravel(leg.inverse_numeric(l, 0.0, np.pi / 2))
        hip_y = l
        knees_y = [hip_y + v["L1"] * np.sin(np.pi / 2 - t) for t in th]
        body = v["m"] * (hip_y + v["L"] / 2)
        links = sum(v["m_u"] * (hip_y + ky) / 2 + v["m_l"] * ky / 2 for ky in knees_y)
        return v["g"] * (body + ml.LEGS * links)

    h = 1e-6
    want = (U(v["delta"] + h) - U(v["delta"] - h)) / (2 * h)
    got = float(ml.F_eq.subs({ml.MODEL.symbol(k): x for k, x in v.items()}))
    assert abs(got - want) < 1e-6
    assert got > v["m"] * v["g"] + 1.0  # the links' weight is felt


@pytest.mark.slow
def test_plant_model_with_massless_links_is_the_massless_plant():
    """The massless design on minitaur_legs with m_u = m_l = 0 runs as on minitaur: spectral
    radius to 1e-9, a 2 s trajectory to 3e-11 (measured 2.9e-12 through the controller step, whose
    differenced rates amplify by 1/dt the 8e-14 by which the two plant headers round
    differently; a double controller, since a float one turns 1e-16 into float roundings);
    8 % leg mass changes both."""
    from modelgen.sim import program, simulate
    from modelgen.studies.basin import x0_grid
    model, cfg, pm = models.get("minitaur"), builtin("minitaur").with_scalar("double"), models.get("minitaur_legs")
    x0 = x0_grid(model, cfg, [1.0], [-0.8])[0]
    base = program(model, cfg)
    zero = program(model, cfg, {"m_u": 0.0, "m_l": 0.0}, plant_model=pm)
    heavy = program(model, cfg, {"m_u": 0.05, "m_l": 0.05}, plant_model=pm)
    assert abs(zero.spectral_radius - base.spectral_radius) < 1e-9
    a, b, c = (simulate(p, x0) for p in (base, zero, heavy))
    n = min(len(a.x), len(b.x))
    assert len(a.x) == len(b.x) == 2000 and np.max(np.abs(a.x[:n] - b.x[:n])) < 3e-11
    assert abs(heavy.spectral_radius - base.spectral_radius) > 1e-5
    assert np.max(np.abs(a.x[:50] - c.x[:50])) > 1e-6


def test_plant_parameters_are_checked():
    from modelgen.sim import program
    model, cfg, pm = models.get("minitaur"), builtin("minitaur"), models.get("minitaur_legs")
    with pytest.raises(InputError, match="no value for parameter 'm_u'"):
        program(model, cfg, plant_model=pm)
    with pytest.raises(InputError, match="'m_x' is not a parameter of minitaur_legs"):
        program(model, cfg, {"m_x": 1.0}, plant_model=pm)
    with pytest.raises(InputError, match="differ in states or inputs"):
        program(model, cfg, plant_model=models.get("acrobot"))


@pytest.mark.slow
def test_legmass_study(tmp_path):
    """The study's zero-mass case is the massless plant's radius (computed here on minitaur
    itself); the loss fraction sits between the last stable and the first unstable row; the
    verdict follows the stated criterion."""
    from modelgen.studies import run_study
    from modelgen.studies.basin import RESOLUTION_DEG, StudyOptions, radii
    model, cfg = models.get("minitaur"), builtin("minitaur")
    opts = StudyOptions(grid=3)
    res = run_study("legmass", model, cfg, opts, tmp_path)
    for f in res.files:
        assert (tmp_path / f).stat().st_size > 0
    data = json.loads((tmp_path / "legmass.json").read_text())
    cases = [c for c in data["cases"] if c["case"].startswith("leg mass")]
    assert [c["leg_mass_fraction_pct"] for c in cases][-1] == 30.0
    ref = radii(model, cfg, StudyOptions())
    assert cases[0]["radius_by_direction_deg"] == {k: round(v, 3) for k, v in
                                                  zip((f"{a:g}" for a in ref.directions_deg), ref.radius_deg)}
    for c in cases:
        assert c["plant_F_eq_N"] >= cfg.parameters["m"] * cfg.parameters["g"] - 1e-9
        assert (c["radius_min_deg"] == 0) or c["linearly_stable"]
    # each row is measured on its own plant (a study that ignored its fraction passed the rest):
    # the link masses are the fraction of m over the 8 links, and the row's sampled loop is the
    # one of a program built here on those masses
    from modelgen.sim import program
    pm, m = models.get("minitaur_legs"), cfg.parameters["m"]
    for c in cases:
        link = c["leg_mass_fraction_pct"] / 100 * m / 8
        assert c["plant"] == {"m_u": pytest.approx(link, rel=1e-12), "m_l": pytest.approx(link, rel=1e-12)}
        if c["leg_mass_fraction_pct"] in (0.0, 10.0, 30.0):
            rho = program(model, cfg, {"m_u": link, "m_l": link}, plant_model=pm).spectral_radius
            assert c["spectral_radius"] == pytest.approx(rho, abs=1e-9)
    rho_of = {c["leg_mass_fraction_pct"]: c["spectral_radius"] for c in cases}
    assert abs(rho_of[10.0] - rho_of[0.0]) > 1e-4
    claim = data["claims"][0]
    paper = next(c for c in data["cases"] if c["case"].startswith("paper's leg mass"))
    moved = abs(paper["radius_min_deg"] - cases[0]["radius_min_deg"])
    assert claim["verdict"] == ("reproduced" if moved <= RESOLUTION_DEG else "contradicted")
    md = (tmp_path / "legmass.md").read_text()
    stable = [c["leg_mass_fraction_pct"] for c in cases if c["linearly_stable"]]
    unstable = [c["leg_mass_fraction_pct"] for c in cases if not c["linearly_stable"]]
    if unstable:
        import re
        lo, hi = (float(x) for x in re.search(r"lost between ([\d.]+) and ([\d.]+) %", md).groups())
        assert max(f for f in stable if f < unstable[0]) <= lo < hi <= unstable[0] and hi - lo <= 0.25


def test_legmass_needs_the_massless_minitaur(tmp_path):
    from modelgen.studies import run_study
    from modelgen.studies.basin import StudyOptions
    with pytest.raises(InputError, match="legmass"):
        run_study("legmass", models.get("minitaur_legs"), builtin("minitaur_legs"), StudyOptions(), tmp_path / "x")
    assert not (tmp_path / "x").exists()
