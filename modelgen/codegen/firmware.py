"""Firmware-grade checks of a generated header on the Minitaur's MCU class (Cortex-M4F).

Cross-compiles with Debian's arm-none-eabi-gcc + newlib using the koduino flags,
runs the functions under the unicorn engine (ARMv7E-M with the single-precision FPU),
and measures what firmware engineers ask: flash/RAM (arm-none-eabi-size), stack
(-fstack-usage), instructions per call, and that no double precision is left.
"""
from __future__ import annotations

import re
import shutil
import subprocess
import tempfile
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from modelgen.about import EXAMPLES
from modelgen.codegen.emulator import ANALYSIS_FLASH_SIZE, CYCLE_MODEL, FLASH_SIZE, CortexM4, Firmware
from modelgen.errors import InputError
from modelgen.symbolic.kinematics import FiveBarLeg
from modelgen.symbolic.linearization import equilibrium_values

CPU_FLAGS = ["-mcpu=cortex-m4", "-mthumb", "-mfpu=fpv4-sp-d16", "-mfloat-abi=hard"]


C_FLAGS = CPU_FLAGS + ["-std=c99", "-O2", "-fno-math-errno", "-ffunction-sections", "-fdata-sections",
                       "-Wall", "-Wextra", "-Wpedantic", "-Wconversion", "-Wshadow", "-Wdouble-promotion", "-Werror"]


LINKER_SCRIPT = EXAMPLES / "firmware" / "stm32f303vc.ld"


def toolchain_missing() -> str | None:
    for tool in ("arm-none-eabi-gcc", "arm-none-eabi-objdump", "arm-none-eabi-size"):
        if shutil.which(tool) is None:
            return f"{tool} not found (Debian packages gcc-arm-none-eabi, libnewlib-arm-none-eabi)"
    return None


def emu_source(prefix: str, leg: bool, gyro: bool = False) -> str:
    """Wrappers with a pointer-only ABI, so the emulator passes everything in r0-r3."""
    r = f"{prefix}_real"
    lines = [f'#include "{prefix}.h"',
             f"void emu_forward_dynamics(const {r} *x, const {r} *u, {r} *xdot);",
             f"void emu_forward_dynamics(const {r} *x, const {r} *u, {r} *xdot) {{ {prefix}_forward_dynamics(x, u, xdot); }}",
             f"void emu_lqr_control(const {r} *x, {r} *u);",
             f"void emu_lqr_control(const {r} *x, {r} *u) {{ {prefix}_lqr_control(x, u); }}",
             f"void emu_energy(const {r} *x, {r} *e);",
             f"void emu_energy(const {r} *x, {r} *e) {{ *e = {prefix}_energy(x); }}"]
    if leg:
        lines += [f"int emu_controller_step({prefix}_estimator *est, const {r} *in, {r} *tau);",
                  f"int emu_controller_step({prefix}_estimator *est, const {r} *in, {r} *tau) "
                  f"{{ return {prefix}_controller_step(est, in[0], in[1], in[2], {'in[3], ' if gyro else ''}tau); }}"]
    return "\n".join(lines) + "\n"


@dataclass
class CrossBuild:
    elf: Path
    objdump: str            # disassembly of the controller code (our object only)
    stack: dict             # function -> bytes (-fstack-usage)
    size: dict              # text, data, bss of the linked ELF
    symbols: dict           # name -> (address, size)


