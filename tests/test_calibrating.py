"""The calibrating model-based controller (kmfdq.controllers.calibrating): told the nominal arm only, it
recovers each trial's link lengths from the poses it sees, and reaches more precisely than model_based."""

import numpy as np

from kmfdq.controllers import registry
from kmfdq.studies import study

from support import SMALL, lapack_calls

# Three trials of the planar arm whose links differ from the nominal ones by up to ±30 % (model_based keeps
# the nominal); two joints keep the compile of the Jacobian through the MJX primitive small.
SPREAD = {**SMALL, "trials": {"n": 3, "budget": 30}, "arm": {"preset": "planar2", "link_length_spread": 0.3}}


def test_recovers_the_link_lengths_it_was_not_told():
    r = study.run(SPREAD, "calibrating", progress=False)
    a = r.arrays
    true = a["link_scale"]
    believed = np.stack([a[f"link_factor_{j + 1}"] for j in range(2)], axis=1)
    assert np.abs(true - 1).max() > 0.15  # the draws are far from the nominal arm
    assert a["reached"].sum() >= 2, a["done_step"]  # (one long move is torque-limited past 30 primitives)
    np.testing.assert_allclose(believed, true, atol=0.02)
    assert np.all(a["ik_residual"] < 6e-3)  # the believed arm explains the final pose (nominal: up to 0.1)
    assert registry.get("calibrating").knows_arm
    assert not lapack_calls(SPREAD, "calibrating")  # its Gauss-Newton and IK solves too (kmfdq.algebra.spd)
