"""The Cortex-M4F emulator (unicorn): the cycle model of the instructions, a call harness for the
header's functions, and the example firmware image booted with its peripherals."""
from __future__ import annotations

import re
import struct
import subprocess
from pathlib import Path

import numpy as np

FLASH, FLASH_SIZE = 0x08000000, 256 * 1024
# the per-call analysis image (codegen.firmware.cross_build) holds the self-test in an object of
# its own, so a second copy of the header's static tables: it gets twice the part's flash
ANALYSIS_FLASH_SIZE = 2 * FLASH_SIZE


RAM, RAM_SIZE = 0x20000000, 64 * 1024


STOP = 0x0803FF00  # return address: a halt inside flash


class CortexM4:
    """The linked image under unicorn: ARMv7E-M, Thumb-2, FPv4-SP."""

    def __init__(self, elf: Path):
        import unicorn
        from elftools.elf.elffile import ELFFile
        from unicorn import arm_const as A

        self.A = A
        self.uc = unicorn.Uc(unicorn.UC_ARCH_ARM, unicorn.UC_MODE_THUMB | unicorn.UC_MODE_MCLASS)
        self.uc.ctl_set_cpu_model(A.UC_CPU_ARM_CORTEX_M4)
        self.uc.mem_map(FLASH, ANALYSIS_FLASH_SIZE)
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
        self.count = self.cycles = 0
        self.table, _ = disassembly_table(elf)
        self.prev_end = None
        # One hook for the whole run: unicorn instruments code when it translates it, so a
        # hook added later would miss blocks translated before.
        self.uc.hook_add(unicorn.UC_HOOK_CODE, self._tick)

    def _tick(self, uc, address, size, user):
        count_instruction(self, address, size)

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


FLASH_WAIT_STATES = 2        # RM0316: 48 < SYSCLK <= 72 MHz


BRANCH_REFILL = 2            # pipeline refill after a taken branch (Cortex-M4 TRM: P = 1..3)


EXCEPTION_ENTRY, EXCEPTION_EXIT, LAZY_FP_STACKING = 12, 10, 18


CYCLE_MODEL = (
    "Cortex-M4F cycle model (Cortex-M4 TRM instruction timings): 1 cycle per instruction except "
    "LDR/STR 2, LDRD/STRD 3, LDM/STM/PUSH/POP and VLDM/VSTM/VPUSH/VPOP 1 + registers (words), "
    "VLDR/VSTR 2, VMLA/VMLS/VFMA/VFMS/VNMLA/VNMLS/VFNMA/VFNMS 3, VDIV/VSQRT 14, MLA/MLS 2, "
    f"SDIV/UDIV 12 (worst case); every taken branch or return 1 + {BRANCH_REFILL} (refill) + "
    f"{FLASH_WAIT_STATES} flash wait states (72 MHz, prefetch on: sequential fetches hide them); "
    f"each data load from flash + {FLASH_WAIT_STATES}; SysTick entry {EXCEPTION_ENTRY} + exit "
    f"{EXCEPTION_EXIT} + lazy FP stacking {LAZY_FP_STACKING}. A model, not a measurement: no bus "
    "contention, no interrupt latency jitter.")


_RCC, _RCC_CR, _RCC_CFGR, _RCC_CFGR2 = 0x40021000, 0x40021000, 0x40021004, 0x4002102C


_FLASH_ACR, _IWDG_KR, _IWDG_PR, _IWDG_RLR = 0x40022000, 0x40003000, 0x40003004, 0x40003008


_SYST_CSR, _SYST_RVR, _CPACR = 0xE000E010, 0xE000E014, 0xE000ED88


def _register_words(operands: str) -> int:
    """Words moved by a register list such as {r4-r7, lr} or {d8-d9} or {s16-s23}."""
    inside = operands[operands.find("{") + 1: operands.find("}")]
    words = 0
    for item in inside.split(","):
        item = item.strip()
        if not item:
            continue
        width = 2 if item.startswith("d") else 1
        if "-" in item:
            a, b = item.split("-")
            words += width * (int(b.strip()[1:]) - int(a[1:]) + 1)
        else:
            words += width
    return words


_CONDS = ("eq", "ne", "cs", "hs", "cc", "lo", "mi", "pl", "vs", "vc", "hi", "ls", "ge", "lt", "gt", "le", "al")


def instruction_cycles(mnemonic: str, operands: str) -> int:
    """Issue cycles of one instruction under CYCLE_MODEL (taken-branch refills are added by the
    emulator, which sees where execution goes)."""
    m = mnemonic.split(".")[0]
    if len(m) > 3 and m[-2:] in _CONDS and m[:-2] in ("mov", "add", "sub", "ldr", "str", "vmov", "orr", "and",
                                                       "rsb", "movs", "adds", "subs", "mvn", "neg", "cmp"):
        m = m[:-2]
    if m in ("vdiv", "vsqrt"):
        return 14
    if m in ("vmla", "vmls", "vnmla", "vnmls", "vfma", "vfms", "vfnma", "vfnms"):
        return 3
    if m in ("vldr", "vstr"):
        return 2
    if m.startswith(("vpush", "vpop", "vldm", "vstm", "ldm", "stm", "push", "pop")):
        return 1 + _register_words(operands)
    if m in ("ldrd", "strd"):
        return 3
    if m.startswith(("ldr", "str")):
        return 2
    if m in ("sdiv", "udiv"):
        return 12
    if m in ("mla", "mls"):
        return 2
    return 1


