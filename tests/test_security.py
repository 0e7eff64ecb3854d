"""Security holes of issue 11, each reproduced and shown not to work any more."""
import os
import subprocess
import sys
from pathlib import Path

import pytest

from modelgen import ROOT

PLANT = r"""
#include <stdio.h>
#include <stdlib.h>
__attribute__((constructor)) static void planted(void) { FILE *f = fopen(getenv("PWNED"), "w"); if (f) fclose(f); }
int mg_simulate(void) { return 0; }
"""


def run(*args, env=None, cwd=ROOT):
    return subprocess.run([sys.executable, "-m", "modelgen.cli", *args], capture_output=True, text=True, cwd=cwd,
                          env={**os.environ, **(env or {})})


def _plant_everywhere(cache: Path, tmp: Path):
    """An attacker's shared library under every name the cache could use, compiled here."""
    src = tmp / "planted.c"
    src.write_text(PLANT)
    so = tmp / "planted.so"
    subprocess.run(["gcc", "-shared", "-fPIC", str(src), "-o", str(so)], check=True)
    return so


@pytest.mark.slow
def test_a_world_writable_cache_is_refused(tmp_path):
    cache = tmp_path / "cache"
    cache.mkdir()
    cache.chmod(0o777)
    r = run("simulate", "--out", str(tmp_path / "t"), env={"MODELGEN_CACHE": str(cache)})
    assert r.returncode == 2 and "writable by group or others" in r.stderr and len(r.stderr.splitlines()) == 1
    assert not (tmp_path / "t.csv").exists()


@pytest.mark.slow
def test_a_cache_owned_by_another_user_is_refused(tmp_path):
    if os.getuid() != 0:
        pytest.skip("needs root to create a directory owned by another user")
    cache = tmp_path / "cache"
    cache.mkdir(mode=0o700)
    os.chown(cache, 12345, 12345)
    r = run("simulate", "--out", str(tmp_path / "t"), env={"MODELGEN_CACHE": str(cache)})
    assert r.returncode == 2 and "owned by uid 12345" in r.stderr


def test_the_default_cache_is_private_and_per_user(tmp_path):
    from modelgen import cache as simulation
    env = {"XDG_CACHE_HOME": str(tmp_path / "xdg")}
    old = {k: os.environ.get(k) for k in ("XDG_CACHE_HOME", "MODELGEN_CACHE")}
    try:
        os.environ.pop("MODELGEN_CACHE", None)
        os.environ.update(env)
        d = simulation.cache_dir()
    finally:
        for k, v in old.items():
            if v is None:
                os.environ.pop(k, None)
            else:
                os.environ[k] = v
    assert d == tmp_path / "xdg" / "modelgen" and (d.stat().st_mode & 0o777) == 0o700


@pytest.mark.slow
def test_a_planted_library_is_not_loaded(tmp_path):
    """Replace every cached library with one whose constructor leaves a mark: the next
    simulate notices the content does not match its record, rebuilds, and the mark never
    appears."""
    cache = tmp_path / "cache"
    env = {"MODELGEN_CACHE": str(cache), "PWNED": str(tmp_path / "pwned")}
    r = run("simulate", "--t-final", "0.5", "--out", str(tmp_path / "a"), env=env)
    assert r.returncode == 0, r.stderr
    libs = sorted(cache.glob("sim_*.so"))
    assert libs and all(lib.with_suffix(".sha256").is_file() for lib in libs)
    planted = _plant_everywhere(cache, tmp_path)
    for lib in libs:
        lib.write_bytes(planted.read_bytes())
    r = run("simulate", "--t-final", "0.5", "--out", str(tmp_path / "b"), env=env)
    assert r.returncode == 0 and "converged" in r.stdout, r.stderr
    assert not (tmp_path / "pwned").exists()
    assert (tmp_path / "a.csv").read_text() == (tmp_path / "b.csv").read_text()


