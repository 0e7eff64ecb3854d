"""The controller step's fault contract on the host, in float and double, for every shipped
model: no non-finite value reaches the output, every rejection says why, the hold and the safe
output behave as the header states, and the estimator recovers. The numeric comparison with
the Python reference (modelgen.codegen.reference) uses mostly unclamped ticks plus a saturated set."""
import ctypes

import numpy as np
import pytest
from c_harness import CLib, compile_library
from test_c_header import STEP_CASES, functions_of, load_case

from modelgen.build import build_outputs
from modelgen.codegen.reference import ControllerStep, S, StepDesign, motor_map
from modelgen.design.controller import design_controller

# Controller-step agreement with the double reference, relative to step_scale (output_scale plus
# the estimator's condition). At most 10x the largest error measured over >= 10^4 ticks
# (test_step_bound_is_measured). Measured (max over models): float 5.3e-8 (minitaur_robust, the
# Kalman filter's recursion; rates by differences 2.2e-8), double 9.6e-17 (minitaur_robust; on
# the saturated set of the agreement test 1.8e-16, hence 3e-16). The gyro kind on its own:
# its complementary-filtered pitch, rounded each tick, is differenced (float 2.1e-7).
STEP_BOUND = {"float": 1e-7, "double": 3e-16}
GYRO_STEP_BOUND = {"float": 1e-6, "double": 3e-16}


def bound(d, scalar):
    return (GYRO_STEP_BOUND if d.estimator == "gyro" else STEP_BOUND)[scalar]
N_SEQUENCES, N_TICKS = 500, 20


def _build(name, scalar, tmp_path, edit=None):
    model, config = load_case(name, scalar)
    if edit is not None:
        from modelgen.config import load
        config = load(model, edit(config.text), config.source).with_scalar(scalar)
    files, report = build_outputs(model, config)
    header = tmp_path / f"{config.prefix}.h"
    header.write_text(files[f"{config.prefix}.h"])
    lib = CLib(compile_library(header, config.prefix, functions_of(model, config), tmp_path), scalar)
    design = StepDesign.from_design(design_controller(model, config))
    return model, config, report, lib, design


@pytest.fixture(scope="module", params=[(n, s) for n in STEP_CASES for s in ("float", "double")],
                ids=lambda p: f"{p[0]}-{p[1]}")
def case(request, tmp_path_factory):
    return _build(*request.param, tmp_path_factory.mktemp("fault"))


def measurement(design, x, scalar):
    """The step's measured inputs at state x: motor angles and pitch (and the gyro's rate, phi'),
    or the coordinates."""
    n = design.n
    if design.leg is not None:
        th = np.ravel(design.leg.inverse_numeric(x[0], x[1], x[2]))
        m = np.array([th[0], th[1], *x[2:n], *([x[n + 2]] if design.gyro else [])])
    else:
        m = np.array(x[:n], float)
    return m.astype(np.float32).astype(float) if scalar == "float" else m


def step_scale(design, ref):
    """Size of the summed terms behind the command (output_scale) plus the condition of the
    estimator: for rates by differences |K_v| rate |q| (each difference of two rounded angles
    is amplified by rate); for the Kalman filter |K| |L| |y|, y the absolute terms whose
    differences from upright the corrector weighs."""
    x = ref.last_x
    if x is None:
        return 0.0
    n = design.n
    s_u = np.abs(design.u_eq) + np.abs(design.K) @ (np.abs(x) + np.abs(design.x_eq))
    if design.kf is None:
        s_u = s_u + np.abs(design.K[:, n:]) @ (design.rate * np.abs(x[:n]))
    else:
        e = np.abs(design.x_eq)
        y = np.array([abs(x[0]) + e[0], abs(x[1]) + abs(x[2]) + abs(design.x_eq[1] - design.x_eq[2]), abs(x[2]) + e[2],
                      abs(x[n + 2])])
        s_u = s_u + np.abs(design.K) @ (np.abs(design.kf.L[: 2 * n]) @ y)
    if design.leg is not None:
        s_u = np.abs(motor_map(design, x[0])) @ s_u
    return float(np.max(s_u))


