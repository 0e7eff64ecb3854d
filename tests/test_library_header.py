"""The trajectory library in the header (issue 24): examples/minitaur_recovery.toml with its
library file, as a build emits it. The header's tables and functions against the file's own
numbers (design.library_table, numpy double), the step through the library against its
Python reference, the simulator running the flashed step against the same design without the
library, and the file refused for another design."""
import dataclasses
import json

import numpy as np
import pytest
from c_harness import CLib, compile_library
from test_c_header import functions_of
from test_fault_contract import STEP_BOUND, measurement

from modelgen import ROOT
from modelgen.build import build_outputs
from modelgen.codegen.reference import ControllerStep, S, StepDesign
from modelgen.config import load, read_text
from modelgen.design.controller import design_controller
from modelgen.design.library_table import (SEED_FRACTION, SEED_TEST_FROM, rest_seed_ticks, select_ranks,
                                           small_ball_radius2)
from modelgen.design.recovery import Method
from modelgen.errors import InputError
from modelgen.symbolic import models

RECOVERY = ROOT / "examples" / "minitaur_recovery.toml"
LIBRARY_FUNCTIONS = ["library_select", "library_torques", "library_lqr_cost", "estimator_rest", "estimator_state"]
# C library_torques against the double table, relative to the summed terms |tau| + |K| |d| of
# the entry's law at the sample: measured over 16 entries x 2 frames x 40 ticks x 5 states,
# float 3.9e-8, double 1.8e-17 (15 entries planned for m x 1.05: 3.0e-8, 1.5e-17); allowed about 10x
TORQUE_BOUND = {"float": 4e-7, "double": 2e-16}
# library_lqr_cost against V, relative to |d|' |P| |d| (d = x - x_ss): measured over 640 states
# float 1.2e-7, double 3.0e-16; allowed about 10x
COST_BOUND = {"float": 1.5e-6, "double": 3e-15}


def recovery_config(scalar="float", text=None):
    return load(models.get("minitaur"), text or read_text(RECOVERY), str(RECOVERY)).with_scalar(scalar)


@pytest.fixture(scope="module", params=["float", "double"])
def built(request, tmp_path_factory):
    scalar = request.param
    model, cfg = models.get("minitaur"), recovery_config(scalar)
    files, _ = build_outputs(model, cfg)
    d = tmp_path_factory.mktemp(f"library_{scalar}")
    (d / "minitaur.h").write_text(files["minitaur.h"])
    lib = CLib(compile_library(d / "minitaur.h", "minitaur", functions_of(model, cfg) + LIBRARY_FUNCTIONS, d), scalar)
    design = design_controller(model, cfg)
    return scalar, lib, design


def _samples(table, rng):
    """(code, tick, x): each entry in both frames at knots, between knots and at the last tick,
    x the entry's nominal there (in the code's frame) moved by a small random error."""
    codes = [e + 1 for e in range(len(table.entries))]
    codes += [-c for c in codes] if table.mirror is not None else []
    ticks = [0, 1, table.knot_ticks - 1, table.knot_ticks, table.knot_ticks + 7, table.ticks - 1]
    ticks += list(rng.integers(0, table.ticks, 34))
    for code in codes:
        for k in ticks:
            for _ in range(5):
                xk = table.nominal(abs(code) - 1, int(k))[0]
                x = xk + rng.normal(0, 1, len(xk)) * np.r_[0.005, 0.02, 0.02, 0.05, 0.2, 0.2]
                yield code, int(k), table.mirror_state(x) if code < 0 else x


def test_the_header_tracks_the_table(built):
    """library_torques at every sample equals the file's law tau(k) - K(k) (x - x(k)), linear
    between the knots, mirrored where the code says, to the scalar's rounding."""
    scalar, lib, design = built
    t = design.library
    rng, worst, n = np.random.default_rng(3), 0.0, 0
    for code, k, x in _samples(t, rng):
        xs = lib.arr(x).astype(float)   # the C sees x in its scalar
        want = t.torques(code, k, xs)
        xm = t.mirror_state(xs) if code < 0 else xs
        xk, K, tau = t.nominal(abs(code) - 1, k)
        scale = float(np.max(np.abs(tau) + np.abs(K) @ (np.abs(xm) + np.abs(xk))))
        worst = max(worst, float(np.max(np.abs(lib.library_torques(code, k, x) - want))) / scale)
        n += 1
    print(f"{scalar}: library_torques worst {worst:.2e} of the summed terms over {n} samples")
    assert n >= len(t.entries) * 2 * 40 * 5 and worst <= TORQUE_BOUND[scalar], worst


def test_the_header_selects_as_the_table(built):
    """library_select and library_lqr_cost against the file's select and V: the starts of the
    plans and of their mirrors, and random errors around them (a sample whose depth q = cost /
    rho is within 1e-4 of 1 or of another entry's is skipped: float may order those otherwise).
    Most samples land in some funnel, some in none; the example's rule (select = "gentlest": the
    least planned error first) picks another entry than the deepest funnel's at some of them."""
    scalar, lib, design = built
    t = design.library
    assert design.config.library.select == "gentlest" and t.ranks == select_ranks(t, "gentlest")
    deepest = dataclasses.replace(t, ranks=select_ranks(t, "deepest"))
    rng = np.random.default_rng(11)
    hits = misses = ranked = 0
    worst_v = 0.0
    for e in t.entries:
        for mirrored in (False, True):
            for k in range(20):
                x = e.x[0] + (0 if k == 0 else 1) * rng.normal(0, 1, 6) * np.r_[0.002, 0.03, 0.03, 0.1, 0.3, 0.3]
                x = t.mirror_state(x) if mirrored else x
                x = lib.arr(x).astype(float)
                d = x - t.x_ss
                worst_v = max(worst_v, abs(lib.library_lqr_cost(x) - t.V(x)) / float(np.abs(d) @ np.abs(t.P) @ np.abs(d)))
                qs = sorted(_depths(t, x))
                if any(abs(q - 1) < 1e-4 for q in qs) or (len(qs) > 1 and qs[1] - qs[0] < 1e-4 * qs[0]):
                    continue
                want = t.select(x)
                assert lib.library_select(x) == want, (want, qs[:2])
                hits, misses, ranked = hits + (want != 0), misses + (want == 0), ranked + (want != deepest.select(x))
    print(f"{scalar}: library_lqr_cost worst {worst_v:.2e} of |d|' |P| |d|; {hits} samples in a funnel, {misses} in "
          f"none, {ranked} where the rank picked another entry than the deepest")
    assert worst_v <= COST_BOUND[scalar], worst_v
    assert hits >= 100 and misses >= 20 and ranked >= 20, (hits, misses, ranked)