def cross_build(header: Path, prefix: str, leg: bool, workdir: Path, gyro: bool = False) -> CrossBuild:
    missing = toolchain_missing()
    if missing:
        raise InputError(missing)
    workdir.mkdir(parents=True, exist_ok=True)
    src = workdir / "emu.c"
    src.write_text(emu_source(prefix, leg, gyro))
    obj = workdir / "emu.o"
    elf = workdir / "emu.elf"
    run = lambda cmd: subprocess.run(cmd, capture_output=True, text=True, check=False)
    r = run(["arm-none-eabi-gcc", *C_FLAGS, "-fstack-usage", "-I", str(header.parent), "-c", str(src), "-o", str(obj)])
    if r.returncode != 0:
        raise RuntimeError(f"cross-compiling {header.name} failed:\n{r.stderr}")
    # the self-test in its own object, so that it does not change how emu.o inlines the rest; the
    # header's static tables are then in the image twice (a trajectory library's: 247 kB), so the
    # image is linked for ANALYSIS_FLASH_SIZE, not the part's (the example firmware has them once)
    st_src, st_obj = workdir / "emu_self_test.c", workdir / "emu_self_test.o"
    st_src.write_text(f'#include "{prefix}.h"\nint emu_self_test(void);\n'
                      f"int emu_self_test(void) {{ return {prefix}_self_test(); }}\n")
    r = run(["arm-none-eabi-gcc", *C_FLAGS, "-I", str(header.parent), "-c", str(st_src), "-o", str(st_obj)])
    if r.returncode != 0:
        raise RuntimeError(f"cross-compiling {header.name} failed:\n{r.stderr}")
    undefined = [f"-Wl,--undefined=emu_{n}" for n in ("forward_dynamics", "lqr_control", "energy", "controller_step",
                                                                  "self_test")]
    part, analysis = f"LENGTH = {FLASH_SIZE // 1024}K", f"LENGTH = {ANALYSIS_FLASH_SIZE // 1024}K"
    text = LINKER_SCRIPT.read_text()
    if part not in text:   # the part's script and the emulator's map must agree (emulator.FLASH_SIZE)
        raise RuntimeError(f"{LINKER_SCRIPT.name} does not give the part's flash as '{part}'")
    script = workdir / "analysis.ld"
    script.write_text(text.replace(part, analysis, 1))
    r = run(["arm-none-eabi-gcc", *CPU_FLAGS, "-T", str(script), "-nostartfiles", "-specs=nano.specs",
             "-specs=nosys.specs", "-Wl,--gc-sections", "-Wl,--entry=emu_lqr_control", *undefined, str(obj), str(st_obj), "-o",
             str(elf), "-lm"])
    if r.returncode != 0:
        raise RuntimeError(f"linking the emulation image failed:\n{r.stderr}")
    objdump = run(["arm-none-eabi-objdump", "-d", str(obj)]).stdout
    stack = {}
    for line in (workdir / "emu.su").read_text().splitlines():
        loc, size, _ = line.split("\t")
        stack[loc.split(":")[-1]] = int(size)
    size_line = run(["arm-none-eabi-size", str(elf)]).stdout.splitlines()[1].split()
    nm = run(["arm-none-eabi-nm", "-S", str(elf)]).stdout
    symbols = {}
    for line in nm.splitlines():
        parts = line.split()
        if len(parts) == 4:
            symbols[parts[3]] = (int(parts[0], 16), int(parts[1], 16))
    return CrossBuild(elf, objdump, stack, {"text": int(size_line[0]), "data": int(size_line[1]),
                                           "bss": int(size_line[2])}, symbols)


def double_precision_uses(disassembly: str) -> list[str]:
    """Lines that compute in double precision: .f64 FPU instructions or soft-float
    __aeabi_d* calls. (vpush/vpop of d8-d15 only save callee-saved single registers.)"""
    return [l.strip() for l in disassembly.splitlines() if re.search(r"\.f64|__aeabi_d", l)]


def instructions_per_call(cpu: CortexM4, name: str, *pointers) -> int:
    cpu.count = cpu.cycles = 0
    cpu.prev_end = None
    cpu.call(name, *pointers)
    return cpu.count


def firmware_tick_report(header_text: str, config, x_eq, ticks: int = 1000) -> dict:
    """The example firmware built against this header, booted and run for ``ticks`` SysTicks of
    a gentle motion about the equilibrium: instructions and modelled cycles per tick."""
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        (tmp / "gen").mkdir()
        (tmp / "gen" / "minitaur.h").write_text(header_text)
        elf = build_example_firmware(tmp / "gen", tmp / "build")
        size = subprocess.run(["arm-none-eabi-size", str(elf)], capture_output=True, text=True, check=True).stdout
        text_b, data_b, bss_b = (int(v) for v in size.splitlines()[1].split()[:3])
        fw = Firmware(elf)
        boot = fw.boot()
        leg = FiveBarLeg(config.parameters["L1"], config.parameters["L2"])
        enc = config.encoder
        n_i, n_c = [], []
        for k in range(ticks):
            t = k * config.dt
            l, g, phi = x_eq[0] + 2e-4 * np.sin(2 * np.pi * t), 3e-4 * np.sin(4 * np.pi * t), x_eq[2]
            th = np.ravel(leg.inverse_numeric(l, g, phi))
            counts = [[(enc.zero_count[2 * j + i] + int(round(enc.direction[2 * j + i] * (th[i] - enc.zero_angle[2 * j + i])
                                                                * enc.counts_per_rev / (2 * np.pi)))) % enc.counts_per_rev
                       for i in range(2)] for j in range(config.legs)]
            r = fw.tick(counts, float(phi))
            n_i.append(r["instructions"])
            n_c.append(r["cycles"])
    budget = boot["core_hz"] // config.rate_int
    stats = lambda v: {"min": int(np.min(v)), "median": int(np.median(v)), "max": int(np.max(v))}
    return {"ticks": ticks, "instructions_per_tick": stats(n_i), "cycles_per_tick": stats(n_c),
            "cycle_budget_per_tick": int(budget), "utilisation_max": round(float(np.max(n_c)) / budget, 5),
            # the whole example firmware (its one translation unit with the header: tables once)
            "image_bytes": {"text": text_b, "data": data_b, "bss": bss_b},
            "boot": {"instructions": boot["instructions"], "cycles": boot["cycles"], "self_test": boot["self_test"],
                     "core_hz": boot["core_hz"]},
            "cycle_model": CYCLE_MODEL}


