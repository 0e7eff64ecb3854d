"""The whole example firmware image under emulation, from Reset_Handler: clock tree, FPU,
self-test, watchdog, SysTick at the header's rate, then 1200 ticks of injected encoder and
IMU streams (faults included) compared tick by tick with the host reference."""
import re
import subprocess

import numpy as np
import pytest
from test_fault_contract import bound, rel_err

from modelgen import EXAMPLES
from modelgen.build import build_outputs
from modelgen.codegen.emulator import Firmware
from modelgen.codegen.firmware import build_example_firmware, toolchain_missing
from modelgen.codegen.reference import ControllerStep, S, StepDesign
from modelgen.config import builtin, load
from modelgen.design.controller import design_controller
from modelgen.symbolic import models

F32 = np.float32
N_TICKS = 1200
# Status bits (SATURATED masked) the stream's faults must give, tick by tick: stated here from
# the contract, not taken from the reference. Hold is 5 ticks (examples/minitaur.toml).
EXPECTED = {200: S.INPUT_NONFINITE, 202: S.INPUT_NONFINITE, 203: 0, 300: S.GLITCH_REJECTED, 301: 0,
            400: S.INPUT_NONFINITE, 404: S.INPUT_NONFINITE, 405: S.INPUT_NONFINITE | S.SAFE_OUTPUT,
            407: S.INPUT_NONFINITE | S.SAFE_OUTPUT, 408: S.ESTIMATOR_RESET, 409: 0, 500: S.INPUT_NONFINITE,
            600: S.INPUT_NONFINITE, 900: S.IMPLAUSIBLE, 950: S.GLITCH_REJECTED, 1025: 0,
            1100: S.OUT_OF_REACH, 1101: S.OUT_OF_REACH, 1102: 0}
# and for a header that reads the gyro: its faults (phi's max_rate, 34.9 rad/s, bounds the rate)
EXPECTED_GYRO = {800: S.INPUT_NONFINITE, 801: 0, 850: S.GLITCH_REJECTED, 851: 0}


def _header(tmp_path, edit=None, config_file=None):
    model, cfg = models.get("minitaur"), builtin("minitaur")
    if config_file is not None:
        cfg = load(model, config_file.read_text(), str(config_file))
    if edit is not None:
        cfg = load(model, edit(cfg.text), cfg.source)
    files, report = build_outputs(model, cfg)
    gen = tmp_path / "generated"
    gen.mkdir()
    (gen / "minitaur.h").write_text(files["minitaur.h"])
    return model, cfg, report, gen


@pytest.fixture(scope="module", params=[None, "minitaur_robust.toml", "minitaur_recovery.toml"],
                ids=["default", "robust", "recovery"])
def firmware(request, tmp_path_factory):
    """The example firmware on the built-in design, and on examples/minitaur_robust.toml (the
    Kalman filter reading the gyro)."""
    missing = toolchain_missing()
    if missing:
        pytest.fail(missing + " (tools/apt-packages.txt lists them)")
    tmp = tmp_path_factory.mktemp("image")
    model, cfg, report, gen = _header(tmp, config_file=None if request.param is None else EXAMPLES / request.param)
    elf = build_example_firmware(gen, tmp / "build")
    return model, cfg, report, elf


def counts_for(cfg, theta, motor):
    """Raw counts of each leg's encoder on motor ``motor`` reading angle theta."""
    enc = cfg.encoder
    out = []
    for leg in range(cfg.legs):
        k = 2 * leg + motor
        d = int(round(enc.direction[k] * (theta - enc.zero_angle[k]) * enc.counts_per_rev / (2 * np.pi)))
        out.append((enc.zero_count[k] + d) % enc.counts_per_rev)
    return out


def firmware_angle(cfg, counts, motor):
    """control.c's motor_angle in float: each count through encoder_angle, summed, x 1/legs."""
    enc = cfg.encoder
    total = F32(0.0)
    lsb = F32(2 * np.pi / enc.counts_per_rev)
    for leg, c in enumerate(counts):
        k = 2 * leg + motor
        if not 0 <= c < enc.counts_per_rev:
            return float("nan")
        d = (c - enc.zero_count[k]) % enc.counts_per_rev
        d = d - enc.counts_per_rev if d >= enc.counts_per_rev // 2 else d
        total = F32(total + F32(F32(enc.zero_angle[k]) + F32(F32(enc.direction[k] * d) * lsb)))
    return float(F32(total * F32(1.0 / cfg.legs)))


