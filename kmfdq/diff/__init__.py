"""Differentiable studies: a study config as a pure function of its trials' numbers (``rollout``), and
which of them move closed-loop accuracy most (``sensitivity``). docs/differentiable.md."""

from kmfdq.diff.rollout import ARM_KEYS, TRIAL_KEYS, rollout

__all__ = ["rollout", "ARM_KEYS", "TRIAL_KEYS"]
