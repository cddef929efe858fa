"""XLA's CPU flags, which must be set before JAX's backend starts: code generation, and ``--host-devices N``.

``import kmfdq`` sets nothing. The ``kmfdq`` command, the scripts in ``experiments/`` and ``kmfdq.run``
(and its siblings) call :func:`apply_if_unstarted`, which sets the code-generation flag below only if
JAX's backend has not started yet and neither the user (a ``--xla_cpu_use_fusion_emitters`` of their own
in XLA_FLAGS, which wins) nor ``KMFDQ_XLA_FLAGS=0`` says otherwise; a study's provenance records the
XLA_FLAGS it ran with.

``cpu_codegen``: XLA's newer CPU fusion emitters turned off. With them,
MJX's steps of the 6- and 7-joint arms run orders of magnitude slower, the paper arm's barely
(``scripts/codegen.py`` measures it; figures in docs/performance.md). Setting the flag yourself
(``--xla_cpu_use_fusion_emitters=true`` in XLA_FLAGS) wins.

``--host-devices N``: split a CPU host into N XLA devices; by default one fewer than the cores (at
least one). Why not one per core: XLA runs each CPU device's program on its intra-op thread pool (one
thread per core, or ``PJRT_NPROC``), and a batched LAPACK kernel splits its batch over that same pool
and waits for it. With as many devices as pool threads, both threads can wait at once for work that no
thread is left to run: a study on 2 devices on a 2-core CPU hung so, at 0 % CPU, both pool threads in
``ParallelBatchMap``'s wait inside ``lapack_ssyevd_ffi`` (gdb). A study's programs now call no LAPACK
kernel on any arm (``kmfdq.algebra.spd``; MuJoCo's CG solver for limits and friction, ``mjx_arm.build``),
so ``--host-devices 2`` on 2 cores is safe and faster; the default stays one fewer than the cores
until the documented one-device figures are re-measured on two (docs/performance.md).

XLA fixes the CPU device count when JAX starts, so ``apply`` runs before ``import jax`` (this
module imports nothing of JAX). The trial axis of a sweep is split over every device, so N devices
use N cores; each device steps the same lane batches, so results depend on N only through float32
round-off (docs/reproducibility.md). On a GPU host the GPUs are the devices and this changes nothing.
A device count already set in XLA_FLAGS (``--xla_force_host_platform_device_count``) wins.

Every flag kmfdq sets is one the installed jaxlib knows: XLA aborts the process on a flag it does not
know, and upstream removes flags (the emitter flag among them), so a newer jaxlib would otherwise kill
every kmfdq process at start-up. :func:`known` answers without starting JAX: XLA registers each flag
under its name as a C string, so the name between NUL bytes in jaxlib's XLA libraries (and any
``jax_plugins`` library, which parses XLA_FLAGS too) means the flag is known; a removed flag survives
only as a reserved name in the protobuf descriptor, never NUL-delimited. Where no library is found, a
child process tries each flag. The answer is cached on disk per library (path, size, mtime), so only
the first start after an install pays the scan. A flag it does not know is not set, with one line on
stderr; the provenance lists it (:func:`unknown`).
"""

from __future__ import annotations

import functools
import importlib.util
import json
import os
import sys
from pathlib import Path

FLAG = "--xla_force_host_platform_device_count"
CODEGEN_FLAG = "--xla_cpu_use_fusion_emitters"
KMFDQ_FLAGS = (CODEGEN_FLAG, FLAG)  # every flag kmfdq may set

CACHE = Path.home() / ".cache" / "kmfdq" / "xla-flags.json"
"""Where :func:`known` keeps its answers, per library."""


def libraries() -> list[Path]:
    """The shared libraries holding an XLA that parses XLA_FLAGS: jaxlib's and the ``jax_plugins``' (found
    without importing them)."""
    found = []
    spec = importlib.util.find_spec("jaxlib")
    if spec is not None and spec.origin:
        d = Path(spec.origin).parent
        found += sorted(d.glob("libjax_common*.so*")) + sorted(d.glob("xla_extension*.so")) + \
            sorted(d.glob("xla_extension*.pyd"))
    plugins = importlib.util.find_spec("jax_plugins")
    for d in (plugins.submodule_search_locations or []) if plugins is not None else []:
        found += sorted(p for p in Path(d).glob("*/*.so") if p.stat().st_size > 1 << 20)  # not the small shims
    return found


def _scan(path: Path, names: list[str]) -> dict[str, bool]:
    """Which of ``names`` (flags without dashes) the library at ``path`` holds as a NUL-delimited C string."""
    import mmap

    with open(path, "rb") as f, mmap.mmap(f.fileno(), 0, access=mmap.ACCESS_READ) as m:
        return {n: m.find(b"\0" + n.encode() + b"\0") >= 0 for n in names}


PROBE = "import jax; jax.devices('cpu')"