def test_the_ranks_order_the_planned_errors():
    """[library] select: "gentlest" ranks each entry by its planned radius' place among the
    table's (mirrored entries are the stored ones, so they share it), "deepest" ranks none; the
    rule is the step's, not the file's (the same file serves both); a rule not known is refused."""
    cfg = recovery_config()
    t = design_controller(models.get("minitaur"), cfg).library
    radii = sorted(cfg.library.settings["radii"])
    assert t.ranks == tuple(radii.index(e.source[0]) for e in t.entries) and set(t.ranks) == set(range(len(radii)))
    assert select_ranks(t, "deepest") == () and dataclasses.replace(t, ranks=()).rank(3) == 0
    with pytest.raises(InputError, match=r"'library.select' must be one of 'deepest', 'gentlest', got 'nearest'"):
        recovery_config(text=read_text(RECOVERY).replace('select = "gentlest"', 'select = "nearest"'))


def _depths(t, x):
    for mirrored in (False, True):
        xm = t.mirror_state(x) if mirrored else x
        for e in t.entries:
            if e.rho > 0:
                d = xm - e.x[0]
                yield float(d @ e.S0 @ d) / e.rho


def test_the_step_tracks_an_entry_as_its_reference(built):
    """The C step and its Python reference, ticked on the measurements of the reference's own
    closed loop (the design layer's plant) from six plans' starts and their mirrors: the same
    status bits; no entry before the seed's test has two innovations (exact readings: the test
    finds the IMU quiet, so the wait is LIBRARY_QUIET_TICKS), then
    LIBRARY_TRACKING for exactly the entry's ticks (then the LQR); the same torques to the fault
    contract's STEP_BOUND of the law's summed terms (the nonlinear predictor runs while tracking)."""
    from modelgen.design.library import tick_step
    from modelgen.design.recovery import CONSERVATIVE, Method, RecoveryProblem

    scalar, lib, design = built
    t, d = design.library, StepDesign.from_design(design)
    problem = RecoveryProblem(design.model, design.config, Method(horizon=t.settings["horizon"]), CONSERVATIVE)
    step = tick_step(problem, design.config.dt)
    worst, tracked = 0.0, 0
    middle = t.settings["radii"][1]
    for e in [i for i, en in enumerate(t.entries) if en.source[0] == middle and en.source[1] <= 135.0]:   # 5 deg, 0-135 deg
        for mirrored in (False, True):
            x = problem.initial_state(*t.entries[e].source)
            x = t.mirror_state(x) if mirrored else x
            ref, est = ControllerStep(d), lib.new_estimator()
            start = None
            for k in range(design.library_seed.ticks + t.ticks + 500):
                m = measurement(d, x, scalar)   # the motor angles, the pitch and (a gyro design) its rate
                want, st_ref = ref.step(m)
                got, st = lib.controller_step(est, m, 2)
                assert st == st_ref, (e, mirrored, k, hex(st), hex(st_ref))
                tracking = bool(st & S.LIBRARY_TRACKING)
                if st & S.SAFE_OUTPUT:
                    break   # the fault contract stopped it (a fall's readings move faster than the gate allows)
                if tracking and start is None:
                    start, code = k, ref.lib_code
                    assert k >= max(SEED_TEST_FROM, design.library_seed.quiet_ticks) and code != 0   # not before the test
                if start is not None:
                    assert tracking == (k < start + t.ticks), (e, mirrored, k, hex(st))   # to the entry's end
                if tracking:
                    worst = max(worst, float(np.max(np.abs(got - want))) / _law_scale(t, code, k - start, ref.last_x, d))
                else:
                    assert np.max(np.abs(got - want)) <= 1e-3 * d.motor_limit, (k, got, want)  # the LQR's (test_fault_contract)
                x = np.array(step(x, want)).ravel()
                if not (np.all(np.isfinite(x)) and problem.reach[0] < x[0] < problem.reach[1]):
                    break   # fell (after the entry: the runs are not all caught)
            tracked += start is not None
    print(f"{scalar}: {tracked} of 12 runs tracked an entry; controller_step while tracking, worst {worst:.2e} of "
          "the law's summed terms")
    assert tracked >= 4 and worst <= STEP_BOUND[scalar], (tracked, worst)


def _law_scale(t, code, k, x, d):
    """The summed terms behind the tracking law's torques at tick k, the rates' differences
    included (each of two rounded angles amplified by the rate, as test_fault_contract.step_scale)."""
    xm = t.mirror_state(x) if code < 0 else x
    xk, K, tau = t.nominal(abs(code) - 1, k)
    return float(np.max(np.abs(tau) + np.abs(K) @ (np.abs(xm) + np.abs(xk)) + np.abs(K[:, d.n:]) @ (d.rate * np.abs(xm[:d.n]))))


