"""A build's output set, written as a unit: atomically, under a lock, with a manifest."""
from __future__ import annotations

import contextlib
import fcntl
import hashlib
import json
import os
import tempfile
from pathlib import Path

from modelgen.errors import InputError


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