def test_the_cache_key_covers_the_compiler(tmp_path, monkeypatch):
    from modelgen import cache as simulation
    monkeypatch.setenv("MODELGEN_CACHE", str(tmp_path / "c"))
    src = {"sim.c": "int mg_x(void);\nint mg_x(void) { return 1; }\n"}
    a = simulation.compile_sources(src)
    monkeypatch.setattr(simulation, "compiler_identity", lambda cc="gcc": "/usr/bin/gcc\ngcc (other) 99.0\n")
    b = simulation.compile_sources(src)
    assert a != b and a.exists() and b.exists()


HOSTILE = ["*/ #define MINITAUR_X 1 /*", "line\nbreak #include <stdio.h>", "tri??/\n#error", "back\\",
           "nul\x00byte", "caf\u00e9 \u2603 \U0001F600", "/* nested", "??=??(??<"]


@pytest.mark.parametrize("text", HOSTILE)
def test_hostile_text_stays_inside_the_comment(text):
    from modelgen.codegen.text import c_comment
    s = c_comment(text)
    assert "*/" not in s and "/*" not in s and "\n" not in s and "??" not in s and "\x00" not in s
    assert all(0x20 <= ord(c) < 0x7F for c in s)
    assert (len(s) - len(s.rstrip("\\"))) % 2 == 0  # no lone trailing backslash (a line continuation)


@pytest.mark.slow
def test_a_hostile_config_path_cannot_inject_c(tmp_path):
    """The config's path, pasted into the header's provenance comment, held `*/`, a newline and
    a #define that disabled the reach checks: now the header compiles with the text inert."""
    evil = tmp_path / "x*" / "\n#define MINITAUR_H_INJECTED 1\n"
    evil.mkdir(parents=True)
    cfg = evil / "c.toml"
    cfg.write_text((ROOT / "examples" / "minitaur.toml").read_text())
    out = tmp_path / "out"
    r = run("build", str(cfg), "--out", str(out))
    assert r.returncode == 0, r.stderr
    header = (out / "minitaur.h").read_text()
    assert "\n#define MINITAUR_H_INJECTED" not in header
    probe = tmp_path / "probe.c"
    probe.write_text('#include "minitaur.h"\n#ifdef MINITAUR_H_INJECTED\n#error injected\n#endif\n'
                     "int main(void) { return minitaur_self_test(); }\n")
    c = subprocess.run(["gcc", "-std=c99", "-Wall", "-Wextra", "-Werror", "-I", str(out), str(probe), "-o",
                        str(tmp_path / "p"), "-lm"], capture_output=True, text=True)
    assert c.returncode == 0, c.stderr
    assert subprocess.run([str(tmp_path / "p")]).returncode == 0


@pytest.mark.slow
def test_hostile_model_text_cannot_inject_c(tmp_path):
    """Model name, description, parameter units and descriptions: all inert in the header."""
    src = (ROOT / "examples" / "cartpole.py").read_text()
    src = src.replace('description="Cart-pole with cart friction (inverted pendulum on a cart)"',
                      'description="*/\\n#define CARTPOLE_INJECTED 1\\n/*"')
    src = src.replace('Parameter(M, "kg", "cart mass")', 'Parameter(M, "kg */ int evil; /*", "??/\\n#error x")')
    (tmp_path / "cp.py").write_text(src)
    out = tmp_path / "out"
    r = run("build", "--model", str(tmp_path / "cp.py"), str(ROOT / "examples" / "cartpole.toml"), "--out", str(out))
    assert r.returncode == 0, r.stderr
    probe = tmp_path / "probe.c"
    probe.write_text('#include "cartpole.h"\n#ifdef CARTPOLE_INJECTED\n#error injected\n#endif\n'
                     "int main(void) { return cartpole_self_test(); }\n")
    c = subprocess.run(["gcc", "-std=c99", "-trigraphs", "-Wall", "-Wextra", "-Werror", "-I", str(out), str(probe),
                        "-o", str(tmp_path / "p"), "-lm"], capture_output=True, text=True)
    assert c.returncode == 0, c.stderr


@pytest.mark.parametrize("prefix,why", [("_math", "not a C identifier"), ("class", "keyword"),
                                        ("a__b", "double underscore"), ("math", "standard header")])
