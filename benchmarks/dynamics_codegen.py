"""Forward dynamics C from three generators, side by side, on the Minitaur stance model:

- CasADi: the paper's Lagrangian written directly in CasADi's SX API (eq. 7-12; not from
  modelgen's expressions), M and the right-hand side by AD, the solve by CasADi, C by its
  CodeGenerator;
- sympy cse + ccode of M \\ (Q - h) (the usual hand route);
- modelgen's header, with its inline polynomial sincos, and a variant with glibc's sin/cos.

Same parameter values and compiler. Reports, per generator: instructions per call (callgrind,
libm included; deterministic) and ns per call, min and median of 5 interleaved runs, for
independent calls (inputs from a table) and dependent calls (each output nudges the next input,
as RK4 stages do), at gcc -O2 and at -O3 -march=native. Then the same three generators in
single precision on the firmware target (Cortex-M4F, arm-none-eabi-gcc -O2, newlib's sinf/cosf for
CasADi and sympy, modelgen's inline sincos), cycles per call under the emulator's cycle model
(modelgen.codegen.emulator.CYCLE_MODEL), min / median / max over 16 states. Issue 13's targets: modelgen
at least 1.5x faster than CasADi in time for dependent calls at -O2 and in M4F cycles.
"""
import re
import shutil
import statistics
import subprocess
import sys
import tempfile
from pathlib import Path

import casadi as ca
import sympy as sp

from modelgen.symbolic import models
from modelgen.build import build_outputs
from modelgen.config import builtin
from modelgen.symbolic.mechanics import derive

N_CALLS = 1000
N_TIMED = 2_000_000

DRIVER = r"""
#include <stdio.h>
#include <stdlib.h>
#include <time.h>
#include "casadi_fd.h"
#include "MG_HEADER"
void sympy_fd(const double *x, const double *u, double *xdot);
__attribute__((noinline)) void casadi_call(const double *x, const double *u, double *xdot) {
    const double *arg[2] = {x, u}; double *res[1] = {xdot}; casadi_int iw[CASADI_SZ_IW]; double w[CASADI_SZ_W];
    casadi_fd(arg, res, iw, w, 0);
}
__attribute__((noinline)) void mg_call(const double *x, const double *u, double *xdot) {
    mg_plant_forward_dynamics(x, u, xdot);
}
__attribute__((noinline)) void sympy_call(const double *x, const double *u, double *xdot) { sympy_fd(x, u, xdot); }
static double X[64][6], U[64][2];
int main(int argc, char **argv) {
    int which = argv[1][0] - '0', n = atoi(argv[2]), dependent = argc > 3, i, k;
    double xdot[6], acc = 0, x[6];
    void (*f)(const double *, const double *, double *) = which == 0 ? casadi_call : which == 1 ? sympy_call : mg_call;
    for (i = 0; i < 64; ++i) {
        for (k = 0; k < 6; ++k) X[i][k] = (k == 0 ? 0.2 : k == 2 ? 1.5707963 : 0.0) + 0.01 * ((i * 7 + k * 3) % 11 - 5);
        U[i][0] = 49.0 + (i % 5); U[i][1] = 0.1 * (i % 7 - 3);
    }
    for (k = 0; k < 6; ++k) x[k] = X[0][k];
    struct timespec t0, t1;
    clock_gettime(CLOCK_MONOTONIC, &t0);
    if (dependent) {
        for (i = 0; i < n; ++i) { f(x, U[0], xdot); for (k = 0; k < 6; ++k) x[k] += 1e-9 * xdot[k]; }
        acc = x[5];
    } else {
        for (i = 0; i < n; ++i) { f(X[i & 63], U[i & 63], xdot); acc += xdot[5]; }
    }
    clock_gettime(CLOCK_MONOTONIC, &t1);
    printf("%.3f %g\n", ((t1.tv_sec - t0.tv_sec) * 1e9 + (t1.tv_nsec - t0.tv_nsec)) / n, acc);
    return 0;
}
"""


