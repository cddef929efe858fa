"""What a study prints: a progress line while it runs, a summary table after."""

from __future__ import annotations

import sys


def print_progress(steps: int, horizon: int, done: int, n: int) -> None:
    """A one-line progress bar on stderr: primitives stepped and trials finished."""
    width = 30
    fill = int(width * steps / horizon)
    sys.stderr.write(f"\r[{'#' * fill}{'.' * (width - fill)}] step {steps}/{horizon}  trials finished {done}/{n}")
    if steps >= horizon or done == n:
        sys.stderr.write("\n")
    sys.stderr.flush()


def _fmt(v, spec: str) -> str:
    return "—" if v is None else format(v, spec)


def table(m: dict) -> str:
    """The summary table printed after a study (``results.metrics``)."""
    rows = [
        ("trials", str(m["trials"])),
        ("budget (primitives)", str(m["budget"])),
        ("success_rate", _fmt(100 * m["success_rate"], ".1f") + " %"),
        ("success_rate_control_steps", _fmt(100 * m["success_rate_control_steps"], ".1f") + " %"),
        ("steps_median / p90", f"{_fmt(m['steps_median'], '.1f')} / {_fmt(m['steps_p90'], '.1f')}"),
        ("pos_err_mm_median (max)", f"{_fmt(m['pos_err_mm_median'], '.3f')} ({_fmt(m['pos_err_mm_max'], '.3f')})"),
        ("ori_err_deg_median (max)", f"{_fmt(m['ori_err_deg_median'], '.4f')} ({_fmt(m['ori_err_deg_max'], '.4f')})"),
        *((f"{k} (mean per trial)", _fmt(v, ".4g")) for k, v in m["summary"].items()),
        ("failures", ", ".join(f"{k} {v}" for k, v in m["failures"].items())),
    ]
    w = max(len(k) for k, _ in rows)
    return "\n".join(f"{k:<{w}}  {v}" for k, v in rows)


def compare_table(metrics: dict[str, dict]) -> str:
    """A markdown table, one row per controller (``compare.json``)."""
    head = ("controller", "success", "control-only", "steps median / p90", "median error", "failures")
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for name, m in metrics.items():
        lines.append("| " + " | ".join((
            name, _fmt(100 * m["success_rate"], ".0f") + " %", _fmt(100 * m["success_rate_control_steps"], ".0f") + " %",
            f"{_fmt(m['steps_median'], 'g')} / {_fmt(m['steps_p90'], '.1f')}",
            f"{_fmt(m['pos_err_mm_median'], '.2f')} mm, {_fmt(m['ori_err_deg_median'], '.2f')}°",
            ", ".join(f"{k} {v}" for k, v in m["failures"].items() if v))) + " |")
    return "\n".join(lines)
