"""What every CLI in ``experiments/`` shares: a user's mistake is one line on stderr and exit status 2."""

from __future__ import annotations

import json
import sys
from pathlib import Path
from typing import Callable

from kmfdq.errors import UsageError
from kmfdq.rundir import make_writable, write_atomic


def guarded(main: Callable[[], object], argv0: str | None = None) -> None:
    """Runs ``main()``; a ``UsageError`` prints ``<prog>: error: <message>`` (no traceback) and exits 2, as argparse does."""
    try:
        main()
    except UsageError as e:
        prog = Path(argv0 or sys.argv[0]).name
        print(f"{prog}: error: {e}", file=sys.stderr)
        raise SystemExit(2) from None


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
