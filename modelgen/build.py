"""`modelgen build`: config -> LQR design -> C header + report.json, written atomically."""
from __future__ import annotations

import contextlib
import hashlib
import json
import os
import sys
import tempfile
from pathlib import Path

import numpy as np

from modelgen import ROOT, __version__, in_checkout
from modelgen.errors import InputError, UnstableLoopError

GAIN_DIGITS = 12  # gains and report numbers are rounded so LAPACK's last bits cannot change the output


def _round(a, digits: int = GAIN_DIGITS):
    """Round to ``digits`` significant digits; entries below 1e-12 of the largest are noise -> 0."""
    a = np.asarray(a, dtype=float)
    scale = np.max(np.abs(a)) if a.size else 0.0
    out = np.zeros_like(a)
    mask = np.abs(a) > 1e-12 * scale
    out[mask] = [float(f"{v:.{digits - 1}e}") for v in a[mask]]
    return out


def _num(v) -> float:
    """One report number, rounded as _round does."""
    return float(_round([v])[0])


def _eig(vals) -> list:
    vals = sorted((complex(v) for v in vals), key=lambda z: (round(z.real, 9), round(z.imag, 9)))
    re, im = _round([z.real for z in vals]), _round([z.imag for z in vals])
    return [[float(r), float(i)] for r, i in zip(re, im)]


def _rows(a) -> list:
    return [[float(v) for v in row] for row in _round(a)]


def check_mass_matrix(model, config):
    """M(q) at the equilibrium must be symmetric positive definite for these parameters:
    otherwise the accelerations are not determined (a coordinate without inertia, or two
    coordinates that describe one motion)."""
    import numpy as np
    import sympy as sp

    from modelgen.linearization import equilibrium_values
    from modelgen.mechanics import derive
    x_eq, _ = equilibrium_values(model, config.parameters)
    f = sp.lambdify([list(model.coordinates), list(model.parameter_symbols)], derive(model).M, "numpy")
    M = np.array(f(list(x_eq[:len(model.coordinates)]), [config.parameters[p.name] for p in model.parameters]),
                 dtype=float)
    w = np.linalg.eigvalsh((M + M.T) / 2) if np.all(np.isfinite(M)) else np.array([np.nan])
    if not (np.all(np.isfinite(w)) and w.min() > 1e-12 * max(1.0, np.abs(w).max())):
        raise InputError(f"{config.source}: model {model.name}: the mass matrix at the equilibrium is singular or not "
                         f"positive definite (eigenvalues {', '.join(f'{v:.3g}' for v in w)}): some coordinate "
                         "has no inertia")


def design_for(model, config):
    """Numeric linearization and LQR design (continuous and discrete) for a config."""
    from modelgen import lqr
    from modelgen.errors import VerificationError
    from modelgen.linearization import linearize_numeric

    check_mass_matrix(model, config)
    try:
        A, B, x_eq, u_eq = linearize_numeric(model, config.parameters)
    except VerificationError as exc:
        raise InputError(f"{config.source}: {exc}") from None
    try:
        d = lqr.design(A, B, config.Q, config.R, config.dt)
    except lqr.DesignError as exc:
        raise InputError(f"{config.source}: LQR problem refused: {exc}") from None
    return d, x_eq, u_eq


def build_outputs(model, config) -> tuple[dict, dict]:
    """Everything a build writes, as {filename: text}, and the report dict."""
    from modelgen import lqr
    from modelgen.codegen import c_header, model_hash

    d, x_eq, u_eq = design_for(model, config)
    n = len(model.coordinates)
    K_c, K_d = _round(d.K), _round(d.K_discrete)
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
        eig_c = np.linalg.eigvals(d.A - d.B @ Kc_cap)
        eig_d = np.linalg.eigvals(d.Ad - d.Bd @ Kd_cap)
        report["reduced_gains"] = {
            "derivative_gain_cap": cap,
            "capped_rates": [model.coordinates[i].name + "_dot" for i in
                             (config.derivative_cap_coordinates or range(n))],
            "K": Kc_cap.tolist(), "eig_closed_loop": _eig(eig_c), "stable": bool(np.all(eig_c.real < 0)),
            "K_discrete": Kd_cap.tolist(), "eig_closed_loop_discrete": _eig(eig_d),
            "stable_discrete": bool(np.all(np.abs(eig_d) < 1)),
            "used_in_header": config.apply_cap,
        }
    gains = header_gains(model, config, d)
    kf = None
    if config.estimator.kind == "kalman":
        from modelgen.design.estimator import header_filter
        kf = header_filter(model, config, d.Ad, d.Bd, gains)
    if config.estimator.kind != "differences":
        report["estimator"] = estimator_report(model, config, kf)
    schedule = None
    if config.schedule is not None:
        from modelgen.design.schedule import design_schedule
        schedule = design_schedule(model, config)
        report["schedule"] = schedule_report(model, schedule)
    loop = emitted_loop(model, config, d, gains, x_eq, u_eq, kf)
    report["loop"] = loop_report(loop, config)
    header, report["ops"] = c_header(model, config, gains, x_eq, u_eq, kalman=kf, schedule=schedule,
                                     loop_text=loop_text(report["loop"]))
    files = {f"{config.prefix}.h": header,
             "report.json": json.dumps(report, indent=2, sort_keys=False) + "\n"}
    return files, report


