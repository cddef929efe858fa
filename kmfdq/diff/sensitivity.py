"""Which arm parameters move closed-loop accuracy most: elasticities of the final DQdist (``rollout``).

For each physical parameter p of each trial's arm (:data:`~kmfdq.diff.rollout.ARM_KEYS`, per joint), the
elasticity ∂d/∂ln p = p·∂d/∂p of the trial's DQdist d after ``horizon`` primitives: the change of d for a
1 % change of p, ×100. A study's trials differ in start, target and arm, so the median of |∂d/∂ln p| over
them is what ``sensitivity`` reports, with the trials whose gradient is not finite counted apart.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from kmfdq.diff import check
from kmfdq.diff.rollout import ARM_KEYS, rollout

__all__ = ["sensitivity"]


def sensitivity(cfg: Any, horizon: int, controller=None) -> dict[str, dict[str, np.ndarray]]:
    """{key: {"median_abs": (n,) or (1,), "finite": same, the share of trials with a finite gradient}} of the
    elasticities of the final DQdist in each arm parameter (module docstring), and under ``"final"`` the
    trials' final DQdist itself."""
    f, params = rollout(cfg, horizon, controller)
    (_, final), grad = check.value_and_grad(f)(params)  # one program: the outcomes come with their gradient
    final = np.asarray(final)
    out = {"final": {"median_abs": np.median(final, keepdims=True), "finite": np.isfinite(final).mean(keepdims=True)}}
    for key in ARM_KEYS:
        e = np.asarray(grad[key]) * np.asarray(params[key])
        e = e.reshape(e.shape[0], -1)
        finite = np.isfinite(e)
        med = np.array([np.median(np.abs(col[ok])) if ok.any() else np.nan for col, ok in zip(e.T, finite.T)])
        out[key] = {"median_abs": med, "finite": finite.mean(axis=0)}
    return out
