"""The memory this process may still use: what a study's size is checked against before it starts.

Linux's ``MemAvailable`` (/proc/meminfo: free memory plus what the kernel can reclaim), lowered to the
room left under a cgroup v2 limit (``memory.max`` − ``memory.current``) where one is set; elsewhere the
free physical pages (``os.sysconf``); None where neither is known.
"""

from __future__ import annotations

import os
from pathlib import Path


def _meminfo(path: Path = Path("/proc/meminfo")) -> int | None:
    try:
        for line in path.read_text().splitlines():
            if line.startswith("MemAvailable:"):
                return int(line.split()[1]) * 1024
    except (OSError, ValueError, IndexError):
        pass
    return None


def _cgroup_room(root: Path = Path("/sys/fs/cgroup")) -> int | None:
    try:
        limit = (root / "memory.max").read_text().strip()
        if limit == "max":
            return None
        return max(int(limit) - int((root / "memory.current").read_text()), 0)
    except (OSError, ValueError):
        return None


def available() -> int | None:
    """Bytes of memory this process can still take, or None where this platform does not say."""
    avail = _meminfo()
    if avail is None:
        try:
            avail = os.sysconf("SC_AVPHYS_PAGES") * os.sysconf("SC_PAGE_SIZE")
        except (ValueError, OSError, AttributeError):
            avail = None
    room = _cgroup_room()
    if room is not None:
        avail = room if avail is None else min(avail, room)
    return avail


def gib(b: float) -> str:
    """Bytes as GiB with 3 significant digits (``1.27 GiB``), large counts in full (``9.31e+06 GiB``)."""
    return f"{b / 2**30:.3g} GiB"
