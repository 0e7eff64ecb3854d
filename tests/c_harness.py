"""Compile generated headers into shared libraries and call them through ctypes."""
from __future__ import annotations

import ctypes
import subprocess
from pathlib import Path

import numpy as np

STRICT = ["-std=c99", "-Wall", "-Wextra", "-Wpedantic", "-Werror", "-Wconversion",
          "-Wdouble-promotion", "-Wshadow"]


def wrapper_source(header: Path, prefix: str, functions: list[str]) -> str:
    """Non-inline wrappers with a flat ABI (pointers to the scalar type)."""
    r = f"{prefix}_real"
    lines = [f'#include "{header.name}"']
    sigs = {
        "forward_dynamics": (f"int w_forward_dynamics(const {r} *x, const {r} *u, {r} *xdot)",
                             f"return {prefix}_forward_dynamics(x, u, xdot);"),
        "lqr_control": (f"int w_lqr_control(const {r} *x, {r} *u)", f"return {prefix}_lqr_control(x, u);"),
        "energy": (f"{r} w_energy(const {r} *x)", f"return {prefix}_energy(x);"),
        "ground_reaction_force": (f"void w_ground_reaction_force(const {r} *x, const {r} *u, {r} *grf)",
                                  f"{prefix}_ground_reaction_force(x, u, grf);"),
        "leg_from_motors": (f"int w_leg_from_motors({r} t1, {r} t2, {r} phi, {r} *out)",
                            f"return {prefix}_leg_from_motors(t1, t2, phi, &out[0], &out[1]);"),
        "motors_from_leg": (f"int w_motors_from_leg({r} l, {r} gamma, {r} phi, {r} *theta)",
                            f"return {prefix}_motors_from_leg(l, gamma, phi, theta);"),
        "motor_torques": (f"int w_motor_torques({r} l, {r} F, {r} tau, {r} *mt)",
                          f"return {prefix}_motor_torques(l, F, tau, mt);"),
        "virtual_inputs": (f"int w_virtual_inputs({r} l, {r} t1, {r} t2, {r} *v)",
                           f"return {prefix}_virtual_inputs(l, t1, t2, v);"),
        "self_test": ("int w_self_test(void)", f"return {prefix}_self_test();"),
        "estimator": ("unsigned long w_estimator_size(void)", f"return (unsigned long)sizeof({prefix}_estimator);"),
        "estimator_reset": ("void w_estimator_reset(void *est)", f"{prefix}_estimator_reset(({prefix}_estimator *)est);"),
        "kalman": (f"void w_kalman_tick({r} *xhat, const {r} *m, const {r} *u)",
                   f"{{ {r} y[{prefix.upper()}_KF_NY]; {prefix}_kalman_measurement(m[0], m[1], m[2], m[3], y); "
                   f"{prefix}_kalman_correct(xhat, y, {prefix}_kf_L); {prefix}_kalman_predict(xhat, u); }}"),
        "estimator_state": (f"int w_estimator_state(void *est, {r} *x)",
                            f"return {prefix}_estimator_state((const {prefix}_estimator *)est, x);"),
        "controller_step_leg": (f"int w_controller_step(void *est, const {r} *m, {r} *out)",
                                f"return {prefix}_controller_step(({prefix}_estimator *)est, m[0], m[1], m[2], out);"),
        "controller_step_gyro": (f"int w_controller_step(void *est, const {r} *m, {r} *out)",
                                 f"return {prefix}_controller_step(({prefix}_estimator *)est, m[0], m[1], m[2], m[3], "
                                 "out);"),
        "estimator_rest": (f"int w_estimator_rest(void *est, const {r} *m, {r} *out)",
                           f"return {prefix}_estimator_rest(({prefix}_estimator *)est, m[0], m[1], m[2], m[3], out);"),
        "controller_step": (f"int w_controller_step(void *est, const {r} *m, {r} *out)",
                            f"return {prefix}_controller_step(({prefix}_estimator *)est, m, out);"),
        "schedule_at": (f"int w_schedule_at({r} value, {r} *K, {r} *x_eq, {r} *u_eq)",
                        f"return {prefix}_schedule_at(value, ({r} (*)[{prefix.upper()}_N_STATES])K, x_eq, u_eq);"),
        "lqr_control_at": (f"int w_lqr_control_at({r} value, const {r} *x, {r} *u)",
                           f"return {prefix}_lqr_control_at(value, x, u);"),
        "set_delta": (f"int w_set_delta(void *est, {r} value)",
                      f"return {prefix}_set_delta(({prefix}_estimator *)est, value);"),
        "library_select": (f"int w_library_select(const {r} *x)", f"return (int){prefix}_library_select(x);"),
        "library_torques": (f"void w_library_torques(int code, int k, const {r} *x, {r} *out)",
                            f"{prefix}_library_torques((int32_t)code, (int32_t)k, x, out);"),
        "library_lqr_cost": (f"{r} w_library_lqr_cost(const {r} *x)", f"return {prefix}_library_lqr_cost(x);"),
        "encoder_angle": (f"int w_encoder_angle(unsigned int count, int k, {r} *angle)",
                          f"return {prefix}_encoder_angle((uint32_t)count, &{prefix}_encoder_calibration_default[k], "
                          "angle);"),
    }
    for name in functions:
        sig, call = sigs[name]
        lines += [f"{sig};", f"{sig} {{ {call} }}"]
    return "\n".join(lines) + "\n"