def casadi_source(values, d: Path, real: str = "double"):
    """The Minitaur stance Lagrangian (paper eq. 7-12) in SX: T, U and the input power."""
    m, I_b, L, g = (values[k] for k in ("m", "I_b", "L", "g"))
    q, qd, u = ca.SX.sym("q", 3), ca.SX.sym("qd", 3), ca.SX.sym("u", 2)
    l, gamma, phi = q[0], q[1], q[2]
    x_cm = -l * ca.sin(gamma) + L / 2 * ca.cos(phi)
    y_cm = l * ca.cos(gamma) + L / 2 * ca.sin(phi)
    vx, vy = ca.jtimes(x_cm, q, qd), ca.jtimes(y_cm, q, qd)
    T = m / 2 * (vx**2 + vy**2) + I_b / 2 * qd[2] ** 2
    Lag = T - m * g * y_cm
    Q = ca.vertcat(u[0], u[1], -u[1])  # tau on beta = gamma - phi, F on l
    dL_dqd = ca.gradient(Lag, qd)
    M = ca.jacobian(dL_dqd, qd)
    rhs = ca.gradient(Lag, q) - ca.jacobian(dL_dqd, q) @ qd + Q
    f = ca.Function("casadi_fd", [ca.vertcat(q, qd), u], [ca.vertcat(qd, ca.solve(M, rhs))])
    cg = ca.CodeGenerator("casadi_fd.c", {"with_header": True, "casadi_real": real})
    cg.add(f)
    cg.generate(str(d) + "/")
    if real == "float":  # CasADi prints sin/cos whatever casadi_real is: the float calls, as firmware would
        c = (d / "casadi_fd.c").read_text()
        (d / "casadi_fd.c").write_text(re.sub(r"\b(sin|cos)\(", r"\1f(", c))
    h = (d / "casadi_fd.h").read_text()
    (d / "casadi_fd.h").write_text(h + f"\n#define CASADI_SZ_W {max(f.sz_w(), 1)}\n#define CASADI_SZ_IW "
                                   f"{max(f.sz_iw(), 1)}\n")
    return f


def sympy_source(model, values, d: Path, real: str = "double"):
    eom = derive(model)
    subs = {model.symbol(k): v for k, v in values.items()}
    M, rhs = eom.M.subs(subs), (eom.Q - eom.h).subs(subs)
    qdd = M.LUsolve(rhs)
    names = {s: sp.Symbol(f"x[{i}]") for i, s in enumerate(model.states)}
    names.update({s: sp.Symbol(f"u[{i}]") for i, s in enumerate(model.inputs)})
    outs = [e.xreplace(names) for e in list(model.velocities) + list(qdd)]
    reps, red = sp.cse(outs)
    from sympy.codegen.ast import float32, real as sp_real
    aliases = {sp_real: float32} if real == "float" else {}
    code = lambda e: sp.ccode(e, standard="C99", type_aliases=aliases)
    lines = ["#include <math.h>", f"void sympy_fd(const {real} *x, const {real} *u, {real} *xdot);",
             f"void sympy_fd(const {real} *x, const {real} *u, {real} *xdot) {{"]
    lines += [f"    const {real} {s} = {code(e)};" for s, e in reps]
    lines += [f"    xdot[{i}] = {code(e)};" for i, e in enumerate(red)]
    (d / "sympy_fd.c").write_text("\n".join(lines) + "\n}\n")


def glibc_variant(header: str) -> str:
    """modelgen's header with its polynomial sincos replaced by glibc's sin and cos."""
    start = header.index("static inline void mg_plant_sincos(")
    body_start = header.index("{", start)
    depth, i = 0, body_start
    while True:
        depth += {"{": 1, "}": -1}.get(header[i], 0)
        if depth == 0:
            break
        i += 1
    return header[:body_start] + "{\n    *s_out = sin(x);\n    *c_out = cos(x);\n}" + header[i + 1:]


def callgrind_ir(exe: Path, which: int, fn: str) -> float:
    out = exe.parent / f"cg.{which}"
    r = subprocess.run(["valgrind", "--tool=callgrind", f"--callgrind-out-file={out}", f"--toggle-collect={fn}",
                        str(exe), str(which), str(N_CALLS)], capture_output=True)
    if r.returncode != 0:  # e.g. -march=native code valgrind cannot decode
        return float("nan")
    total = int(re.search(r"^summary:\s+(\d+)", out.read_text(), re.M).group(1))
    return total / N_CALLS


