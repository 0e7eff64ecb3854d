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

from modelgen import ROOT
from modelgen.errors import InputError

CPU_FLAGS = ["-mcpu=cortex-m4", "-mthumb", "-mfpu=fpv4-sp-d16", "-mfloat-abi=hard"]
C_FLAGS = CPU_FLAGS + ["-std=c99", "-O2", "-fno-math-errno", "-ffunction-sections", "-fdata-sections",
                       "-Wall", "-Wextra", "-Wpedantic", "-Wconversion", "-Wshadow", "-Wdouble-promotion", "-Werror"]
LINKER_SCRIPT = ROOT / "examples" / "firmware" / "stm32f303vc.ld"
FLASH, FLASH_SIZE = 0x08000000, 256 * 1024
RAM, RAM_SIZE = 0x20000000, 64 * 1024
STOP = 0x0803FF00  # return address: a halt inside flash


def toolchain_missing() -> str | None:
    for tool in ("arm-none-eabi-gcc", "arm-none-eabi-objdump", "arm-none-eabi-size"):
        if shutil.which(tool) is None:
            return f"{tool} not found (Debian packages gcc-arm-none-eabi, libnewlib-arm-none-eabi)"
    return None


def emu_source(prefix: str, leg: bool) -> str:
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
                  f"{{ return {prefix}_controller_step(est, in[0], in[1], in[2], tau); }}"]
    return "\n".join(lines) + "\n"


@dataclass
class CrossBuild:
    elf: Path
    objdump: str            # disassembly of the controller code (our object only)
    stack: dict             # function -> bytes (-fstack-usage)
    size: dict              # text, data, bss of the linked ELF
    symbols: dict           # name -> (address, size)


