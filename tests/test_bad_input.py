"""Bad input to `modelgen build`: one line naming problem and place, exit 2, no traceback,
output directory unchanged."""

import pytest
from cli_runner import run_cli

from modelgen import ROOT

BASE = (ROOT / "examples" / "minitaur.toml").read_text()


def edit(old, new):
    assert old in BASE, old
    return BASE.replace(old, new, 1)


CASES = {
    "estimator kind": (BASE + '\n[estimator]\nkind = "magic"\n', "'estimator.kind' must be one of differences, gyro, kalman"),
    "kalman without process noise": (BASE + '\n[estimator]\nkind = "kalman"\n', "needs 'estimator.process_noise'"),
    "kalman process noise length": (BASE + '\n[estimator]\nkind = "kalman"\nprocess_noise = [1.0, 1.0]\n',
                                    "'estimator.process_noise' must be a list of 3 numbers"),
    "kalman process noise zero": (BASE + '\n[estimator]\nkind = "kalman"\nprocess_noise = [1.0, 0.0, 1.0]\n',
                                  "'estimator.process_noise' entries must be in (0, 1e6]"),
    "kalman with pitch filter": (BASE + '\n[estimator]\nkind = "kalman"\nprocess_noise = [1, 1, 1]\npitch_filter_tau = 1.0\n',
                                 "'estimator.pitch_filter_tau' does not apply to estimator.kind = 'kalman'"),
    "kalman imu noise zero": (BASE + '\n[estimator]\nkind = "kalman"\nprocess_noise = [1, 1, 1]\nimu_noise_rms = 0.0\n',
                              "'estimator.imu_noise_rms' must be in (0, 1] rad"),
    "kalman encoder bits": (BASE + '\n[estimator]\nkind = "kalman"\nprocess_noise = [1, 1, 1]\nencoder_useful_bits = 13\n',
                            "'estimator.encoder_useful_bits' must be a whole number in [1, 12]"),
    "gyro with imu noise": (BASE + '\n[estimator]\nkind = "gyro"\nimu_noise_rms = 0.05\n',
                            "'estimator.imu_noise_rms' does not apply to estimator.kind = 'gyro'"),
    "gyro filter zero": (BASE + '\n[estimator]\nkind = "gyro"\npitch_filter_tau = 0.0\n',
                         "'estimator.pitch_filter_tau' must be in (0, 100] s"),
    "gyro noise negative": (BASE + '\n[estimator]\nkind = "gyro"\ngyro_noise_density = -1e-3\n',
                            "'estimator.gyro_noise_density' must be in [0, 1]"),
    "malformed": (BASE + "\n[lqr\n", "malformed TOML"),
    "unknown top key": ('colour = "red"\n' + BASE, "unknown key 'colour'"),
    "unknown key in table": (BASE + '\ncolour = "red"\n', "unknown key 'simulation.colour'"),
    "cap coordinate unknown": (edit('derivative_cap_coordinates = ["gamma", "phi"]', 'derivative_cap_coordinates = ["theta"]'),
                               "'lqr.derivative_cap_coordinates' must list distinct coordinates of minitaur"),
    "fractional rate": (edit("rate_hz = 1000.0", "rate_hz = 999.5"), "'firmware.rate_hz' must be a whole number"),
    "max_rate length": (edit("max_rate = [167.7, 167.7, 34.9]", "max_rate = [167.7, 34.9]"),
                        "'safety.max_rate' must be a list of 3 numbers"),
    "max_rate negative": (edit("max_rate = [167.7, 167.7, 34.9]", "max_rate = [167.7, -1.0, 34.9]"),
                          "'safety.max_rate' entries must be in (0, 1e6]"),
    "hold_ticks negative": (edit("hold_ticks = 5", "hold_ticks = -1"), "'safety.hold_ticks' must be in [0, 1000]"),
    "gate sigmas negative": (edit("hold_ticks = 5", "hold_ticks = 5\ngate_sigmas = -1.0"),
                             "'safety.gate_sigmas' must be in [0, 100] standard deviations, got -1"),
    "gate sigmas without gate": (edit("max_rate = [167.7, 167.7, 34.9]", "gate_sigmas = 3.0"),
                                 "'safety.gate_sigmas' widens the rate gate, which is off"),
    "safe output beyond motor limit": (edit("safe_output = [0.0, 0.0]", "safe_output = [0.0, 4.0]"),
                                       "'safety.safe_output' (motor torques) exceeds"),
    "slew rate zero": (edit("safe_output = [0.0, 0.0]", "safe_output = [0.0, 0.0]\nslew_rate = [0.0, 1.0]"),
                       "'safety.slew_rate' entries must be positive"),
    "slew rate huge": (edit("safe_output = [0.0, 0.0]", "safe_output = [0.0, 0.0]\nslew_rate = [1e50, 1.0]"),
                       "'safety.slew_rate' entries must be at most 1e9"),
    "encoder count range": (edit("zero_count = [2048, 2048, 2048, 2048]", "zero_count = [2048, 4096, 2048, 2048]"),
                            "'encoder.zero_count' must be a list of integer counts in [0, counts_per_rev)"),
    "encoder count number": (edit("zero_count = [2048, 2048, 2048, 2048]", "zero_count = [2048, 2048]"),
                             "'encoder.zero_count' must list 4 counts"),
    "encoder direction": (edit("direction = [1, 1, 1, 1]", "direction = [1, 0, 1, 1]"),
                          "'encoder.direction' must be a list of 4 entries, each 1 or -1"),
    "unknown lqr key": (edit("[lqr]\n", "[lqr]\nQ_scale = 2.0\n"), "unknown key 'lqr.Q_scale'"),
    "unknown parameter": (edit("[parameters] ", "[parameters]\nmu = 0.5\n"), "unknown parameter 'parameters.mu'"),
    "missing parameter": (edit("m = 5.0 ", "# m = 5.0 "), "missing parameter 'parameters.m'"),
    "missing table": (BASE.replace("[firmware]", "[firmwar]"), "unknown key 'firmwar'"),
    "wrong type": (edit("m = 5.0 ", 'm = "five" '), "'parameters.m' must be a number"),
    "wrong type rate": (edit("rate_hz = 1000.0", 'rate_hz = "fast"'), "'firmware.rate_hz' must be a number"),
    "non-physical mass": (edit("m = 5.0 ", "m = -5.0 "), "'parameters.m' = -5 is not physical"),
    "zero inertia": (edit("I_b = 0.131", "I_b = 0.0"), "'parameters.I_b' = 0 is not physical"),
    "nan": (edit("L = 0.40", "L = nan"), "'parameters.L' must be finite"),
    "delta out of reach": (edit("delta = 0.20", "delta = 0.35"), "not inside the leg's reach"),
    "L2 <= L1": (edit("L2 = 0.200", "L2 = 0.100"), "L2 > L1"),
    "Q not symmetric": (edit("x_max = [0.01, 0.2, 0.2, 0.5, 2.0, 2.0]",
                             "Q = [[1,2,0,0,0,0],[0,1,0,0,0,0],[0,0,1,0,0,0],[0,0,0,1,0,0],[0,0,0,0,1,0],"
                             "[0,0,0,0,0,1]]"), "'lqr.Q' is not symmetric"),
    "Q not PSD": (edit("x_max = [0.01, 0.2, 0.2, 0.5, 2.0, 2.0]", "Q_diag = [1, 1, -1, 1, 1, 1]"),
                  "'lqr.Q' is not positive semidefinite"),
    "Q wrong size": (edit("x_max = [0.01, 0.2, 0.2, 0.5, 2.0, 2.0]", "Q_diag = [1, 1, 1]"),
                     "'lqr.Q_diag' must be a list of 6 numbers"),
    "two Q": (edit("[lqr]\n", "[lqr]\nQ_diag = [1, 1, 1, 1, 1, 1]\n"), "give exactly one of 'lqr.Q'"),
    "R not PD": (edit("u_max = [30.0, 10.0]", "R_diag = [1.0, 0.0]"), "'lqr.R' is not positive definite"),
    "Bryson zero": (edit("u_max = [30.0, 10.0]", "u_max = [30.0, 0.0]"), "'lqr.u_max' entries must be positive"),
    "prefix not identifier": (edit('prefix = "minitaur"', 'prefix = "3-legs"'), "'firmware.prefix' '3-legs' is not a C identifier"),
    "prefix keyword": (edit('prefix = "minitaur"', 'prefix = "float"'), "'firmware.prefix' 'float' is a C or C++ keyword"),
    "scalar": (edit('scalar = "float"', 'scalar = "half"'), "'firmware.scalar' must be"),
    "limits exclude holding input": (edit("u_max = [120.0, 14.0]", "u_max = [40.0, 14.0]"),
                                     "holding input F = 49.05 lies outside"),
    "negative rate": (edit("rate_hz = 1000.0", "rate_hz = -5.0"), "'firmware.rate_hz' must be positive"),
    "unknown model": (edit('model = "minitaur"', 'model = "hexapod"'), "unknown model 'hexapod'"),
}

