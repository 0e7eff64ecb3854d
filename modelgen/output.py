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
from modelgen.files import TMP_PREFIX, as_bytes, write_whole


def check_out_dir(out: Path) -> None:
    """An output directory that exists, or can be made: checked before anything is computed or
    written (a directory created to probe a missing one is removed again)."""
    try:
        _check_out_dir(Path(out))
    except OSError as exc:  # a name too long for the file system, a component that is a file, ...
        raise InputError(f"{str(out)[:80]}: unusable output path: {exc.strerror or exc}") from None


def _check_out_dir(out: Path) -> None:
    if out.exists() and not out.is_dir():
        raise InputError(f"{out}: output path exists and is not a directory")
    probe = out if out.exists() else next((p for p in out.parents if p.exists()), Path("."))
    if not probe.is_dir():
        raise InputError(f"{out}: {probe} is not a directory")
    if not os.access(probe, os.W_OK | os.X_OK):
        raise InputError(f"{out}: output directory is not writable")
    if not out.exists():
        missing = out.relative_to(probe).parts
        first = probe / missing[0]  # the first directory that would be made
        try:
            for part in missing:  # each name within the file system's limit
                if len(os.fsencode(part)) > os.pathconf(probe, "PC_NAME_MAX"):
                    raise InputError(f"{out}: the name {part[:40]}... is longer than this file system allows "
                                     f"({os.pathconf(probe, 'PC_NAME_MAX')} bytes)")
            try:
                first.mkdir()
            except FileExistsError:  # made meanwhile by a concurrent command: usable
                return
            try:
                first.rmdir()
            except OSError:  # a concurrent command already writes into it
                pass
        except OSError as exc:
            raise InputError(f"{out}: cannot create the output directory: {exc.strerror or exc}") from None


MANIFEST = "modelgen-manifest.json"   # written last: the set of files a build wrote, with their sha256
LOCK = ".modelgen.lock"                # builds into one directory take it in turn


def _sha(content: str | bytes) -> str:
    return hashlib.sha256(as_bytes(content)).hexdigest()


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
            for name in [*files, MANIFEST]:  # every target checked before the first rename
                if (out / name).is_dir() or ((out / name).exists() and not (out / name).is_file()):
                    raise InputError(f"{out / name}: exists and is not a regular file; nothing was written")
            for name, text in [*files.items(), (MANIFEST, manifest_text(files))]:
                fd, tmp = tempfile.mkstemp(prefix=TMP_PREFIX, dir=out)
                temps.append((tmp, out / name))  # cleaned up whether or not its write finishes
                with os.fdopen(fd, "wb") as fh:
                    fh.write(as_bytes(text))
            for tmp, final in temps:  # the manifest is the last
                os.chmod(tmp, 0o644)
                os.replace(tmp, final)
        return strays
    except (OSError, InputError) as exc:
        for tmp, _ in temps:
            Path(tmp).unlink(missing_ok=True)
        if isinstance(exc, InputError):
            raise
        raise InputError(f"{out}: cannot write output: {exc.strerror or exc}") from None


def write_file_atomically(path: Path, content: str | bytes) -> None:
    """One file into an output directory, checked first, whole or not at all."""
    check_out_dir(path.parent)
    write_whole(path, content)


def stale_files(out: Path, files: dict) -> list[str]:
    """What differs from a fresh build: files, the manifest, stray temporaries."""
    stale = []
    for name, text in [*files.items(), (MANIFEST, manifest_text(files))]:
        path = out / name
        try:
            if not path.is_file() or path.read_bytes() != as_bytes(text):
                stale.append(name)
        except OSError:
            stale.append(name)
    stale += [f"{p.name} (stray temporary)" for p in sorted(out.glob(TMP_PREFIX + "*"))] if out.is_dir() else []
    return stale