def timed(exe: Path, which: int, dependent: bool) -> float:
    args = [str(exe), str(which), str(N_TIMED)] + (["dep"] if dependent else [])
    return float(subprocess.run(args, capture_output=True, text=True, check=True).stdout.split()[0])


M4F_DRIVER = r"""
#include "casadi_fd.h"
#include "mg_plant.h"
void sympy_fd(const float *x, const float *u, float *xdot);
void emu_casadi(const float *x, const float *u, float *xdot);
void emu_sympy(const float *x, const float *u, float *xdot);
void emu_mg(const float *x, const float *u, float *xdot);
void emu_casadi(const float *x, const float *u, float *xdot) {
    const float *arg[2]; float *res[1]; casadi_int iw[CASADI_SZ_IW]; float w[CASADI_SZ_W];
    arg[0] = x; arg[1] = u; res[0] = xdot;
    casadi_fd(arg, res, iw, w, 0);
}
void emu_sympy(const float *x, const float *u, float *xdot) { sympy_fd(x, u, xdot); }
void emu_mg(const float *x, const float *u, float *xdot) { mg_plant_forward_dynamics(x, u, xdot); }
"""


def m4f_cycles(model, cfg, d: Path) -> dict | None:
    """{generator: [cycles per call at 16 states]} on the Cortex-M4F emulator, or None without
    the cross toolchain or the emulator."""
    import dataclasses
    import numpy as np
    from modelgen.codegen import firmware
    if firmware.toolchain_missing():
        return None
    import importlib.util
    if importlib.util.find_spec("elftools") is None or importlib.util.find_spec("unicorn") is None:
        return None
    casadi_source(cfg.parameters, d, "float")
    sympy_source(model, cfg.parameters, d, "float")
    plant = dataclasses.replace(cfg.with_scalar("float"), prefix="mg_plant")
    (d / "mg_plant.h").write_text(build_outputs(model, plant)[0]["mg_plant.h"])
    (d / "m4f.c").write_text(M4F_DRIVER)
    flags = [*firmware.CPU_FLAGS, "-std=c99", "-O2", "-fno-math-errno", "-ffunction-sections", "-fdata-sections"]
    objs = []
    for src in ("m4f.c", "casadi_fd.c", "sympy_fd.c"):
        obj = d / (src[:-2] + ".o")
        subprocess.run(["arm-none-eabi-gcc", *flags, "-I", str(d), "-c", str(d / src), "-o", str(obj)], check=True)
        objs.append(str(obj))
    elf = d / "m4f.elf"
    subprocess.run(["arm-none-eabi-gcc", *firmware.CPU_FLAGS, "-T", str(firmware.LINKER_SCRIPT), "-nostartfiles",
                    "-specs=nano.specs", "-specs=nosys.specs", "-Wl,--gc-sections", "-Wl,--entry=emu_mg",
                    *[f"-Wl,--undefined=emu_{g}" for g in ("casadi", "sympy", "mg")], *objs, "-o", str(elf), "-lm"],
                   check=True)
    doubles = firmware.double_precision_uses(subprocess.run(["arm-none-eabi-objdump", "-d", str(elf)], capture_output=True,
                                                            text=True, check=True).stdout)
    if doubles:
        raise RuntimeError(f"double precision left in the M4F image: {doubles[:3]}")
    cpu = firmware.CortexM4(elf)
    from modelgen.symbolic.linearization import equilibrium_values
    x_eq, u_eq = equilibrium_values(model, cfg.parameters)
    rng = np.random.default_rng(0)
    out = {"casadi": [], "sympy": [], "mg": []}
    for _ in range(16):
        x = np.asarray(x_eq, float) + rng.uniform(-0.05, 0.05, 6)
        u = np.asarray(u_eq, float) + rng.uniform(-1, 1, 2)
        px, pu, pout = cpu.write_floats(0, x), cpu.write_floats(256, u), cpu.zero(512, 64)
        ref = None
        for g in out:
            firmware.instructions_per_call(cpu, f"emu_{g}", px, pu, pout)
            out[g].append(cpu.cycles)
            got = cpu.read_floats(pout, 6)
            ref = got if ref is None else ref
            if not np.allclose(got, ref, rtol=1e-3, atol=1e-3):  # float roundings only: a check that all compute the same
                raise RuntimeError(f"{g} disagrees with casadi on the M4F: {got} vs {ref}")
    return out


