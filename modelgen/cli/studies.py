"""`modelgen study` and `reproduce`: the studies' options, their executor (local workers that end
with the command, or a Dask scheduler) and the report directory."""
from __future__ import annotations

import argparse
import contextlib
import ctypes
import os
import signal
from concurrent.futures import ProcessPoolExecutor

from modelgen import studies
from modelgen.cli.commands import out_path, sim_settings
from modelgen.config import load_for
from modelgen.errors import InputError
from modelgen.progress import Progress
from modelgen.studies import StudyOptions


def parse_seed(text: str) -> int:
    try:
        v = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not an integer") from None
    if not 0 <= v < 2**63:
        raise argparse.ArgumentTypeError(f"{v} is outside [0, 2^63)")
    return v


MAX_WORKERS_PER_CORE = 4   # more processes than this only queue: each study task is CPU-bound


def scale_options(q):
    q.add_argument("--grid", type=int, default=31, help="basin map cells per axis (default 31)")
    q.add_argument("--span", type=float, default=20.0, help="basin map half-width (deg, default 20)")
    q.add_argument("--out", default="reports", help="report directory (default reports/)")
    q.add_argument("--sets", default="conservative,permissive",
                   help="the physical limit's admissible sets, comma-separated (recoverable; default both)")
    g = q.add_mutually_exclusive_group()
    g.add_argument("--workers", type=int, default=None, help="local worker processes (default: all cores)")
    g.add_argument("--scheduler", help="Dask distributed scheduler address, e.g. tcp://127.0.0.1:8786")


def _executor(args):
    if args.scheduler:
        try:
            from distributed import Client
        except ImportError:
            raise InputError("--scheduler needs dask distributed: pip install -e '.[dask]'") from None
        try:
            client = Client(args.scheduler, timeout=10)
        except Exception as exc:  # connection problems are the user's input
            raise InputError(f"--scheduler {args.scheduler}: cannot connect: {exc}") from None
        return contextlib.closing(client), client.get_executor()
    if args.workers is not None and args.workers < 1:
        raise InputError(f"--workers must be at least 1, got {args.workers}")
    most = MAX_WORKERS_PER_CORE * (os.cpu_count() or 1)
    if args.workers is not None and args.workers > most:
        raise InputError(f"--workers {args.workers}: at most {most} ({MAX_WORKERS_PER_CORE} per core of this machine)")
    ex = ProcessPoolExecutor(max_workers=args.workers, initializer=_die_with_parent)
    return ex, ex


def _die_with_parent() -> None:
    """A worker ends when the command does, even when the command is killed (a timeout's
    SIGKILL): Linux's PR_SET_PDEATHSIG; elsewhere the pool's own shutdown."""
    try:
        libc = ctypes.CDLL(None, use_errno=True)
        libc.prctl(1, signal.SIGTERM, 0, 0, 0)  # PR_SET_PDEATHSIG = 1
        if os.getppid() == 1:  # the parent was gone before the call
            os._exit(1)
    except (OSError, AttributeError):
        pass


def _study_options(args, progress, config):
    return StudyOptions(grid=args.grid, span=args.span, seed=args.seed, settings=sim_settings(args, config),
                        t_final_given=args.t_final is not None, limit_sets=tuple(s.strip() for s in args.sets.split(",")),
                        progress=progress)


def cmd_study(args, names=None) -> int:

    if names is None and args.name not in studies.STUDIES:
        raise InputError(f"unknown study {args.name!r} (studies: {', '.join(studies.STUDIES)})")
    model, config = load_for(args.config, args.model_file)
    more = getattr(args, "more", None) or []
    if more and (names is not None or args.name != "designs"):
        raise InputError(f"only the designs study compares several configs (got {len(more) + 1})")
    extra = []
    for path in more:
        m2, c2 = load_for(path, args.model_file)
        if m2.name != model.name:
            raise InputError(f"{path}: model {m2.name} differs from the base config's {model.name}")
        extra.append(c2)
    progress = Progress(label="modelgen " + ("reproduce" if names is not None else "study"))
    opts = _study_options(args, progress, config)
    opts.check()
    opts.settings.criteria(model, config)
    owner, executor = _executor(args)
    with owner:
        opts.executor = executor
        out = out_path(args.out, "directory")
        if names is None:
            progress.steps(1)
            results = [studies.run_study(args.name, model, config, opts, out, extra)]
            progress.step(args.name)
        else:
            results = studies.reproduce(model, config, opts, out)
    progress.done()
    for r in results:
        print(f"{r.title}: {', '.join(str(out / f) for f in r.files)}")
    if names is not None:
        print(f"index: {out / 'index.md'}")
    return 0


def cmd_reproduce(args) -> int:
    return cmd_study(args, names="all")
