r"""Contact of a membrane's flex: the parameters a user tunes (:class:`Contact`) and the forces it takes.

MuJoCo collides a membrane through its flex: a triangle with radius ``r`` (half its collision thickness)
against geoms, other flexes or itself. Its contact is a soft constraint of MuJoCo's solver (geom contact
semantics: ``solref``, ``solimp``, ``friction``, ``condim``, ``margin``, ``gap``, ``priority``,
``contype``/``conaffinity``); :class:`Contact` sets every one of them explicitly, so that nothing comes from
a host model's ``<default>`` classes.

**Why these defaults.** A membrane vertex is light (``rho t A / 3``, often below a gram), and MuJoCo's soft
contact scales its stiffness by the effective mass of the contact: at rest under a normal force ``F`` on a
vertex of mass ``m`` it penetrates about

.. math:: \delta \approx \frac{1 - d}{d^2}\, d_{max}^2\, \tau^2\, \zeta^2\, \frac{F}{m},

with ``tau, zeta = solref`` and ``d`` the impedance (``solimp``) at that depth (MuJoCo's
``b = 2 / (d_max tau)``, ``k = d(r) / (d_max^2 tau^2 zeta^2)``). MuJoCo's own default ``solref = (0.02, 1)``,
``solimp = (0.9, 0.95, 0.001)`` lets a finger pressing 1 N on a 0.1 g vertex sink about 0.2 m. The default here
keeps MuJoCo's time constant at its default timestep's stability floor, ``tau = 4`` ms (``refsafe``: twice the
timestep; MuJoCo raises it to ``2 h`` by itself above ``h = 2`` ms), so that the contact, and a run's result, do not
change with the timestep, and makes the contact nearly hard instead: an impedance of ``0.999`` reached within a
tenth of the flex radius, so ``(1 - d) / d^2 = 1e-3``. The same finger then sinks about 0.16 mm.
``priority = 1`` makes these parameters win over geoms of MuJoCo's default priority 0 (equal priorities average
them). Softer contact (a tactile skin's foam) is a larger ``tau`` or a lower ``dmax``; a membrane that should let
rigid bodies through is ``contype = conaffinity = 0``.

**Contact forces** (:func:`vertex_contact_forces`, :func:`total_contact_force`) are read from the constraint
solver's result of the last ``mj_step`` or ``mj_forward``: per free vertex, ``J^T f`` of the contact rows that
involve the membrane's flex (the share of contacts near fixed vertices goes to the parent body and is in the total
only); in total, the sum of those contacts' forces on the membrane, in the world frame, which equals minus the
force on whatever touches it.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import mujoco
import numpy as np

#: Default contact time constant (s): MuJoCo's ``refsafe`` floor (twice the timestep) at its default 2 ms timestep.
DEFAULT_TIMECONST = 0.004
#: Impedance of the default contact at zero and at full depth (``solimp`` ``dmin``, ``dmax``).
DEFAULT_IMPEDANCE = (0.99, 0.999)
#: Depth, as a fraction of the flex radius, over which the default impedance ramps from ``dmin`` to ``dmax``.
IMPEDANCE_WIDTH_PER_RADIUS = 0.1
#: Self-collision modes of a flex, by name (MuJoCo's ``selfcollide``).
SELFCOLLIDE = {
    "none": mujoco.mjtFlexSelf.mjFLEXSELF_NONE,
    "narrow": mujoco.mjtFlexSelf.mjFLEXSELF_NARROW,
    "bvh": mujoco.mjtFlexSelf.mjFLEXSELF_BVH,
    "sap": mujoco.mjtFlexSelf.mjFLEXSELF_SAP,
    "auto": mujoco.mjtFlexSelf.mjFLEXSELF_AUTO,
}
#: MuJoCo's own flex/geom contact defaults; a declared flex with these values gets :class:`Contact`'s defaults.
MUJOCO_SOLREF = (0.02, 1.0)
MUJOCO_SOLIMP = (0.9, 0.95, 0.001, 0.5, 2.0)


def default_solref() -> tuple[float, float]:
    """``(DEFAULT_TIMECONST, 1)``: critically damped, the same at every timestep (MuJoCo clamps it above 2 ms)."""
    return (DEFAULT_TIMECONST, 1.0)


def default_solimp(radius: float) -> tuple[float, float, float, float, float]:
    """Impedance :data:`DEFAULT_IMPEDANCE` over a depth of :data:`IMPEDANCE_WIDTH_PER_RADIUS` flex radii."""
    return (*DEFAULT_IMPEDANCE, IMPEDANCE_WIDTH_PER_RADIUS * float(radius), 0.5, 2.0)


def _floats(name: str, value, size: int) -> tuple[float, ...]:
    arr = np.asarray(value, dtype=np.float64).ravel()
    if arr.shape != (size,) or not np.all(np.isfinite(arr)):
        raise ValueError(f"contact {name} must be {size} finite numbers, got {value!r}")
    return tuple(float(v) for v in arr)


def _int(name: str, value, low: int, high: int | None = None) -> int:
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < low:
        raise ValueError(f"contact {name} must be an integer >= {low}, got {value!r}")
    if high is not None and value > high:
        raise ValueError(f"contact {name} must be at most {high}, got {value!r}")
    return int(value)


@dataclass(frozen=True)
class Contact:
    """Contact parameters of a membrane's flex (MuJoCo's geom semantics, see the module docstring).

    ``None`` for ``solref``/``solimp`` means the defaults of :func:`default_solref` and :func:`default_solimp` (from
    the flex radius), resolved by :meth:`resolved`.

    Args:
        solref: ``(2,)`` time constant (s) and damping ratio, or ``(-stiffness, -damping)``.
        solimp: ``(5,)`` impedance ``dmin, dmax, width, midpoint, power``.
        friction: ``(3,)`` sliding, torsional, rolling friction.
        condim: contact dimensionality, 1, 3, 4 or 6.
        margin: distance (m) at which contacts are detected.
        gap: contacts within ``gap`` of ``margin`` are inactive (m).
        priority: the higher priority's parameters win in a pair; equal ones are mixed.
        contype: collision type bits.
        conaffinity: collision affinity bits.
        selfcollide: self-collision of the flex, a key of :data:`SELFCOLLIDE`.
    """

    solref: tuple | None = None
    solimp: tuple | None = None
    friction: tuple = (1.0, 0.005, 0.0001)
    condim: int = 3
    margin: float = 0.0
    gap: float = 0.0
    priority: int = 1
    contype: int = 1
    conaffinity: int = 1
    selfcollide: str = "none"

    def __post_init__(self):
        put = object.__setattr__
        if self.solref is not None:
            put(self, "solref", _floats("solref", self.solref, 2))
        if self.solimp is not None:
            put(self, "solimp", _floats("solimp", self.solimp, 5))
            if not 0.0 < self.solimp[0] < 1.0 or not 0.0 < self.solimp[1] < 1.0:
                raise ValueError(f"contact solimp dmin and dmax must lie in (0, 1), got {self.solimp[:2]}")
        put(self, "friction", _floats("friction", self.friction, 3))
        if any(f < 0.0 for f in self.friction):
            raise ValueError(f"contact friction must be >= 0, got {self.friction}")
        if self.condim not in (1, 3, 4, 6) or isinstance(self.condim, bool):
            raise ValueError(f"contact condim must be 1, 3, 4 or 6, got {self.condim!r}")
        for key in ("margin", "gap"):
            value = _floats(key, getattr(self, key), 1)[0]
            if value < 0.0:
                raise ValueError(f"contact {key} must be >= 0, got {value!r}")
            put(self, key, value)
        put(self, "priority", _int("priority", self.priority, -(2**31)))
        put(self, "contype", _int("contype", self.contype, 0, 2**31 - 1))
        put(self, "conaffinity", _int("conaffinity", self.conaffinity, 0, 2**31 - 1))
        if self.selfcollide not in SELFCOLLIDE:
            raise ValueError(f"contact selfcollide must be one of {sorted(SELFCOLLIDE)}, got {self.selfcollide!r}")

    @classmethod
    def coerce(cls, contact) -> "Contact | None":
        """``None`` (no contact) from ``False``/``None``, the defaults from ``True``, else a Contact or a dict."""
        if contact is None or contact is False:
            return None
        if contact is True:
            return cls()
        if isinstance(contact, Contact):
            return contact
        if isinstance(contact, dict):
            unknown = sorted(set(contact) - set(cls.__dataclass_fields__))
            if unknown:
                raise ValueError(f"unknown contact parameter {unknown[0]!r}, have {sorted(cls.__dataclass_fields__)}")
            return cls(**contact)
        raise ValueError(f"contact must be a bool, a dict or a msmtn_mj.Contact, got {contact!r}")

    def resolved(self, radius: float) -> "Contact":
        """This contact with ``solref``/``solimp`` defaults filled in (``solimp``'s width for flex ``radius``)."""
        return Contact(
            **(asdict(self) | {
                "solref": self.solref if self.solref is not None else default_solref(),
                "solimp": self.solimp if self.solimp is not None else default_solimp(radius),
            })
        )  # fmt: skip

    def to_dict(self) -> dict:
        """JSON-ready dictionary (the membrane metadata keeps it)."""
        out = asdict(self)
        return {k: (list(v) if isinstance(v, tuple) else v) for k, v in out.items()}

    def apply(self, flex) -> None:
        """Write every parameter into an ``MjsFlex`` (``solref``/``solimp`` must be resolved)."""
        if self.solref is None or self.solimp is None:
            raise ValueError("resolve the contact (Contact.resolved) before applying it")
        flex.solref = list(self.solref)
        flex.solimp = list(self.solimp)
        flex.friction = list(self.friction)
        flex.condim = self.condim
        flex.margin = self.margin
        flex.gap = self.gap
        flex.priority = self.priority
        flex.contype = self.contype
        flex.conaffinity = self.conaffinity
        flex.selfcollide = SELFCOLLIDE[self.selfcollide]
        if hasattr(flex, "passive"):  # MuJoCo < 4.2: constraint-solver contact, not the removed passive option
            flex.passive = False


#: A flex that does not collide (drawing only): no type, no affinity.
NO_CONTACT = Contact(contype=0, conaffinity=0, priority=0)


@dataclass
class ContactReport:
    """Contact forces on one membrane at one instant.

    Attributes:
        vertex: ``(n, 3) float`` force on each vertex from contacts, world frame (zero at fixed vertices).
        total: ``(3,) float`` sum of the contacts' forces on the membrane, world frame (fixed vertices' share
            included).
        count: number of active contacts on the membrane's flex.
    """

    vertex: np.ndarray
    total: np.ndarray
    count: int = 0


def flex_contacts(data: mujoco.MjData, flex_id: int) -> np.ndarray:
    """``(k,) int`` indices of the active contacts involving flex ``flex_id`` (``efc_address >= 0``)."""
    con = data.contact
    n = data.ncon
    if n == 0 or flex_id < 0:
        return np.zeros(0, dtype=int)
    hit = np.any(con.flex[:n] == flex_id, axis=1) & (con.efc_address[:n] >= 0)
    return np.flatnonzero(hit)


def _world_force(model: mujoco.MjModel, data: mujoco.MjData, i: int) -> np.ndarray:
    """``(3,)`` world force of contact ``i`` on its second side (``mj_contactForce`` is in the contact frame)."""
    f6 = np.zeros(6)
    mujoco.mj_contactForce(model, data, int(i), f6)
    frame = data.contact.frame[i].reshape(3, 3)  # rows: normal (from side 1 to side 2), tangents
    return frame.T @ f6[:3]


def total_contact_force(model: mujoco.MjModel, data: mujoco.MjData, flex_id: int) -> np.ndarray:
    """``(3,) float`` world force that all contacts on flex ``flex_id`` exert on the membrane."""
    total = np.zeros(3)
    con = data.contact
    for i in flex_contacts(data, flex_id):
        if con.flex[i, 0] == con.flex[i, 1]:  # self-collision: equal and opposite on the same membrane
            continue
        f = _world_force(model, data, i)
        # the contact normal points from side 1 to side 2; the force pushes side 2 along it
        total += f if con.flex[i, 1] == flex_id else -f
    return total


def vertex_contact_forces(model: mujoco.MjModel, data: mujoco.MjData, flex_id: int, dofs: np.ndarray,
                          axes: np.ndarray) -> np.ndarray:  # fmt: skip
    """``(f, 3) float`` world force on each free vertex from the contacts on flex ``flex_id``.

    ``J^T f`` of those contacts' constraint rows (``mj_mulJacTVec``) at the vertex slide dofs.

    Args:
        model: the compiled model.
        data: after ``mj_step`` or ``mj_forward``.
        flex_id: the membrane's flex.
        dofs: ``(f, 3) int`` dof addresses of each free vertex's slide joints.
        axes: ``(f, 3, 3) float`` world directions of those joints (rows), ``d.xaxis`` of the joints.
    """
    rows = np.zeros(data.nefc)
    con = data.contact
    for i in flex_contacts(data, flex_id):
        adr, dim = int(con.efc_address[i]), int(con.dim[i])
        span = 2 * (dim - 1) if model.opt.cone == mujoco.mjtCone.mjCONE_PYRAMIDAL and dim > 1 else dim
        rows[adr : adr + span] = data.efc_force[adr : adr + span]
    qfrc = np.zeros(model.nv)
    if data.nefc:
        mujoco.mj_mulJacTVec(model, data, qfrc, rows)
    gen = qfrc[dofs]  # (f, 3) force components along each slide axis
    return np.einsum("fa,fac->fc", gen, axes)


def membrane_contact(model: mujoco.MjModel, data: mujoco.MjData, membrane) -> ContactReport:
    """Contact forces on a :class:`msmtn_mj.runtime.membrane.Membrane` after ``mj_step``/``mj_forward``.

    Zero for a membrane without a colliding flex.
    """
    plan = membrane.plan
    n = membrane.mesh.n_vertices
    fid = -1
    if membrane.record.flex is not None and membrane.record.contact:
        fid = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_FLEX, membrane.record.flex)
    vertex = np.zeros((n, 3))
    hits = flex_contacts(data, fid)
    if hits.size == 0:
        return ContactReport(vertex=vertex, total=np.zeros(3), count=0)
    axes = data.xaxis[plan.joint]  # (f, 3, 3) world slide axes
    vertex[plan.free] = vertex_contact_forces(model, data, fid, plan.dof, axes)
    return ContactReport(vertex=vertex, total=total_contact_force(model, data, fid), count=int(hits.size))