def test_the_seed_test_bounds_a_small_ball():
    """The seed's test's thresholds (design.library_table.small_ball_radius2) against independent
    references: for white Gaussian noise, scipy's chi-square puts at most alpha in the ball and,
    for few samples (where the ball is small and the density flat), at least 0.99 alpha; and the
    bound holds for innovations that are the noise plus any function of the earlier noise (the
    volume-preserving triangular map the argument rests on), here nu_j = n_j - 0.95 n_(j-1) +
    0.3 n_(j-1)^2, by Monte Carlo at alpha = 0.01. Power: the same noise at a quarter of the
    variance falls in the ball far more often."""
    from scipy.stats import chi2

    for k in range(SEED_TEST_FROM, 62):
        c = small_ball_radius2(1e-6, k, 1.0)
        p = chi2.cdf(c, k)
        assert p <= 1e-6 * (1 + 1e-9) and (k > 5 or p >= 0.99e-6), (k, p)
    rng = np.random.default_rng(7)
    for k in (2, 3, 5):
        c = small_ball_radius2(0.01, k, 1.0)
        n = rng.standard_normal((400_000, k))
        nu = n.copy()
        nu[:, 1:] += -0.95 * n[:, :-1] + 0.3 * n[:, :-1] ** 2
        rate = np.mean(np.sum(nu**2, axis=1) <= c)
        quiet = np.mean(np.sum((0.5 * n) ** 2, axis=1) <= c)
        print(f"k {k}: in the ball {rate:.4f} (bound 0.01), a quarter of the variance {quiet:.4f}")
        assert rate <= 0.01 + 4 * np.sqrt(0.01 / 400_000) and quiet >= 0.03, (k, rate, quiet)


def test_the_seed_test_ends_the_wait_only_for_a_quiet_imu(built):
    """The flashed step from a plan's start (5 deg along 45 deg) on the design layer's plant, the
    IMU reading the pitch plus white noise: with the designed noise (the paper's 0.0723 rad) no
    entry is selected before LIBRARY_SEED_TICKS in any of 60 runs; with a twentieth of its
    variance (above the test's 0.01) in none either; with a thousandth of the variance, before it
    in every run (measured 13-31 ticks: the test needs more readings the closer the noise is to its
    level); with a millionth and with exact readings, within 3 ticks of LIBRARY_SEED_TEST_FROM."""
    from modelgen.design.library import tick_step
    from modelgen.design.recovery import CONSERVATIVE, Method, RecoveryProblem

    scalar, lib, design = built
    t, d, w = design.library, StepDesign.from_design(design), design.library_seed
    assert w.ticks > 20 and w.quiet_ticks <= SEED_TEST_FROM < w.ticks   # a wait worth ending
    problem = RecoveryProblem(design.model, design.config, Method(horizon=t.settings["horizon"]), CONSERVATIVE)
    step = tick_step(problem, design.config.dt)
    x0 = problem.initial_state(*t.entries[5].source)   # 5 deg along 45 deg
    sigma = design.config.estimator.imu_noise_rms
    rng = np.random.default_rng(3)

    def first_selection(std):
        x, est = x0, lib.new_estimator()
        for k in range(w.ticks + 1):
            m = measurement(d, x, scalar)
            m[2] += std * rng.standard_normal()
            got, st = lib.controller_step(est, m, 2)
            if st & (S.LIBRARY_TRACKING | S.LIBRARY_NONE):
                return k
            x = np.array(step(x, got)).ravel()
        return None

    found = {name: [first_selection(sigma * np.sqrt(v)) for _ in range(runs)]
             for name, v, runs in (("designed", 1.0, 60), ("a twentieth", 0.05, 30), ("a thousandth", 0.001, 20),
                                   ("a millionth", 1e-6, 10), ("exact", 0.0, 1))}
    print(scalar, {name: (min(v), max(v)) if None not in v else v for name, v in found.items()})
    for name in ("designed", "a twentieth"):
        assert all(k is None or k >= w.ticks for k in found[name]), (name, found[name])
    assert all(k is not None and k < w.ticks for k in found["a thousandth"]), found["a thousandth"]
    for name in ("a millionth", "exact"):
        assert all(k is not None and k <= SEED_TEST_FROM + 3 for k in found[name]), (name, found[name])


def test_the_rest_seed_is_the_fewest_readings_as_good_as_the_filter(built):
    """rest_seed_ticks against the rule it states, recomputed here by brute force: the smallest N
    whose mean (the stationary posterior plus 1/N of one reading's IMU share D) has D_ii / N within
    the stationary posterior on every coordinate and E[V] within a quarter of the LQR's funnel;
    N - 1 is not; the seed's rule alone passes far sooner; and a larger share (the IMU variance
    doubled) needs more."""
    _, _, design = built
    kf, t = design.kalman, design.library
    n = len(t.x_ss)
    post, D = np.asarray(kf.P_post), np.asarray(kf.P_seed) - np.asarray(kf.P_post)
    ev = lambda N: float(np.sum(t.P * (post + D / N)[:n, :n]))
    good = lambda N: bool(np.all(np.diag(D) / N <= np.diag(post))) and ev(N) <= SEED_FRACTION * t.lqr_rho
    N = design.library_seed.rest_ticks
    brute = next(k for k in range(1, 100_000) if good(k))
    assert N == brute and not good(N - 1), (N, brute)
    rule_alone = next(k for k in range(1, 100_000) if ev(k) <= SEED_FRACTION * t.lqr_rho)
    assert rule_alone < N / 10, (rule_alone, N)
    double = dataclasses.replace(kf, P_seed=post + 2 * D)
    assert rest_seed_ticks(double, t) > N


