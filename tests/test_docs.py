"""The documentation is built from the repository with warnings as errors (issue 22, section 4),
so that it cannot drift from the code: the config reference from the schema, the API from the
docstrings."""
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

import modelgen as mg
from modelgen import ROOT
from modelgen.config.schema import json_schema


def mkdocs(*args, cwd=ROOT):
    exe = shutil.which("mkdocs", path=str(Path(sys.executable).parent)) or shutil.which("mkdocs")
    assert exe, "mkdocs is a test dependency (pyproject [test])"
    return subprocess.run([exe, "build", "--strict", *args], cwd=cwd, capture_output=True, text=True)


@pytest.mark.slow
def test_the_documentation_builds_strict_with_the_schema_and_the_api(tmp_path):
    r = mkdocs("-d", str(tmp_path / "site"))
    assert r.returncode == 0, r.stdout + r.stderr
    config = (tmp_path / "site" / "config" / "index.html").read_text()
    for table, spec in json_schema()["properties"].items():
        assert f"[{table}]" in config or f"<code>{table}</code>" in config, table
        for key in spec.get("properties", {}):
            assert f"<code>{key}</code>" in config, (table, key)
    api = (tmp_path / "site" / "api" / "index.html").read_text()
    for name in mg.__all__:
        if name not in ("__version__", "InputError", "Model"):
            assert name in api, name


@pytest.mark.slow
def test_a_broken_link_fails_the_build(tmp_path):
    """Power: strict mode turns a dangling link into a failure."""
    shutil.copytree(ROOT / "docs", tmp_path / "docs")
    shutil.copy(ROOT / "mkdocs.yml", tmp_path)
    (tmp_path / "docs" / "guide.md").write_text((ROOT / "docs" / "guide.md").read_text()
                                                + "\nSee [the missing page](missing.md).\n")
    r = mkdocs("-d", str(tmp_path / "site"), cwd=tmp_path)
    assert r.returncode != 0 and "missing.md" in r.stdout + r.stderr
