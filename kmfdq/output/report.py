"""What a study prints: a progress line while it runs, a summary table after."""

from __future__ import annotations

import sys


class Progress:
    """A study's progress bar (tqdm, on stderr): primitives stepped of the horizon, trials finished,
    elapsed and ETA; silent when stderr is not a terminal. Called between chunks as
    ``progress(steps, horizon, finished, n)``; a Ctrl-C note or a table printed after it starts on a new line."""

    def __init__(self):
        self.bar = None

    def __call__(self, steps: int, horizon: int, done: int, n: int) -> None:
        from tqdm import tqdm

        if self.bar is not None and self.bar.n >= self.bar.total:
            return
        if self.bar is None:
            self.bar = tqdm(total=horizon, unit="primitive", file=sys.stderr, disable=None,
                            dynamic_ncols=True, leave=True)
        self.bar.update(steps - self.bar.n)
        self.bar.set_postfix_str(f"trials finished {done}/{n}", refresh=True)
        if steps >= horizon or done == n:
            self.bar.update(self.bar.total - self.bar.n)  # finished early: the bar ends full
            self.bar.close()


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
    if "rest" in m:  # under gravity: the reached poses after the rest at the holding torque
        r = m["rest"]
        rows += [(f"held through a {r['seconds']:g} s rest", _fmt(100 * r["success_rate_held"], ".1f") + " %"),
                 ("rest drift mm / deg median (max)", f"{_fmt(r['drift_mm_median'], '.3f')} / "
                  f"{_fmt(r['drift_deg_median'], '.3f')} ({_fmt(r['drift_mm_max'], '.3f')} / "
                  f"{_fmt(r['drift_deg_max'], '.3f')})")]
    w = max(len(k) for k, _ in rows)
    return "\n".join(f"{k:<{w}}  {v}" for k, v in rows)


def compare_table(metrics: dict[str, dict]) -> str:
    """A markdown table, one row per controller (``compare.json``)."""
    head = ("controller", "success", "control-only", "steps median / p90", "median error", "failures")
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for name, m in metrics.items():
        lines.append("| " + " | ".join((
            name, _fmt(100 * m["success_rate"], ".0f") + " %",
            _fmt(100 * m["success_rate_control_steps"], ".0f") + " %",
            f"{_fmt(m['steps_median'], 'g')} / {_fmt(m['steps_p90'], '.1f')}",
            f"{_fmt(m['pos_err_mm_median'], '.2f')} mm, {_fmt(m['ori_err_deg_median'], '.2f')}°",
            ", ".join(f"{k} {v}" for k, v in m["failures"].items() if v))) + " |")
    return "\n".join(lines)


def grid_table(rows: dict[str, dict]) -> str:
    """A markdown table, one row per grid cell (``grid.json``: cell id → settings and metrics)."""
    keys = list(next(iter(rows.values()))["settings"])
    head = (*keys, "success", "control-only", "steps median / p90", "median error", "re-explorations", "wall s")
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for row in rows.values():
        m, st = row["metrics"], row["settings"]
        lines.append("| " + " | ".join((
            *(str(st[k]) for k in keys),
            _fmt(100 * m["success_rate"], ".0f") + " %", _fmt(100 * m["success_rate_control_steps"], ".0f") + " %",
            f"{_fmt(m['steps_median'], 'g')} / {_fmt(m['steps_p90'], '.1f')}",
            f"{_fmt(m['pos_err_mm_median'], '.2f')} mm, {_fmt(m['ori_err_deg_median'], '.2f')}°",
            _fmt(m["summary"].get("reexplored"), ".1f"), _fmt(m["wall_s"], ".1f"))) + " |")
    return "\n".join(lines)


def adaptation_table(metrics: dict[str, dict[str, dict]]) -> str:
    """A markdown table, one row per scenario × controller (``adaptation.json``)."""
    head = ("scenario", "controller", "success", "after the change", "primitives from the change",
            "re-explorations after", "steps median / p90", "median error", "failures")
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for scenario, by in metrics.items():
        for name, m in by.items():
            ev = m.get("events")
            after = "—" if ev is None else (
                f"{_fmt(ev['success_rate_after_change'] and 100 * ev['success_rate_after_change'], '.0f')} % "
                f"of {ev['trials_changed']}")
            since = "—" if ev is None else (
                f"{_fmt(ev['steps_from_change_median'], 'g')} / {_fmt(ev['steps_from_change_p90'], '.1f')}")
            lines.append("| " + " | ".join((
                scenario, name, _fmt(100 * m["success_rate"], ".0f") + " %", after, since,
                "—" if ev is None else _fmt(ev["explored_after_change_mean"], ".1f"),
                f"{_fmt(m['steps_median'], 'g')} / {_fmt(m['steps_p90'], '.1f')}",
                f"{_fmt(m['pos_err_mm_median'], '.2f')} mm, {_fmt(m['ori_err_deg_median'], '.2f')}°",
                ", ".join(f"{k} {v}" for k, v in m["failures"].items() if v) or "—")) + " |")
    return "\n".join(lines)
