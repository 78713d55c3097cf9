"""Membranes on MuJoCo Warp's batched worlds: :func:`attach` sets the per-model passive hook.

MuJoCo Warp calls ``Model.callback.passive(m, d)`` at the end of its passive stage, where MuJoCo C calls
``mjcb_passive``; the hook here launches :mod:`msmtn_mj.warp.kernels` for every membrane, adding into
``d.qfrc_passive`` ``(nworld, nv)`` in every world, and reads nothing back to the host (so a captured graph
replays it). A membrane is ported from its :class:`msmtn_mj.runtime.native.binding.Binding` (the numba callback's packed
membrane: the ``msmtn`` table, the slide-joint addresses, the explicit mass damping), so both backends read one
policy; its addresses are then taken again through MuJoCo Warp's own body and joint maps (``body_jntadr``,
``jnt_qposadr``, ``jnt_dofadr`` of ``mujoco_warp.Model``) and must agree.

Supported: the default finite-strain ``msmtn`` (pre-stressed, with a tension field), follower pressure,
mass-proportional and Kelvin–Voigt strain damping, on the world or a moving parent (the pressure's wrench then
goes to the parent's dofs as the numba callback's ``mj_applyFT``; the elastic and damping forces are balanced and
have none). Everything else is refused by name. Explicit only: MuJoCo Warp's integrators do not see these forces'
stiffness, so the timestep must be below the explicit limit (``msmtn_mj.stable_timestep``).
"""

from __future__ import annotations

import mujoco
import numpy as np

try:
    import mujoco_warp  # noqa: F401  (checked here: the extra brings both)
    import warp as wp
except ImportError as exc:  # pragma: no cover - exercised without the extra (tests/test_warp_extra.py)
    raise ImportError(f"msmtn_mj.warp needs the [warp] extra: pip install 'msmtn_mj[warp]' ({exc})") from exc

from msmtn_mj.runtime.membrane import _as_list
from msmtn_mj.runtime.native import kernels as nk
from msmtn_mj.runtime.native.binding import binding_from_membrane
from msmtn_mj.runtime.native.guard import MAX_EDGE_STRETCH
from msmtn_mj.warp import kernels as wk

#: The only elastic model with a Warp kernel.
SUPPORTED_MODEL = "msmtn"
#: Why a world was marked, by the code :func:`msmtn_mj.warp.kernels.guard` stores (``0``: not marked).
REASONS = ("", "non-finite position", "stretched triangle")
#: The MuJoCo Warp release this backend is tested on (the ``[warp]`` extra pins it; a test ties them): its passive
#: hook ``Model.callback.passive`` and the body/joint/dof maps read here are public fields of that release.
SUPPORTED_MUJOCO_WARP = "4.2.0"


class _Packed:
    """One membrane's device arrays (:func:`_pack`)."""

    def __init__(self, name, arrays, n_triangles, damping, nworld, pressure, device, parent=None, host=None):
        self.name, self.arrays, self.n_triangles, self.damping = name, arrays, n_triangles, damping
        self.host = host  # (membrane handle, base (n, 3) float64, qadr (n,) int) for read-backs
        self.parent = parent  # (body, root, rotation, offset, chain) of a moving parent, else None
        self.wrench = wp.zeros((nworld, 2), dtype=wp.vec3, device=device)
        self.young_scale = wp.array(np.ones(nworld, dtype=np.float32), dtype=float, device=device)
        self.damping_scale = wp.array(np.ones(nworld, dtype=np.float32), dtype=float, device=device)
        self.pressure = wp.array(np.full(nworld, pressure, dtype=np.float32), dtype=float, device=device)


