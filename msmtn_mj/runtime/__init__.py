"""Time stepping in Python: implicit step, timestep limits, divergence guard.

Time stepping in Python: the backward-Euler step (:mod:`.implicit`), the explicit timestep limit
(:mod:`.stability`) and the divergence guard (:mod:`.divergence`).
"""
