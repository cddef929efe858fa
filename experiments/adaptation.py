"""Adaptation to a kinematic change mid-run and to a noisy camera (``kmfdq adapt``).

    python experiments/adaptation.py --config configs/adaptation.yaml --out runs/adaptation

A thin wrapper kept for the command users know: the same as
``kmfdq adapt configs/adaptation.yaml --out runs/adaptation`` (every option of ``kmfdq adapt --help``; the config
defaults to configs/adaptation.yaml).
"""

from __future__ import annotations

import sys

from kmfdq.cli import common
from kmfdq.cli import main as kmfdq_cli


def main(argv: list[str] | None = None) -> dict:
    argv = sys.argv[1:] if argv is None else list(argv)
    given = any(a == "--config" or a.startswith("--config=") for a in argv)
    return kmfdq_cli.main(["adapt", *argv] if given else ["adapt", "--config", "configs/adaptation.yaml", *argv])


if __name__ == "__main__":
    common.run(main)
