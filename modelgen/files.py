"""One file written whole or not at all, beneath every layer that writes files (the build's
output set, the studies' saved stages)."""
from __future__ import annotations

import os
import tempfile
from pathlib import Path

from modelgen.errors import InputError

TMP_PREFIX = ".modelgen-tmp-"  # temporaries; a build removes strays left by a killed one


def as_bytes(content: str | bytes) -> bytes:
    """A file's content: text (UTF-8, LF) or bytes (the .mat export, a pickle)."""
    return content if isinstance(content, bytes) else content.encode("utf-8")


def write_whole(path: Path, content: str | bytes) -> None:
    """A temporary beside ``path``, renamed over it: a reader sees the old file or the new one,
    never part of one. A failure is one line (InputError) and leaves no temporary."""
    path = Path(path)
    tmp = None
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(prefix=TMP_PREFIX, dir=path.parent)
        with os.fdopen(fd, "wb") as fh:
            fh.write(as_bytes(content))
        os.chmod(tmp, 0o644)
        os.replace(tmp, path)
    except OSError as exc:
        if tmp:
            Path(tmp).unlink(missing_ok=True)
        raise InputError(f"{path}: cannot write: {exc.strerror or exc}") from None
