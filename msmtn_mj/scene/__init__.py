"""Membranes in MuJoCo scenes.

Membranes in MuJoCo scenes: the spec builder (:mod:`.spec`), MJCF loading (:mod:`.mjcf`, :mod:`.declaration`,
:mod:`.directives`), contact (:mod:`.contact`), the membrane handles (:mod:`.membrane`), the Python passive callback
(:mod:`.callback`) and :class:`~msmtn_mj.runtime.simulation.Simulation`.
"""

from msmtn_mj.scene.spec import FLEX_MODEL, MembraneSpec, add_membrane, lumped_masses, read_membranes

__all__ = ["FLEX_MODEL", "MembraneSpec", "add_membrane", "lumped_masses", "read_membranes"]