LOOP_CRITERION = ("sampled closed loop: the true linearization under zero-order hold at the loop rate, "
                  "closed through the header's estimator and gains (design.loop); stable: spectral radius < 1")


def emitted_loop(model, config, d, gains, x_eq, u_eq, kf):
    """The loop the header runs (design.loop), refused when unstable unless the config's
    [lqr] allow_unstable says so."""
    from modelgen.design.loop import check_loop, estimator_dynamics
    loop = check_loop(estimator_dynamics(model, config, gains, x_eq, u_eq, kf), d.Ad, d.Bd)
    if not loop.stable and not config.allow_unstable:
        raise UnstableLoopError(f"{config.source}: the sampled closed loop the header runs is unstable: spectral radius "
                         f"{loop.spectral_radius:.6f} with the {config.estimator.kind} estimator and the header's gains "
                         "(set [lqr] allow_unstable = true to build it anyway)")
    return loop


def loop_report(loop, config) -> dict:
    return {"estimator": loop.estimator, "spectral_radius": round(loop.spectral_radius, 9),
            "stable": loop.stable, "allow_unstable": config.allow_unstable, "states": loop.n_states,
            "criterion": LOOP_CRITERION}


def loop_text(rep: dict) -> str:
    return (f"sampled closed loop with the {rep['estimator']} estimator and these gains: spectral radius "
            f"{rep['spectral_radius']:.6f}, " + ("stable" if rep["stable"] else "UNSTABLE ([lqr] allow_unstable)"))


def header_gains(model, config, d) -> np.ndarray:
    """The gains the header uses for design ``d``: discrete or continuous (config.gains),
    rounded, derivative gains capped if config.apply_cap."""
    from modelgen import lqr
    K = _round(d.K_discrete if config.gains == "discrete" else d.K)
    if config.apply_cap:
        K = lqr.cap_derivative_gains(K, len(model.coordinates), config.derivative_gain_cap,
                                     config.derivative_cap_coordinates)
    return K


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
    from modelgen.design.estimator import MEASUREMENTS
    est = config.estimator
    out = {"kind": est.kind, "in_header": True,
           "gyro_noise_density": est.gyro_noise_density, "gyro_bias": est.gyro_bias}
    # what reading the gyro does to the rate estimates, and so to the usable derivative gains
    from modelgen.design.estimator import noise_sensors, rate_noise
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
                "separation_spectral_radius": _num(kf.spectral_radius)})
    return out


def check_out_dir(out: Path) -> None:
    if out.exists() and not out.is_dir():
        raise InputError(f"{out}: output path exists and is not a directory")
    probe = out if out.exists() else next((p for p in out.parents if p.exists()), Path("."))
    if not os.access(probe, os.W_OK | os.X_OK):
        raise InputError(f"{out}: output directory is not writable")


MANIFEST = "modelgen-manifest.json"   # written last: the set of files a build wrote, with their sha256
LOCK = ".modelgen.lock"                # builds into one directory take it in turn
TMP_PREFIX = ".modelgen-tmp-"          # temporaries; a build removes strays left by a killed one


def _sha(text: str) -> str:
    return hashlib.sha256(text.encode("utf-8")).hexdigest()


def manifest_text(files: dict) -> str:
    return json.dumps({"files": {name: _sha(text) for name, text in sorted(files.items())}}, indent=2) + "\n"


@contextlib.contextmanager
def _locked(out: Path):
    import fcntl
    fd = os.open(out / LOCK, os.O_RDWR | os.O_CREAT, 0o644)
    try:
        fcntl.flock(fd, fcntl.LOCK_EX)
        yield
    finally:
        os.close(fd)