def test_the_rest_seed_averages_and_seeds_as_its_reference(built):
    """estimator_rest and the seed it makes, the C step against its Python reference: at rest at
    a plan's start with white IMU noise (the designed 0.0723 rad) for REST_TICKS + 200 readings,
    the same status (SAFE_OUTPUT, the safe output) each tick; at the release the seed takes the
    mean (ESTIMATOR_RESET, no wait: the library may select at once), its pitch error the mean's
    (within 4 sigma / sqrt(N) of the truth, where one reading's is sigma), and the estimates agree
    to the scalar's rounding. The gyro reads a bias (0.1 deg/s, the paper's conditions' gyro) and
    white noise: the seed takes the mean reading as the filter's bias (the robot still), within
    4 sigma / sqrt(N) of it, and the C step and the reference agree over 50 ticks after the
    release (a C seed without the bias parts from the reference's on the rates). A rejected
    reading at rest restarts the mean: a release after fewer than REST_TICKS readings seeds from
    its own reading and waits LIBRARY_SEED_TICKS."""
    scalar, lib, design = built
    t, d, w = design.library, StepDesign.from_design(design), design.library_seed
    from modelgen.design.recovery import CONSERVATIVE, Method, RecoveryProblem
    problem = RecoveryProblem(design.model, design.config, Method(horizon=t.settings["horizon"]), CONSERVATIVE)
    x0 = problem.initial_state(*t.entries[5].source)   # 5 deg along 45 deg, outside the LQR's funnel
    sigma = design.config.estimator.imu_noise_rms
    bias, sigma_g = np.radians(0.1), np.radians(0.16)   # the paper's conditions' gyro: bias, white noise at 1 kHz
    assert d.gyro
    rng = np.random.default_rng(5)
    N = w.rest_ticks
    errors, bias_errors = [], []
    tol = 1e-5 if scalar == "float" else 1e-12
    for run in range(6):
        ref, est = ControllerStep(d), lib.new_estimator()
        for k in range(N + 200):
            m = measurement(d, x0, scalar)
            m[2] += sigma * rng.standard_normal()
            m[3] += bias + sigma_g * rng.standard_normal()
            m = lib.arr(m).astype(float)
            want, st_ref = ref.rest(m)
            got, st = lib.estimator_rest(est, m, 2)
            assert st == st_ref == S.SAFE_OUTPUT and np.array_equal(got, want), (k, hex(st))
        m = measurement(d, x0, scalar)
        m[3] += bias
        m = lib.arr(m).astype(float)
        want, st_ref = ref.step(m)
        got, st = lib.controller_step(est, m, 2)
        assert st == st_ref and st & S.ESTIMATOR_RESET and st & (S.LIBRARY_TRACKING | S.LIBRARY_NONE), hex(st)
        assert ref.rest_seeded and ref.kf_ticks == N + 200 + 1
        xc = lib.estimator_state(est, 6)
        assert np.max(np.abs(xc - ref.last_x)) <= tol, xc - ref.last_x
        errors.append(xc[2] - x0[2])
        bias_errors.append(ref.xhat[-1] - bias)
        for k in range(50):   # the seeded bias acts on the corrections that follow
            want, st_ref = ref.step(m)
            got, st = lib.controller_step(est, m, 2)
            xc = lib.estimator_state(est, 6)
            assert st == st_ref and np.max(np.abs(xc - ref.last_x)) <= 10 * tol, (k, xc - ref.last_x)
    assert np.max(np.abs(errors)) <= 4 * sigma / np.sqrt(N), np.degrees(errors)
    assert np.max(np.abs(bias_errors)) <= 4 * sigma_g / np.sqrt(N), np.degrees(bias_errors)
    # a rejected reading restarts the mean
    ref, est = ControllerStep(d), lib.new_estimator()
    for k in range(N + 5):
        m = lib.arr(measurement(d, x0, scalar)).astype(float)
        if k == 10:
            m[2] = np.nan
        want, st_ref = ref.rest(m)
        got, st = lib.estimator_rest(est, m, 2)
        assert st == st_ref, (k, hex(st), hex(st_ref))
    assert ref.rest_n == N + 5 - 11
    m = lib.arr(measurement(d, x0, scalar)).astype(float)
    want, st_ref = ref.step(m)
    got, st = lib.controller_step(est, m, 2)
    assert st == st_ref and st & S.ESTIMATOR_RESET and not st & (S.LIBRARY_TRACKING | S.LIBRARY_NONE), hex(st)
    assert not ref.rest_seeded and ref.kf_ticks == 1


def test_the_lqr_keeps_acting_in_its_band_once_inside_its_funnel(built):
    """[library] lqr_keep, the C step against its reference on a closed loop with exact readings
    of the paper's true plant (the design layer's plant 5 % heavier): released at rest from 2.4
    deg along 22.5 deg and 2.1 along 45 (V inside the LQR's funnel), the LQR's transient on the
    heavier body carries the estimate's V past the funnel's level into the band (measured 1.17
    and 1.05 of the level), and the step keeps the LQR (no entry, no LIBRARY_NONE) until the run
    converges; released from 3 deg along 45 (V above the level, in the band, never inside) it
    selects an entry as soon as the seed's wait ends. Statuses equal tick by tick. Planted: the
    band ignored in C (keep = the funnel's level), and the statuses part."""
    from modelgen.design.library import tick_step
    from modelgen.design.recovery import CONSERVATIVE, Method, RecoveryProblem

    scalar, lib, design = built
    t, d, cfg = design.library, StepDesign.from_design(design), design.config
    assert t.lqr_rho < d.lqr_keep == pytest.approx(cfg.library.lqr_keep * t.lqr_rho, rel=1e-6)
    method = Method(horizon=t.settings["horizon"])
    nominal = RecoveryProblem(design.model, cfg, method, CONSERVATIVE)
    from modelgen.studies.search import Conditions
    heavy = dataclasses.replace(cfg, parameters={**cfg.parameters, **Conditions().plant(cfg)}, library=None)
    step = tick_step(RecoveryProblem(design.model, heavy, method, CONSERVATIVE), cfg.dt)

    def run(x, ticks):
        ref, est, out = ControllerStep(d), lib.new_estimator(), []
        for k in range(ticks):
            m = measurement(d, x, scalar)
            want, st_ref = ref.step(m)
            _, st = lib.controller_step(est, m, 2)
            assert st == st_ref, (k, hex(st), hex(st_ref))
            out.append((st, t.V(ref.last_x)))
            x = np.array(step(x, want)).ravel()
        return out, x

    for r, direction in ((2.4, 22.5), (2.1, 45.0)):
        x0 = nominal.initial_state(r, direction)
        assert t.V(x0) < t.lqr_rho
        moved, x_end = run(x0, 3000)
        peak = max(v for _, v in moved)
        assert t.lqr_rho < peak < d.lqr_keep, (r, direction, peak / t.lqr_rho)   # through the band
        assert not any(st & (S.LIBRARY_TRACKING | S.LIBRARY_NONE) for st, _ in moved), (r, direction)
        assert t.V(x_end) <= t.level, (r, direction)   # the LQR caught it
    x_out = nominal.initial_state(3.0, 45.0)
    assert t.lqr_rho < t.V(x_out) < d.lqr_keep and t.select(x_out) != 0
    direct, _ = run(x_out, 20)
    first = next(k for k, (st, _) in enumerate(direct) if st & S.LIBRARY_TRACKING)
    assert first <= SEED_TEST_FROM + 3, first


