"""Gain scheduling over delta (issue 12, section 2): each table entry is the build at that delta,
the C interpolates as numpy does, the stability checks at and between grid values recomputed
independently, the controller step stands at another height, and a closed loop through the
generated C (its forward dynamics and scheduled law) settles there."""
import subprocess
import sys

import numpy as np
import pytest
from c_harness import CLib, compile_library
from test_c_header import SCHEDULE_TABLE, functions_of
from test_fault_contract import STEP_BOUND, measurement, rel_err

from modelgen import ROOT
from modelgen.build import build_outputs
from modelgen.codegen.reference import ControllerStep, S, StepDesign
from modelgen.config import load
from modelgen.design import lqr
from modelgen.design.controller import design_controller
from modelgen.symbolic import models
from modelgen.symbolic.linearization import linearize_numeric

GRID = [0.14, 0.17, 0.2, 0.23, 0.26]
BASE = (ROOT / "examples" / "minitaur.toml").read_text()


@pytest.fixture(scope="module")
def sched(tmp_path_factory):
    model = models.get("minitaur")
    cfg = load(model, BASE + SCHEDULE_TABLE, "schedule.toml").with_scalar("double")
    assert list(cfg.schedule.values) == GRID
    files, report = build_outputs(model, cfg)
    d = tmp_path_factory.mktemp("sched")
    (d / "minitaur.h").write_text(files["minitaur.h"])
    lib = CLib(compile_library(d / "minitaur.h", "minitaur", functions_of(model, cfg)
                               + ["schedule_at", "lqr_control_at", "set_delta"], d), "double")
    design = StepDesign.from_design(design_controller(model, cfg))
    return model, cfg, report, lib, design


@pytest.mark.slow
def test_each_entry_is_the_build_at_that_delta(sched):
    """The table's gains and operating point at delta = v are those of a plain build of the
    config with delta = v (no schedule)."""
    model, cfg, report, *_ = sched
    sch = report["schedule"]
    for k, v in enumerate(GRID):
        plain = load(model, BASE.replace("delta = 0.20 ", f"delta = {v!r} "), "plain.toml")
        assert plain.parameters["delta"] == v
        _, r = build_outputs(model, plain)
        assert np.array_equal(sch["K"][k], r["K_discrete"]), v
        assert np.array_equal(sch["x_eq"][k], r["equilibrium"]["x_eq"]) and sch["x_eq"][k][0] == v
        assert np.allclose(sch["u_eq"][k], r["equilibrium"]["u_eq"], rtol=1e-12)
    assert sch["K"][GRID.index(0.2)] == report["K_discrete"]  # the nominal entry is the header's K


def test_c_interpolates_as_numpy(sched):
    """Random values, the grid values and the ends: elementwise np.interp of the table (double,
    agreement to 1e-15 of the table's size); outside the table or NaN: -1, outputs untouched."""
    model, cfg, report, lib, _ = sched
    sch = report["schedule"]
    K, X, U = (np.array(sch[k]) for k in ("K", "x_eq", "u_eq"))
    nu, nx = K.shape[1:]
    rng = np.random.default_rng(3)
    for v in list(rng.uniform(GRID[0], GRID[-1], 200)) + GRID:
        st, Kc, xc, uc = lib.schedule_at(v, nu, nx)
        assert st == 0
        want_K = np.array([[np.interp(v, GRID, K[:, a, b]) for b in range(nx)] for a in range(nu)])
        assert np.allclose(Kc, want_K, rtol=0, atol=1e-15 * np.abs(K).max()), v
        assert np.allclose(xc, [np.interp(v, GRID, X[:, b]) for b in range(nx)], rtol=0, atol=1e-15)
        assert np.allclose(uc, [np.interp(v, GRID, U[:, a]) for a in range(nu)], rtol=0, atol=1e-13)
    for bad in (GRID[0] - 1e-9, GRID[-1] + 1e-9, np.nan, np.inf, -np.inf):
        st, Kc, xc, uc = lib.schedule_at(bad, nu, nx)
        assert st == -1 and np.all(np.isnan(Kc)) and np.all(np.isnan(xc)) and np.all(np.isnan(uc))
        u = lib.lqr_control_at(bad, X[2], nu)
        assert lib.status == S.INPUT_NONFINITE and np.array_equal(u, np.zeros(nu))


