"""What every command line shares (``kmfdq``, the scripts in ``experiments/`` and ``benchmarks/``): a user's
mistake is one line on stderr and exit status 2."""

from __future__ import annotations

import argparse
import atexit
import json
import os
import sys
from pathlib import Path
from typing import Callable

from kmfdq._runtime import xla_flags
from kmfdq.errors import UsageError
from kmfdq.output.rundir import make_writable, write_atomic


HOST_DEVICES_HELP = ("XLA CPU devices to split the trials over (default: one fewer than the cores, at least one; "
                     "read at start-up)")


def bench_parser(doc: str, config: str, reps: int) -> argparse.ArgumentParser:
    """A benchmark's parser: ``--config``, ``--reps`` (timed runs, best kept), ``--out`` (a JSON file) and
    ``--host-devices``."""
    ap = argparse.ArgumentParser(description=doc, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--config", default=config)
    ap.add_argument("--reps", type=int, default=reps)
    ap.add_argument("--out", default=None, help="JSON file for the results")
    ap.add_argument("--host-devices", type=int, default=None, help=HOST_DEVICES_HELP)
    return ap


def guarded(main: Callable[[], object], argv0: str | None = None) -> None:
    """Runs ``main()``; a ``UsageError`` prints ``<prog>: error: <message>`` (no traceback) and exits 2, as argparse
    does."""
    try:
        main()
    except UsageError as e:
        prog = Path(argv0 or sys.argv[0]).name
        print(f"{prog}: error: {e}", file=sys.stderr)
        raise SystemExit(2) from None


def run(main: Callable[[], object], argv0: str | None = None) -> None:
    """A CLI's ``__main__``: the XLA flags a study sets (``xla_flags.apply_if_unstarted``), ``guarded(main)``,
    then the process ends without the interpreter's teardown.

    Tearing down a process that has loaded JAX's compiled programs (destroying the XLA client, the
    loaded executables and every module) takes most of a second here, longer than a short study's
    stepping. Everything a study writes is closed by then, so after the ``atexit`` handlers (logging,
    ``jax.distributed``) and a flush of stdout and stderr the process exits at once, with status 0.
    Errors and ``SystemExit`` take the normal way out, and so does a process under a profiler or a
    tracer (``python -m cProfile``, a debugger), which writes its results after the script returns.
    """
    xla_flags.apply_if_unstarted()  # the code-generation flag a study sets, before JAX starts
    guarded(main, argv0)
    if sys.getprofile() is not None or sys.gettrace() is not None:
        return
    atexit._run_exitfuncs()
    sys.stdout.flush()
    sys.stderr.flush()
    os._exit(0)


def out_file(path: str | None) -> Path | None:
    """A benchmark's ``--out`` JSON file, checked before any work: not a directory, its folder made and writable."""
    if path is None:
        return None
    p = Path(path)
    if p.is_dir():
        raise UsageError(f"--out {p}: is a directory, expected a JSON file name")
    try:
        make_writable(p.parent)
    except OSError as e:
        raise UsageError(f"--out {p}: cannot be written ({e.strerror or e})") from None
    return p


def write_json(path: Path | None, obj) -> None:
    """Writes ``obj`` as JSON to ``path`` (atomically; nothing when path is None) and says where."""
    if path is None:
        return
    write_atomic(path, json.dumps(obj, indent=2) + "\n")
    print(f"wrote {path}")