def stream(cfg, report):
    """A gentle motion about upright stance with faults at stated ticks:
    200-202 IMU NaN (held), 300 a 1000-count glitch on one encoder (rejected), 400-407 IMU NaN
    (beyond the 5-tick hold: safe output, then re-seed), 500 an invalid count (> 4095), 600 IMU
    +inf, 700 a one-count glitch, 900 IMU FLT_MAX (outside the plausibility window), 950 IMU subnormal, 1000-1049 the IMU stuck
    at one value, 1100-1101 motor 1 reading motor 2's counts (out of reach). The gyro reads phi'
    (float), NaN at 800 and 40 rad/s (beyond its range) at 850."""
    from modelgen.symbolic.kinematics import FiveBarLeg
    leg = FiveBarLeg(cfg.parameters["L1"], cfg.parameters["L2"])
    x_eq = np.array(report["equilibrium"]["x_eq"])
    ticks = []
    for k in range(N_TICKS):
        t = k * cfg.dt
        l = x_eq[0] + 2e-4 * np.sin(2 * np.pi * 1.0 * t)
        gamma = 3e-4 * np.sin(2 * np.pi * 2.0 * t)
        phi = x_eq[2] + 2e-4 * np.sin(2 * np.pi * 3.0 * t)
        rate = float(F32(2e-4 * 2 * np.pi * 3.0 * np.cos(2 * np.pi * 3.0 * t)))
        rate = float("nan") if k == 800 else 40.0 if k == 850 else rate
        th = np.ravel(leg.inverse_numeric(l, gamma, phi))
        c = [counts_for(cfg, th[0], 0), counts_for(cfg, th[1], 1)]   # [motor][leg]
        pitch = float(F32(phi))
        if 200 <= k <= 202 or 400 <= k <= 407:
            pitch = float("nan")
        elif k == 300:
            c[0][0] = (c[0][0] + 1000) % 4096
        elif k == 500:
            c[1][1] = 5000
        elif k == 600:
            pitch = float("inf")
        elif k == 700:
            c[0][1] = (c[0][1] + 1) % 4096
        elif k == 900:
            pitch = float(np.finfo(F32).max)
        elif k == 950:
            pitch = float(np.finfo(F32).smallest_subnormal)
        elif 1000 <= k <= 1049:
            pitch = ticks[999][1]
        elif k in (1100, 1101):
            c[0] = list(c[1])
        ticks.append((c, pitch, rate))
    return ticks


def test_boot_configures_the_board(firmware):
    model, cfg, report, elf = firmware
    fw = Firmware(elf)
    b = fw.boot()
    assert b["pc_at_wfi"] and b["self_test"] == 0
    assert b["pll_source_hse"] and b["pll_mul"] == 9 and b["core_hz"] == 72_000_000
    assert b["flash_acr"] & 7 == 2 and b["flash_acr"] & 0x10  # 2 wait states, prefetch on
    assert b["cpacr"] & (0xF << 20) == 0xF << 20                # FPU enabled
    assert b["systick_reload"] + 1 == 72_000_000 // cfg.rate_int and b["systick_csr"] == 7
    assert b["iwdg"][:4] == [0x5555, 1, 25, 0xCCCC]             # unlock, /8, reload 25, start
    assert np.all(fw.torques() == 0)


def test_hse_failure_falls_back_to_64_mhz_at_the_same_rate(firmware):
    *_, elf = firmware
    fw = Firmware(elf, hse_ok=False)
    b = fw.boot()
    assert b["self_test"] == 0 and not b["pll_source_hse"] and b["pll_mul"] == 16 and b["core_hz"] == 64_000_000
    assert b["systick_reload"] + 1 == 64_000


@pytest.mark.slow
def test_1200_ticks_with_faults_match_the_host_reference(firmware):
    model, cfg, report, elf = firmware
    fw = Firmware(elf)
    assert fw.boot()["self_test"] == 0
    d = StepDesign.from_design(design_controller(model, cfg))
    ref = ControllerStep(d)
    seen, cycles, unclamped = 0, [], 0
    expected = {**EXPECTED, **(EXPECTED_GYRO if d.gyro else {})}
    for k, (c, pitch, rate) in enumerate(stream(cfg, report)):
        counts = [[c[0][leg], c[1][leg]] for leg in range(cfg.legs)]
        r = fw.tick(counts, pitch, rate)
        assert r["returned"] and r["kicked"] and r["ticks"] == k + 1
        m = [firmware_angle(cfg, c[0], 0), firmware_angle(cfg, c[1], 1), float(F32(pitch)), *([rate] if d.gyro else [])]
        want, st_ref = ref.step(m)
        got = r["torque"]
        assert np.all(np.isfinite(got)) and np.array_equal(got[0], got[1])  # both legs the same command
        assert r["status"] == st_ref, (k, r["status"], st_ref)
        assert rel_err(got[0], want, d, ref) <= bound(d, "float"), (k, got[0], want)
        seen |= st_ref
        unclamped += not st_ref & S.SATURATED
        if k in expected:
            assert r["status"] & ~S.SATURATED == expected[k], (k, r["status"])
        if st_ref & S.SAFE_OUTPUT:
            assert np.all(got == 0)
        cycles.append(r["cycles"])
    # every fault path of the stream was taken
    for bit in (S.INPUT_NONFINITE, S.GLITCH_REJECTED, S.SAFE_OUTPUT, S.ESTIMATOR_RESET, S.OUT_OF_REACH):
        assert seen & bit, bit
    assert unclamped / N_TICKS >= 0.8
    # well inside the 1 ms tick at 72 MHz; a library design within issue 24's half of it
    assert max(cycles) < 72_000 // (2 if cfg.library is not None else 10)


