"""The polygon experiment of Section 5, Table 2 and Figs. 3–6 (``kmfdq polygon``).

    python experiments/polygon.py --config configs/polygon.yaml --out runs/polygon

A thin wrapper kept for the command users know: the same as ``kmfdq polygon configs/polygon.yaml --out runs/polygon``
(every option of ``kmfdq polygon --help``; the config defaults to configs/polygon.yaml).
"""

from __future__ import annotations

import sys

from kmfdq.cli import common
from kmfdq.cli import main as kmfdq_cli


def main(argv: list[str] | None = None) -> dict:
    argv = sys.argv[1:] if argv is None else list(argv)
    given = any(a == "--config" or a.startswith("--config=") for a in argv)
    return kmfdq_cli.main(["polygon", *argv] if given else ["polygon", "--config", "configs/polygon.yaml", *argv])


if __name__ == "__main__":
    common.run(main)