def write_atomically(out: Path, files: dict) -> list[str]:
    """The output set as a unit: under the directory's lock, every file to a temporary, then
    the renames, then the manifest (renamed last). A reader or `--check` that finds files not
    matching the manifest knows a build was interrupted. Returns the stray temporaries of an
    earlier, killed build that were removed."""
    check_out_dir(out)
    temps = []
    try:
        out.mkdir(parents=True, exist_ok=True)
        with _locked(out):
            strays = sorted(p.name for p in out.glob(TMP_PREFIX + "*"))
            for name in strays:
                (out / name).unlink(missing_ok=True)
            for name, text in [*files.items(), (MANIFEST, manifest_text(files))]:
                fd, tmp = tempfile.mkstemp(prefix=TMP_PREFIX, dir=out)
                with os.fdopen(fd, "w", encoding="utf-8", newline="\n") as fh:
                    fh.write(text)
                temps.append((tmp, out / name))
            for tmp, final in temps:  # the manifest is the last
                os.chmod(tmp, 0o644)
                os.replace(tmp, final)
        return strays
    except OSError as exc:
        for tmp, _ in temps:
            Path(tmp).unlink(missing_ok=True)
        raise InputError(f"{out}: cannot write output: {exc.strerror or exc}") from None


def stale_files(out: Path, files: dict) -> list[str]:
    """What differs from a fresh build: files, the manifest, stray temporaries."""
    stale = []
    for name, text in [*files.items(), (MANIFEST, manifest_text(files))]:
        path = out / name
        try:
            if not path.is_file() or path.read_bytes() != text.encode("utf-8"):
                stale.append(name)
        except OSError:
            stale.append(name)
    stale += [f"{p.name} (stray temporary)" for p in sorted(out.glob(TMP_PREFIX + "*"))] if out.is_dir() else []
    return stale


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
             f"  the loop the header runs: {loop_text(report['loop'])}"]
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
                "kalman": "steady-state Kalman filter of encoders, IMU pitch and gyro"}[est["kind"]]
        lines.append(f"  estimator: {est['kind']} ({what}; in the header's controller step, which takes the gyro "
                     f"rate){extra}")
    return "\n".join(lines)


def default_out(model, config) -> Path:
    """generated/ (the checkout's, kept current by a test; installed: ./generated) holds the
    built-in Minitaur build; any other model or config goes into generated/<prefix>/, so it
    never overwrites that header's report.json."""
    from modelgen.config import builtin_path
    base = ROOT / "generated" if in_checkout() else Path("generated")
    default = builtin_path("minitaur")
    if model.name == "minitaur" and model_file_is_builtin(model) and config.text == default.read_text(encoding="utf-8"):
        return base
    return base / config.prefix


def model_file_is_builtin(model) -> bool:
    from modelgen import models
    return models.is_builtin(model.name) and models.get(model.name) is model


def run_build(config_path, model_file, out, check: bool, resources: bool = False) -> int:
    from modelgen.config import load_for

    model, config = load_for(config_path, model_file)
    out = Path(out) if out is not None else default_out(model, config)
    files, report = build_outputs(model, config)
    if resources:
        from modelgen.firmware import resource_report
        res = {"model": model.name, "ops": report["ops"],
               **resource_report(model, config, files[f"{config.prefix}.h"])}
        files["resources.json"] = json.dumps(res, indent=2) + "\n"
    if check:
        stale = stale_files(out, files)
        if stale:
            print(f"modelgen build --check: {out}/ is not current: {', '.join(stale)} differ from a fresh build",
                  file=sys.stderr)
            return 1
        print(f"modelgen build --check: {out}/ is current")
        return 0
    strays = write_atomically(out, files)
    print(summary(report, files, out))
    if strays:
        print(f"  removed {len(strays)} stray temporaries of an interrupted build: {', '.join(strays)}")
    if resources:
        r = json.loads(files["resources.json"])
        calls = ", ".join(f"{k} {v} ({r['cycles_per_call'][k]} cycles)" for k, v in r["instructions_per_call"].items())
        print(f"  Cortex-M4F: instructions per call: {calls}; image {r['image_bytes']['text']} B flash, "
              f"{r['image_bytes']['data'] + r['image_bytes']['bss']} B RAM; "
              f"{r['double_precision_instructions']} double-precision instructions")
        tick = r.get("firmware_tick")
        if tick:
            i, c = tick["instructions_per_tick"], tick["cycles_per_tick"]
            print(f"  firmware tick (examples/firmware, {tick['ticks']} emulated SysTicks): instructions "
                  f"{i['min']}/{i['median']}/{i['max']} (min/median/max), modelled cycles {c['min']}/{c['median']}/"
                  f"{c['max']} of {tick['cycle_budget_per_tick']} per tick at {tick['boot']['core_hz'] // 10**6} MHz "
                  f"({100 * tick['utilisation_max']:.1f} %)")
        else:
            print("  firmware tick: not measured (examples/firmware is written for the minitaur prefix and its encoders)")
    return 0
