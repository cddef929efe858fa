"""The simulation layer: the arm as data (``arm``), its MJCF/MJX model (``model``), the square-wave
primitives and their settling (``primitives``, eq. 18), kinematic changes (``events``) and the camera
(``camera``). Only this layer and the harness know joint angles.

``kmfdq.sim.arm`` and ``kmfdq.sim.settings`` import no JAX: a config loads and fails before any JAX work.
"""
