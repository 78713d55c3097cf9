"""Triangle meshes of membranes.

Triangle meshes: :class:`Mesh` (:mod:`.mesh`), its generators (:mod:`.meshing`), checks (:mod:`.checks`)
and per-triangle geometry (:mod:`.geometry`).
"""

from msmtn_mj.mesh.mesh import GRID_DIAGONALS, MESHER_MIN_ANGLE_DEG, MIN_ANGLE_LIMIT_DEG, Mesh

__all__ = ["GRID_DIAGONALS", "MESHER_MIN_ANGLE_DEG", "MIN_ANGLE_LIMIT_DEG", "Mesh"]