def test_fault_handler_turns_the_motors_off_and_starves_the_watchdog(firmware):
    model, cfg, report, elf = firmware
    fw = Firmware(elf)
    fw.boot()
    c, pitch, _ = stream(cfg, report)[0]
    for _ in range(3):
        r = fw.tick([[c[0][leg], c[1][leg]] for leg in range(cfg.legs)], pitch + 0.01)
    assert np.any(r["torque"] != 0)
    kicks = sum(1 for a, v in fw.writes if v == 0xAAAA)
    n, _, returned = fw.exception(3, limit=20_000)  # HardFault
    assert not returned and n == 20_000                # spins: the watchdog will reset the MCU
    assert np.all(fw.torques() == 0)
    assert sum(1 for a, v in fw.writes if v == 0xAAAA) == kicks


def test_failed_self_test_never_drives_the_motors(tmp_path):
    """A header whose known answers disagree (one vector corrupted): boot stops before SysTick."""
    model, cfg, report, gen = _header(tmp_path)
    h = gen / "minitaur.h"
    text = h.read_text()
    m = re.search(r"(static const minitaur_real want\[6\] = \{ )([-0-9.e]+)f", text)
    h.write_text(text[:m.start(2)] + "1.25" + text[m.end(2):])
    fw = Firmware(build_example_firmware(gen, tmp_path / "build"))
    b = fw.boot()
    assert b["pc_at_wfi"] and b["self_test"] == 1
    assert b["systick_csr"] is None and not any(a == 0x40003000 for a, _ in fw.writes)  # no SysTick, no watchdog
    assert np.all(fw.torques() == 0)


def test_rate_mismatch_does_not_compile(tmp_path):
    """Firmware whose tick rate differs from the header's: a compile-time error, not a 9x slow loop."""
    model, cfg, report, gen = _header(tmp_path, lambda t: t.replace("rate_hz = 1000.0", "rate_hz = 500.0"))
    with pytest.raises(RuntimeError, match="SysTick rate differs"):
        build_example_firmware(gen, tmp_path / "build")


@pytest.mark.parametrize("std", ["c99", "gnu99"])
def test_gnu99_and_fma_contraction_on_target(tmp_path, std):
    """-std=gnu99 lets gcc contract into VFMA: the self-test still passes on the target."""
    model, cfg, report, gen = _header(tmp_path)
    elf = build_example_firmware(gen, tmp_path / "build", std=std)
    dis = subprocess.run(["arm-none-eabi-objdump", "-d", str(tmp_path / "build" / "control.o")],
                         capture_output=True, text=True).stdout
    assert ("vfma" in dis or "vfms" in dis or "vfnm" in dis) == (std == "gnu99")
    assert Firmware(elf).boot()["self_test"] == 0


def test_encoder_seam_in_the_travel_under_emulation(tmp_path):
    """Motor 2's encoders mounted with their 4095 / 0 seam at the upright-stance angle; the
    leg swings through it for 300 ticks: no rejection, torques as the host reference's."""
    from modelgen.symbolic.kinematics import FiveBarLeg
    th2 = float(np.ravel(FiveBarLeg(0.1, 0.2).inverse_numeric(0.2, 0.0, np.pi / 2))[1])
    z = int(round(-(th2 - np.pi) / (2 * np.pi) * 4096)) % 4096
    model, cfg, report, gen = _header(tmp_path, lambda t: t.replace("zero_count = [2048, 2048, 2048, 2048]",
                                                                    f"zero_count = [2048, {z}, 2048, {z}]"))
    fw = Firmware(build_example_firmware(gen, tmp_path / "build"))
    assert fw.boot()["self_test"] == 0
    d = StepDesign.from_design(design_controller(model, cfg))
    ref = ControllerStep(d)
    leg = FiveBarLeg(0.1, 0.2)
    crossed = set()
    for k in range(300):
        gamma = 2e-3 * np.sin(2 * np.pi * 5 * k * cfg.dt)  # the leg swings: motor 2 crosses its seam
        th = np.ravel(leg.inverse_numeric(0.2, gamma, np.pi / 2))
        c = [counts_for(cfg, th[0], 0), counts_for(cfg, th[1], 1)]
        crossed |= {c[1][0] > 2048}
        r = fw.tick([[c[0][j], c[1][j]] for j in range(cfg.legs)], float(F32(np.pi / 2)))
        m = [firmware_angle(cfg, c[0], 0), firmware_angle(cfg, c[1], 1), float(F32(np.pi / 2))]
        want, st_ref = ref.step(m)
        assert r["status"] == st_ref and not r["status"] & (S.GLITCH_REJECTED | S.SAFE_OUTPUT), (k, r["status"])
        assert rel_err(r["torque"][0], want, d, ref) <= bound(d, "float"), k
    assert crossed == {True, False}  # counts on both sides of the seam