UNSTABILIZABLE_MODEL = '''
import sympy as sp
from modelgen.symbolic.model import Model, Parameter, dot
x, y = sp.symbols("x y", real=True)
k = sp.Symbol("k", positive=True)
F = sp.Symbol("F", real=True)
# y is an unactuated inverted mode: nothing can stabilize it
MODEL = Model(name="halfdrive", coordinates=(x, y), parameters=(Parameter(k, "N/m", "negative stiffness"),),
              inputs=(F,), kinetic=(dot(x)**2 + dot(y)**2) / 2, potential=-k * y**2 / 2, power=F * dot(x),
              equilibrium=((x, sp.Integer(0)), (y, sp.Integer(0)), (F, sp.Integer(0))))
'''
UNSTABILIZABLE_CONFIG = '''
model = "halfdrive"
[parameters]
k = 1.0
[lqr]
Q_diag = [1, 1, 1, 1]
R_diag = [1]
[firmware]
rate_hz = 100.0
scalar = "double"
prefix = "half"
u_min = [-1.0]
u_max = [1.0]
'''


@pytest.fixture
def out_dir(tmp_path):
    d = tmp_path / "out"
    d.mkdir()
    (d / "minitaur.h").write_text("previous header\n")
    (d / "report.json").write_text("{}\n")
    return d


