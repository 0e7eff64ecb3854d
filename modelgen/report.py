"""report.json: the design of a build (design.controller.ControllerDesign) as numbers, rounded
as the header's (design.gains.round_sig), and the build's summary lines."""
from __future__ import annotations

from pathlib import Path

import numpy as np

from modelgen.about import __version__
from modelgen.codegen import model_hash
from modelgen.design import lqr, precise
from modelgen.design.controller import ControllerDesign, loop_text
from modelgen.design.estimator import MEASUREMENTS, noise_sensors, rate_noise
from modelgen.design.gains import round_sig


def _num(v) -> float:
    """One report number, rounded as round_sig does."""
    return float(round_sig([v])[0])


def _eig(vals) -> list:
    vals = sorted((complex(v) for v in vals), key=lambda z: (round(z.real, 9), round(z.imag, 9)))
    re, im = round_sig([z.real for z in vals]), round_sig([z.imag for z in vals])
    return [[float(r), float(i)] for r, i in zip(re, im)]


def _rows(a) -> list:
    return [[float(v) for v in row] for row in round_sig(a)]



def build_report(design: ControllerDesign, ops: dict) -> dict:
    """report.json of ``design`` (``ops``: the header's operation counts)."""
    model, config, d = design.model, design.config, design.lqr
    x_eq, u_eq = design.x_eq, design.u_eq
    n = len(model.coordinates)
    K_c, K_d = round_sig(d.K), round_sig(d.K_discrete)
    report = {
        "tool": f"modelgen {__version__}",
        "model": model.name,
        "model_hash": model_hash(model),
        "config": config.source,
        "config_sha256": config.digest,
        "states": [s.name for s in model.states],
        "inputs": [u.name for u in model.inputs],
        "parameters": dict(config.parameters),
        "equilibrium": {"x_eq": [float(v) for v in x_eq], "u_eq": [float(v) for v in u_eq]},
        "A": _rows(d.A), "B": _rows(d.B), "Q": _rows(config.Q), "R": _rows(config.R),
        "weights": config.weights_rule,
        "controllable": bool(d.controllable), "kalman_rank": d.kalman_rank,
        "K": K_c.tolist(), "P": _rows(d.P), "eig_closed_loop": _eig(d.eig),
        "dt": config.dt, "Ad": _rows(d.Ad), "Bd": _rows(d.Bd),
        "K_discrete": K_d.tolist(), "P_discrete": _rows(d.P_discrete),
        "eig_closed_loop_discrete": _eig(d.eig_discrete),
        "gains_in_header": config.gains,
        "u_min": config.u_min.tolist(), "u_max": config.u_max.tolist(),
    }
    if config.derivative_gain_cap is not None:
        cap = config.derivative_gain_cap
        Kc_cap = lqr.cap_derivative_gains(K_c, n, cap, config.derivative_cap_coordinates)
        Kd_cap = lqr.cap_derivative_gains(K_d, n, cap, config.derivative_cap_coordinates)
        eig_c = precise.eigvals(d.A - precise.product(d.B, Kc_cap))
        eig_d = precise.eigvals(d.Ad - precise.product(d.Bd, Kd_cap))
        report["reduced_gains"] = {
            "derivative_gain_cap": cap,
            "capped_rates": [model.coordinates[i].name + "_dot" for i in
                             (config.derivative_cap_coordinates or range(n))],
            "K": Kc_cap.tolist(), "eig_closed_loop": _eig(eig_c), "stable": bool(np.all(eig_c.real < 0)),
            "K_discrete": Kd_cap.tolist(), "eig_closed_loop_discrete": _eig(eig_d),
            "stable_discrete": bool(np.all(np.abs(eig_d) < 1)),
            "used_in_header": config.apply_cap,
        }
    if config.estimator.kind != "differences":
        report["estimator"] = estimator_report(model, config, design.kalman)
    if design.schedule is not None:
        report["schedule"] = schedule_report(model, design.schedule)
    report["loop"] = loop_report(design.loop, config)
    report["ops"] = ops
    return report


LOOP_CRITERION = ("sampled closed loop: the true linearization under zero-order hold at the loop rate, "
                  "closed through the header's estimator and gains (design.loop); stable: spectral radius < 1")


def loop_report(loop, config) -> dict:
    return {"estimator": loop.estimator, "spectral_radius": round(loop.spectral_radius, 9),
            "stable": loop.stable, "allow_unstable": config.allow_unstable, "states": loop.n_states,
            "criterion": LOOP_CRITERION}


def schedule_report(model, sch) -> dict:
    v, rho, grid = sch.worst
    return {"parameter": sch.parameter, "values": [float(x) for x in sch.values],
            "K": [_rows(K) for K in sch.K], "x_eq": [[float(v) for v in x] for x in sch.x_eq],
            "u_eq": [[float(v) for v in u] for u in sch.u_eq],
            "checks": [{"value": _num(c[0]), "spectral_radius": _num(c[1]), "grid": c[2]} for c in sch.checks],
            "worst": {"value": _num(v), "spectral_radius": _num(rho)}, "max_rate": _num(sch.max_rate),
            "criterion": "sampled closed loop at the loop rate, true linearization, interpolated gains, "
                         "the header's estimator"}