def cross_build(header: Path, prefix: str, leg: bool, workdir: Path) -> CrossBuild:
    missing = toolchain_missing()
    if missing:
        raise InputError(missing)
    workdir.mkdir(parents=True, exist_ok=True)
    src = workdir / "emu.c"
    src.write_text(emu_source(prefix, leg))
    obj = workdir / "emu.o"
    elf = workdir / "emu.elf"
    run = lambda cmd: subprocess.run(cmd, capture_output=True, text=True, check=False)
    r = run(["arm-none-eabi-gcc", *C_FLAGS, "-fstack-usage", "-I", str(header.parent), "-c", str(src), "-o", str(obj)])
    if r.returncode != 0:
        raise RuntimeError(f"cross-compiling {header.name} failed:\n{r.stderr}")
    undefined = [f"-Wl,--undefined=emu_{n}" for n in ("forward_dynamics", "lqr_control", "energy", "controller_step")]
    r = run(["arm-none-eabi-gcc", *CPU_FLAGS, "-T", str(LINKER_SCRIPT), "-nostartfiles", "-specs=nano.specs",
             "-specs=nosys.specs", "-Wl,--gc-sections", "-Wl,--entry=emu_lqr_control", *undefined, str(obj), "-o",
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


class CortexM4:
    """The linked image under unicorn: ARMv7E-M, Thumb-2, FPv4-SP."""

    def __init__(self, elf: Path):
        import unicorn
        from elftools.elf.elffile import ELFFile
        from unicorn import arm_const as A

        self.A = A
        self.uc = unicorn.Uc(unicorn.UC_ARCH_ARM, unicorn.UC_MODE_THUMB | unicorn.UC_MODE_MCLASS)
        self.uc.ctl_set_cpu_model(A.UC_CPU_ARM_CORTEX_M4)
        self.uc.mem_map(FLASH, FLASH_SIZE)
        self.uc.mem_map(RAM, RAM_SIZE)
        with open(elf, "rb") as fh:
            e = ELFFile(fh)
            for seg in e.iter_segments():
                if seg["p_type"] == "PT_LOAD" and seg["p_memsz"]:
                    self.uc.mem_write(seg["p_vaddr"], seg.data().ljust(seg["p_memsz"], b"\0"))
            self.symbols = {s.name: s["st_value"] for sec in e.iter_sections() if sec.name == ".symtab"
                            for s in sec.iter_symbols()}
        self.uc.mem_write(STOP, b"\x00\xbe\x00\xbe")  # bkpt
        self.uc.reg_write(A.UC_ARM_REG_FPEXC, 0x40000000)
        self.scratch = RAM + RAM_SIZE // 2
        self.count = 0
        # One hook for the whole run: unicorn instruments code when it translates it, so a
        # hook added later would miss blocks translated before.
        self.uc.hook_add(unicorn.UC_HOOK_CODE, self._tick)

    def _tick(self, uc, address, size, user):
        self.count += 1

    def call(self, name: str, *pointers: int) -> int:
        A = self.A
        for reg, p in zip((A.UC_ARM_REG_R0, A.UC_ARM_REG_R1, A.UC_ARM_REG_R2, A.UC_ARM_REG_R3), pointers):
            self.uc.reg_write(reg, p)
        self.uc.reg_write(A.UC_ARM_REG_SP, RAM + RAM_SIZE // 2 - 64)
        self.uc.reg_write(A.UC_ARM_REG_LR, STOP | 1)
        self.uc.emu_start(self.symbols[name] | 1, STOP, count=1_000_000)
        return self.uc.reg_read(A.UC_ARM_REG_R0)

    def write_floats(self, offset: int, values) -> int:
        addr = self.scratch + offset
        self.uc.mem_write(addr, np.asarray(values, dtype="<f4").tobytes())
        return addr

    def read_floats(self, addr: int, n: int) -> np.ndarray:
        return np.frombuffer(bytes(self.uc.mem_read(addr, 4 * n)), dtype="<f4").astype(float)

    def zero(self, offset: int, nbytes: int) -> int:
        addr = self.scratch + offset
        self.uc.mem_write(addr, b"\0" * nbytes)
        return addr


def instructions_per_call(cpu: CortexM4, name: str, *pointers) -> int:
    cpu.count = 0
    cpu.call(name, *pointers)
    return cpu.count


def resource_report(model, config, header_text: str) -> dict:
    """Flash, RAM, stack, instructions per call and double-precision check, for report.json."""
    if config.scalar != "float":
        raise InputError("--report measures the float (firmware) header: set firmware.scalar = \"float\"")
    leg = bool(model.extras.get("leg"))
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        header = tmp / f"{config.prefix}.h"
        header.write_text(header_text)
        cb = cross_build(header, config.prefix, leg, tmp)
        cpu = CortexM4(cb.elf)
        nx = len(model.states)
        from modelgen.linearization import equilibrium_values
        x_eq, u_eq = equilibrium_values(model, config.parameters)
        x = np.array(x_eq, float)
        x[: nx // 2] += 0.05
        px, pu, pout = cpu.write_floats(0, x), cpu.write_floats(256, u_eq), cpu.zero(512, 64)
        calls = {"forward_dynamics": instructions_per_call(cpu, "emu_forward_dynamics", px, pu, pout),
                 "lqr_control": instructions_per_call(cpu, "emu_lqr_control", px, pout),
                 "energy": instructions_per_call(cpu, "emu_energy", px, pout)}
        if leg:
            from modelgen.kinematics import FiveBarLeg
            th = FiveBarLeg(config.parameters["L1"], config.parameters["L2"]).inverse_numeric(x[0], x[1], x[2])
            est = cpu.zero(768, 64)
            pin = cpu.write_floats(1024, [float(th[0]), float(th[1]), x[2]])
            cpu.call("emu_controller_step", est, pin, pout)  # first tick initialises the estimator
            calls["controller_step"] = instructions_per_call(cpu, "emu_controller_step", est, pin, pout)
        sym = lambda n: cb.symbols.get(n, (0, 0))[1]
        return {
            "target": "Cortex-M4F (STM32F303VC class), " + " ".join(C_FLAGS[:4]) + " -O2",
            "instructions_per_call": calls,
            "stack_bytes": {k.replace("emu_", ""): v for k, v in sorted(cb.stack.items())},
            "code_bytes": {k.replace("emu_", ""): sym(k) for k in sorted(cb.symbols) if k.startswith("emu_")},
            "image_bytes": cb.size,
            "heap_bytes": 0 if "malloc" not in cb.symbols else None,
            "double_precision_instructions": len(double_precision_uses(cb.objdump)),
        }