def test_the_rest_seed_takes_the_gyros_bias_under_the_papers_conditions():
    """Through the flashed step under the paper's conditions (studies.search.Conditions: a gyro
    reading 0.1 deg/s of bias, the IMU's 0.0723 rad white error, +5 % mass), 256 runs from 3 deg
    along evenly spaced directions, released from rest as the simulator does, 6 s each: every
    run that stands converges (in 3 s 2 do not yet: the LQR's band holds them longer). Unseeded,
    the filter learns the bias over seconds; its pitch estimate meanwhile errs by 0.1-0.4 deg,
    which the LQR's weak hip-angle direction (the COM over the toe at any gamma - phi) turns into
    a 5-8 deg sway. Planted (the seed's bias 0): 21 of these 256 stand unconverged (17 in 3 s
    before the band)."""
    from modelgen.sim import SimSettings
    from modelgen.studies.basin import StudyOptions
    from modelgen.studies.search import Conditions, outcome_counts

    model = models.get("minitaur")
    opts = StudyOptions(settings=SimSettings(t_final=6.0))
    n = outcome_counts(model, recovery_config(), opts, 3.0, runs=256, cond=Conditions())
    assert n["not_converged"] == 0 and n["converged"] >= 250, n


def test_the_lqr_band_keeps_the_runs_from_2_deg_under_the_papers_conditions():
    """[library] lqr_keep through the flashed step under the paper's conditions, 256 runs from 2
    deg along evenly spaced directions (3 s, released from rest): none falls. Without the band
    (lqr_keep = 1), measured, 7 of 256 fall, each right after an entry picked where the LQR's
    own transient carried the estimate just past its funnel's level (README)."""
    from modelgen.sim import SimSettings
    from modelgen.studies.basin import StudyOptions
    from modelgen.studies.search import Conditions, outcome_counts

    opts = StudyOptions(settings=SimSettings(t_final=3.0))
    n = outcome_counts(models.get("minitaur"), recovery_config(), opts, 2.0, runs=256, cond=Conditions())
    assert n["fell"] == 0 and n["converged"] >= 254, n


def test_the_shipped_library_meets_the_ideal_strict_target(monkeypatch):
    """Issue 24's target with ideal sensors and strict contact, 5 deg in the worst direction,
    through the flashed step (studies.basin.radii: 16 directions, 0.1 deg, 3 s runs as the
    example's t_final; a slip at mu = 0.8 or a liftoff fails): the shipped design holds at least
    that (measured 6.94; 6.44 before the plans' 60 deg pitch bound), released from rest (the rest
    seed) and without a rest (warm-up 0: a single reading seeds, and the seed's test ends the
    wait). Power: without a rest and with the fixed wait (the seed's test never ending it early)
    it holds less (measured 4.25; 4.12 with stop 41's library, 4.31 before the LQR's band)."""
    from modelgen.design import controller
    from modelgen.design.library_table import seed_wait
    from modelgen.sim import SimSettings
    from modelgen.studies.basin import StudyOptions, radii

    model = models.get("minitaur")
    opts = StudyOptions(settings=SimSettings(t_final=3.0, strict_contact=True))
    at_rest = radii(model, recovery_config(), opts)   # the float step the example flashes
    opts = StudyOptions(settings=SimSettings(t_final=3.0, strict_contact=True, warmup=0.0))
    shipped = radii(model, recovery_config(), opts)
    monkeypatch.setattr(controller, "seed_wait", lambda kf, t: dataclasses.replace(seed_wait(kf, t),
                                                                                   quiet_ticks=seed_wait(kf, t).ticks))
    fixed = radii(model, recovery_config(), opts)
    print(f"worst direction: {at_rest.radius_min:.2f} deg from rest; without a rest {shipped.radius_min:.2f} with the "
          f"seed's test, {fixed.radius_min:.2f} with the fixed wait")
    assert at_rest.radius_min >= 5.0 and shipped.radius_min >= 5.0 > fixed.radius_min, \
        (at_rest.radius_min, shipped.radius_min, fixed.radius_min)


def test_the_library_is_refused_for_another_design():
    """The file carries the fingerprint of the design it was made for: a build with another body
    mass, or other plan settings, refuses it in one line naming the file and the command that
    makes it again; a malformed file is refused too."""
    text = read_text(RECOVERY)
    for edit in (("m = 5.0 ", "m = 5.1 "), ("radii = [3.0, 5.0, 6.0]", "radii = [3.0, 5.5, 6.0]")):
        assert edit[0] in text
        cfg = recovery_config(text=text.replace(*edit))
        with pytest.raises(InputError, match=r"minitaur_recovery\.library\.json: made for another design .* "
                                             r"modelgen library .*minitaur_recovery\.toml"):
            design_controller(models.get("minitaur"), cfg)


def test_a_malformed_library_is_refused(tmp_path):
    doc = json.loads((ROOT / "examples" / "minitaur_recovery.library.json").read_text())
    cfg_path = tmp_path / "minitaur_recovery.toml"
    cfg_path.write_text(read_text(RECOVERY))
    model = models.get("minitaur")
    for what, change in (("a number that is not finite", lambda d: d["entries"][3]["K"].__setitem__(7, float("nan"))),
                         ("cannot reshape", lambda d: d["entries"][0]["x"].pop()),
                         ("format must be", lambda d: d.__setitem__("format", "other/1"))):
        bad = json.loads(json.dumps(doc))
        change(bad)
        (tmp_path / "minitaur_recovery.library.json").write_text(json.dumps(bad))
        cfg = load(model, cfg_path.read_text(), str(cfg_path))
        with pytest.raises(InputError, match=what):
            design_controller(model, cfg)