def resource_report(model, config, header_text: str) -> dict:
    """Flash, RAM, stack, instructions per call and double-precision check, for report.json."""
    if config.scalar != "float":
        raise InputError("--report measures the float (firmware) header: set firmware.scalar = \"float\"")
    try:
        import elftools
        import unicorn
        del elftools, unicorn  # present: the emulator below imports what it needs
    except ImportError as exc:
        raise InputError(f"--report emulates the Cortex-M4F and needs {exc.name}: pip install 'modelgen[firmware]'") \
            from None
    leg = bool(model.extras.get("leg"))
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        header = tmp / f"{config.prefix}.h"
        header.write_text(header_text)
        gyro = config.estimator.kind != "differences"
        cb = cross_build(header, config.prefix, leg, tmp, gyro)
        cpu = CortexM4(cb.elf)
        nx = len(model.states)
        x_eq, u_eq = equilibrium_values(model, config.parameters)
        x = np.array(x_eq, float)
        x[: nx // 2] += 0.05
        px, pu, pout = cpu.write_floats(0, x), cpu.write_floats(256, u_eq), cpu.zero(512, 64)
        calls, cycles = {}, {}
        for name, args in (("forward_dynamics", (px, pu, pout)), ("lqr_control", (px, pout)), ("energy", (px, pout))):
            calls[name] = instructions_per_call(cpu, f"emu_{name}", *args)
            cycles[name] = cpu.cycles
        if leg:
            th = FiveBarLeg(config.parameters["L1"], config.parameters["L2"]).inverse_numeric(x[0], x[1], x[2])
            est = cpu.zero(768, 64)
            pin = cpu.write_floats(1024, [float(th[0]), float(th[1]), x[2], *([x[5]] if gyro else [])])
            cpu.call("emu_controller_step", est, pin, pout)  # first tick initialises the estimator
            calls["controller_step"] = instructions_per_call(cpu, "emu_controller_step", est, pin, pout)
            cycles["controller_step"] = cpu.cycles
        sym = lambda n: cb.symbols.get(n, (0, 0))[1]
        out = {
            "target": "Cortex-M4F (STM32F303VC class), " + " ".join(C_FLAGS[:4]) + " -O2",
            "instructions_per_call": calls,
            "cycles_per_call": cycles,
            "stack_bytes": {k.replace("emu_", ""): v for k, v in sorted(cb.stack.items())},
            "code_bytes": {k.replace("emu_", ""): sym(k) for k in sorted(cb.symbols) if k.startswith("emu_")},
            "image_bytes": cb.size,
            "heap_bytes": 0 if "malloc" not in cb.symbols else None,
            "double_precision_instructions": len(double_precision_uses(cb.objdump)),
        }
    if leg and config.prefix == "minitaur" and config.encoder is not None:
        out["firmware_tick"] = firmware_tick_report(header_text, config, np.asarray(x_eq, float))
    else:
        out["firmware_tick"] = None  # examples/firmware is written for the minitaur prefix and its encoders
    out["cycle_model"] = CYCLE_MODEL
    return out


EXAMPLE = EXAMPLES / "firmware"


def build_example_firmware(generated: Path, build: Path, std: str = "c99") -> Path:
    """make -C examples/firmware against the header in ``generated``; returns the ELF."""
    missing = toolchain_missing()
    if missing:
        raise InputError(missing)
    build.mkdir(parents=True, exist_ok=True)
    r = subprocess.run(["make", "--no-print-directory", "-B", "-C", str(EXAMPLE), f"GENERATED={generated}",
                        f"BUILD={build}", f"STD={std}"], capture_output=True, text=True)
    if r.returncode != 0:
        raise RuntimeError(f"building the example firmware failed:\n{r.stdout}\n{r.stderr}")
    return build / "firmware.elf"
