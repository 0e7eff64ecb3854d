"""The float header on the Minitaur's MCU class: Cortex-M4F cross-build, emulated
execution against the host reference, no double precision, resource targets."""
import subprocess
import sys

import numpy as np
import pytest
from test_c_header import BOUNDS, unclamped_states
from test_fault_contract import bound, measurement, rel_err, step_states

from modelgen import ROOT
from modelgen.build import build_outputs
from modelgen.codegen.emulator import CortexM4
from modelgen.codegen.firmware import cross_build, double_precision_uses, resource_report, toolchain_missing
from modelgen.codegen.reference import ControllerStep, S, StepDesign
from modelgen.config import builtin
from modelgen.design.controller import design_controller
from modelgen.symbolic import models
from modelgen.symbolic.numerics import casadi_model


@pytest.fixture(scope="module")
def image(tmp_path_factory):
    missing = toolchain_missing()
    if missing:
        pytest.fail(missing + " (tools/apt-packages.txt lists them)")
    model, cfg = models.get("minitaur"), builtin("minitaur")
    files, report = build_outputs(model, cfg)
    d = tmp_path_factory.mktemp("arm")
    header = d / "minitaur.h"
    header.write_text(files["minitaur.h"])
    cb = cross_build(header, "minitaur", True, d)
    return model, cfg, report, cb, CortexM4(cb.elf)


def test_example_firmware_cross_builds(tmp_path):
    r = subprocess.run(["make", "--no-print-directory", "-C", str(ROOT / "examples" / "firmware"), f"BUILD={tmp_path}"],
                       capture_output=True, text=True)
    assert r.returncode == 0, r.stdout + r.stderr
    assert "-mfpu=fpv4-sp-d16" in r.stdout and "-Wdouble-promotion" in r.stdout and "-Werror" in r.stdout
    dis = subprocess.run(["arm-none-eabi-objdump", "-d", str(tmp_path / "control.o")], capture_output=True,
                         text=True).stdout
    assert "<control_tick>" in dis
    assert double_precision_uses(dis) == []
    text = int(r.stdout.strip().splitlines()[-1].split()[0])
    assert 0 < text < 256 * 1024


def test_no_double_precision_in_controller_code(image):
    *_, cb, _ = image
    assert "<emu_controller_step>" in cb.objdump and "<emu_forward_dynamics>" in cb.objdump
    assert double_precision_uses(cb.objdump) == []


def test_double_precision_check_can_fail(tmp_path):
    """The check finds what it looks for: a double computation compiled for the same target."""
    src = tmp_path / "d.c"
    src.write_text("double twice(double x); double twice(double x) { return 2.0 * x + 1e-3; }\n"
                   "float f(float x); float f(float x) { return (float)twice((double)x); }\n")
    subprocess.run(["arm-none-eabi-gcc", "-mcpu=cortex-m4", "-mthumb", "-mfpu=fpv4-sp-d16", "-mfloat-abi=hard",
                    "-O2", "-c", str(src), "-o", str(tmp_path / "d.o")], check=True)
    dis = subprocess.run(["arm-none-eabi-objdump", "-d", str(tmp_path / "d.o")], capture_output=True, text=True).stdout
    assert any("__aeabi_d" in line for line in double_precision_uses(dis))


def test_emulated_functions_agree_with_host_reference(image, rng):
    """forward_dynamics at random states and lqr_control at mostly unclamped states, on the
    target, within the host's measured float bounds (tests/test_c_header.py)."""
    model, cfg, report, cb, cpu = image
    cm = casadi_model(model)
    p = [cfg.parameters[k] for k in cm.parameter_names]
    K = np.array(report["K_discrete"])
    x_eq, u_eq = np.array(report["equilibrium"]["x_eq"]), np.array(report["equilibrium"]["u_eq"])
    px, pu, pout = cpu.scratch, cpu.scratch + 256, cpu.scratch + 512
    Xu = unclamped_states(report, cfg, rng, 1000).astype(np.float32).astype(float)
    unclamped = 0
    for xu in Xu:
        x = x_eq + np.concatenate([rng.uniform(-0.08, 0.08, 1), rng.uniform(-0.5, 0.5, 2), rng.normal(0, 1, 3)])
        u = rng.uniform(cfg.u_min, cfg.u_max)
        x, u = x.astype(np.float32).astype(float), u.astype(np.float32).astype(float)
        cpu.write_floats(0, x)
        cpu.write_floats(256, u)
        cpu.call("emu_forward_dynamics", px, pu, pout)
        ref = np.array(cm.forward_dynamics(x, u, p)).ravel()
        assert np.abs(cpu.read_floats(pout, 6) - ref).max() <= BOUNDS["float"]["forward_dynamics"] * np.abs(ref).max()
        cpu.write_floats(0, xu)
        cpu.call("emu_lqr_control", px, pout)
        acc = u_eq - K @ (xu - x_eq)
        ref = np.clip(acc, cfg.u_min, cfg.u_max)
        unclamped += bool(np.all(ref == acc))
        scale = np.max(np.abs(u_eq) + np.abs(K) @ (np.abs(xu) + np.abs(x_eq)))
        assert np.abs(cpu.read_floats(pout, 2) - ref).max() <= BOUNDS["float"]["lqr_control"] * scale
    assert unclamped >= 800