@pytest.mark.parametrize("direction", [0.0, 45.0, 90.0, 225.0])
def test_the_flashed_step_recovers_where_the_lqr_falls(direction):
    """The simulator running the header's controller_step (ideal sensors, strict contact: a slip
    at mu = 0.8 or a liftoff fails the run), from 4 deg along the direction: the same design
    without the library ([contact] only) fails, with it the run converges."""
    from modelgen.sim import SimSettings, program, simulate
    from modelgen.symbolic.linearization import equilibrium_values

    model = models.get("minitaur")
    contact = load(model, read_text(ROOT / "examples" / "minitaur_contact.toml"), "minitaur_contact.toml")
    outcome = {}
    for name, cfg in (("contact", contact), ("library", recovery_config())):
        prog = program(model, cfg, settings=SimSettings(t_final=3.0, strict_contact=True))
        x0 = np.array(equilibrium_values(model, cfg.parameters)[0], float)
        x0[1] += np.radians(4.0 * np.cos(np.radians(direction)))
        x0[2] += np.radians(4.0 * np.sin(np.radians(direction)))
        outcome[name] = simulate(prog, x0, 0).outcome
    assert outcome["library"] == "converged" and outcome["contact"] != "converged", outcome


def test_the_library_fits_the_target(tmp_path):
    """Section 2 on the emulated STM32F303VC (examples/firmware, the build's float header): the
    self-test passes at boot; the library's tables (the ELF's minitaur_library_* symbols) take at
    most 128 kB and the whole image at most 256 kB of flash, its RAM at most 40 kB; and over a
    sweep of errors that makes the step select, track, find no funnel and limit the contact
    (held at rest 14 deg along 45 deg for the rest seed, released there: seeded from the rest's
    mean and selecting at once; then 16 directions x 2, 4, 6 deg, each reached by a jump), no tick
    uses more than half of its 72,000 cycles (the estimator and the board's glue included)."""
    import subprocess

    from modelgen.codegen.emulator import Firmware
    from modelgen.codegen.firmware import build_example_firmware, toolchain_missing
    from modelgen.symbolic.kinematics import FiveBarLeg

    missing = toolchain_missing()
    if missing:
        pytest.fail(missing + " (tools/apt-packages.txt lists them)")
    model, cfg = models.get("minitaur"), recovery_config()
    files, _ = build_outputs(model, cfg)
    (tmp_path / "gen").mkdir()
    (tmp_path / "gen" / "minitaur.h").write_text(files["minitaur.h"])
    elf = build_example_firmware(tmp_path / "gen", tmp_path / "build")
    text, data, bss = (int(v) for v in subprocess.run(["arm-none-eabi-size", str(elf)], capture_output=True, text=True,
                                                       check=True).stdout.splitlines()[1].split()[:3])
    nm = subprocess.run(["arm-none-eabi-nm", "-S", str(elf)], capture_output=True, text=True, check=True).stdout
    tables = sum(int(p[1], 16) for p in (line.split() for line in nm.splitlines())
                 if len(p) == 4 and p[3].startswith("minitaur_library_"))
    des = design_controller(model, cfg)
    t = des.library
    assert tables >= 4 * t.floats, (tables, t.floats)   # the tables are in the image, once
    assert tables <= 128 * 1024 and text + data <= 256 * 1024 and data + bss <= 40 * 1024, (tables, text, data, bss)
    fw = Firmware(elf)
    assert fw.boot()["self_test"] == 0
    leg, enc, x_eq = FiveBarLeg(cfg.parameters["L1"], cfg.parameters["L2"]), cfg.encoder, t.x_ss

    def counts(l, g, phi):
        th = np.ravel(leg.inverse_numeric(l, g, phi))
        return [[(enc.zero_count[2 * j + i] + int(round(enc.direction[2 * j + i] * (th[i] - enc.zero_angle[2 * j + i])
                                                        * enc.counts_per_rev / (2 * np.pi)))) % enc.counts_per_rev
                 for i in range(2)] for j in range(cfg.legs)]

    worst, seen = 0, 0
    # first 14 deg along 45 deg, held: outside every funnel (LIBRARY_NONE). The readings are exact,
    # so the seed's test ends the wait within a few ticks, and the sweep's first selection then
    # tracks an entry for longer than the sweep lasts
    sweep = [(45.0, 14.0, 6)] + [(d, r, 3) for d in np.arange(0.0, 360.0, 22.5) for r in (2.0, 4.0, 6.0)]
    # held at the sweep's first pose for the rest seed's readings (board_robot_at_rest), then released
    g, p = np.radians(14.0 * np.cos(np.radians(45.0))), x_eq[2] + np.radians(14.0 * np.sin(np.radians(45.0)))
    for _ in range(des.library_seed.rest_ticks):
        tick = fw.tick(counts(x_eq[0], g, p), float(p), at_rest=True)
        assert tick["status"] == S.SAFE_OUTPUT and not np.any(tick["torque"]), tick
        worst = max(worst, tick["cycles"])
    rest_worst = worst
    # the release: seeded from the rest's mean, so the step may select at once (14 deg is in no funnel)
    release = fw.tick(counts(x_eq[0], g, p), float(p))
    assert release["status"] & S.ESTIMATOR_RESET and release["status"] & S.LIBRARY_NONE, hex(release["status"])
    worst, seen = max(worst, release["cycles"]), seen | release["status"]
    for d, r, ticks in sweep:
        g, p = np.radians(r * np.cos(np.radians(d))), x_eq[2] + np.radians(r * np.sin(np.radians(d)))
        for _ in range(ticks):
            tick = fw.tick(counts(x_eq[0], g, p), float(p))
            worst, seen = max(worst, tick["cycles"]), seen | tick["status"]
    print(f"tables {tables} B, image {text + data} B flash, {data + bss} B RAM; worst tick {worst} cycles "
          f"(at rest {rest_worst})")
    assert seen & S.LIBRARY_TRACKING and seen & S.LIBRARY_NONE and seen & S.CONTACT_LIMITED, hex(seen)
    assert worst <= 36_000, worst