def _refuse(membrane) -> None:
    """``ValueError`` naming what this backend does not run on ``membrane``."""
    rec = membrane.record
    if rec.model != SUPPORTED_MODEL:
        raise ValueError(
            f"membrane {rec.name!r}: model {rec.model!r} has no Warp kernel; msmtn_mj.warp runs {SUPPORTED_MODEL!r}"
        )
    if getattr(membrane, "volume_control", None) is not None:
        raise ValueError(f"membrane {rec.name!r}: volume control (GasLaw, VolumeTarget) has no Warp kernel; set "
                         "per-world pressures (WarpMembranes.set_pressure) instead")  # fmt: skip


def _warp_addresses(mjw_model, body: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``(f,)`` qpos and dof addresses of each vertex body's first slide joint, from MuJoCo Warp's maps."""
    jnt = mjw_model.body_jntadr.numpy()[body]
    return mjw_model.jnt_qposadr.numpy()[jnt], mjw_model.jnt_dofadr.numpy()[jnt]


def _pack(mjw_model, model, membrane, nworld, device) -> _Packed:
    """Port ``membrane``'s binding to device arrays, its addresses checked against MuJoCo Warp's."""
    _refuse(membrane)
    b = binding_from_membrane(model, membrane)
    if b.kind not in nk.GREEN_KINDS:
        raise ValueError(f"membrane {membrane.name!r}: kernel kind {b.kind} is not msmtn's")
    plan = membrane.plan
    qadr, dofadr = _warp_addresses(mjw_model, plan.body)
    if not (np.array_equal(qadr, b.qadr[plan.free]) and np.array_equal(dofadr, b.dofadr[plan.free])):
        raise ValueError(
            f"membrane {membrane.name!r}: MuJoCo Warp's body/joint maps give other slide-joint addresses than "
            "MuJoCo's (was mjw_model put from this model?)"
        )
    k = b.native.constants
    tri = b.triangles.T  # (m, 3)
    e1 = b.base[tri[:, 1]] - b.base[tri[:, 0]]
    e2 = b.base[tri[:, 2]] - b.base[tri[:, 0]]
    g0 = k[nk.ROW_G0 : nk.ROW_G0 + 3].T
    residual = np.stack([np.sum(e1 * e1, 1), np.sum(e2 * e2, 1), np.sum(e1 * e2, 1)], axis=1) - g0
    q = k[nk.ROW_GQ : nk.ROW_GQ + 6].T  # Q00, Q11, Q22, Q01, Q02, Q12

    def vec3(a):
        return wp.array(np.ascontiguousarray(a, dtype=np.float32), dtype=wp.vec3, device=device)

    def ints(a):
        return wp.array(np.ascontiguousarray(a, dtype=np.int32), dtype=int, device=device)

    arrays = dict(
        tri=wp.array(np.ascontiguousarray(tri, dtype=np.int32), dtype=wp.vec3i, device=device),
        qadr=ints(b.qadr), dofadr=ints(b.dofadr), base=vec3(b.base), rest_e1=vec3(e1), rest_e2=vec3(e2),
        gram_residual=vec3(residual), relax=int(b.kind == nk.KIND_GREEN_TF),
        rest_inverse=wp.array(k[nk.ROW_GA : nk.ROW_GA + 4].T.astype(np.float32), dtype=wp.vec4, device=device),
        rest_edges=wp.array(k[nk.ROW_GT : nk.ROW_GT + 4].T.astype(np.float32), dtype=wp.vec4, device=device),
        poisson=wp.array(k[nk.ROW_GNU].astype(np.float32), dtype=float, device=device),
        q_diag=vec3(q[:, :3]), q_off=vec3(q[:, 3:]),
    )  # fmt: skip
    damping = None
    if b.mass_damping is not None:
        free = np.flatnonzero(b.dofadr >= 0)
        dof = (b.dofadr[free][:, None] + np.arange(3)).ravel()
        coeff = np.repeat(b.mass_damping[free], 3)
        damping = (ints(dof), wp.array(coeff.astype(np.float32), dtype=float, device=device))
    parent = None
    if plan.parent_moves:  # the pressure's wrench goes to the parent's dofs (the numba callback's mj_applyFT)
        parent = (
            plan.parent, int(mjw_model.body_rootid.numpy()[plan.parent]),
            wp.mat33(*plan.rotation.ravel().astype(np.float32)), wp.vec3(*plan.offset.astype(np.float32)),
            ints(_dof_chain(mjw_model, plan.parent)),
        )  # fmt: skip
    if b.beta > 0.0:  # Kelvin-Voigt: the rest shape gradients and A t of the binding's table
        g = b.strain[nk.KV_G : nk.KV_G + 6].T.reshape(-1, 3, 2)
        arrays["grads"] = wp.array(np.concatenate([g, np.zeros_like(g[..., :1])], -1).astype(np.float32),
                                   dtype=wp.mat33, device=device)  # fmt: skip
        arrays["at"] = wp.array(b.strain[nk.KV_AT].astype(np.float32), dtype=float, device=device)
        arrays["dmat"], arrays["beta"] = wp.mat33(*b.D.ravel().astype(np.float32)), float(b.beta)
    host = (membrane, b.base, b.qadr)
    return _Packed(membrane.name, arrays, len(tri), damping, nworld, b.pressure, device, parent, host)


def _dof_chain(mjw_model, body: int) -> np.ndarray:
    """``(c,) int`` the dofs whose motion moves ``body`` (its weld's last dof and its ancestors, MuJoCo Warp's maps)."""
    weld = int(mjw_model.body_weldid.numpy()[body])
    dofnum, dofadr = mjw_model.body_dofnum.numpy()[weld], mjw_model.body_dofadr.numpy()[weld]
    parent_of = mjw_model.dof_parentid.numpy()
    chain, dof = [], int(dofadr + dofnum - 1) if dofnum > 0 else -1
    while dof >= 0:
        chain.append(dof)
        dof = int(parent_of[dof])
    return np.array(chain, dtype=np.int32)


class WarpMembranes:
    """The membranes attached to one ``mujoco_warp.Model`` (from :func:`attach`), with per-world parameters.

    Attributes:
        nworld: number of worlds the per-world arrays hold.
        names: membrane names, in order.
    """

    def __init__(self, mjw_model, packed: list[_Packed], nworld: int, previous):
        self.mjw_model, self._packed, self.nworld, self._previous = mjw_model, packed, nworld, previous
        self.names = [p.name for p in packed]
        self._by_name = {p.name: p for p in packed}
        device = mjw_model.qpos0.device
        self._marked = wp.zeros(nworld, dtype=int, device=device)
        self._mark_time = wp.zeros(nworld, dtype=float, device=device)
        self._mark_membrane = wp.zeros(nworld, dtype=int, device=device)

    def __call__(self, m, d) -> None:
        """The passive hook: add every membrane's forces into ``d.qfrc_passive`` in every world."""
        if self._previous is not None:
            self._previous(m, d)
        if d.nworld != self.nworld:
            raise ValueError(f"msmtn_mj.warp was attached for nworld={self.nworld}, the Data has {d.nworld} worlds")
        for index, p in enumerate(self._packed):  # the guard first: a world it marks gets no forces from here on
            a = p.arrays
            wp.launch(
                wk.guard, dim=(d.nworld, p.n_triangles),
                inputs=[d.qpos, d.time, a["tri"], a["qadr"], a["rest_e1"], a["rest_e2"], MAX_EDGE_STRETCH**2,
                        index],
                outputs=[self._marked, self._mark_time, self._mark_membrane],
            )  # fmt: skip
        for p in self._packed:
            a = p.arrays
            if p.parent is not None:
                p.wrench.zero_()
            wp.launch(
                wk.green_forces, dim=(d.nworld, p.n_triangles),
                inputs=[d.qpos, a["tri"], a["qadr"], a["dofadr"], a["base"], a["rest_e1"], a["rest_e2"],
                        a["gram_residual"], a["q_diag"], a["q_off"], a["relax"], a["rest_inverse"],
                        a["rest_edges"], a["poisson"], p.young_scale, p.pressure,
                        int(p.parent is not None), self._marked],
                outputs=[d.qfrc_passive, p.wrench],
            )  # fmt: skip
            if p.parent is not None and p.parent[4].shape[0] > 0:
                body, root, rotation, offset, chain = p.parent
                wp.launch(
                    wk.parent_wrench, dim=(d.nworld, chain.shape[0]),
                    inputs=[d.xpos, d.xquat, d.subtree_com, d.cdof, body, root, rotation, offset, chain, p.wrench],
                    outputs=[d.qfrc_passive],
                )  # fmt: skip
            if "beta" in a:
                wp.launch(
                    wk.strain_damping, dim=(d.nworld, p.n_triangles),
                    inputs=[d.qpos, d.qvel, a["tri"], a["qadr"], a["dofadr"], a["base"], a["grads"], a["at"],
                            a["dmat"], a["beta"], self._marked],
                    outputs=[d.qfrc_passive],
                )  # fmt: skip
            if p.damping is not None:
                wp.launch(
                    wk.mass_damping, dim=(d.nworld, p.damping[0].shape[0]),
                    inputs=[d.qvel, p.damping[0], p.damping[1], p.damping_scale, self._marked],
                    outputs=[d.qfrc_passive],
                )  # fmt: skip

    def _membrane(self, name: str) -> _Packed:
        if name not in self._by_name:
            raise ValueError(f"no membrane {name!r} attached; have {self.names}")
        return self._by_name[name]

    def _per_world(self, what: str, values, *, positive: bool) -> np.ndarray:
        arr = np.broadcast_to(np.asarray(values, dtype=np.float64), (self.nworld,)) if np.ndim(values) == 0 else values
        arr = np.asarray(arr, dtype=np.float64)
        if arr.shape != (self.nworld,):
            raise ValueError(f"{what} must be a number or ({self.nworld},) per world, got shape {arr.shape}")
        bad = np.flatnonzero(~np.isfinite(arr) | ((arr <= 0.0) if positive else False))
        if bad.size:
            rule = "finite and > 0" if positive else "finite"
            raise ValueError(f"{what} must be {rule}: world {bad[0]} has {arr[bad[0]]!r}")
        return arr.astype(np.float32)

    def set_pressure(self, name: str, pressure) -> None:
        """Follower pressure of membrane ``name``: a number, or ``(nworld,) float`` one per world."""
        self._membrane(name).pressure.assign(self._per_world("pressure", pressure, positive=False))

    def set_pressure_device(self, pressure, *, name: str | None = None) -> None:
        """Follower pressures copied from a Warp array on the device: one kernel launch per membrane, no host copy.

        For a policy whose action is computed on the device: called inside ``wp.ScopedCapture``, the launch is
        recorded with ``pressure``'s memory, so each replay copies what that array holds then (written by a kernel
        of the same graph, or assigned between replays). :meth:`set_pressure` instead copies from the host.

        The values are not checked (that would read them back): a non-finite pressure makes its world's positions
        non-finite at the next step, and the guard marks the world.

        Args:
            pressure: ``wp.array`` of float32 on this hook's device, ``(nworld,)`` for membrane ``name`` (or the
                only membrane), or ``(nworld, nmembrane)`` with a column per membrane in :attr:`names` order.
            name: the membrane a ``(nworld,)`` array is for; not with ``(nworld, nmembrane)``.

        Raises:
            TypeError: ``pressure`` is not a Warp array, or not float32.
            ValueError: another device, another shape, ``name`` with a 2D array, or no such membrane.
        """
        if not isinstance(pressure, wp.array):
            raise TypeError(
                f"pressure must be a warp.array on the device, got {type(pressure).__name__} "
                "(set_pressure takes numbers and numpy arrays)"
            )
        if pressure.dtype != wp.float32:
            raise TypeError(f"pressure must be a float32 warp.array, got dtype {wp.types.type_repr(pressure.dtype)}")
        device = self._marked.device
        if pressure.device != device:
            raise ValueError(f"pressure is on device {pressure.device}, the membranes are on {device}")
        n, k = self.nworld, len(self._packed)
        if pressure.ndim == 1 and pressure.shape == (n,):
            if name is None and k != 1:
                raise ValueError(f"a ({n},) pressure needs name= (one of {self.names}), or pass ({n}, {k})")
            target = self._membrane(name) if name is not None else self._packed[0]
            wp.launch(wk.copy_world, dim=n, inputs=[pressure], outputs=[target.pressure], device=device)
            return
        if pressure.ndim == 2 and pressure.shape == (n, k):
            if name is not None:
                raise ValueError(f"name= goes with a ({n},) pressure; a ({n}, {k}) one has a column per membrane")
            for column, p in enumerate(self._packed):
                wp.launch(wk.copy_column, dim=n, inputs=[pressure, column], outputs=[p.pressure], device=device)
            return
        raise ValueError(
            f"pressure must have shape ({n},) (one membrane) or ({n}, {k}) (a column per membrane {self.names}), "
            f"got {pressure.shape}"
        )

    def set_young_scale(self, name: str, scale) -> None:
        """Young's modulus of membrane ``name`` relative to its own, ``(nworld,) float`` (or one number), > 0.

        It scales the elastic forces (every spring constant is linear in ``E``); the Kelvin–Voigt damping keeps the
        membrane's own ``beta D``.
        """
        self._membrane(name).young_scale.assign(self._per_world("young_scale", scale, positive=True))

    def set_damping_scale(self, name: str, scale) -> None:
        """Mass damping ``alpha`` of membrane ``name`` relative to its own, ``(nworld,) float`` (or one number), > 0."""
        self._membrane(name).damping_scale.assign(self._per_world("damping_scale", scale, positive=True))

    def pressure(self, name: str) -> np.ndarray:
        """``(nworld,) float`` follower pressure of membrane ``name``."""
        return self._membrane(name).pressure.numpy().astype(np.float64)

    @property
    def marked(self) -> np.ndarray:
        """``(nworld,) bool`` the worlds the guard marked (a non-finite or torn membrane); they get no forces."""
        return self._marked.numpy() != 0

    def marks(self) -> list[tuple[int, float, str, str]]:
        """``[(world, time, reason, membrane), ...]`` of the marked worlds, from each world's first mark.

        ``membrane`` names the membrane that tripped the guard; the whole world is marked (no membrane of it gets
        forces until :meth:`reset_marked`).
        """
        codes, times, which = self._marked.numpy(), self._mark_time.numpy(), self._mark_membrane.numpy()
        return [(int(w), float(times[w]), REASONS[codes[w]], self.names[which[w]]) for w in np.flatnonzero(codes)]

    def reset_marked(self, d) -> np.ndarray:
        """Reset the marked worlds of ``d`` (``mujoco_warp.reset_data`` on them) and clear their marks.

        As ``reset_data``, a reset world loses its ``ctrl`` and ``xfrc_applied`` too; the others are untouched.

        Returns:
            ``(k,) int`` the worlds reset.
        """
        import mujoco_warp as mjw

        mask = self.marked
        if mask.any():
            mjw.reset_data(self.mjw_model, d, reset=wp.array(mask, dtype=bool, device=self._marked.device))
            self._marked.zero_()  # marks are per world: cleared only where they were set
            self._mark_time.zero_()
            self._mark_membrane.zero_()
        return np.flatnonzero(mask)

    def positions(self, name: str, d) -> np.ndarray:
        """``(nworld, n, 3) float`` vertex positions of membrane ``name`` in its frame, read back from ``d.qpos``."""
        _, base, qadr = self._membrane(name).host
        if d.nworld != self.nworld:
            raise ValueError(f"d has {d.nworld} worlds, msmtn_mj.warp was attached for {self.nworld}")
        qpos = d.qpos.numpy().astype(np.float64)
        x = np.repeat(base[None], d.nworld, axis=0)
        free = np.flatnonzero(qadr >= 0)
        x[:, free] += qpos[:, qadr[free, None] + np.arange(3)]
        return x

    def stress(self, name: str, d) -> np.ndarray:
        """``(nworld, m, 3) float`` second Piola–Kirchhoff stress per world and triangle, Voigt ``(xx, yy, xy)``.

        As :meth:`msmtn_mj.runtime.membrane.Membrane.stress` (``D`` times the Green strain, membrane-aligned triangle
        frames), from the positions read back by :meth:`positions`, in float64.
        """
        kin = self._membrane(name).host[0].kinematics
        return np.stack([kin.stress(kin.green_strain(x)) for x in self.positions(name, d)])

    def detach(self) -> None:
        """Restore the passive hook that was set before :func:`attach`."""
        if self.mjw_model.callback.passive is not self:
            raise RuntimeError("msmtn_mj.warp: the passive hook was replaced since attach; not restoring it")
        self.mjw_model.callback.passive = self._previous


def attach(mjw_model, model: mujoco.MjModel, membranes, *, nworld: int) -> WarpMembranes:
    """Set ``mjw_model``'s passive hook so that every ``mujoco_warp.step`` adds the membranes' forces in every world.

    A hook set before is called first (chained) and restored by :meth:`WarpMembranes.detach`.

    Args:
        mjw_model: ``mujoco_warp.Model`` put from ``model`` (``mujoco_warp.put_model``).
        model: the compiled ``MjModel`` the membranes were loaded with (:func:`msmtn_mj.load`).
        membranes: :class:`~msmtn_mj.runtime.membrane.Membrane` handles: one, a list, or the dict ``load`` returns.
        nworld: number of worlds of the ``mujoco_warp.Data`` that will be stepped (the per-world arrays' length).

    Returns:
        the :class:`WarpMembranes` hook (per-world pressure, Young's modulus scale, damping scale).

    Raises:
        ValueError: a model this backend does not run (not ``msmtn``), membranes of another
            ``MjModel``, or a ``mjw_model`` of another model.
    """
    import mujoco_warp as mjw

    if mjw.__version__ != SUPPORTED_MUJOCO_WARP:
        raise ImportError(
            f"msmtn_mj.warp is tested on mujoco-warp {SUPPORTED_MUJOCO_WARP}, found {mjw.__version__}: "
            f"pip install 'msmtn_mj[warp]' (mujoco-warp=={SUPPORTED_MUJOCO_WARP})"
        )
    if not isinstance(mjw_model, mjw.Model):
        raise TypeError(f"mjw_model must be a mujoco_warp.Model, got {type(mjw_model).__name__}")
    if not hasattr(getattr(mjw_model, "callback", None), "passive"):
        raise RuntimeError("this mujoco_warp.Model has no callback.passive hook: msmtn_mj.warp cannot attach")
    if not isinstance(model, mujoco.MjModel):
        raise TypeError(f"model must be a compiled mujoco.MjModel, got {type(model).__name__}")
    if (mjw_model.nq, mjw_model.nv, mjw_model.nbody) != (model.nq, model.nv, model.nbody):
        raise ValueError(
            f"mjw_model (nq, nv, nbody) = {(mjw_model.nq, mjw_model.nv, mjw_model.nbody)} is not model's "
            f"{(model.nq, model.nv, model.nbody)}: put it from this model"
        )
    nworld = int(nworld)
    if nworld < 1:
        raise ValueError(f"nworld must be >= 1, got {nworld}")
    mems = _as_list(membranes)
    if not mems:
        raise ValueError("no membranes to attach")
    device = mjw_model.qpos0.device
    packed = [_pack(mjw_model, model, mem, nworld, device) for mem in mems]
    hook = WarpMembranes(mjw_model, packed, nworld, mjw_model.callback.passive)
    mjw_model.callback.passive = hook
    return hook
