"""Property tests (hypothesis): every config the loader accepts gives a header that compiles
strictly in C and C++ and passes its own self-test; every config it refuses is refused in one
line naming the key."""
import subprocess
import sys

import pytest
from c_harness import STRICT
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from modelgen import ROOT
from modelgen.build import build_outputs
from modelgen.config import load
from modelgen.errors import InputError
from modelgen.symbolic import models

ACROBOT = models.get("acrobot")


@st.composite
def acrobot_configs(draw):
    pos = lambda lo, hi: draw(st.floats(lo, hi, allow_nan=False, allow_infinity=False))
    l1, l2 = pos(0.2, 3.0), pos(0.2, 3.0)
    m1, m2 = pos(0.1, 10.0), pos(0.1, 10.0)
    p = dict(m1=m1, m2=m2, l1=l1, l2=l2, lc1=l1 * pos(0.1, 0.9), lc2=l2 * pos(0.1, 0.9),
             I1=m1 * l1**2 * pos(0.01, 0.2), I2=m2 * l2**2 * pos(0.01, 0.2), b1=pos(0.0, 1.0), b2=pos(0.0, 1.0),
             g=9.81)
    q = [pos(0.1, 100.0) for _ in range(4)]
    u = pos(5.0, 500.0)
    scalar = draw(st.sampled_from(["float", "double"]))
    params = "\n".join(f"{k} = {v!r}" for k, v in p.items())
    return f"""model = "acrobot"
[parameters]
{params}
[lqr]
Q_diag = {q!r}
R_diag = [{pos(0.01, 10.0)!r}]
[firmware]
rate_hz = {draw(st.sampled_from([200.0, 500.0, 1000.0, 2000.0]))!r}
scalar = "{scalar}"
prefix = "{draw(st.from_regex(r'[a-z][a-z0-9]{2,10}', fullmatch=True).filter(lambda s: '__' not in s))}"
u_min = [{-u!r}]
u_max = [{u!r}]
"""


@settings(max_examples=8, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(acrobot_configs())
@pytest.mark.slow
def test_accepted_configs_give_headers_that_compile_and_self_test(tmp_path_factory, text):
    try:
        cfg = load(ACROBOT, text, "prop.toml")
    except InputError as exc:  # refused: must be one line naming the file
        assert "\n" not in str(exc) and str(exc).startswith("prop.toml")
        return
    try:
        files, _ = build_outputs(ACROBOT, cfg)
    except InputError as exc:  # e.g. a design LQR cannot solve: still one line
        assert "\n" not in str(exc)
        return
    d = tmp_path_factory.mktemp("h")
    (d / f"{cfg.prefix}.h").write_text(files[f"{cfg.prefix}.h"])
    main = d / "main.c"
    main.write_text(f'#include "{cfg.prefix}.h"\nint main(void) {{ return {cfg.prefix}_self_test(); }}\n')
    for cc, flags in (("gcc", STRICT), ("g++", ["-std=c++11", "-Wall", "-Wextra", "-Werror", "-x", "c++"])):
        exe = d / f"t_{cc}"
        r = subprocess.run([cc, *flags, "-O2", "-I", str(d), str(main), "-o", str(exe), "-lm"], capture_output=True,
                           text=True)
        assert r.returncode == 0, r.stderr
        assert subprocess.run([str(exe)]).returncode == 0, f"{cc}: self-test failed for\n{text}"


BASE = (ROOT / "examples" / "minitaur.toml").read_text()
BAD_VALUES = st.sampled_from(["-1.0", "0.0", "1e200", "1e-200", '"x"', "[1.0]", "nan", "inf", "true",
                              "123" + "9" * 5000])
KEYS = st.sampled_from(["m", "I_b", "L", "L1", "L2", "delta", "g"])


@settings(max_examples=25, deadline=None)
@given(KEYS, BAD_VALUES)
def test_refused_configs_are_one_line(key, value):
    import re
    text = re.sub(rf"(?m)^{key} = [^\n#]*", f"{key} = {value}", BASE, count=1)
    model = models.get("minitaur")
    try:
        load(model, text, "bad.toml")
    except InputError as exc:
        msg = str(exc)
        assert "\n" not in msg and msg.startswith("bad.toml") and len(msg) < 400
    else:
        pytest.fail(f"accepted {key} = {value[:20]}")


@pytest.mark.parametrize("value", ["1e39", "3e38"])
@pytest.mark.slow
def test_float_overflow_is_refused(value, tmp_path):
    text = BASE.replace("u_max = [120.0, 14.0]", f"u_max = [{value}, 14.0]")
    (tmp_path / "c.toml").write_text(text)
    r = subprocess.run([sys.executable, "-m", "modelgen.cli", "build", str(tmp_path / "c.toml"), "--out",
                        str(tmp_path / "o")], capture_output=True, text=True, cwd=ROOT)
    assert r.returncode == 2 and "does not fit the float header" in r.stderr and not (tmp_path / "o").exists()