@pytest.mark.slow
def test_modelgen_library_makes_the_shipped_file_again(tmp_path):
    """`modelgen library` on the example's settings restricted to two directions, on 2 workers:
    the file it writes is accepted by a build, and its entries are the shipped file's for those
    directions (IPOPT's and numpy's last bits may differ by host: the plans to 1e-4 of their
    scale, the funnel levels to 2 %, the LQR's funnel the same level)."""
    from cli_runner import run_cli

    text = read_text(RECOVERY).replace("directions = [0.0, 22.5, 45.0, 67.5, 90.0, 112.5, 135.0, 157.5]",
                                      "directions = [0.0, 45.0]")
    assert "directions = [0.0, 45.0]" in text
    cfg_path = tmp_path / "minitaur_recovery.toml"
    cfg_path.write_text(text)
    r = run_cli("library", cfg_path, "--workers", "2")
    assert r.returncode == 0, r.stderr
    made = design_controller(models.get("minitaur"), load(models.get("minitaur"), text, str(cfg_path))).library
    shipped = design_controller(models.get("minitaur"), recovery_config()).library
    assert made.lqr_rho == pytest.approx(shipped.lqr_rho, rel=1e-6)
    by = {e.source: e for e in shipped.entries}
    assert [e.source for e in made.entries] == [(r, d) for d in (0.0, 45.0) for r in (3.0, 5.0, 6.0)]
    for e in made.entries:
        s = by[e.source]
        for a, b in ((e.x, s.x), (e.K, s.K), (e.tau, s.tau)):
            assert np.max(np.abs(a - b)) <= 1e-4 * np.max(np.abs(b)), e.source
        assert e.rho == pytest.approx(s.rho, rel=0.02), e.source


def test_the_nonlinear_predictor_is_one_rk4_tick_of_the_dynamics():
    """The reference's predictor while tracking (the header's, to the agreement tests' bounds):
    one RK4 tick of the model's forward dynamics, against scipy's DOP853 (rtol 1e-12) over the
    same tick, at states along every entry's nominal, with its torques as (F, tau): within 1e-9
    of the state's scale (RK4's local error at 1 ms: measured at most 6.6e-11)."""
    from scipy.integrate import solve_ivp

    from modelgen.codegen.reference import motor_map, rk4_tick

    design = design_controller(models.get("minitaur"), recovery_config("double"))
    d, t = StepDesign.from_design(design), design.library
    worst = 0.0
    for e in range(len(t.entries)):
        for k in (0, 137, 611, 1201):
            x, _, tau = t.nominal(e, k)
            u = np.linalg.solve(motor_map(d, x[0]), tau)
            want = solve_ivp(lambda _, y: d.forward(y, u), (0, design.config.dt), x, method="DOP853", rtol=1e-12,
                             atol=1e-14).y[:, -1]
            worst = max(worst, float(np.max(np.abs(rk4_tick(d.forward, x, u, design.config.dt) - want))) / np.max(np.abs(x)))
    print(f"RK4 tick against DOP853: worst {worst:.2e} of the state's scale")
    assert worst <= 1e-9, worst


def test_the_library_options_are_refused_where_they_cannot_act():
    """One line each: the nonlinear predictor without a library (it acts while an entry is
    tracked), and a Kalman filter whose steady error alone would keep the library acting on noise."""
    text = read_text(RECOVERY)
    no_library = text[:text.index("\n[library]")] + "\n"
    with pytest.raises(InputError, match=r"'estimator.predict' = 'nonlinear' acts while a trajectory library .* needs \[library\]"):
        recovery_config(text=no_library)
    noisy = text.replace("process_noise = [1.0, 1.0, 1.0]", "process_noise = [2.7937, 2.7937, 2.7937]")
    assert noisy != text
    with pytest.raises(InputError, match="the library would act on noise"):
        design_controller(models.get("minitaur"), recovery_config(text=noisy))


def test_library_settings_a_user_can_get_wrong_are_refused():
    """One line each, before anything is planned or written: a file name with a control
    character, a plan mass factor out of range or for a model without m, an LQR band below the
    funnel's level or absurdly wide, and a horizon that is not a whole number of knots (was an
    internal error)."""
    from modelgen.config.tables import read_library
    from modelgen.config.types import Contact
    from modelgen.design.library import make_library

    text = read_text(RECOVERY)
    with pytest.raises(InputError, match="'library.file' must name the library file in printable characters"):
        recovery_config(text=text.replace('file = "minitaur_recovery.library.json"', 'file = "a\\nb.json"'))
    with pytest.raises(InputError, match=r"'library.plan_mass_factor' must be in \[0.5, 2\], got 5"):
        recovery_config(text=text.replace("plan_mass_factor = 1.05", "plan_mass_factor = 5.0"))
    for bad in ("0.5", "1000.0"):   # the band is a multiple of the funnel's level, at least the level
        with pytest.raises(InputError, match=r"'library.lqr_keep' must be in \[1, 100\] \(a multiple of the "
                                             rf"LQR's funnel level\), got {float(bad):g}"):
            recovery_config(text=text.replace("lqr_keep = 1.5", f"lqr_keep = {bad}"))
    for bad in ("0.0", "95.0"):
        with pytest.raises(InputError, match=rf"'library.plan_max_pitch' must be in \(0, 90\] deg \(\|phi - 90 deg\|\), "
                                             rf"got {float(bad):g}"):
            recovery_config(text=text.replace("plan_max_pitch = 60.0", f"plan_max_pitch = {bad}"))
    with pytest.raises(InputError, match="'library.plan_mass_factor' scales the parameter 'm'; model acrobot has none"):
        read_library({"file": "x.json", "plan_mass_factor": 1.05}, models.get("acrobot"), 3.5, Contact(0.8, 0.1, 5.0),
                     "cfg.toml")
    cfg = recovery_config(text=text.replace("knot_ticks = 25 ", "knot_ticks = 7 "))
    design = design_controller(models.get("minitaur"), dataclasses.replace(cfg, library=None))
    with pytest.raises(InputError, match="'library.horizon' = 1.5 s is not a whole number of 'library.knot_ticks' = 7"):
        make_library(models.get("minitaur"), cfg, design, cfg.library.settings)


