"""kmfdq: kinematic-model-free pose control with dual quaternions, in JAX and MJX."""

from kmfdq import dq, quat

__all__ = ["dq", "quat"]
__version__ = "0.1.0"