def step_states(d, rng, n_samples, factor):
    """unclamped_states for the whole step: the input limits and, for a leg, the motor limits
    (motor torques M(l) (u_eq - K dx) at the equilibrium leg length)."""
    A, room = d.K, np.minimum(d.u_max - d.u_eq, d.u_eq - d.u_min)
    if d.leg is not None:
        M = motor_map(d, d.x_eq[0])
        A = np.vstack([A, M @ d.K])
        room = np.r_[room, d.motor_limit - np.abs(M @ d.u_eq)]
    D = rng.normal(0, 1, (n_samples, len(d.x_eq)))
    r_lim = np.min(room / (np.abs(D @ A.T) + 1e-300), axis=1)
    X = d.x_eq + D * (rng.uniform(*factor, n_samples) * r_lim)[:, None]
    if d.leg is not None:  # keep the leg inside its reach (the saturated set goes far)
        L1, L2 = d.leg._values()
        X[:, 0] = np.clip(X[:, 0], L2 - L1 + 0.01, L1 + L2 - 0.01)
    return X


def rel_err(got, want, d, ref):
    """|got - want| relative to step_scale; a safe-output tick (scale 0) must match exactly."""
    scale = step_scale(d, ref)
    if scale == 0.0:
        assert np.array_equal(got, want)
        return 0.0
    return float(np.max(np.abs(got - want)) / scale)


def run(lib, design, ms, est=None):
    est = lib.new_estimator() if est is None else est
    n_out = len(design.safe_output)
    return [lib.controller_step(est, m, n_out) for m in ms], est


def nominal(design, scalar, ticks=12):
    """A resting measurement near upright whose command is unclamped."""
    x = design.x_eq.copy()
    x[: design.n] += 1e-4
    return [measurement(design, x, scalar)] * ticks


def big(scalar):
    return float(np.finfo(np.float32 if scalar == "float" else np.float64).max)


def tiny(scalar):
    return float(np.finfo(np.float32 if scalar == "float" else np.float64).smallest_subnormal)


@pytest.mark.slow
def test_step_agrees_with_reference_unclamped_and_saturated(case):
    model, config, report, lib, d = case
    scalar = config.scalar
    rng = np.random.default_rng(5)
    for factor, want_unclamped in (((0.0, 1.0), 0.8), ((2.0, 10.0), None)):
        X0 = step_states(d, rng, 60, factor)
        unclamped = total = 0
        for x0 in X0:
            v0 = x0[d.n:] - d.x_eq[d.n:]
            ref, est = ControllerStep(d), lib.new_estimator()
            for k in range(N_TICKS):
                q = x0[: d.n] + v0 * k / config.rate_hz
                m = measurement(d, np.r_[q, v0], scalar)
                want, st_ref = ref.step(m)
                got, st = lib.controller_step(est, m, len(d.safe_output))
                assert np.all(np.isfinite(got))
                assert rel_err(got, want, d, ref) <= bound(d, scalar), (k, got, want)
                borderline = np.min(np.abs(np.abs(want) - d.motor_limit)) < 1e-3 if d.leg else False
                assert st == st_ref or borderline, (k, st, st_ref)
                total += 1
                unclamped += not (st_ref & S.SATURATED)
        if want_unclamped is not None:
            assert unclamped / total >= want_unclamped, unclamped / total
        else:
            assert unclamped / total < 0.2  # the saturated set is mostly saturated


@pytest.mark.slow
def test_step_bound_is_measured(tmp_path):
    """STEP_BOUND holds over 10^4 unclamped ticks of each model and is at most 10x the largest
    error measured."""
    for scalar in ("float", "double"):
        worst = {False: 0.0, True: 0.0}
        for name in STEP_CASES:
            (tmp_path / f"{name}_{scalar}").mkdir()
            _, config, report, lib, d = _build(name, scalar, tmp_path / f"{name}_{scalar}")
            rng = np.random.default_rng(9)
            w = 0.0
            for x0 in step_states(d, rng, N_SEQUENCES, (0.0, 1.0)):
                v0 = x0[d.n:] - d.x_eq[d.n:]
                ref, est = ControllerStep(d), lib.new_estimator()
                for k in range(N_TICKS):
                    m = measurement(d, np.r_[x0[: d.n] + v0 * k / config.rate_hz, v0], scalar)
                    want, _ = ref.step(m)
                    got, _ = lib.controller_step(est, m, len(d.safe_output))
                    w = max(w, rel_err(got, want, d, ref))
            print(f"{name} {scalar}: controller_step max error {w:.3g} over {N_SEQUENCES * N_TICKS} ticks")
            worst[d.estimator == "gyro"] = max(worst[d.estimator == "gyro"], w)
        assert worst[False] <= bound(d, scalar) <= 10 * worst[False], (scalar, worst)
        assert worst[True] <= GYRO_STEP_BOUND[scalar] <= 10 * max(worst[True], worst[False]), (scalar, worst)