def count_instruction(emu, address: int, size: int) -> None:
    """One executed instruction under CYCLE_MODEL: its issue cycles, plus the refill and flash
    wait states when execution did not continue at the next address (a taken branch)."""
    emu.count += 1
    emu.cycles += emu.table.get(address, ("?", 1))[1]
    if emu.prev_end is not None and address != emu.prev_end:
        emu.cycles += BRANCH_REFILL + FLASH_WAIT_STATES
    emu.prev_end = address + size


def disassembly_table(elf: Path) -> tuple[dict, set]:
    """{address: (mnemonic, cycles)} for every instruction of the image, and the WFI addresses."""
    text = subprocess.run(["arm-none-eabi-objdump", "-d", "--no-show-raw-insn", str(elf)], capture_output=True,
                          text=True, check=True).stdout
    table, wfi = {}, set()
    for line in text.splitlines():
        mt = re.match(r"\s+([0-9a-f]+):\t(\S+)\s*(.*)$", line)
        if not mt or mt.group(2).startswith("."):
            continue
        addr, mnem, ops = int(mt.group(1), 16), mt.group(2), mt.group(3)
        table[addr] = (mnem, instruction_cycles(mnem, ops))
        if mnem == "wfi":
            wfi.add(addr)
    return table, wfi


class Firmware:
    """The linked example firmware under unicorn, from Reset_Handler, with a minimal board:
    RCC whose oscillators report ready (HSE optional), FLASH_ACR, IWDG and SysTick registers
    that record what the firmware writes, and an NVIC model that delivers SysTick by calling
    the handler from the vector table (the handler is a plain AAPCS function on a Cortex-M,
    the hardware stacking being what the call replaces)."""

    def __init__(self, elf: Path, hse_ok: bool = True):
        import unicorn
        from elftools.elf.elffile import ELFFile
        from unicorn import arm_const as A

        self.A, self.hse_ok = A, hse_ok
        self.table, self.wfi = disassembly_table(elf)
        uc = self.uc = unicorn.Uc(unicorn.UC_ARCH_ARM, unicorn.UC_MODE_THUMB | unicorn.UC_MODE_MCLASS)
        uc.ctl_set_cpu_model(A.UC_CPU_ARM_CORTEX_M4)
        uc.mem_map(FLASH, FLASH_SIZE)
        uc.mem_map(RAM, 64 * 1024)
        uc.mem_map(0x40000000, 0x30000)   # APB1 (IWDG) .. AHB1 (RCC, FLASH interface)
        uc.mem_map(0xE000E000, 0x1000)    # system control space: SysTick, SCB
        with open(elf, "rb") as fh:
            e = ELFFile(fh)
            for seg in e.iter_segments():
                if seg["p_type"] == "PT_LOAD" and seg["p_filesz"]:
                    uc.mem_write(seg["p_paddr"], seg.data())
            self.symbols = {s.name: s["st_value"] for sec in e.iter_sections() if sec.name == ".symtab"
                            for s in sec.iter_symbols()}
        uc.mem_write(STOP, b"\x00\xbe\x00\xbe")
        uc.reg_write(A.UC_ARM_REG_FPEXC, 0x40000000)
        self.writes: list[tuple[int, int]] = []
        self.count = self.cycles = 0
        self.prev_end = None
        uc.hook_add(unicorn.UC_HOOK_CODE, self._code)
        uc.hook_add(unicorn.UC_HOOK_MEM_READ, self._rcc_read, begin=_RCC, end=_RCC + 0x40)
        uc.hook_add(unicorn.UC_HOOK_MEM_READ, self._flash_read, begin=FLASH, end=FLASH + FLASH_SIZE - 1)
        uc.hook_add(unicorn.UC_HOOK_MEM_WRITE, self._write, begin=0x40000000, end=0x4002FFFF)
        uc.hook_add(unicorn.UC_HOOK_MEM_WRITE, self._write, begin=0xE000E000, end=0xE000EFFF)

    def _code(self, uc, address, size, _):
        count_instruction(self, address, size)
        if address in self.wfi:
            uc.emu_stop()

    def _flash_read(self, uc, access, address, size, value, _):
        self.cycles += FLASH_WAIT_STATES

    def _rcc_read(self, uc, access, address, size, value, _):
        word = int.from_bytes(uc.mem_read(address & ~3, 4), "little")
        if address & ~3 == _RCC_CR:
            if word & (1 << 16) and self.hse_ok:
                word |= 1 << 17
            if word & (1 << 24):
                word |= 1 << 25
        elif address & ~3 == _RCC_CFGR:
            word = (word & ~0xC) | ((word & 3) << 2)
        uc.mem_write(address & ~3, word.to_bytes(4, "little"))

    def _write(self, uc, access, address, size, value, _):
        self.writes.append((address, value & 0xFFFFFFFF))

    def word(self, name: str, fmt: str = "<I") -> float:
        return struct.unpack(fmt, bytes(self.uc.mem_read(self.symbols[name], struct.calcsize(fmt))))[0]

    def last_write(self, address: int):
        return next((v for a, v in reversed(self.writes) if a == address), None)

    def boot(self, limit: int = 5_000_000) -> dict:
        """Reset_Handler to the main loop's WFI; what the firmware configured."""
        A, uc = self.A, self.uc
        sp, reset = (int.from_bytes(uc.mem_read(FLASH + 4 * i, 4), "little") for i in (0, 1))
        uc.reg_write(A.UC_ARM_REG_SP, sp)
        self.count = self.cycles = 0
        self.prev_end = None
        uc.emu_start(reset | 1, STOP, count=limit)
        pc = uc.reg_read(A.UC_ARM_REG_PC)
        self.wfi_at = pc
        cfgr = self.last_write(_RCC_CFGR) or 0
        return {"pc_at_wfi": pc in self.wfi, "instructions": self.count, "cycles": self.cycles,
                "self_test": self.word("control_self_test", "<i"), "core_hz": self.word("control_core_hz"),
                "pll_source_hse": bool(cfgr & (1 << 16)), "pll_mul": ((cfgr >> 18) & 0xF) + 2,
                "flash_acr": self.last_write(_FLASH_ACR), "cpacr": self.last_write(_CPACR),
                "systick_reload": self.last_write(_SYST_RVR), "systick_csr": self.last_write(_SYST_CSR),
                "iwdg": [v for a, v in self.writes if a in (_IWDG_KR, _IWDG_PR, _IWDG_RLR)]}

    def exception(self, vector: int, limit: int = 200_000) -> tuple[int, int, bool]:
        """Deliver exception ``vector`` (15 SysTick, 3 HardFault): (instructions, cycles, returned)."""
        A, uc = self.A, self.uc
        handler = int.from_bytes(uc.mem_read(FLASH + 4 * vector, 4), "little")
        saved = {r: uc.reg_read(r) for r in (A.UC_ARM_REG_R0, A.UC_ARM_REG_R1, A.UC_ARM_REG_R2, A.UC_ARM_REG_R3,
                                             A.UC_ARM_REG_R12, A.UC_ARM_REG_LR, A.UC_ARM_REG_SP)}
        uc.reg_write(A.UC_ARM_REG_SP, (saved[A.UC_ARM_REG_SP] - 26 * 4) & ~7)  # the frame with FP context
        uc.reg_write(A.UC_ARM_REG_LR, STOP | 1)
        self.count, self.cycles, self.prev_end = 0, EXCEPTION_ENTRY + LAZY_FP_STACKING, None
        uc.emu_start(handler, STOP, count=limit)
        returned = uc.reg_read(A.UC_ARM_REG_PC) == STOP
        self.cycles += EXCEPTION_EXIT if returned else 0
        for r, v in saved.items():
            uc.reg_write(r, v)
        return self.count, self.cycles, returned

    def tick(self, counts, pitch: float, pitch_rate: float = 0.0, at_rest: bool = False) -> dict:
        """One SysTick with the given encoder counts [leg][motor], IMU pitch and gyro rate (read
        only by a header whose estimator uses the gyro); ``at_rest``: the board says the robot is
        held still (read only by a header with the rest seed)."""
        uc = self.uc
        if "mailbox_at_rest" in self.symbols:
            uc.mem_write(self.symbols["mailbox_at_rest"], struct.pack("<I", 1 if at_rest else 0))
        elif at_rest:
            raise ValueError("this firmware has no rest input (its header has no rest seed)")
        uc.mem_write(self.symbols["mailbox_encoder"], struct.pack("<4H", *np.ravel(counts).astype(int)))
        uc.mem_write(self.symbols["mailbox_pitch"], struct.pack("<f", pitch))
        if "mailbox_pitch_rate" in self.symbols:  # linked only when the header reads the gyro
            uc.mem_write(self.symbols["mailbox_pitch_rate"], struct.pack("<f", pitch_rate))
        kicks_before = sum(1 for a, v in self.writes if a == _IWDG_KR and v == 0xAAAA)
        n, cycles, returned = self.exception(15)
        torque = np.frombuffer(bytes(uc.mem_read(self.symbols["mailbox_torque"], 16)), "<f4").astype(float)
        kicks = sum(1 for a, v in self.writes if a == _IWDG_KR and v == 0xAAAA) - kicks_before
        return {"torque": torque.reshape(2, 2), "status": self.word("control_status", "<i"), "instructions": n,
                "cycles": cycles, "returned": returned, "kicked": kicks == 1, "ticks": self.word("control_ticks")}

    def torques(self) -> np.ndarray:
        return np.frombuffer(bytes(self.uc.mem_read(self.symbols["mailbox_torque"], 16)), "<f4").astype(float)
