"""Controllers compared on identical trials (``kmfdq compare``).

    python experiments/compare.py --config configs/compare.yaml --out runs/compare

A thin wrapper kept for the command users know: the same as ``kmfdq compare configs/compare.yaml --out runs/compare``
(every option of ``kmfdq compare --help``; the config defaults to configs/compare.yaml).
"""

from __future__ import annotations

import sys

from kmfdq.cli import common
from kmfdq.cli import main as kmfdq_cli


def main(argv: list[str] | None = None) -> dict:
    argv = sys.argv[1:] if argv is None else list(argv)
    given = any(a == "--config" or a.startswith("--config=") for a in argv)
    return kmfdq_cli.main(["compare", *argv] if given else ["compare", "--config", "configs/compare.yaml", *argv])


if __name__ == "__main__":
    common.run(main)