def test_stability_checks_recomputed(sched):
    """Every reported check (grid values and 4 points inside each interval): the spectral radius
    of the loop the header runs (design.loop: its rate estimator closed around Ad, Bd, the exact
    ZOH of the true linearization there, and K the interpolated table), recomputed here; all
    below 1, and above the radius of Ad - Bd K with the state known (the estimator's lag)."""
    from modelgen.design.loop import check_loop, estimator_dynamics
    from modelgen.design.schedule import at_value
    model, cfg, report, *_ = sched
    sch = report["schedule"]
    K = np.array(sch["K"])
    checks = sch["checks"]
    assert len(checks) == len(GRID) + (len(GRID) - 1) * 4 and sum(c["grid"] for c in checks) == len(GRID)
    for c in checks:
        v = c["value"]
        A, B, _, _ = linearize_numeric(model, {**cfg.parameters, "delta": v})
        Ad, Bd = lqr.c2d(A, B, cfg.dt)
        Kv = np.array([[np.interp(v, GRID, K[:, a, b]) for b in range(K.shape[2])] for a in range(K.shape[1])])
        x_eq = np.array([np.interp(v, GRID, np.array(sch["x_eq"])[:, i]) for i in range(6)])
        u_eq = np.array([np.interp(v, GRID, np.array(sch["u_eq"])[:, i]) for i in range(2)])
        rho = check_loop(estimator_dynamics(model, at_value(cfg, v), Kv, x_eq, u_eq), Ad, Bd).spectral_radius
        assert rho == pytest.approx(c["spectral_radius"], abs=1e-9) and rho < 1, v
        assert rho > np.max(np.abs(np.linalg.eigvals(Ad - Bd @ Kv)))
    assert sch["worst"]["spectral_radius"] == max(c["spectral_radius"] for c in checks)


def test_controller_step_stands_at_another_height(sched):
    """set_delta(0.17): the step's command at the 0.17 equilibrium is the holding torque there
    (the reference's, and the default setpoint's command differs); a setpoint outside the table
    is refused and leaves the old one; the safe output keeps it."""
    model, cfg, report, lib, d = sched
    x17 = np.array(report["schedule"]["x_eq"][GRID.index(0.17)])
    m = measurement(d, x17, "double")
    est, ref = lib.new_estimator(), ControllerStep(d)
    assert lib.set_delta(est, 0.17) == 0 and ref.set_setpoint(0.17) == 0
    for bad in (0.3, 0.1, np.nan):
        assert lib.set_delta(est, bad) == -1 and ref.set_setpoint(bad) == -1
    out, st = lib.controller_step(est, m, 2)
    want, st_ref = ref.step(m)
    # the first tick stands near 0.2 still (the ramp starts): the leg 3 cm off may saturate
    assert st == st_ref and st & ~S.SATURATED == S.ESTIMATOR_RESET and rel_err(out, want, d, ref) <= STEP_BOUND["double"]
    first = out
    # the setpoint ramps at the schedule's max_rate: 0.03 m takes this many ticks
    ramp = int(np.ceil(0.03 / (report["schedule"]["max_rate"] * cfg.dt)))
    for k in range(ramp + 1):
        out, st = lib.controller_step(est, m, 2)
        want, st_ref = ref.step(m)
        assert st == st_ref and rel_err(out, want, d, ref) <= STEP_BOUND["double"]
        if k == ramp // 2:
            assert 0.17 < ref.setpoint < 0.2  # half way down the ramp
    assert ref.setpoint == 0.17 and np.max(np.abs(first - out)) > 0.1
    hold = np.ravel(d.leg.motor_torques_numeric(report["schedule"]["u_eq"][GRID.index(0.17)][0], 0.0, 0.17, legs=2))
    assert np.allclose(out, hold, rtol=0, atol=1e-9), out - hold  # at rest at 0.17: just the holding torque
    default, _ = lib.controller_step(lib.new_estimator(), m, 2)
    assert np.max(np.abs(default - out)) > 0.1  # the config's delta (0.2) would push the leg out
    bad = m.copy()
    bad[0] = np.nan
    for _ in range(d.hold_ticks + 1):
        lib.controller_step(est, bad, 2)
    out2, st2 = lib.controller_step(est, m, 2)
    assert st2 == S.ESTIMATOR_RESET and np.array_equal(out2, out)  # re-seeded, still at 0.17
    lib.estimator_reset(est)  # a reset by the driver keeps the setpoint too
    out3, st3 = lib.controller_step(est, m, 2)
    assert st3 == S.ESTIMATOR_RESET and np.array_equal(out3, out)