@pytest.mark.parametrize("bad", ["nan", "inf", "-inf"])
def test_nonfinite_held_then_safe_then_reseeded(case, bad):
    model, config, report, lib, d = case
    scalar = config.scalar
    good = nominal(d, scalar)
    for i in range(len(good[0])):  # each measured input, the gyro's too
        est = lib.new_estimator()
        (ok_out, ok_st), = run(lib, d, good[:1], est)[0]
        assert ok_st == S.ESTIMATOR_RESET
        m = good[0].copy()
        m[i] = float(bad)
        outs, _ = run(lib, d, [m] * (d.hold_ticks + 2), est)
        ref = ControllerStep(d)
        ref.step(good[0])
        for k, (out, st) in enumerate(outs):
            assert np.all(np.isfinite(out))
            want, st_ref = ref.step(m)
            if k < d.hold_ticks and d.kf is not None:  # held: the filter's prediction
                assert st == st_ref == S.INPUT_NONFINITE and rel_err(out, want, d, ref) <= bound(d, scalar), (k, st)
                assert not np.array_equal(out, ok_out)  # the prediction moves on
            elif k < d.hold_ticks:  # held: the command of the last good state
                assert st == S.INPUT_NONFINITE and np.array_equal(out, ok_out), (k, st, out, ok_out)
            else:
                assert st == S.INPUT_NONFINITE | S.SAFE_OUTPUT and np.array_equal(out, d.safe_output), (k, st)
        (out, st), = run(lib, d, good[:1], est)[0]
        assert st == S.ESTIMATOR_RESET and np.array_equal(out, ok_out)  # re-seeded: as on the first tick


@pytest.mark.parametrize("which", ["max", "-max", "subnormal"])
def test_extreme_finite_values(case, which):
    """+-FLT_MAX / DBL_MAX and subnormals: finite output; a huge jump is a glitch (gate on)."""
    model, config, report, lib, d = case
    scalar = config.scalar
    good = nominal(d, scalar)
    value = {"max": big(scalar), "-max": -big(scalar), "subnormal": tiny(scalar)}[which]
    for i in range(len(good[0])):
        m = good[0].copy()
        m[i] = value
        outs, _ = run(lib, d, good[:3] + [m] + good[:3])
        for out, st in outs:
            assert np.all(np.isfinite(out)) and np.all(np.abs(out) <= np.max(np.abs(np.r_[d.u_min, d.u_max])) + 1e-9)
        st = outs[3][1]
        glitch = abs(value - good[0][i]) > d.max_step[i] if i < d.n else abs(value) > d.gyro_max
        if glitch:
            assert st & (S.GLITCH_REJECTED | S.OUT_OF_REACH | S.IMPLAUSIBLE) and not st & S.SAFE_OUTPUT, st
            assert outs[4][1] & S.SAFE_OUTPUT == 0 and outs[4][1] & S.GLITCH_REJECTED == 0  # recovered next tick
        else:
            assert st & ~(S.SATURATED | S.SLEW_LIMITED) == 0, st


def test_without_gate_huge_values_still_give_finite_output(tmp_path):
    """With the rate gate off: on the stance model the plausibility window still rejects
    -FLT_MAX as a pitch (IMPLAUSIBLE, held, never seeding the estimator); on a model without a
    window (acrobot) it passes, the rate estimate overflows and the step commands the safe
    output (NUMERIC_FAULT) instead of inf."""
    drop_gate = lambda text: text.replace("max_rate = [167.7, 167.7, 34.9]", "")
    _, config, _, lib, d = _build("minitaur", "float", tmp_path, drop_gate)
    assert d.max_step is None and d.window is not None
    good = nominal(d, "float")
    m = good[0].copy()
    m[2] = -big("float")
    outs, _ = run(lib, d, good[:2] + [m] + good[:2])
    assert all(np.all(np.isfinite(o)) for o, _ in outs)
    assert outs[2][1] & S.IMPLAUSIBLE and not outs[2][1] & S.SAFE_OUTPUT
    assert outs[3][1] == S.OK and np.array_equal(outs[3][0], outs[1][0])  # held through it, back as before
    drop = lambda text: text.replace("max_rate = [50.0, 50.0]", "")
    _, config, _, lib, d = _build("acrobot", "float", tmp_path, drop)
    assert d.max_step is None and d.window is None
    good = nominal(d, "float")
    m = good[0].copy()
    m[1] = -big("float")
    outs, _ = run(lib, d, good[:2] + [m] + good[:2])
    assert all(np.all(np.isfinite(o)) for o, _ in outs)
    assert outs[2][1] & S.NUMERIC_FAULT and outs[2][1] & S.SAFE_OUTPUT
    assert np.array_equal(outs[2][0], d.safe_output) and outs[3][1] == S.ESTIMATOR_RESET