def _probe(names: list[str]) -> dict[str, bool]:
    """Which of ``names`` a child process's XLA does not call unknown (the fallback where no library is found)."""
    import subprocess

    env = {k: v for k, v in os.environ.items() if k != "XLA_FLAGS"}
    children = {n: subprocess.Popen([sys.executable, "-c", PROBE], env={**env, "XLA_FLAGS": f"--{n}=1"},
                                    stdout=subprocess.DEVNULL, stderr=subprocess.PIPE) for n in names}
    return {n: b"Unknown flag" not in p.communicate()[1] for n, p in children.items()}


def known(flags=KMFDQ_FLAGS, cache: Path | None = CACHE) -> dict[str, bool]:
    """Whether the installed jaxlib knows each of ``flags`` (``--name``), without starting JAX in this process.

    The answer is read from ``cache`` when it holds one for these libraries (their path, size and mtime),
    else found (a scan of the libraries, or a child process where none is found) and stored there."""
    names = [f.lstrip("-") for f in flags]
    libs = libraries()
    key = "|".join(f"{p}:{(st := p.stat()).st_size}:{st.st_mtime_ns}" for p in libs) or f"probe:{sys.executable}"
    saved = {}
    if cache is not None:
        try:
            saved = json.loads(cache.read_text())
        except (OSError, ValueError):
            saved = {}
    mine = saved.get(key, {}) if isinstance(saved, dict) else {}
    missing = [n for n in names if n not in mine]
    if missing:
        if libs:
            scans = [_scan(p, missing) for p in libs]
            mine.update({n: all(s[n] for s in scans) for n in missing})
        else:
            mine.update(_probe(missing))
        if cache is not None:
            try:
                cache.parent.mkdir(parents=True, exist_ok=True)
                tmp = cache.with_name(f".{cache.name}.{os.getpid()}.tmp")
                tmp.write_text(json.dumps({**(saved if isinstance(saved, dict) else {}), key: mine}))
                os.replace(tmp, cache)
            except OSError:
                pass  # an unwritable cache: the check runs again next time
    return {f: bool(mine[f.lstrip("-")]) for f in flags}


def unknown() -> list[str]:
    """kmfdq's flags (``KMFDQ_FLAGS``) that the installed jaxlib does not know, hence never sets."""
    return [f for f, ok in known().items() if not ok]


@functools.cache
def _note(flag: str) -> None:
    """One line on stderr, once per process and flag: the flag is not set."""
    print(f"kmfdq: note: this jaxlib does not know {flag}; not set", file=sys.stderr, flush=True)


def _add_flag(flag: str, value) -> None:
    """Appends ``flag=value`` to XLA_FLAGS unless the flag is there already (the user's setting wins) or the
    installed jaxlib does not know it (then one line on stderr says so)."""
    flags = os.environ.get("XLA_FLAGS", "")
    if flag in flags:
        return
    if not known((flag,))[flag]:
        _note(flag)
        return
    os.environ["XLA_FLAGS"] = f"{flags} {flag}={value}".strip()


def cpu_codegen() -> None:
    """Adds ``--xla_cpu_use_fusion_emitters=false`` to XLA_FLAGS unless it is there already (see above)."""
    _add_flag(CODEGEN_FLAG, "false")


def apply_if_unstarted() -> bool:
    """Sets the code-generation flag (``cpu_codegen``) if JAX's backend has not started and
    ``KMFDQ_XLA_FLAGS`` is not ``0``; returns whether the flag is now in effect for this process."""
    if os.environ.get("KMFDQ_XLA_FLAGS", "1") == "0":
        return False
    if "jax" in sys.modules:
        from jax._src import xla_bridge

        if xla_bridge.backends_are_initialized():
            return CODEGEN_FLAG + "=false" in os.environ.get("XLA_FLAGS", "")
    cpu_codegen()
    return CODEGEN_FLAG + "=false" in os.environ.get("XLA_FLAGS", "")


def requested(argv: list[str], default: int) -> int:
    """The N of ``--host-devices N`` / ``--host-devices=N`` in argv, else default."""
    for i, arg in enumerate(argv):
        if arg == "--host-devices" and i + 1 < len(argv):
            return int(argv[i + 1])
        if arg.startswith("--host-devices="):
            return int(arg.split("=", 1)[1])
    return default


def default_count() -> int:
    """CPU devices by default: one fewer than the cores, at least one (see above)."""
    return max(1, (os.cpu_count() or 1) - 1)


def apply(argv: list[str], default: int | None = None) -> int:
    """What a command line sets before JAX starts: XLA_FLAGS for ``--host-devices`` (default:
    ``default_count()``) and the code-generation flag (:func:`apply_if_unstarted`); returns the count."""
    n = requested(argv, default_count() if default is None else default)
    if n > 1:
        _add_flag(FLAG, n)
    apply_if_unstarted()
    return n