def test_emulated_controller_step_sequence(image):
    """The cross-compiled controller_step over 20 unclamped sequences of 20 ticks against the
    Python reference, within the host bound (tests/test_fault_contract.py)."""
    model, cfg, report, cb, cpu = image
    d = StepDesign.from_design(design_controller(model, cfg))
    rng = np.random.default_rng(4)
    unclamped = total = 0
    for x0 in step_states(d, rng, 20, (0.0, 1.0)):
        est, pin, pout = cpu.zero(768, 128), cpu.scratch + 1024, cpu.scratch + 512
        ref = ControllerStep(d)
        v0 = x0[3:] - d.x_eq[3:]
        for tick in range(20):
            m = measurement(d, np.r_[x0[:3] + v0 * tick * cfg.dt, np.zeros(3)], "float")
            cpu.write_floats(1024, m)
            status = cpu.call("emu_controller_step", est, pin, pout)
            want, st_ref = ref.step(m)
            got = cpu.read_floats(pout, 2)
            assert rel_err(got, want, d, ref) <= bound(d, "float"), (tick, got, want)
            assert status == st_ref, (tick, status, st_ref)
            total += 1
            unclamped += not st_ref & S.SATURATED
    assert unclamped / total >= 0.8


def test_resource_targets():
    model, cfg = models.get("minitaur"), builtin("minitaur")
    files, _ = build_outputs(model, cfg)
    r = resource_report(model, cfg, files["minitaur.h"])
    assert 0 < r["instructions_per_call"]["controller_step"] <= 1500
    assert r["heap_bytes"] == 0 and r["double_precision_instructions"] == 0
    assert r["image_bytes"]["text"] < 32 * 1024
    assert 0 < r["stack_bytes"]["controller_step"] < 256


@pytest.mark.slow
def test_build_report_cli(tmp_path):
    r = subprocess.run([sys.executable, "-m", "modelgen.cli", "build", "--report", "--out",
                        str(tmp_path)], capture_output=True, text=True, cwd=ROOT)
    assert r.returncode == 0, r.stderr
    import json
    res = json.loads((tmp_path / "resources.json").read_text())
    assert set(res["instructions_per_call"]) == {"forward_dynamics", "lqr_control", "energy", "controller_step"}
    assert set(res["cycles_per_call"]) == set(res["instructions_per_call"])
    tick = res["firmware_tick"]
    assert tick["ticks"] == 1000 and tick["boot"]["self_test"] == 0 and tick["boot"]["core_hz"] == 72_000_000
    assert tick["instructions_per_tick"]["min"] > res["instructions_per_call"]["controller_step"]  # glue included
    assert tick["instructions_per_tick"]["max"] < tick["cycles_per_tick"]["min"]  # loads, FPU and branches cost more
    assert tick["cycles_per_tick"]["max"] < tick["cycle_budget_per_tick"] == 72_000
    assert "modelled cycles" in r.stdout and "per tick" in r.stdout and "VDIV/VSQRT 14" in res["cycle_model"]
    assert res["ops"]["minitaur_forward_dynamics"]["sincos"] == 2  # one per angle: gamma, phi
    assert "sin" not in res["ops"]["minitaur_forward_dynamics"]


def test_example_firmware_cmake_interface_library(tmp_path):
    """The header as a CMake INTERFACE library, cross-built with the example toolchain file."""
    fw = ROOT / "examples" / "firmware"
    r = subprocess.run(["cmake", "-S", str(fw), "-B", str(tmp_path), f"-DCMAKE_TOOLCHAIN_FILE={fw / 'arm-none-eabi.cmake'}"],
                       capture_output=True, text=True)
    assert r.returncode == 0, r.stdout + r.stderr
    r = subprocess.run(["cmake", "--build", str(tmp_path)], capture_output=True, text=True)
    assert r.returncode == 0, r.stdout + r.stderr
    assert (tmp_path / "firmware.elf").is_file()


def test_cycle_model_follows_the_m4_timings():
    """instruction_cycles against the Cortex-M4 TRM numbers the model states."""
    from modelgen.codegen.emulator import instruction_cycles as c
    assert c("vdiv.f32", "s0, s1, s2") == c("vsqrt.f32", "s0, s1") == 14
    assert c("vfma.f32", "s0, s1, s2") == c("vmla.f32", "s0, s1, s2") == 3
    assert c("vadd.f32", "s0, s1, s2") == c("vmul.f32", "s0, s1, s2") == 1
    assert c("vldr", "s15, [r3]") == c("ldr.w", "r0, [r1, #4]") == 2
    assert c("push", "{r4, r5, r6, lr}") == 5 and c("vpush", "{d8-d9}") == 5 and c("vpop", "{s16-s23}") == 9
    assert c("ldrd", "r0, r1, [r2]") == 3 and c("sdiv", "r0, r1, r2") == 12 and c("movgt", "r3, #1") == 1


@pytest.mark.parametrize("name", ["minitaur", "acrobot", "cartpole"])
def test_self_test_passes_on_the_target(name, tmp_path):
    """Each shipped model's float header, cross-compiled: its self-test returns 0 under the
    emulator (IEEE single precision as the M4F's FPU computes it)."""
    from test_c_header import load_case
    model, cfg = load_case(name, "float")
    files, _ = build_outputs(model, cfg)
    header = tmp_path / f"{cfg.prefix}.h"
    header.write_text(files[header.name])
    cb = cross_build(header, cfg.prefix, bool(model.extras.get("leg")), tmp_path)
    cpu = CortexM4(cb.elf)
    assert cpu.call("emu_self_test") == 0
    # and a corrupted known answer is caught: the self-test has power on the target too
    text = header.read_text()
    i = text.index("static const " + cfg.prefix + "_real want[")
    j = text.index("{ ", i) + 2
    header.write_text(text[:j] + "-" + text[j:] if text[j] != "-" else text[:j] + text[j + 1:])
    cb = cross_build(header, cfg.prefix, bool(model.extras.get("leg")), tmp_path / "bad")
    assert CortexM4(cb.elf).call("emu_self_test") == 1
