"""Membranes in MuJoCo Warp's batched worlds (optional extra ``msmtn_mj[warp]``; not imported by ``msmtn_mj``).

``attach(mjw_model, model, membranes, nworld=...)`` sets MuJoCo Warp's per-model passive hook so that every
``mujoco_warp.step`` adds the membranes' forces in every world (:mod:`msmtn_mj.warp.membranes`), computed by the
Warp kernels of :mod:`msmtn_mj.warp.kernels` in float32.
"""

from msmtn_mj.warp.membranes import SUPPORTED_MODEL, SUPPORTED_MUJOCO_WARP, WarpMembranes, attach

__all__ = ["SUPPORTED_MODEL", "SUPPORTED_MUJOCO_WARP", "WarpMembranes", "attach"]
