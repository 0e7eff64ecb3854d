"""Issue 21, section 3: plant each defect alone in a copy of the tree and run the test meant to
catch it; prints CAUGHT (the test fails, with its first assertion lines) or SURVIVED.

    .venv/bin/python tools/plant_defects.py [NAME-FRAGMENT ...]
"""
import os
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

SRC = Path(__file__).resolve().parents[1]
DST = Path(tempfile.mkdtemp(prefix="modelgen-planted-")) / "tree"
PT = 'tests/test_planted_defects.py::'
DEFECTS = [
 ("converged 4x", 'modelgen/sim/program.py', 'values["v_c"] = -1.0 if settings.open_loop else cert.level', 'values["v_c"] = -1.0 if settings.open_loop else 4 * cert.level', PT + 'test_converged_is_the_certificate_level_set_held_over_the_settle_window'),
 ("score ignores mass", 'modelgen/studies/search.py', 'plant = {"m": cfg.parameters["m"] * (1 + cond.mass_error)}', 'plant = {"m": cfg.parameters["m"]}', PT + 'test_the_search_score_is_measured_on_the_plant_with_the_mass_error'),
 ("verify EL always PASS", 'modelgen/verify.py', 'return "Euler-Lagrange equations = paper eq. 14-16", not bad,', 'return "Euler-Lagrange equations = paper eq. 14-16", True,', PT + 'test_verify_el_check_fails_when_the_paper_equation_loses_a_term'),
 ("emulator 1 cycle", 'modelgen/codegen/emulator.py', 'emu.cycles += emu.table.get(address, ("?", 1))[1]', 'emu.cycles += 1', PT + 'test_the_emulator_counts_the_trm_cycles_of_a_known_sequence'),
 ("Gamma dt^2", 'modelgen/design/estimator.py', 'G = np.vstack([np.eye(n) * dt**2 / 2, np.eye(n) * dt])', 'G = np.vstack([np.eye(n) * dt**2, np.eye(n) * dt])', PT + 'test_process_noise_is_a_held_acceleration_over_one_period'),
 ("posterior = prior", 'modelgen/design/estimator.py', 'P_post = (np.eye(nx) - L @ C) @ P', 'P_post = P', PT + 'test_posterior_covariance_is_the_measurement_update_of_the_prior'),
 ("slip ignores mu", 'templates/sim.c.j2', 'fabs(st->grf[0]) > s[S_MU] * st->grf[1]', 'fabs(st->grf[0]) > 0.8 * st->grf[1]', PT + 'test_slip_is_judged_against_mu'),
 ("l0 sign", 'modelgen/studies/basin.py', 'X[:, names.index(model.extras["leg_length"])] += l0_error', 'X[:, names.index(model.extras["leg_length"])] -= l0_error', PT + 'test_the_initial_grid_adds_the_leg_length_error'),
 ("c2d Euler", 'modelgen/design/lqr.py', '    return E[:n, :n], E[:n, n:]\n', '    return np.eye(n) + A * dt, B * dt\n', PT + 'test_c2d_is_the_zero_order_hold_of_scipy ' + PT + 'test_certificate_loop_is_the_zoh_loop_of_the_linearization'),
 ("bias dropped (design)", 'modelgen/design/estimator.py', '[np.zeros((1, nx0)), np.ones((1, 1))]', '[np.zeros((1, nx0)), np.zeros((1, 1))]', PT + 'test_the_filter_holds_a_constant_gyro_bias'),
 ("bias dropped (C)", 'templates/c_header.h.j2', 'for (j = 0; j < {{ PU }}_KF_N; ++j) acc += {{ P }}_kf_Ad[i][j] * xhat[j];', 'for (j = 0; j < {{ PU }}_KF_N - 1; ++j) acc += {{ P }}_kf_Ad[i][j] * xhat[j];', PT + 'test_the_filter_holds_a_constant_gyro_bias'),
 ("friction cone dropped", 'modelgen/design/recovery.py', '            opti.subject_to(opti.bounded(-ad.mu * G[1, :], G[0, :], ad.mu * G[1, :]))\n', '', 'tests/test_recoverable.py::test_the_friction_cone_binds_and_holds_between_the_nodes'),
 ("mirror ignores the power", 'modelgen/symbolic/symmetry.py', '("dissipation", model.dissipation), ("input power", model.power)):', '("dissipation", model.dissipation)):', 'tests/test_symmetry.py::test_a_declared_mirror_that_is_not_a_symmetry_is_refused'),
 ("mirror motor map negated", 'modelgen/design/mirror.py', 'return ProblemMirror(m, P, problem.index), None', 'return ProblemMirror(m, -P, problem.index), None', 'tests/test_recoverable.py::test_the_mirrored_recovery_is_the_mirror_directions_own'),
 ("effort not doubled", 'modelgen/studies/limit.py', 'doubled = {k: 2 * v for k, v in effort.items()}', 'doubled = dict(effort)', 'tests/test_recoverable.py::test_the_convergence_table_has_every_knob'),
 ("pitch weights swapped (design)", 'modelgen/design/loop.py', 'est.pitch_filter_tau / (est.pitch_filter_tau + dt) if est.kind == "gyro"', 'dt / (est.pitch_filter_tau + dt) if est.kind == "gyro"', PT + 'test_pitch_filter_weights_follow_tau_on_inconsistent_readings'),
 ("pitch weights swapped (C)", 'templates/c_header.h.j2', 'return {{ pitch_b }} * (phi_est + (gyro + gyro_prev) * ticks * {{ P }}_half_dt) + {{ pitch_1mb }} * phi_imu;', 'return {{ pitch_1mb }} * (phi_est + (gyro + gyro_prev) * ticks * {{ P }}_half_dt) + {{ pitch_b }} * phi_imu;', PT + 'test_pitch_filter_weights_follow_tau_on_inconsistent_readings'),
 ("legmass ignores fraction", 'modelgen/studies/legmass.py', '        r = radii(model, cfg, opts, plant, plant_model=plant_model)\n', '        r = radii(model, cfg, opts, leg_plant(cfg, 0.0), plant_model=plant_model)\n', 'tests/test_minitaur_legs.py::test_legmass_study'),
]
only = sys.argv[1:]
for name, f, old, new, tests in DEFECTS:
    if only and not any(o in name for o in only):
        continue
    if DST.exists(): shutil.rmtree(DST)
    shutil.copytree(SRC, DST, ignore=shutil.ignore_patterns('.venv', '.git', '__pycache__', 'generated'))
    p = DST / f; s = p.read_text()
    assert s.count(old) == 1, (name, s.count(old))
    p.write_text(s.replace(old, new))
    env = dict(os.environ, PYTHONPATH=str(DST), MODELGEN_CACHE=str(DST.parent / 'cache'))
    r = subprocess.run([sys.executable, '-m', 'pytest', '-q', '-n0', '-p', 'no:cacheprovider', '-x', *tests.split()],
                       cwd=DST, env=env, capture_output=True, text=True)
    last = [l.strip()[:150] for l in r.stdout.splitlines() if l.startswith('E  ') or l.startswith('FAILED') or l.startswith('ERROR')][:3]
    print(f"{'CAUGHT' if r.returncode else 'SURVIVED'}: {name}: {last}", flush=True)
shutil.rmtree(DST.parent, ignore_errors=True)