@pytest.mark.parametrize("value", [100.0, 1e30, -7.0])
@pytest.mark.parametrize("which", [0, 1, 2])
def test_absurd_finite_reading_never_seeds_the_estimator(tmp_path_factory, which, value):
    """A finite but absurd reading (a pitch of 100 rad or 1e30, a motor angle half a turn off),
    first tick or later: IMPLAUSIBLE, never ESTIMATOR_RESET on it; the first plausible sample
    after it seeds the estimator exactly as a fresh one does."""
    key = ("minitaur", "float")
    if key not in _ABSURD:
        _ABSURD[key] = _build(*key, tmp_path_factory.mktemp("absurd"))
    _, config, _, lib, d = _ABSURD[key]
    good = nominal(d, "float")
    bad = good[0].copy()
    bad[which] = value
    assert not (d.window[0][which] <= value <= d.window[1][which])
    outs, _ = run(lib, d, [bad, good[0]])  # before any good sample
    assert outs[0][1] & S.IMPLAUSIBLE and outs[0][1] & S.SAFE_OUTPUT and not outs[0][1] & S.ESTIMATOR_RESET
    fresh, _ = run(lib, d, [good[0]])
    assert outs[1][1] == fresh[0][1] == S.ESTIMATOR_RESET and np.array_equal(outs[1][0], fresh[0][0])
    outs, _ = run(lib, d, good[:3] + [bad] + good[:3])  # later: held, not absorbed
    ref = ControllerStep(d)
    for m, (out, st) in zip(good[:3] + [bad] + good[:3], outs):
        want, st_ref = ref.step(m)
        assert st == st_ref and np.max(np.abs(out - want)) <= bound(d, "float") * max(step_scale(d, ref), 1.0)
    assert outs[3][1] & S.IMPLAUSIBLE and not outs[3][1] & (S.SAFE_OUTPUT | S.ESTIMATOR_RESET)


_ABSURD = {}


def test_first_tick_zero_initialised_equals_reset(case):
    model, config, report, lib, d = case
    zeroed = ctypes.create_string_buffer(len(lib.new_estimator().raw))  # {0}
    m = nominal(d, config.scalar)[0]
    a = lib.controller_step(zeroed, m, len(d.safe_output))
    b = lib.controller_step(lib.new_estimator(), m, len(d.safe_output))
    assert a[1] == b[1] == S.ESTIMATOR_RESET and np.array_equal(a[0], b[0])
    ref = ControllerStep(d)
    want, _ = ref.step(m)
    assert np.max(np.abs(a[0] - want)) <= bound(d, config.scalar) * step_scale(d, ref)


def _leg_case(tmp_path, scalar="float", edit=None):
    return _build("minitaur", scalar, tmp_path, edit)


def test_out_of_reach_is_held_then_safe(tmp_path):
    _, config, _, lib, d = _leg_case(tmp_path)
    good = nominal(d, "float")
    bad = good[0].copy()
    bad[1] = bad[0]  # (theta2 - theta1)/2 = 0: folded, inside the plausibility window
    outs, _ = run(lib, d, good[:2] + [bad] * (d.hold_ticks + 1) + good[:1])
    for k, (out, st) in enumerate(outs[2:-1]):
        assert st & S.OUT_OF_REACH and np.all(np.isfinite(out))
        assert bool(st & S.SAFE_OUTPUT) == (k == d.hold_ticks)
    assert outs[-1][1] == S.ESTIMATOR_RESET
    # the case that poisoned the old estimator: 20 ticks out of reach, then a 0.02 rad move
    moved = good[0].copy()
    moved[2] += 0.02
    outs, _ = run(lib, d, good[:2] + [bad] * 20 + [moved])
    fresh, _ = run(lib, d, [moved])
    assert outs[-1][1] == fresh[0][1] and outs[-1][1] & S.ESTIMATOR_RESET  # re-seeded: zero rates, not -20 rad/s
    assert np.array_equal(outs[-1][0], fresh[0][0])


