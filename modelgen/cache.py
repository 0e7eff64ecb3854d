"""The compile cache: generated C compiled once per source, compiler and host into a shared
library, keyed by all three."""
from __future__ import annotations

import ctypes
import fcntl
import functools
import hashlib
import os
import platform
import shutil
import stat
import subprocess
import tempfile
from pathlib import Path

from modelgen.errors import InputError

# -O3 and the host's vector width for the batched kernel (1.5x on the all-converging map);
# ISO C99 with contraction off keeps every result bit for bit what -O2 without them gives.
COMPILE_FLAGS = ("-std=c99", "-O3", "-ffp-contract=off", "-fPIC", "-shared", "-Wall", "-Wextra", "-Werror")


# -mtune=generic: with -march=native alone, gcc 12 on an AMD EPYC (znver1 tuning) made the batched
# kernel differ from the scalar loop in the last bit of the ground force (every operation is
# IEEE, contraction is off; the cause was not found). Generic tuning keeps the instruction set
# and restores bit-for-bit equality (tests/test_simulation.py checks it on every host).
NATIVE_FLAGS = ("-march=native", "-mtune=generic")


@functools.lru_cache(maxsize=None)
def compile_flags(cc: str) -> tuple:
    """COMPILE_FLAGS, plus -march=native where the compiler accepts it."""
    with tempfile.TemporaryDirectory() as tmp:
        src = Path(tmp) / "probe.c"
        src.write_text("int mg_probe(void) { return 0; }\n")
        r = subprocess.run([cc, *COMPILE_FLAGS, *NATIVE_FLAGS, str(src), "-o", str(Path(tmp) / "probe.so")],
                           capture_output=True, text=True)
    return COMPILE_FLAGS + (NATIVE_FLAGS if r.returncode == 0 else ())


@functools.lru_cache(maxsize=None)
def host_cpu() -> str:
    """What -march=native means here (part of the cache key: a cache shared between machines
    must not hand one CPU's library to another)."""
    try:
        info = Path("/proc/cpuinfo").read_text()
        lines = [l for l in info.splitlines() if l.split(":")[0].strip() in ("model name", "flags", "Features",
                                                                              "CPU part")]
        return "\n".join(sorted(set(lines)))
    except OSError:
        return f"{platform.machine()} {platform.processor()}"


def cache_dir() -> Path:
    """The per-user compile cache: $MODELGEN_CACHE, else $XDG_CACHE_HOME/modelgen, else
    ~/.cache/modelgen; created with mode 0700. A directory another user owns, or that group or
    others may write, is refused: a library planted there would run as us."""
    env = os.environ.get("MODELGEN_CACHE")
    if env:
        d = Path(env)
    else:
        xdg = os.environ.get("XDG_CACHE_HOME", "")
        # the XDG spec: a relative path is invalid and ignored
        base = xdg if xdg and os.path.isabs(xdg) else str(Path.home() / ".cache")
        d = Path(base) / "modelgen"
    try:
        d.mkdir(mode=0o700, parents=True, exist_ok=True)
        st = d.lstat()
    except OSError as exc:
        raise InputError(f"compile cache {d}: cannot create it: {exc.strerror}") from None
    if not stat.S_ISDIR(st.st_mode):
        raise InputError(f"compile cache {d}: not a directory (a symlink or file is refused)")
    if st.st_uid != os.getuid():
        raise InputError(f"compile cache {d}: owned by uid {st.st_uid}, not by you (uid {os.getuid()}): refused")
    if st.st_mode & 0o022:
        raise InputError(f"compile cache {d}: writable by group or others (mode {stat.S_IMODE(st.st_mode):o}): "
                         "refused; chmod 700 it or remove it")
    return d


@functools.lru_cache(maxsize=None)
def compiler_identity(cc: str = "gcc") -> str:
    """The compiler's resolved path and its --version text: part of every cache key."""
    path = shutil.which(cc)
    if path is None:
        raise InputError(f"simulation needs a C compiler: {cc} not found on PATH")
    r = subprocess.run([path, "--version"], capture_output=True, text=True)
    return f"{os.path.realpath(path)}\n{r.stdout}"


def _digest(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


def compile_sources(sources: dict, main: str = "sim.c", flags: tuple | None = None, prefix: str = "sim",
                    libs: tuple = ("-lm",)) -> Path:
    """Compile {filename: text} (``main`` + headers; by default sim.c with the simulation's flags)
    into a shared library, cached by the sources, the compiler (path and version), the host and
    the flags. The library's sha256 is recorded beside it and checked before every load: a
    library that does not match is rebuilt, never loaded. Concurrent processes that need the
    same library wait for one compile (a lock per key) instead of each compiling it."""
    ident = compiler_identity()
    cc = ident.split("\n")[0]
    flags = compile_flags(cc) if flags is None else tuple(flags)
    material = "\0".join([ident, host_cpu(), " ".join(flags), main, " ".join(libs),
                           *(f"{k}\0{v}" for k, v in sorted(sources.items()))])
    key = hashlib.sha256(material.encode()).hexdigest()[:32]
    d = cache_dir()
    lib, record = d / f"{prefix}_{key}.so", d / f"{prefix}_{key}.sha256"

    def cached() -> bool:
        try:
            return lib.is_file() and record.is_file() and record.read_text().strip() == _digest(lib)
        except OSError:
            return False

    if cached():
        return lib
    with open(d / f"{prefix}_{key}.lock", "w") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)   # released when closed
        if cached():  # another process compiled it while this one waited
            return lib
        with tempfile.TemporaryDirectory(dir=d) as tmp:
            for name, text in sources.items():
                Path(tmp, name).write_text(text)
            out = Path(tmp) / "out.so"
            cmd = [cc, *flags, "-I", tmp, str(Path(tmp) / main), "-o", str(out), *libs]
            r = subprocess.run(cmd, capture_output=True, text=True)
            if r.returncode != 0:
                raise RuntimeError(f"compiling {main} failed:\n{r.stderr}")
            digest = _digest(out)
            Path(tmp, "rec").write_text(digest + "\n")
            os.replace(out, lib)  # atomic: a reader never sees a half-written library
            os.replace(Path(tmp, "rec"), record)
    return lib


def load_library(sources: dict):
    """ctypes handle of the compiled sources (compile_sources verified its content against the
    key's record; the cache is private to this user, so no one else can swap it after). A
    library the loader refuses (truncated by a full disk, its record written after it) is
    removed and built again, once."""
    lib = compile_sources(sources)
    try:
        return ctypes.CDLL(str(lib))
    except OSError:
        lib.unlink(missing_ok=True)
        lib.with_suffix(".sha256").unlink(missing_ok=True)
        return ctypes.CDLL(str(compile_sources(sources)))