def compile_library(header: Path, prefix: str, functions: list[str], out_dir: Path, compiler: str = "gcc",
                    extra: list[str] = ()) -> Path:
    src = out_dir / f"wrap_{prefix}.c"
    src.write_text(wrapper_source(header, prefix, functions))
    lib = out_dir / f"lib{prefix}_{compiler}_{abs(hash(tuple(extra)))}.so"
    cmd = [compiler, *STRICT, "-Wmissing-prototypes", "-O2", "-fPIC", "-shared", *extra, "-I", str(header.parent),
           str(src), "-o", str(lib), "-lm"]
    r = subprocess.run(cmd, capture_output=True, text=True)
    if r.returncode != 0:
        raise AssertionError(f"{' '.join(cmd)} failed:\n{r.stderr}")
    return lib


class CLib:
    def __init__(self, path: Path, scalar: str):
        self.lib = ctypes.CDLL(str(path))
        self.dtype = np.float32 if scalar == "float" else np.float64
        self.ct = ctypes.c_float if scalar == "float" else ctypes.c_double
        if hasattr(self.lib, "w_energy"):
            self.lib.w_energy.restype = self.ct

    def _ptr(self, a):
        return a.ctypes.data_as(ctypes.POINTER(self.ct))

    def arr(self, v):
        return np.ascontiguousarray(v, dtype=self.dtype)

    def forward_dynamics(self, x, u, fill=0.0):
        x, u = self.arr(x), self.arr(u)
        out = np.full_like(x, fill)
        self.status = int(self.lib.w_forward_dynamics(self._ptr(x), self._ptr(u), self._ptr(out)))
        return out

    def lqr_control(self, x, nu):
        x = self.arr(x)
        out = np.zeros(nu, self.dtype)
        self.status = int(self.lib.w_lqr_control(self._ptr(x), self._ptr(out)))
        return out

    def energy(self, x):
        x = self.arr(x)
        return float(self.lib.w_energy(self._ptr(x)))

    def ground_reaction_force(self, x, u):
        x, u = self.arr(x), self.arr(u)
        out = np.zeros(2, self.dtype)
        self.lib.w_ground_reaction_force(self._ptr(x), self._ptr(u), self._ptr(out))
        return out

    def _leg(self, name, a, b, c):
        out = np.full(2, np.nan, self.dtype)
        status = getattr(self.lib, name)(self.ct(a), self.ct(b), self.ct(c), self._ptr(out))
        return status, out

    def leg_from_motors(self, t1, t2, phi):
        return self._leg("w_leg_from_motors", t1, t2, phi)

    def motors_from_leg(self, l, gamma, phi):
        return self._leg("w_motors_from_leg", l, gamma, phi)

    def motor_torques(self, l, F, tau):
        return self._leg("w_motor_torques", l, F, tau)

    def virtual_inputs(self, l, t1, t2):
        return self._leg("w_virtual_inputs", l, t1, t2)

    def self_test(self) -> int:
        return int(self.lib.w_self_test())

    def new_estimator(self):
        self.lib.w_estimator_size.restype = ctypes.c_ulong
        est = ctypes.create_string_buffer(int(self.lib.w_estimator_size()))
        self.lib.w_estimator_reset(est)
        return est

    def estimator_reset(self, est):
        self.lib.w_estimator_reset(est)

    def kalman_tick(self, xhat, m, u):
        """The header's Kalman filter over one tick: measurement (l, gamma, phi, gyro), corrector,
        predictor with the delivered absolute u; returns the next a-priori estimate."""
        xhat = self.arr(xhat).copy()
        self.lib.w_kalman_tick(self._ptr(xhat), self._ptr(self.arr(m)), self._ptr(self.arr(u)))
        return xhat.astype(float)

    def estimator_state(self, est, nx):
        """The state the law acted on at the last tick (NaN before the first accepted sample)."""
        x = np.full(nx, np.nan, self.dtype)
        self.lib.w_estimator_state(est, self._ptr(x))
        return x.astype(float)

    def controller_step(self, est, m, n_out):
        m = self.arr(m)
        out = np.full(n_out, np.nan, self.dtype)
        status = self.lib.w_controller_step(est, self._ptr(m), self._ptr(out))
        return out.astype(float), int(status)

    def estimator_rest(self, est, m, n_out):
        m = self.arr(m)
        out = np.full(n_out, np.nan, self.dtype)
        status = self.lib.w_estimator_rest(est, self._ptr(m), self._ptr(out))
        return out.astype(float), int(status)

    def schedule_at(self, value, nu, nx):
        K, x_eq, u_eq = np.full((nu, nx), np.nan, self.dtype), np.full(nx, np.nan, self.dtype), np.full(nu, np.nan, self.dtype)
        status = int(self.lib.w_schedule_at(self.ct(value), self._ptr(K), self._ptr(x_eq), self._ptr(u_eq)))
        return status, K.astype(float), x_eq.astype(float), u_eq.astype(float)

    def lqr_control_at(self, value, x, nu):
        x = self.arr(x)
        out = np.zeros(nu, self.dtype)
        self.status = int(self.lib.w_lqr_control_at(self.ct(value), self._ptr(x), self._ptr(out)))
        return out

    def set_delta(self, est, value) -> int:
        return int(self.lib.w_set_delta(est, self.ct(value)))

    def library_select(self, x) -> int:
        return int(self.lib.w_library_select(self._ptr(self.arr(x))))

    def library_torques(self, code, k, x):
        out = np.full(2, np.nan, self.dtype)
        self.lib.w_library_torques(ctypes.c_int(code), ctypes.c_int(k), self._ptr(self.arr(x)), self._ptr(out))
        return out.astype(float)

    def library_lqr_cost(self, x) -> float:
        self.lib.w_library_lqr_cost.restype = self.ct
        return float(self.lib.w_library_lqr_cost(self._ptr(self.arr(x))))

    def encoder_angle(self, count, k):
        out = np.full(1, np.nan, self.dtype)
        status = self.lib.w_encoder_angle(ctypes.c_uint(count), ctypes.c_int(k), self._ptr(out))
        return int(status), float(out[0])