def snapshot(d):
    return {p.name: p.read_bytes() for p in sorted(d.iterdir())}


def run_build(*args):
    return run_cli("build", *args)


def assert_one_line_error(r, *fragments):
    assert r.returncode == 2, (r.returncode, r.stdout, r.stderr)
    assert "Traceback" not in r.stderr and r.stdout == ""
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1, r.stderr
    for f in fragments:
        assert f in lines[0], (f, lines[0])


@pytest.mark.parametrize("case", list(CASES))
def test_bad_config(case, tmp_path, out_dir):
    text, fragment = CASES[case]
    cfg = tmp_path / "bad.toml"
    cfg.write_text(text)
    before = snapshot(out_dir)
    r = run_build(str(cfg), "--out", str(out_dir))
    assert_one_line_error(r, fragment, str(cfg))
    assert snapshot(out_dir) == before


def test_unstabilizable_pair_refused(tmp_path, out_dir):
    (tmp_path / "half.py").write_text(UNSTABILIZABLE_MODEL)
    (tmp_path / "half.toml").write_text(UNSTABILIZABLE_CONFIG)
    before = snapshot(out_dir)
    r = run_build("--model", str(tmp_path / "half.py"), str(tmp_path / "half.toml"), "--out", str(out_dir))
    assert_one_line_error(r, "not stabilizable", "half.toml")
    assert snapshot(out_dir) == before


def test_unreadable_model_files(tmp_path, out_dir):
    cfg = ROOT / "examples" / "cartpole.toml"
    r = run_build("--model", str(tmp_path / "nope.py"), str(cfg), "--out", str(out_dir))
    assert_one_line_error(r, "nope.py", "not found")
    broken = tmp_path / "broken.py"
    broken.write_text("def (:\n")
    r = run_build("--model", str(broken), str(cfg), "--out", str(out_dir))
    assert_one_line_error(r, "broken.py", "cannot load model file", "SyntaxError")
    nomodel = tmp_path / "nomodel.py"
    nomodel.write_text("x = 1\n")
    r = run_build("--model", str(nomodel), str(cfg), "--out", str(out_dir))
    assert_one_line_error(r, "nomodel.py", "must define MODEL")


def test_missing_config_and_bad_options(tmp_path):
    assert_one_line_error(run_build(str(tmp_path / "none.toml")), "none.toml", "not found")
    assert_one_line_error(run_build("--frobnicate"), "unrecognized arguments")


def test_unwritable_output(tmp_path):
    blocker = tmp_path / "file"
    blocker.write_text("x")
    assert_one_line_error(run_build("--out", str(blocker)), "not a directory")
    assert_one_line_error(run_build("--out", str(blocker / "sub")), str(blocker / "sub"))
    assert blocker.read_text() == "x"


def test_gate_sigmas_on_a_model_without_a_noise_statement(tmp_path, out_dir):
    """The acrobot's config states no sensor noise: a noise allowance there would be a guess."""
    text = (ROOT / "examples" / "acrobot.toml").read_text()
    assert "hold_ticks = 5" in text
    cfg = tmp_path / "acrobot.toml"
    cfg.write_text(text.replace("hold_ticks = 5", "hold_ticks = 5\ngate_sigmas = 5.0", 1))
    before = snapshot(out_dir)
    r = run_build(str(cfg), "--out", str(out_dir))
    assert_one_line_error(r, "'safety.gate_sigmas' needs the sensors' noise", "model acrobot", str(cfg))
    assert snapshot(out_dir) == before