def test_closed_loop_through_the_c_settles_between_grid_values(sched):
    """RK4 (1 ms) of the header's forward dynamics under its scheduled law at delta = 0.185 (between
    grid values), ideal state feedback, from 2 deg off in gamma and phi: settles at the 0.185
    equilibrium within 1e-6 in 3 s; the unscheduled law from the same start goes to 0.2."""
    model, cfg, report, lib, _ = sched
    st, _, x_eq, u_eq = lib.schedule_at(0.185, 2, 6)
    assert st == 0 and x_eq[0] == pytest.approx(0.185, abs=1e-15)

    def run(law):
        x = x_eq.copy()
        x[1] += np.radians(2)
        x[2] -= np.radians(2)
        f = lambda x, u: lib.forward_dynamics(x, u)
        for _ in range(3000):
            u = law(x)
            k1 = f(x, u)
            k2 = f(x + 0.0005 * k1, u)
            k3 = f(x + 0.0005 * k2, u)
            k4 = f(x + 0.001 * k3, u)
            x = x + 0.001 / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
        return x
    x = run(lambda x: lib.lqr_control_at(0.185, x, 2))
    assert np.max(np.abs(x - x_eq)) < 1e-6, x - x_eq
    x = run(lambda x: lib.lqr_control(x, 2))
    assert abs(x[0] - 0.2) < 1e-4  # the nominal law stands at its own delta


@pytest.mark.slow
def test_unstable_or_invalid_schedule_refused(tmp_path):
    """One line, exit 2, nothing written: an interpolation that destabilises between grid values
    (I_b over three decades), the nominal outside the table, values out of the leg's reach, not
    increasing, an unknown parameter, a schedule with the Kalman filter."""
    cases = {
        '[schedule]\nparameter = "I_b"\nvalues = [0.001, 0.131, 10.0]\nchecks_between = 8\n':
            "the gain schedule over I_b is unstable between grid values, at I_b = 0.0154444",
        '[schedule]\nparameter = "delta"\nvalues = [0.22, 0.26]\n': "delta = 0.2 is outside the schedule",
        '[schedule]\nparameter = "delta"\nvalues = [0.05, 0.2]\n': "outside the leg's reach",
        '[schedule]\nparameter = "delta"\nvalues = [0.2, 0.17, 0.23]\n': "must be strictly increasing",
        '[schedule]\nparameter = "height"\nvalues = [0.17, 0.23]\n': "'schedule.parameter' must name a parameter",
        '[schedule]\nparameter = "L1"\nvalues = [0.09, 0.11]\n': "is a 5-bar link length",
        '[schedule]\nparameter = "delta"\nvalues = [0.17, 0.23]\n\n[estimator]\nkind = "kalman"\n'
        'process_noise = [1.0, 1.0, 1.0]\n': "with estimator.kind = 'kalman' is not supported",
    }
    for k, (table, fragment) in enumerate(cases.items()):
        cfg = tmp_path / f"bad{k}.toml"
        cfg.write_text(BASE + "\n" + table)
        out = tmp_path / f"out{k}"
        r = subprocess.run([sys.executable, "-m", "modelgen.cli", "build", str(cfg), "--out", str(out)],
                           capture_output=True, text=True, cwd=ROOT)
        assert r.returncode == 2 and fragment in r.stderr and len(r.stderr.strip().splitlines()) == 1, (table, r.stderr)
        assert "Traceback" not in r.stderr and not out.exists()