def estimator_report(model, config, kf) -> dict:
    """The [estimator] design for report.json: for a Kalman filter (``kf``, what the header
    runs) its gain and the separation eigenvalues (controller with the header's gains, applied at
    the loop rate, and estimator)."""
    est = config.estimator
    out = {"kind": est.kind, "in_header": True,
           "gyro_noise_density": est.gyro_noise_density, "gyro_bias": est.gyro_bias}
    # what reading the gyro does to the rate estimates, and so to the usable derivative gains
    sen = noise_sensors(config)
    noise_text = (f"encoders {sen.encoder_useful_bits} useful of {sen.encoder_bits} bits, IMU pitch "
                  f"{sen.imu_noise_rms:g} rad RMS (white at the loop rate), gyro {est.gyro_noise_density:g} rad/s/sqrt(Hz) "
                  "(config [estimator]; defaults the paper's)")
    diff = rate_noise(model, config, sen, config.velocity_filter_tau, None)
    gyro = rate_noise(model, config, sen, config.velocity_filter_tau, est.gyro_noise_density)
    out["rate_noise_rms"] = {
        "noise_model": f"at rest, {noise_text}; the header's velocity filter",
        "differences": {k: _num(v) for k, v in diff.items()},
        "gyro": {k: _num(v) for k, v in gyro.items()},
        # None: a noise-free estimate (ideal sensors) limits no gain
        "derivative_gain_for_1_Nm_rms": {name: {k: _num(1 / v) if v > 0 else None for k, v in r.items()}
                                         for name, r in (("differences", diff), ("gyro", gyro))}}
    if est.kind == "gyro":
        out["pitch_filter_tau"] = est.pitch_filter_tau
        return out
    out.update({"process_noise": list(est.process_noise), "measurements": list(MEASUREMENTS),
                "state": [s.name for s in model.states] + ["gyro_bias"],
                "noise_model": noise_text,
                "L": _rows(kf.L), "V": _rows(kf.V), "eig_estimator": _eig(kf.eig_estimator),
                "eig_controller": _eig(kf.eig_controller),
                "separation_spectral_radius": _num(kf.spectral_radius),
                # after a seed the header corrects with the time-varying gain (design.estimator)
                "transient": {"end_tick": int(kf.L_ticks[-1]), "knot_ticks": [int(k) for k in kf.L_ticks],
                              "first_gain": _rows(kf.L_table[0]),
                              "seed_covariance": "the stationary posterior plus the IMU's variance on the seeded "
                                                 "pitch and gamma"}})
    return out


def summary(report: dict, files: dict, out: Path) -> str:
    eig = report["eig_closed_loop"]
    slowest = max(e[0] for e in eig)
    lines = [f"modelgen build: {report['model']} -> {out}/ ({', '.join(files)})",
             f"  controllable: {report['controllable']} (PBH; Kalman rank {report['kalman_rank']} of "
             f"{len(report['equilibrium']['x_eq'])} numerically)",
             f"  continuous closed loop: slowest eigenvalue real part {slowest:.4g} 1/s",
             f"  discrete ({1 / report['dt']:g} Hz): spectral radius "
             f"{max(np.hypot(*e) for e in report['eig_closed_loop_discrete']):.6f}",
             f"  gains in header: {report['gains_in_header']}",
             f"  the loop the header runs: {loop_text(report['loop']['estimator'], report['loop']['spectral_radius'], report['loop']['stable'])}"]
    rg = report.get("reduced_gains")
    if rg:
        lines.append(f"  derivative gains capped at {rg['derivative_gain_cap']:g}: closed loop "
                     f"{'stable' if rg['stable'] else 'UNSTABLE'} (continuous), "
                     f"{'stable' if rg['stable_discrete'] else 'UNSTABLE'} (discrete)"
                     + (" [used in header]" if rg["used_in_header"] else ""))
    sch = report.get("schedule")
    if sch:
        lines.append(f"  gain schedule over {sch['parameter']}: {len(sch['values'])} designs on "
                     f"[{sch['values'][0]:g}, {sch['values'][-1]:g}], sampled loop stable at and between them "
                     f"(worst spectral radius {sch['worst']['spectral_radius']:.6f} at {sch['parameter']} = "
                     f"{sch['worst']['value']:g})")
    est = report.get("estimator")
    if est:
        extra = (f", separation spectral radius {est['separation_spectral_radius']:.6f}"
                 if "separation_spectral_radius" in est else "")
        what = {"gyro": "pitch rate from the gyro, pitch by a complementary filter",
                "kalman": "Kalman filter of encoders, IMU pitch and gyro (time-varying after a seed, then "
                          "steady-state)"}[est["kind"]]
        lines.append(f"  estimator: {est['kind']} ({what}; in the header's controller step, which takes the gyro "
                     f"rate){extra}")
    return "\n".join(lines)