def test_the_plans_can_be_made_for_a_heavier_body():
    """[library] plan_mass_factor: the plans' problem has the body's mass m x the factor and
    nothing else changed; the factor is part of what the library was made for (absent from the
    settings at 1, so that a file made before the key keeps its fingerprint)."""
    from modelgen.design.library import plan_problem
    from modelgen.design.library_table import fingerprint

    model, text = models.get("minitaur"), read_text(RECOVERY)
    heavy = recovery_config()   # the shipped example plans for m x 1.05
    nominal = recovery_config(text=text.replace("\nplan_mass_factor = 1.05", "\n"))
    assert "plan_mass_factor" not in nominal.library.settings and heavy.library.settings["plan_mass_factor"] == 1.05
    method = Method(horizon=nominal.library.settings["horizon"])
    a, b = plan_problem(model, nominal, nominal.library.settings, method), plan_problem(model, heavy, heavy.library.settings, method)
    assert b.cfg.parameters == {**a.cfg.parameters, "m": 1.05 * nominal.parameters["m"]} != a.cfg.parameters
    assert a.cfg.parameters == nominal.parameters and a.admissible == b.admissible
    assert a.cfg.motor_torque_limit == b.cfg.motor_torque_limit == nominal.library.settings["plan_torque_limit"]
    # the heavier body needs more leg force at the same upright state: the plans' models differ
    x = a.initial_state(3.0, 45.0)
    assert not np.allclose(a.lqr_torques(x), b.lqr_torques(x))
    d = design_controller(model, dataclasses.replace(nominal, library=None))
    assert fingerprint(d, nominal.library.settings) != fingerprint(d, heavy.library.settings)


@pytest.mark.slow
def test_the_plans_pitch_bound_is_the_settings_and_what_lets_the_far_plans_exist():
    """[library] plan_max_pitch: the plans' problem is the conservative one with that pitch bound
    (|phi - 90 deg|) and nothing else changed; absent, the conservative set's 45 deg (and absent
    from the settings, so that a file made before the key keeps its fingerprint). The shipped
    example's far plan, 6 deg along 45 deg with its headroom, exists only with the wider bound:
    the conservative set's headroom limit there is 5.81 deg (its farthest start, 1.5 s, 20 ms; README),
    and the plan made pitches the body past 45 deg and within 60 (measured 56.3)."""
    from modelgen.design.library import plan_problem
    from modelgen.design.library_table import fingerprint
    from modelgen.design.recovery import CONSERVATIVE

    model, text = models.get("minitaur"), read_text(RECOVERY)
    wide = recovery_config()
    narrow = recovery_config(text=text.replace("\nplan_max_pitch = 60.0", "\n"))
    assert "plan_max_pitch" not in narrow.library.settings and wide.library.settings["plan_max_pitch"] == 60.0
    method = Method(horizon=wide.library.settings["horizon"])
    a, b = plan_problem(model, narrow, narrow.library.settings, method), plan_problem(model, wide, wide.library.settings, method)
    assert a.admissible.max_pitch_deg == CONSERVATIVE.max_pitch_deg == 45.0 and b.admissible.max_pitch_deg == 60.0
    assert dataclasses.replace(b.admissible, max_pitch_deg=45.0) == a.admissible
    assert a.cfg.parameters == b.cfg.parameters and a.cfg.motor_torque_limit == b.cfg.motor_torque_limit
    x0 = a.initial_state(6.0, 45.0)
    far = b.solve(x0, kinds=("straight", "lqr"))
    assert far.feasible, far.attempts
    pitch = np.degrees(np.max(np.abs(far.x[:, b.index[2]] - np.pi / 2)))
    print(f"the 6 deg plan along 45 deg pitches the body {pitch:.1f} deg")
    assert 45.0 < pitch <= 60.0 + 1e-6, pitch
    assert not a.solve(x0, kinds=("straight", "lqr")).feasible
    d = design_controller(model, dataclasses.replace(narrow, library=None))
    assert fingerprint(d, narrow.library.settings) != fingerprint(d, wide.library.settings)


def test_the_resource_report_is_made_for_the_library():
    """`modelgen build --report` on the example (was an internal error once its tables passed
    128 kB): the per-call analysis image holds the self-test in its own object, so the header's
    tables twice, more than the part's 256 kB (so it is linked for ANALYSIS_FLASH_SIZE); the
    example firmware holds them once and fits the part, its 1,000 gentle ticks under half the tick."""
    from modelgen.codegen.emulator import ANALYSIS_FLASH_SIZE, FLASH_SIZE
    from modelgen.codegen.firmware import resource_report

    model, cfg = models.get("minitaur"), recovery_config()
    files, _ = build_outputs(model, cfg)
    r = resource_report(model, cfg, files["minitaur.h"])
    tables = 4 * design_controller(model, cfg).library.floats
    assert FLASH_SIZE < r["image_bytes"]["text"] <= ANALYSIS_FLASH_SIZE and r["image_bytes"]["text"] > 2 * tables
    tick = r["firmware_tick"]
    assert tables < tick["image_bytes"]["text"] + tick["image_bytes"]["data"] <= FLASH_SIZE
    assert tick["utilisation_max"] <= 0.5 and r["cycles_per_call"]["controller_step"] > 0, tick