def _counts_to_angle(config, counts):
    enc = config.encoder
    d = (np.asarray(counts) - np.asarray(enc.zero_count)) % enc.counts_per_rev
    d = np.where(d >= enc.counts_per_rev // 2, d - enc.counts_per_rev, d)
    return np.asarray(enc.zero_angle) + np.asarray(enc.direction) * d * 2 * np.pi / enc.counts_per_rev


def test_encoder_angle_unwraps_across_the_seam(tmp_path):
    """Every count of every encoder against the formula; across the raw 4095 / 0 seam one
    count is one count wherever the seam is mounted (here at, and beside, the zero angle)."""
    mount = lambda t: t.replace("zero_count = [2048, 2048, 2048, 2048]", "zero_count = [0, 100, 4000, 4095]").replace(
        "direction = [1, 1, 1, 1]", "direction = [1, -1, 1, -1]")
    _, config, _, lib, _ = _leg_case(tmp_path, "double", mount)
    enc = config.encoder
    cpr = enc.counts_per_rev
    for k in range(len(enc.zero_count)):
        angles = [lib.encoder_angle(c, k) for c in range(cpr)]
        assert all(st == 0 for st, _ in angles)
        want = [_counts_to_angle(config, [c] * 4)[k] for c in range(cpr)]
        assert np.allclose([a for _, a in angles], want, rtol=0, atol=1e-12)
        across = [angles[c][1] for c in list(range(cpr - 3, cpr)) + list(range(0, 4))]
        assert np.allclose(np.diff(across), enc.direction[k] * 2 * np.pi / cpr, rtol=0, atol=1e-12)
        assert lib.encoder_angle(cpr, k)[0] == -1 and lib.encoder_angle(2**31, k)[0] == -1


def test_seam_crossing_through_the_step_is_smooth(tmp_path):
    """Motor 2's encoder mounted so that its 4095 / 0 seam lies at its upright-stance angle: the
    motor turning through it gives no rejection and the command of the continuous angle."""
    from modelgen.symbolic.kinematics import FiveBarLeg
    th2 = float(np.ravel(FiveBarLeg(0.1, 0.2).inverse_numeric(0.2, 0.0, np.pi / 2))[1])
    z = int(round(-(th2 - np.pi) / (2 * np.pi) * 4096)) % 4096  # count 0 reads th2
    mount = lambda t: t.replace("zero_count = [2048, 2048, 2048, 2048]", f"zero_count = [2048, {z}, 2048, {z}]")
    _, config, _, lib, d = _leg_case(tmp_path, "double", mount)
    th_eq = np.ravel(d.leg.inverse_numeric(d.x_eq[0], d.x_eq[1], d.x_eq[2]))
    c1 = int(round(th_eq[0] / (2 * np.pi) * 4096))  # motor 1: zero_count 2048 reads pi, count c reads c lsb
    est, ref = lib.new_estimator(), ControllerStep(d)
    prev = None
    for j in range(-6, 7):
        c2 = j % 4096
        st1, a1 = lib.encoder_angle(c1, 0)
        st2, a2 = lib.encoder_angle(c2, 1)
        assert st1 == st2 == 0
        assert a2 == pytest.approx(_counts_to_angle(config, [c1, c2, c1, c2])[1], abs=1e-12)
        if prev is not None:
            assert a2 - prev == pytest.approx(2 * np.pi / 4096, abs=1e-12)
        prev = a2
        m = np.array([a1, a2, d.x_eq[2]])
        out, st = lib.controller_step(est, m, 2)
        want, st_ref = ref.step(m)
        assert st & (S.GLITCH_REJECTED | S.SAFE_OUTPUT) == 0 and st == st_ref
        assert np.allclose(out, want, atol=1e-9)


def test_single_count_glitch_recovers(tmp_path):
    """One encoder count off for one tick: within the gate (a count is far below max_rate dt),
    so it enters the rate estimate; the torque deviation from the clean run decays below 1 %
    of the motor limit within 40 ticks ((1 - a)^40 = 7e-4 with a = 1/6)."""
    _, config, _, lib, d = _leg_case(tmp_path, "float")
    good = nominal(d, "float", ticks=60)
    lsb = 2 * np.pi / config.encoder.counts_per_rev / config.legs  # one count on one leg moves the mean by lsb/legs
    glitched = [m.copy() for m in good]
    glitched[10][0] += lsb
    clean, _ = run(lib, d, good)
    dirty, _ = run(lib, d, glitched)
    dev = [np.max(np.abs(a[0] - b[0])) for a, b in zip(clean, dirty)]
    assert all(np.all(np.isfinite(o)) for o, _ in dirty)
    assert dev[10] > 0.01  # the glitch does reach the command: the derivative gain amplifies it
    settled = next(k for k in range(10, 60) if max(dev[k:]) < 0.01 * config.motor_torque_limit)
    assert settled - 10 <= 40, settled


def test_large_glitch_rejected_and_next_tick_clean(case):
    model, config, report, lib, d = case
    good = nominal(d, config.scalar, ticks=20)
    glitched = [m.copy() for m in good]
    glitched[8][0] += 3 * d.max_step[0]  # large, but inside the reach (a leg checks that first)
    clean, _ = run(lib, d, good)
    dirty, _ = run(lib, d, glitched)
    if d.kf is not None:
        # the Kalman filter predicts through the rejected tick and misses one correction: a trace
        # that decays (measured: at most 5.3e-4 N m, 8.2e-7 N m 190 ticks later)
        good = nominal(d, config.scalar, ticks=200)
        glitched = [m.copy() for m in good]
        glitched[8][0] += 3 * d.max_step[0]
        clean, _ = run(lib, d, good)
        dirty, _ = run(lib, d, glitched)
        ref = ControllerStep(d)
        for k, m in enumerate(glitched[:9]):
            want, st_ref = ref.step(m)
        assert dirty[8][1] == st_ref == S.GLITCH_REJECTED and rel_err(dirty[8][0], want, d, ref) <= bound(d, config.scalar)
        dev = [np.max(np.abs(a[0] - b[0])) for a, b in zip(clean, dirty)]
        assert [b[1] for b in dirty[9:]] == [a[1] for a in clean[9:]]
        assert 0 < max(dev[9:]) <= 1e-3 * d.motor_limit and dev[-1] <= 1e-5, (max(dev[9:]), dev[-1])
        return
    assert dirty[8][1] == S.GLITCH_REJECTED and np.array_equal(dirty[8][0], clean[7][0])
    for a, b in zip(clean[9:], dirty[9:]):  # the held tick leaves no trace: same state, same rates
        assert b[1] == a[1] and np.allclose(a[0], b[0], rtol=0, atol=1e-6 * np.max(np.abs(a[0]) + 1))


def test_the_gate_bound_is_max_step_plus_the_noise_allowance(case):
    """A reading that moved (max_step + gate_noise)(1 - 1e-3) since the last one passes the
    gate, (1 + 1e-3) is rejected, input by input, in C and in the reference: the header's gate
    is the design's (a dropped or mis-scaled allowance fails on the stance models)."""
    model, config, report, lib, d = case
    if d.max_step is None:
        pytest.skip("no rate gate in this config")
    good = nominal(d, config.scalar, ticks=10)
    edge = d.max_step + d.gate_noise
    for i in range(d.n):
        for f, rejected in ((1 - 1e-3, False), (1 + 1e-3, True)):
            ms = [m.copy() for m in good]
            ms[8][i] += f * edge[i]
            if config.scalar == "float":
                ms[8] = ms[8].astype(np.float32).astype(float)
            out, _ = run(lib, d, ms)
            ref = ControllerStep(d)
            st_ref = [ref.step(m)[1] for m in ms[:9]][-1]
            got = bool(out[8][1] & S.GLITCH_REJECTED)
            assert got == rejected and bool(st_ref & S.GLITCH_REJECTED) == rejected, (i, f, out[8][1], st_ref)


def test_the_noise_allowance_is_the_stated_sensors(case):
    """gate_noise = gate_sigmas sqrt(2) sigma per reading, sigma recomputed here: the encoders by
    Monte Carlo of the simulator's model (a 12-bit count, uniform noise over +-k counts, k = 4
    for 9 useful bits), the pitch the IMU's 0.0723 rad RMS; none where no noise is stated."""
    model, config, report, lib, d = case
    if d.max_step is None:
        pytest.skip("no rate gate in this config")
    sig = config.safety.gate_sigmas
    if not model.extras.get("leg"):
        assert sig == 0 and np.all(d.gate_noise == 0)
        return
    assert sig == 5.0  # the default: no config of the cases sets it
    rng = np.random.default_rng(7)
    est = config.estimator
    bits, k = 12, 2 ** (12 - est.encoder_useful_bits) // 2
    lsb = 2 * np.pi / 2**bits
    true = rng.uniform(0, 2 * np.pi, 400_000)
    read = (np.round(true / lsb) + rng.integers(-k, k + 1, true.size)) * lsb
    s_enc = np.std(read - true)
    # Monte Carlo: 400k samples give the std to about 0.2 % (1 / sqrt(2 N) = 0.11 %, 2x margin)
    assert d.gate_noise[:2] == pytest.approx(sig * np.sqrt(2) * s_enc, rel=2e-3)
    assert d.gate_noise[2] == pytest.approx(sig * np.sqrt(2) * est.imu_noise_rms, rel=1e-12)
    assert np.all(d.gate_noise[3:d.n] == 0)


def test_stuck_sensor_gives_bounded_output(case):
    """A frozen sensor is plausible data: the header cannot tell it from rest (a driver that
    knows should pass NaN). The output stays finite and within limits; nothing is flagged."""
    model, config, report, lib, d = case
    x = d.x_eq.copy()
    m0 = measurement(d, x, config.scalar)
    outs, _ = run(lib, d, [m0] * 200)
    assert all(np.all(np.isfinite(o)) and st & ~S.SATURATED in (0, S.ESTIMATOR_RESET) for o, st in outs)


@pytest.mark.parametrize("name", ["minitaur", "cartpole"])
def test_slew_limit(tmp_path, name):
    slew = {"minitaur": ("safe_output = [0.0, 0.0]", "slew_rate = [500.0, 500.0]", 500.0),
            "cartpole": ("safe_output = [0.0]", "slew_rate = [200.0]", 200.0)}[name]
    with_slew = lambda t: t.replace(slew[0], slew[0] + "\n" + slew[1])
    _, config, _, lib, d = _build(name, "double", tmp_path, with_slew)
    step = slew[2] / config.rate_hz
    x = d.x_eq.copy()
    x[: d.n] += 0.02 if name == "cartpole" else 1e-4   # a command well away from the safe output
    good = [measurement(d, x, "double")] * 60
    outs, _ = run(lib, d, good)
    ref = ControllerStep(d)
    prev = d.safe_output
    for k, (out, st) in enumerate(outs):
        want, st_ref = ref.step(good[k])
        assert np.all(np.abs(out - prev) <= step + 1e-12) and st == st_ref and np.allclose(out, want, atol=1e-9)
        prev = out
    assert outs[0][1] & S.SLEW_LIMITED and not outs[-1][1] & S.SLEW_LIMITED  # ramps from the safe output, settles


def test_clamping_one_motor_changes_F_and_tau_as_stated(tmp_path):
    """Header: clipping tau1 by d delivers F + legs k d and tau - legs d (tau2: F - legs k d)."""
    _, config, _, lib, d = _leg_case(tmp_path, "double")
    l = d.x_eq[0]
    k = -1.0 / (2 * np.ravel(d.leg.motor_torques_numeric(1.0, 0.0, l, legs=1))[0])  # tau1 = (tau - F/k)/2
    seen = set()
    for F, tau in ((49.05, 13.5), (49.05, -13.5), (110.0, 2.0), (110.0, -2.0)):
        st, mt = lib.motor_torques(l, F, tau)
        clipped = np.clip(mt, -d.motor_limit, d.motor_limit)
        delta = mt - clipped
        assert np.count_nonzero(delta) == 1, (F, tau, mt)  # exactly one motor clipped
        motor = int(np.flatnonzero(delta)[0])
        seen.add(motor)
        st, delivered = lib.virtual_inputs(l, *clipped)
        dd = delta[motor]
        want = [F + d.legs * k * dd, tau - d.legs * dd] if motor == 0 else [F - d.legs * k * dd, tau - d.legs * dd]
        assert np.allclose(delivered, want, rtol=1e-12, atol=1e-9), (delivered, want)
    assert seen == {0, 1}
    assert f"{k:.6g} 1/m at l = " in (tmp_path / "minitaur.h").read_text()


@pytest.mark.parametrize("mutation", ["feedforward 45 N", "gain +20 %", "tau split -12 %"])
def test_step_comparison_has_power(tmp_path, mutation):
    """The unclamped comparison catches the errors the old clamped one let through."""
    model, config = load_case("minitaur", "float")
    files, report = build_outputs(model, config)
    text = files["minitaur.h"]
    old, new = {"feedforward 45 N": ("minitaur_u_eq[2] = { 49.05f,", "minitaur_u_eq[2] = { 45.0f,"),
                "gain +20 %": ("{ 2945.546f, 0.0f, 0.0f, 181.45511f,", "{ 2945.546f, 0.0f, 0.0f, 217.74613f,"),
                "tau split -12 %": ("r[0] = -t5 + 0.25f*tau;", "r[0] = -t5 + 0.22f*tau;")}[mutation]
    assert text.count(old) == 1, old
    header = tmp_path / "minitaur.h"
    header.write_text(text.replace(old, new))
    lib = CLib(compile_library(header, "minitaur", functions_of(model, config), tmp_path), "float")
    d = StepDesign.from_design(design_controller(model, config))
    rng = np.random.default_rng(5)
    worst = 0.0
    for x0 in step_states(d, rng, 20, (0.0, 1.0)):
        v0 = x0[d.n:] - d.x_eq[d.n:]
        ref, est = ControllerStep(d), lib.new_estimator()
        for k in range(N_TICKS):
            m = measurement(d, np.r_[x0[: d.n] + v0 * k / config.rate_hz, v0], "float")
            want, _ = ref.step(m)
            got, _ = lib.controller_step(est, m, 2)
            worst = max(worst, rel_err(got, want, d, ref))
    assert worst > 2 * STEP_BOUND["float"], worst  # the comparison test would fail


def test_lqr_control_and_forward_dynamics_do_what_they_document(case):
    model, config, report, lib, d = case
    nx, nu = len(d.x_eq), len(d.u_eq)
    for bad in (np.nan, np.inf, -np.inf):
        for j in range(nx):
            x = d.x_eq.copy()
            x[j] = bad
            u = lib.lqr_control(x, nu)
            assert lib.status == S.INPUT_NONFINITE and np.array_equal(u, d.u_safe)
            xdot = lib.forward_dynamics(x, d.u_eq, fill=12345.0)
            assert lib.status == S.INPUT_NONFINITE and not np.any(xdot == 12345.0)  # IEEE results, never stale
        uu = d.u_eq.copy()
        uu[0] = bad
        lib.forward_dynamics(d.x_eq, uu)
        assert lib.status == S.INPUT_NONFINITE
    # finite but overflowing: +-FLT_MAX entries whose terms cancel to inf - inf = NaN
    x = d.x_eq.copy()
    signs = np.sign(d.K[0])
    x[signs != 0] = signs[signs != 0] * big(config.scalar) * np.where(np.arange(nx)[signs != 0] % 2, 1, -1)
    u = lib.lqr_control(x, nu)
    assert np.all(np.isfinite(u)) and lib.status in (S.SATURATED, S.NUMERIC_FAULT)
    if lib.status == S.NUMERIC_FAULT:
        assert np.array_equal(u, d.u_safe)
    # the equilibrium is a fixed point and holds exactly
    assert np.array_equal(lib.lqr_control(d.x_eq, nu), d.u_eq.astype(np.float32 if config.scalar == "float" else float))
    assert lib.status == S.OK
    xdot = lib.forward_dynamics(d.x_eq, d.u_eq)
    assert lib.status == S.OK and np.all(np.isfinite(xdot))


def test_leg_maps_refuse_non_finite_input(tmp_path):
    _, config, _, lib, d = _leg_case(tmp_path, "float")
    for bad in (np.nan, np.inf, -np.inf):
        for args in ((0.2, bad, 0.0), (0.2, 49.0, bad)):
            status, out = lib.motor_torques(*args)
            assert status == -1 and np.all(np.isnan(out))  # outputs untouched
            status, out = lib.virtual_inputs(*args)
            assert status == -1 and np.all(np.isnan(out))
        assert lib.leg_from_motors(1.8, 4.4, bad)[0] == -1 and lib.leg_from_motors(bad, 4.4, 1.5)[0] == -1
        assert lib.motors_from_leg(0.2, bad, 1.5)[0] == -1 and lib.motors_from_leg(0.2, 0.0, bad)[0] == -1
    status, out = lib.virtual_inputs(0.2, big("float"), big("float"))  # finite input, overflowing result
    assert status == -1 and np.all(np.isnan(out))
