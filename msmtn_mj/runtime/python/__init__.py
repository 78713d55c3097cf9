"""The Python backend: the passive callback, the backward-Euler step and the host's forces at the passive stage.

:class:`~msmtn_mj.runtime.python.callback.MembraneForces` calls each membrane's per-step forces
(:meth:`msmtn_mj.runtime.membrane.Membrane.step`); :mod:`.implicit` is the reference of
:mod:`msmtn_mj.runtime.native.implicit`, :mod:`.host_forces` what both implicit steps take as known.
"""