def main():
    if shutil.which("valgrind") is None:
        sys.exit("valgrind not found (Debian package valgrind)")
    import dataclasses
    model, cfg = models.get("minitaur"), builtin("minitaur")
    with tempfile.TemporaryDirectory() as tmp:
        d = Path(tmp)
        casadi_source(cfg.parameters, d)
        sympy_source(model, cfg.parameters, d)
        plant = dataclasses.replace(cfg.with_scalar("double"), prefix="mg_plant")
        header = build_outputs(model, plant)[0]["mg_plant.h"]
        (d / "mg_plant.h").write_text(header)
        (d / "mg_glibc.h").write_text(glibc_variant(header))
        exes = {}
        for opt in ("-O2", "-O3 -march=native"):
            for variant, hdr in (("inline sincos", "mg_plant.h"), ("glibc sin/cos", "mg_glibc.h")):
                src = d / f"driver_{len(exes)}.c"
                src.write_text(DRIVER.replace("MG_HEADER", hdr))
                exe = d / f"bench_{len(exes)}"
                subprocess.run(["gcc", *opt.split(), "-I", str(d), str(src), str(d / "casadi_fd.c"),
                                str(d / "sympy_fd.c"), "-o", str(exe), "-lm"], check=True)
                exes[(opt, variant)] = exe
        generators = [(0, "CasADi (SX Lagrangian)", "casadi_call"), (1, "sympy cse + ccode", "sympy_call"),
                      (2, "modelgen", "mg_call")]
        for opt in ("-O2", "-O3 -march=native"):
            print(f"\nminitaur forward dynamics, gcc {opt}, double")
            print(f"  {'generator':34s} {'instr/call':>10s}  {'independent ns min/med':>22s}  "
                  f"{'dependent ns min/med':>20s}  dependent vs CasADi")
            rows = []
            for variant in ("inline sincos", "glibc sin/cos"):
                exe = exes[(opt, variant)]
                for which, name, fn in generators:
                    if which != 2 and variant != "inline sincos":
                        continue
                    label = name + (f" ({variant})" if which == 2 else "")
                    ind, dep = [], []
                    for _ in range(5):
                        ind.append(timed(exe, which, False))
                        dep.append(timed(exe, which, True))
                    rows.append((label, callgrind_ir(exe, which, fn), ind, dep))
            base = min(rows[0][3])
            for label, ir, ind, dep in rows:
                print(f"  {label:34s} {ir:10.1f}  {min(ind):9.1f} / {statistics.median(ind):9.1f}  "
                      f"{min(dep):9.1f} / {statistics.median(dep):8.1f}  {min(dep) / base:.2f}x")
        m4f = m4f_cycles(model, cfg, d)
    if m4f is None:
        print("\nCortex-M4F: skipped (needs arm-none-eabi-gcc and pip install 'modelgen[firmware]')")
    else:
        print("\nminitaur forward dynamics on the Cortex-M4F (float, arm-none-eabi-gcc -O2), cycles per call "
              "(modelled), 16 states")
        base = statistics.median(m4f["casadi"])
        for g, label in (("casadi", "CasADi (SX Lagrangian), newlib sinf/cosf"), ("sympy", "sympy cse + ccode, newlib"),
                         ("mg", "modelgen (inline sincos)")):
            v = m4f[g]
            print(f"  {label:42s} {min(v):6d} / {int(statistics.median(v)):6d} / {max(v):6d}   "
                  f"{statistics.median(v) / base:.2f}x CasADi")
    print("\ntargets (issue 13): modelgen's dependent-call time at -O2 and its M4F cycles at most 1/1.5 of CasADi's")


if __name__ == "__main__":
    main()
