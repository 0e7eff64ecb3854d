"""The bad-input classes of issue 11 through the CLI: one line, exit 2, nothing written;
a bug of ours: one line, a log, exit 3."""
import os
import subprocess
import sys

import pytest

from modelgen import ROOT

BASE = (ROOT / "examples" / "minitaur.toml").read_text()


def run(*args, cwd=ROOT, timeout=300):
    return subprocess.run([sys.executable, "-m", "modelgen.cli", *args], capture_output=True, text=True, cwd=cwd,
                          timeout=timeout)


def one_line(r, *fragments, code=2):
    assert r.returncode == code, (r.returncode, r.stdout, r.stderr)
    assert "Traceback" not in r.stderr and len(r.stderr.strip().splitlines()) == 1, r.stderr
    for f in fragments:
        assert f in r.stderr, (f, r.stderr)


CONFIGS = {
    "delta at the end of the reach": (BASE.replace("delta = 0.20 ", "delta = 0.30 "), "not inside the leg's reach"),
    "absurd leg count": (BASE.replace("legs = 2 ", "legs = 9223372036854775807 "), "'leg.legs' must be in [1, 8]"),
    "absurd filter constant": (BASE.replace("velocity_filter_tau = 0.005", "velocity_filter_tau = 1e308"),
                               "velocity_filter_tau"),
    "denormal mass": (BASE.replace("m = 5.0 ", "m = 5e-320 "), "outside the supported magnitudes"),
    "huge inertia": (BASE.replace("I_b = 0.131", "I_b = 1e308"), "outside the supported magnitudes"),
    "5000-digit integer": (BASE.replace("m = 5.0 ", "m = 1" + "0" * 5000 + " "), "malformed TOML"),
    "a key holding a newline": (BASE.replace("[parameters]", '[parameters]\n"m\\n#define X" = 1.0'),
                                "unknown parameter"),
    "deep nesting": ("a = " + "[" * 5000 + "]" * 5000 + "\n" + BASE, "malformed TOML"),
}


@pytest.mark.parametrize("case", sorted(CONFIGS))
@pytest.mark.slow
def test_bad_configs(case, tmp_path):
    text, fragment = CONFIGS[case]
    (tmp_path / "c.toml").write_text(text)
    r = run("build", str(tmp_path / "c.toml"), "--out", str(tmp_path / "o"))
    one_line(r, fragment)
    assert not (tmp_path / "o").exists()


def test_a_fifo_config_is_refused_without_hanging(tmp_path):
    fifo = tmp_path / "c.toml"
    os.mkfifo(fifo)
    one_line(run("build", str(fifo), "--out", str(tmp_path / "o"), timeout=60), "not a regular file")


@pytest.mark.parametrize("args,fragment", [
    (["--seed", "-1"], "outside [0, 2^63)"),
    (["--seed", str(2**64)], "outside [0, 2^63)"),
    (["--t-final", "1e9"], "at most 2 GB"),
    (["--t-final", "5e5"], "at most 2 GB"),
    (["--mass-error", "-100"], "plant parameter m = 0 is not physical"),
    (["--leg-error", "-150"], "plant parameter L2"),
    (["--gamma0", "inf"], "--gamma0 must be finite"),
    (["--l0", "0.5"], "outside the leg's reach"),
    (["--out", ""], "empty path"),
])
@pytest.mark.slow
def test_bad_simulate_options(args, fragment, tmp_path):
    full = args if "--out" in args else [*args, "--out", str(tmp_path / "t")]
    one_line(run("simulate", *full), fragment)
    assert not (tmp_path / "t.csv").exists()


def test_study_horizon_is_bounded(tmp_path):
    one_line(run("study", "fig7", "--grid", "3", "--t-final", "1e9", "--out", str(tmp_path / "s")), "control periods")
    assert not (tmp_path / "s").exists()


def test_simulate_out_is_a_directory(tmp_path):
    one_line(run("simulate", "--out", str(tmp_path)), "is a directory")


def test_study_out_is_a_file(tmp_path):
    (tmp_path / "f").write_text("x")
    one_line(run("study", "fig7", "--grid", "3", "--out", str(tmp_path / "f")), "exists and is not a directory")


@pytest.mark.slow
def test_check_reads_non_utf8_outputs_without_a_traceback(tmp_path):
    out = tmp_path / "o"
    assert run("build", "--out", str(out)).returncode == 0
    (out / "minitaur.h").write_bytes(b"\xff\xfe\x00garbage")
    r = run("build", "--check", "--out", str(out))
    assert r.returncode == 1 and "minitaur.h" in r.stderr and "Traceback" not in r.stderr


def test_an_internal_error_is_one_line_with_a_log_and_exit_3(tmp_path):
    code = ("import modelgen.build as b\n"
            "def boom(*a, **k):\n    raise RuntimeError('simulated bug')\n"
            "b.build_outputs = boom\n"
            "from modelgen.cli import main\nimport sys\nsys.exit(main(['build', '--out', sys.argv[1]]))\n")
    r = subprocess.run([sys.executable, "-c", code, str(tmp_path / "o")], capture_output=True, text=True, cwd=ROOT)
    one_line(r, "internal error: RuntimeError: simulated bug", "full traceback:", code=3)
    log = r.stderr.split("full traceback: ")[1].split(";")[0]
    assert "Traceback" in open(log).read()
    os.unlink(log)


def test_a_closed_pipe_ends_quietly():
    """`modelgen derive | true` (the reader gone before the first write): exit 0, nothing on
    stderr (it was `internal error: BrokenPipeError`)."""
    p = subprocess.Popen([sys.executable, "-m", "modelgen.cli", "derive", "--model", "minitaur"], cwd=ROOT,
                         stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    p.stdout.close()
    err = p.stderr.read().decode()
    assert p.wait(timeout=120) == 0 and err == "", err


def test_workers_do_not_outlive_a_killed_command(tmp_path):
    """`study --workers 2` killed with SIGKILL (what a timeout does): its worker processes end
    with it (they used to outlive it)."""
    import signal
    import time
    p = subprocess.Popen([sys.executable, "-m", "modelgen.cli", "study", "table1", "--grid", "40", "--workers", "2",
                          "--out", str(tmp_path / "s")], cwd=ROOT, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)

    def children():
        out = subprocess.run(["ps", "-o", "pid=", "--ppid", str(p.pid)], capture_output=True, text=True).stdout
        return [int(x) for x in out.split()]
    deadline = time.time() + 120
    while not children() and time.time() < deadline:
        time.sleep(0.2)
    kids = children()
    assert kids, "the study started no workers"
    time.sleep(1.0)
    p.send_signal(signal.SIGKILL)
    p.wait()
    deadline = time.time() + 20
    alive = kids
    while alive and time.time() < deadline:
        time.sleep(0.2)
        alive = [k for k in kids if os.path.exists(f"/proc/{k}") and "zombie" not in
                 open(f"/proc/{k}/status").read().lower()]
    assert alive == [], alive
