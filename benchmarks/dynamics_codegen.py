"""Forward dynamics C from three generators, side by side: CasADi's CodeGenerator, sympy
cse + ccode (the usual hand route), and modelgen's header. Same model, same parameter
values, same compiler and flags (gcc -O2, double). Reports instructions per call under
callgrind (deterministic; libm included) and ns per call. Target: modelgen <= 0.5x CasADi.
"""
import re
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

import casadi as ca
import sympy as sp

from modelgen import models
from modelgen.build import build_outputs
from modelgen.config import builtin
from modelgen.mechanics import derive
from modelgen.numerics import casadi_model

N_CALLS = 1000
N_TIMED = 2_000_000

DRIVER = r"""
#include <stdio.h>
#include <time.h>
#include "casadi_fd.h"
#include "mg_plant.h"
void sympy_fd(const double *x, const double *u, double *xdot);
__attribute__((noinline)) void casadi_call(const double *x, const double *u, double *xdot) {
    const double *arg[2] = {x, u}; double *res[1] = {xdot}; casadi_int iw[1]; double w[CASADI_SZ_W];
    casadi_fd(arg, res, iw, w, 0);
}
__attribute__((noinline)) void mg_call(const double *x, const double *u, double *xdot) {
    mg_plant_forward_dynamics(x, u, xdot);
}
__attribute__((noinline)) void sympy_call(const double *x, const double *u, double *xdot) { sympy_fd(x, u, xdot); }
static double X[64][6], U[64][2];
int main(int argc, char **argv) {
    int which = argv[1][0] - '0', n = atoi(argv[2]), i, k;
    double xdot[6], acc = 0;
    void (*f)(const double *, const double *, double *) = which == 0 ? casadi_call : which == 1 ? sympy_call : mg_call;
    for (i = 0; i < 64; ++i) {
        for (k = 0; k < 6; ++k) X[i][k] = (k == 0 ? 0.2 : k == 2 ? 1.5707963 : 0.0) + 0.01 * ((i * 7 + k * 3) % 11 - 5);
        U[i][0] = 49.0 + (i % 5); U[i][1] = 0.1 * (i % 7 - 3);
    }
    struct timespec t0, t1;
    clock_gettime(CLOCK_MONOTONIC, &t0);
    for (i = 0; i < n; ++i) { f(X[i & 63], U[i & 63], xdot); acc += xdot[5]; }
    clock_gettime(CLOCK_MONOTONIC, &t1);
    printf("%.3f %g\n", ((t1.tv_sec - t0.tv_sec) * 1e9 + (t1.tv_nsec - t0.tv_nsec)) / n, acc);
    return 0;
}
"""


def casadi_source(model, values, d: Path):
    cm = casadi_model(model)
    x, u = ca.SX.sym("x", 6), ca.SX.sym("u", 2)
    p = [values[k] for k in cm.parameter_names]
    f = ca.Function("casadi_fd", [x, u], [cm.forward_dynamics(x, u, p)])
    cg = ca.CodeGenerator("casadi_fd.c", {"with_header": True})
    cg.add(f)
    cg.generate(str(d) + "/")
    sz_w = f.sz_w()
    h = (d / "casadi_fd.h").read_text()
    (d / "casadi_fd.h").write_text(h + f"\n#define CASADI_SZ_W {max(sz_w, 1)}\n")


def sympy_source(model, values, d: Path):
    eom = derive(model)
    subs = {model.symbol(k): v for k, v in values.items()}
    M, rhs = eom.M.subs(subs), (eom.Q - eom.h).subs(subs)
    qdd = M.LUsolve(rhs)
    names = {s: sp.Symbol(f"x[{i}]") for i, s in enumerate(model.states)}
    names.update({s: sp.Symbol(f"u[{i}]") for i, s in enumerate(model.inputs)})
    outs = [e.xreplace(names) for e in list(model.velocities) + list(qdd)]
    outs = [o.xreplace(names) for o in outs]
    reps, red = sp.cse(outs)
    lines = ["#include <math.h>", "void sympy_fd(const double *x, const double *u, double *xdot) {"]
    lines += [f"    const double {s} = {sp.ccode(e)};" for s, e in reps]
    lines += [f"    xdot[{i}] = {sp.ccode(e)};" for i, e in enumerate(red)]
    (d / "sympy_fd.c").write_text("\n".join(lines) + "\n}\n")


def callgrind_ir(exe: Path, which: int, fn: str) -> float:
    out = exe.parent / f"cg.{which}"
    subprocess.run(["valgrind", "--tool=callgrind", f"--callgrind-out-file={out}", f"--toggle-collect={fn}",
                    str(exe), str(which), str(N_CALLS)], check=True, capture_output=True)
    text = out.read_text()
    total = int(re.search(r"^summary:\s+(\d+)", text, re.M).group(1))
    return total / N_CALLS


def main():
    if shutil.which("valgrind") is None:
        sys.exit("valgrind not found (Debian package valgrind)")
    model, cfg = models.get("minitaur"), builtin("minitaur")
    with tempfile.TemporaryDirectory() as tmp:
        d = Path(tmp)
        casadi_source(model, cfg.parameters, d)
        sympy_source(model, cfg.parameters, d)
        plant = cfg.with_scalar("double")
        import dataclasses
        plant = dataclasses.replace(plant, prefix="mg_plant")
        (d / "mg_plant.h").write_text(build_outputs(model, plant)[0]["mg_plant.h"])
        (d / "driver.c").write_text(DRIVER.replace("#include <stdio.h>", "#include <stdio.h>\n#include <stdlib.h>"))
        exe = d / "bench"
        subprocess.run(["gcc", "-O2", "-I", str(d), str(d / "driver.c"), str(d / "casadi_fd.c"), str(d / "sympy_fd.c"),
                        "-o", str(exe), "-lm"], check=True)
        rows = []
        for which, name, fn in ((0, "CasADi CodeGenerator", "casadi_call"), (1, "sympy cse + ccode", "sympy_call"),
                                (2, "modelgen", "mg_call")):
            ir = callgrind_ir(exe, which, fn)
            ns = float(subprocess.run([str(exe), str(which), str(N_TIMED)], capture_output=True, text=True,
                                      check=True).stdout.split()[0])
            rows.append((name, ir, ns))
    base = rows[0][1]
    print("minitaur forward dynamics, gcc -O2, double; instructions per call (callgrind, libm included)")
    for name, ir, ns in rows:
        print(f"  {name:22s} {ir:8.1f} instructions  {ns:7.1f} ns/call  ratio to CasADi {ir / base:.2f}")
    print("target: modelgen <= 0.5x CasADi's instruction count")


if __name__ == "__main__":
    main()
