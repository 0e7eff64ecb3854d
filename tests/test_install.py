"""A non-editable install: the wheel carries the templates, the built-in configs and the
example firmware as package data, and modelgen works from any directory with it."""
import os
import subprocess
import sys
import zipfile

import pytest

from modelgen import ROOT


@pytest.fixture(scope="module")
def installed(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("wheel")
    r = subprocess.run([sys.executable, "-m", "pip", "wheel", "--no-deps", "--no-build-isolation", "-q", "-w",
                        str(tmp / "dist"), str(ROOT)], capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    wheel = next((tmp / "dist").glob("modelgen-*.whl"))
    target = tmp / "site"
    r = subprocess.run([sys.executable, "-m", "pip", "install", "--no-deps", "-q", "--target", str(target),
                        str(wheel)], capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    return wheel, target


def test_wheel_carries_the_data(installed):
    wheel, _ = installed
    names = set(zipfile.ZipFile(wheel).namelist())
    for f in ("modelgen/templates/c_header.h.j2", "modelgen/templates/sim.c.j2", "modelgen/examples/minitaur.toml",
              "modelgen/examples/cartpole.py", "modelgen/examples/reaction_wheel.py", "modelgen/py.typed",
              "modelgen/examples/minitaur_legs.toml", "modelgen/examples/firmware/startup.c",
              "modelgen/examples/firmware/Makefile", "modelgen/examples/firmware/stm32f303vc.ld"):
        assert f in names, f


def _run(target, cwd, *args):
    env = dict(os.environ, PYTHONPATH=str(target))
    return subprocess.run([sys.executable, "-m", "modelgen.cli", *args], capture_output=True, text=True, cwd=cwd,
                          env=env)


@pytest.mark.slow
def test_installed_build_from_another_directory(installed, tmp_path):
    _, target = installed
    r = _run(target, tmp_path, "build")
    assert r.returncode == 0, r.stderr
    header = (tmp_path / "generated" / "minitaur.h").read_text()
    assert header == (ROOT / "generated" / "minitaur.h").read_text()  # the same header as the checkout's
    r = _run(target, tmp_path, "build", "--model", str(target / "modelgen" / "examples" / "cartpole.py"),
             str(target / "modelgen" / "examples" / "cartpole.toml"), "--out", str(tmp_path / "cp"))
    assert r.returncode == 0, r.stderr
    assert (tmp_path / "cp" / "cartpole.h").is_file()
    r = _run(target, tmp_path, "verify")
    here = subprocess.run([sys.executable, "-m", "modelgen.cli", "verify"], capture_output=True, text=True, cwd=ROOT)
    assert r.returncode == 0 and "FAIL" not in r.stdout, r.stdout + r.stderr
    passes = lambda out: sum(line.startswith("PASS") for line in out.splitlines())
    assert passes(r.stdout) == passes(here.stdout) == 11 and "SKIP" not in r.stdout  # every check
    r = _run(target, tmp_path, "simulate", "--model", str(target / "modelgen" / "examples" / "reaction_wheel.py"),
             str(target / "modelgen" / "examples" / "reaction_wheel.toml"), "--out", str(tmp_path / "rw"))
    assert r.returncode == 0 and "reaction_wheel: converged" in r.stdout, r.stdout + r.stderr
    probe = subprocess.run([sys.executable, "-c", "import modelgen; print(modelgen.TEMPLATES)"], capture_output=True,
                           text=True, cwd=tmp_path, env=dict(os.environ, PYTHONPATH=str(target)))
    assert probe.stdout.strip().startswith(str(target))  # the package's own data, not the checkout's
