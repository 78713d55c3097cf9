"""The runtime: everything that puts membrane forces into ``qfrc_passive``, with two backends.

:func:`~msmtn_mj.runtime.install.install` is the one entry (``backend="auto" | "python" | "native"``). Both backends
read one policy: the guard's limits and words (:mod:`.policy`), the divergence guard (:mod:`.divergence`), the
likely cause (:mod:`.cause`), the MuJoCo settings that switch membranes off (:mod:`.host_settings`), the contact an
implicit step cannot hold (:mod:`.contact_coupling`) and the stable timestep (:mod:`.stability`). Both take the
:class:`~msmtn_mj.runtime.membrane.Membrane` handles of a compiled scene (:mod:`.membrane`, :mod:`.loading`).
The Python backend is :mod:`.python` (the reference), the numba one :mod:`.native` (the fast paths, each tested
against its Python reference); :class:`~msmtn_mj.runtime.simulation.Simulation` runs a scene on either.
"""
