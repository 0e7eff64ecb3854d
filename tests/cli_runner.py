"""The `modelgen` command run inside the test process: main(argv) with its exit status and what
it printed, as subprocess.run would return them. A fresh interpreter per call costs ~2.5 s
(imports and a cold derivation); the process entry point itself (python -m modelgen.cli, the
crash log, non-UTF-8 output) is tested through real subprocesses in test_bad_input_cli.py."""
from __future__ import annotations

import contextlib
import io
import os
import subprocess

from modelgen import ROOT
from modelgen.cli import main


def run_cli(*args, cwd=ROOT) -> subprocess.CompletedProcess:
    out, err = io.StringIO(), io.StringIO()
    here = os.getcwd()
    try:
        os.chdir(cwd)
        with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
            try:
                code = main([str(a) for a in args])
            except SystemExit as exc:  # argparse's usage errors
                code = exc.code if isinstance(exc.code, int) else (0 if exc.code is None else 1)
    finally:
        os.chdir(here)
    return subprocess.CompletedProcess(["modelgen", *args], code, out.getvalue(), err.getvalue())
