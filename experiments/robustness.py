"""The robustness sweep of Section 5 (``kmfdq run``).

    python experiments/robustness.py --config configs/robustness.yaml --out runs/robustness

A thin wrapper kept for the command users know: the same as ``kmfdq run configs/robustness.yaml --out runs/robustness``
(every option of ``kmfdq run --help``; the config defaults to configs/robustness.yaml).
"""

from __future__ import annotations

import sys

from kmfdq.cli import common
from kmfdq.cli import main as kmfdq_cli


def main(argv: list[str] | None = None) -> dict:
    argv = sys.argv[1:] if argv is None else list(argv)
    given = any(a == "--config" or a.startswith("--config=") for a in argv)
    return kmfdq_cli.main(["run", *argv] if given else ["run", "--config", "configs/robustness.yaml", *argv])


if __name__ == "__main__":
    common.run(main)
