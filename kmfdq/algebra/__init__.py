"""The algebra layer: quaternions, dual quaternions (eqs. 1–11) and DQ regression (eqs. 12–17).

Pure functions of arrays that broadcast over leading axes and work under ``jit``, ``vmap`` and
``grad``; nothing here knows an arm, a simulator or a controller.
"""