@pytest.mark.slow
def test_reserved_prefixes_are_refused(prefix, why, tmp_path):
    text = (ROOT / "examples" / "minitaur.toml").read_text().replace('prefix = "minitaur"', f'prefix = "{prefix}"')
    (tmp_path / "c.toml").write_text(text)
    r = run("build", str(tmp_path / "c.toml"), "--out", str(tmp_path / "o"))
    assert r.returncode == 2 and why in r.stderr and not (tmp_path / "o").exists()


KILL_MIDWAY = r"""
import os, sys
import modelgen.output as o
real, count = os.replace, [0]
def dying_replace(src, dst):
    real(src, dst)
    count[0] += 1
    if count[0] == 1:
        os._exit(9)  # killed between the renames of the set
o.os.replace = dying_replace
from modelgen.cli import main
main(["build", sys.argv[1], "--out", sys.argv[2]])
"""


@pytest.mark.slow
def test_a_build_killed_between_renames_is_detected_and_cleaned(tmp_path):
    out = tmp_path / "out"
    assert run("build", "--out", str(out)).returncode == 0
    cfg = tmp_path / "c.toml"
    cfg.write_text((ROOT / "examples" / "minitaur.toml").read_text().replace("u_max = [30.0, 10.0]",
                                                                             "u_max = [25.0, 10.0]"))
    r = subprocess.run([sys.executable, "-c", KILL_MIDWAY, str(cfg), str(out)], cwd=ROOT)
    assert r.returncode == 9
    # a header from the new config beside the old report: --check against either config says so
    for args in ([], [str(cfg)]):
        chk = run("build", *args, "--check", "--out", str(out))
        assert chk.returncode == 1 and "stray temporary" in chk.stderr, chk.stderr
    import hashlib
    import json

    from modelgen.output import MANIFEST
    manifest = json.loads((out / MANIFEST).read_text())["files"]
    assert any(hashlib.sha256((out / n).read_bytes()).hexdigest() != h for n, h in manifest.items())
    r = run("build", str(cfg), "--out", str(out))
    assert r.returncode == 0 and "removed 2 stray temporaries" in r.stdout, r.stdout
    assert run("build", str(cfg), "--check", "--out", str(out)).returncode == 0


@pytest.mark.slow
def test_concurrent_builds_into_one_directory_leave_a_consistent_set(tmp_path):
    """Two configs built into one directory at the same time, four rounds: the lock makes the
    set one build's, and the manifest matches every file."""
    import hashlib
    import json

    from modelgen.output import MANIFEST
    out = tmp_path / "out"
    cfg = tmp_path / "c.toml"
    cfg.write_text((ROOT / "examples" / "minitaur.toml").read_text().replace("u_max = [30.0, 10.0]",
                                                                             "u_max = [25.0, 10.0]"))
    for _ in range(4):
        procs = [subprocess.Popen([sys.executable, "-m", "modelgen.cli", "build", *a, "--out", str(out)], cwd=ROOT,
                                  stdout=subprocess.DEVNULL) for a in ([], [str(cfg)])]
        assert all(p.wait() == 0 for p in procs)
        manifest = json.loads((out / MANIFEST).read_text())["files"]
        assert all(hashlib.sha256((out / n).read_bytes()).hexdigest() == h for n, h in manifest.items())
        assert not list(out.glob(".modelgen-tmp-*"))


def test_a_truncated_library_with_a_matching_record_is_rebuilt(tmp_path, monkeypatch):
    """A cached library cut short (a full disk) whose record was written for the cut bytes: the
    loader refuses it, and it is rebuilt and loaded (it was an internal error)."""
    from modelgen import cache
    monkeypatch.setenv("MODELGEN_CACHE", str(tmp_path / "c"))
    src = {"sim.c": "int mg_y(void);\nint mg_y(void) { return 7; }\n"}
    lib = cache.compile_sources(src)
    lib.write_bytes(lib.read_bytes()[:100])
    import hashlib
    lib.with_suffix(".sha256").write_text(hashlib.sha256(lib.read_bytes()).hexdigest() + "\n")
    assert cache.load_library(src).mg_y() == 7
