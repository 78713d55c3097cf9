"""Tests for the constraint rows of the implicit step (``msmtn_mj.runtime.native.constraints``) beyond the pressed drum.

``tests/test_implicit_contact.py`` ties the native rows to the Python ones on the 9 x 9 drum, whose 160-odd dofs
make MuJoCo use a sparse Jacobian. Here a small drum (fewer than 60 dofs: MuJoCo's ``jacobian="auto"`` is dense)
is read both ways (:func:`~msmtn_mj.runtime.native.constraints.read_rows` from memory against
:func:`~msmtn_mj.runtime.native.constraints.constraint_rows`) with frictionless, pyramidal and elliptic contacts and an
equality constraint on a vertex, and the rows' reference acceleration is checked against MuJoCo's own
``efc_aref``; then the native step with the rows runs through the things a host does to an ``mjData`` (several
of them, ``mj_forward`` between steps, a reset), an equality constraint and a tilted drum, against independent
references (the explicit run, the same run without the extra call).
"""

import mujoco
import numpy as np
import pytest

from msmtn_mj.runtime.loading import load_string
from msmtn_mj.runtime.native import install_native
from msmtn_mj.runtime.native.abi import constraint_offsets
from msmtn_mj.runtime.native.binding import binding_from_membrane
from msmtn_mj.runtime.native.constraints import constraint_rows, read_rows
from msmtn_mj.runtime.native.layout import CROW, CTX

#: The drum's material: rubber, as in ``tests/test_implicit_contact.py``.
DRUM_TEXT = ('<custom><text name="msmtn:drum" data="model=msmtn young=1000000 poisson=0.45 thickness=0.0005 '
             'density=1000 fixed=boundary damping_mass=100"/></custom>')  # fmt: skip
#: Tip radius of the pressing sphere, m.
TIP = 0.012


def _drum(count: int = 5, dt: float = 0.002, cone: str = "pyramidal", condim: int = 1, jacobian: str = "auto",
          margin: float = 0.0, tip: str = "pusher", connect: bool = False, tilt: float = 0.0) -> str:  # fmt: skip
    """A 0.12 m square drum on ``count x count`` vertices and a sphere on a vertical slide above its centre.

    ``tip``: ``"pusher"`` (a servoed sphere that touches the drum), ``"static"`` (the sphere fixed in the world,
    0.5 mm into the drum) or ``"ghost"`` (a servoed body at the centre vertex that collides with nothing).
    ``connect``: an equality ``connect`` of the centre vertex body to the pusher. ``tilt``: degrees about x of
    the whole scene (drum and pusher's slide) in the world.
    """
    centre = count * count // 2
    spacing = 0.12 / (count - 1)
    geom = f'type="sphere" size="{TIP}" condim="{condim}" margin="{margin}"'
    if tip == "static":
        body = f'<geom name="tip" {geom} pos="0.004 0.003 {0.1 + TIP - 0.0005}"/>'
    else:
        z = 0.1 if tip == "ghost" else 0.1 + TIP + 0.002
        hide = ' contype="0" conaffinity="0"' if tip == "ghost" else ""
        body = f"""<body name="pusher" gravcomp="1" pos="0.004 0.003 {z}">
        <joint name="lift" type="slide" axis="0 0 1" damping="2"/>
        <geom name="tip" {geom} mass="0.05"{hide}/>
      </body>"""
    equality = (f'<equality><connect body1="drum_{centre}" body2="pusher" anchor="0.004 0.003 0"/></equality>'
                if connect else "")  # fmt: skip
    actuator = '<actuator><position name="press" joint="lift" kp="2000"/></actuator>' if tip != "static" else ""
    return f"""<mujoco model="small_drum">
  <option timestep="{dt}" integrator="Euler" cone="{cone}" jacobian="{jacobian}" gravity="0 0 -9.81"/>
  <worldbody>
    <body name="tilt" euler="{tilt} 0 0">
      <body name="drum_frame" pos="0 0 0.1">
        <flexcomp name="drum" type="grid" dim="2" count="{count} {count} 1" spacing="{spacing} {spacing} 1"
                  radius="0.002">
          <contact selfcollide="none" condim="{condim}"/>
          <edge damping="1e-6"/>
        </flexcomp>
      </body>
      {body}
    </body>
  </worldbody>
  {equality}{actuator}
  {DRUM_TEXT}
</mujoco>"""


def _system(model, membrane) -> np.ndarray:
    """``(nv,) int32`` the system index of each MuJoCo dof: the free vertices' dofs in order (-1: others)."""
    system = np.full(model.nv, -1, dtype=np.int32)
    system[membrane.plan.dof.ravel()] = np.arange(membrane.plan.dof.size)
    return system


def _native_rows(model, data, system, capacity: int = 256):
    """:func:`read_rows` on ``data`` now, with a context built here from the declared offsets: ``(rows, left out)``.

    The buffer is one row longer than ``capacity``, the extra row filled with a sentinel that must survive.
    """
    off = constraint_offsets()
    ctx = np.zeros(CTX.size, dtype=np.int64)
    ctx[CTX.nv] = model.nv
    fields = {CTX.nefc: "nefc", CTX.efctype: "efc_type", CTX.efcid: "efc_id", CTX.rownnz: "efc_J_rownnz",
              CTX.rowadr: "efc_J_rowadr", CTX.colind: "efc_J_colind", CTX.efcj: "efc_J", CTX.efcpos: "efc_pos",
              CTX.efcr: "efc_R", CTX.kbip: "efc_KBIP", CTX.efcmargin: "efc_margin", CTX.contact: "contact",
              CTX.consize: "contact_size", CTX.conmu: "contact_mu", CTX.confric: "contact_friction"}  # fmt: skip
    for at, field in fields.items():
        ctx[at] = off[field]
    ctx[CTX.nefc64] = int(off["nefc_bytes"] == 8)
    ctx[CTX.sparse] = int(mujoco.mj_isSparse(model))
    buffer = np.full((capacity + 1, CROW.size), 7.25)
    crow = buffer[:capacity]
    count, left_out = read_rows(ctx, data._address, data.qvel, data.qacc, system, crow)
    assert np.all(buffer[capacity] == 7.25), "read_rows wrote past its buffer"
    return crow[:count].copy(), left_out


def _press(t: float) -> float:
    """The servo target: 10 mm down over 0.1 s."""
    return -0.01 * min(t / 0.1, 1.0)


def _pressed_state(**scene):
    """The small drum pressed for 0.15 s at 2 ms with the native implicit step, then ``mj_forward`` (rows now)."""
    m, mems = load_string(_drum(**scene))
    d = mujoco.MjData(m)
    with install_native(m, mems, implicit=True):
        while d.time < 0.15:
            d.ctrl[0] = _press(d.time)
            mujoco.mj_step(m, d)
    mujoco.mj_forward(m, d)  # no callback: the rows of the state, and qacc of it
    return m, d, mems["drum"]


CASES = {
    "frictionless": dict(condim=1),
    "pyramidal": dict(condim=3),
    "elliptic": dict(condim=3, cone="elliptic"),
    "elliptic6": dict(condim=6, cone="elliptic"),  # torsional and rolling friction: five friction rows a contact
    "connect": dict(tip="ghost", connect=True),
}


@pytest.mark.parametrize("jacobian", ["dense", "sparse"])
@pytest.mark.parametrize("case", sorted(CASES))
def test_native_rows_are_the_python_rows_dense_and_sparse(case, jacobian):
    """:func:`read_rows` from memory equals :func:`constraint_rows`, row by row, on either Jacobian layout.

    With ``jacobian="auto"`` this scene (28 dofs) is dense, as every scene below 60 dofs is; the pressed drum of
    the other tests is sparse. Independent of both: each contact's rows are MuJoCo's (``efc_address``, ``dim``),
    one-sided; an elliptic contact's rows held together, its first row carrying the contact's ``mu`` and ``dim``,
    the others its friction coefficients (MuJoCo's ``mjContact``).
    """
    m, d, mem = _pressed_state(jacobian=jacobian, **CASES[case])
    assert mujoco.mj_isSparse(m) == (jacobian == "sparse")
    system = _system(m, mem)
    rows, left_py = constraint_rows(m, d, system)
    native, left_native = _native_rows(m, d, system)
    assert len(rows) > 0 and left_py == left_native == 0
    np.testing.assert_allclose(native, rows, rtol=1e-12, atol=1e-12 * np.abs(rows).max())
    sided = rows[:, CROW.sided]
    if case == "connect":
        assert len(rows) == 3 and np.all(sided == 0.0)  # three rows on the vertex's three slides, two-sided
        assert np.all((rows[:, CROW.dof : CROW.dof + 9] >= 0).sum(axis=1) == 1)
        return
    assert d.ncon > 0
    per_contact = d.contact.dim[: d.ncon] if case != "pyramidal" else 2 * (d.contact.dim[: d.ncon] - 1)
    assert len(rows) == per_contact.sum() == d.nefc  # every row here is a contact of the tip with the drum
    if not case.startswith("elliptic"):
        assert np.all(sided == 1.0) and np.all(rows[:, CROW.dim] == 0.0)  # contacts: one-sided
        return
    first = d.contact.efc_address[: d.ncon]
    np.testing.assert_array_equal(rows[first, CROW.dim], d.contact.dim[: d.ncon])
    np.testing.assert_array_equal(rows[first, CROW.cone], d.contact.mu[: d.ncon])
    assert np.all(d.contact.dim[: d.ncon] == CASES[case]["condim"])
    for j in range(1, CASES[case]["condim"]):  # friction row j: the contact's friction coefficient j - 1
        np.testing.assert_array_equal(rows[first + j, CROW.cone], d.contact.friction[: d.ncon, j - 1])
    np.testing.assert_array_equal(sided, np.isin(np.arange(len(rows)), first).astype(float))


def _cone_state(case: str = "elliptic"):
    """The elliptic pressed drum's rows, its free positions and velocities and the step, for a penalty check."""
    m, d, mem = _pressed_state(**CASES[case])
    system = _system(m, mem)
    rows, _ = constraint_rows(m, d, system)
    assert len(rows) == d.nefc
    xf = d.qpos[m.jnt_qposadr[m.dof_jntid[mem.plan.dof.ravel()]]].copy()
    vel = d.qvel[mem.plan.dof.ravel()].copy()
    return m, d, rows, xf, vel, m.opt.timestep


@pytest.mark.parametrize("case", ["elliptic", "elliptic6"])
def test_the_elliptic_cone_penalty_is_mujocos_cost_in_every_zone(case):
    """The rows' penalty at trial positions against MuJoCo's own ``mj_constraintUpdate`` of the same ``jar``.

    The penalty is ``h^2`` times MuJoCo's primal cost (``jar = gap / h^2``) and its gradient ``-J^T efc_force``,
    natively and in the Python reference; random trial positions put the contacts in all three zones
    (separating, on the cone's surface, inside it), each checked. The Hessians (native blocks, Python matrix)
    against central differences of the gradient.
    """
    from msmtn_mj.runtime.native.constraints import hold_rows, penalty, row_gap
    from msmtn_mj.runtime.python.implicit import _Held

    m, d, rows, xf, vel, h = _cone_state(case)
    rng = np.random.default_rng(3)
    hold_rows(rows, len(rows), h, True)
    states = set()
    held = _Held.of(rows, np.arange(len(xf)), xf, vel, h)
    for scale in np.repeat([1e-5, 1e-4, 1e-3], 4):
        y = xf + h * vel + scale * rng.standard_normal(len(xf))
        grad = np.zeros(len(xf))
        energy = penalty(rows, len(rows), y, xf, vel, h, grad, True)
        jar = np.array([row_gap(r, y, xf, vel, h) for r in rows]) / h**2
        cost = np.zeros(1)
        mujoco.mj_constraintUpdate(m, d, jar, cost)
        states |= set(d.efc_state[: d.nefc].tolist())
        expected = np.zeros(len(xf))
        for r, row in enumerate(rows):
            for j in range(9):
                if row[CROW.dof + j] >= 0:
                    expected[int(row[CROW.dof + j])] -= d.efc_force[r] * row[CROW.jac + j]
        assert energy == pytest.approx(h**2 * cost[0], rel=1e-9, abs=1e-300)
        np.testing.assert_allclose(grad, expected, rtol=1e-9, atol=1e-9 * np.abs(expected).max() + 1e-300)
        assert held.energy(y) == pytest.approx(energy, rel=1e-12, abs=1e-300)
        np.testing.assert_allclose(held.gradient(y), grad, rtol=1e-10, atol=1e-10 * np.abs(grad).max() + 1e-300)
        step = 1e-7 * scale
        numeric = np.array([(held.gradient(y + step * e) - held.gradient(y - step * e)) / (2 * step)
                            for e in np.eye(len(y))])  # fmt: skip
        np.testing.assert_allclose(held.hessian(y).toarray(), numeric, rtol=1e-5, atol=1e-5 * np.abs(numeric).max())
    satisfied, quadratic, cone = (int(mujoco.mjtConstraintState.mjCNSTRSTATE_SATISFIED),
                                  int(mujoco.mjtConstraintState.mjCNSTRSTATE_QUADRATIC),
                                  int(mujoco.mjtConstraintState.mjCNSTRSTATE_CONE))  # fmt: skip
    assert {satisfied, quadratic, cone} <= states, states


@pytest.mark.parametrize("case", ["elliptic", "elliptic6"])
def test_the_native_cone_blocks_are_the_penalty_hessian_each_entry_once(case):
    """:func:`add_row_blocks` into a full lower-triangle pattern: the central differences of the native gradient.

    Every (row, dof) pair of a contact's rows meets every other once, so an entry counted twice (or a half left
    out) shows as a factor 2 (or 1/2) off the differences; trial positions put the contacts in all three zones.
    """
    from msmtn_mj.runtime.native.constraints import add_row_blocks, hold_rows, penalty

    m, d, rows, xf, vel, h = _cone_state(case)
    hold_rows(rows, len(rows), h, True)
    n = len(xf)
    empty = np.zeros(0, dtype=np.int64)
    rowptr = np.arange(n + 1, dtype=np.int64) * np.arange(1, n + 2, dtype=np.int64) // 2  # row r at r (r + 1) / 2
    lin = (0, np.arange(n, dtype=np.int64), np.zeros(n, dtype=np.int64), rowptr, empty, empty, empty, empty, empty,
           np.zeros((0, 4), np.int64), empty)  # fmt: skip
    low = np.tril_indices(n)  # row-major (r, c <= r): the order of the rows above
    rng = np.random.default_rng(5)
    for scale in np.repeat([1e-5, 1e-4, 1e-3], 3):
        y = xf + h * vel + scale * rng.standard_normal(n)
        values = np.zeros(n * (n + 1) // 2)
        add_row_blocks(values, lin, rows, len(rows), y, xf, vel, h)
        native = np.zeros((n, n))
        native[low] = values
        native = native + np.tril(native, -1).T

        def grad(at):
            g = np.zeros(n)
            penalty(rows, len(rows), at, xf, vel, h, g, True)
            return g

        step = 1e-7 * scale
        numeric = np.array([(grad(y + step * e) - grad(y - step * e)) / (2 * step) for e in np.eye(n)])
        np.testing.assert_allclose(native, numeric, rtol=1e-5, atol=1e-5 * np.abs(numeric).max() + 1e-300)


def test_a_small_buffer_leaves_rows_out_and_counts_them():
    """A buffer of two rows on a state with more: two read, the others counted as left out, nothing written past."""
    m, d, mem = _pressed_state(condim=3)
    system = _system(m, mem)
    rows, _ = constraint_rows(m, d, system)
    assert len(rows) > 2
    native, left_out = _native_rows(m, d, system, capacity=2)
    assert len(native) == 2 and left_out == len(rows) - 2
    np.testing.assert_allclose(native, rows[:2], rtol=1e-12, atol=1e-12 * np.abs(rows).max())


def test_a_buffer_that_cannot_hold_an_elliptic_contact_leaves_all_its_rows_out():
    """Four rows of room, elliptic contacts of three: the first contact read, every row of the others left out."""
    m, d, mem = _pressed_state(**CASES["elliptic"])
    system = _system(m, mem)
    rows, _ = constraint_rows(m, d, system)
    assert d.ncon >= 2 and np.all(d.contact.dim[: d.ncon] == 3)
    native, left_out = _native_rows(m, d, system, capacity=4)
    assert len(native) == 3 and left_out == len(rows) - 3
    np.testing.assert_allclose(native, rows[:3], rtol=1e-12, atol=1e-12 * np.abs(rows).max())


def test_an_elliptic_contact_with_a_friction_row_on_more_than_nine_membrane_dofs_is_left_out_whole():
    """A friction row moving ten membrane dofs (its normal row nine or fewer): the contact's rows all left out.

    The Jacobian is edited in place (a self-contact of a membrane whose slide axes are not the contact frame's
    can do it: a normal along one slide axis, a tangent across two): both readers leave out the contact's
    ``dim`` rows, count each, and read the other contacts' rows as before.
    """
    m, d, mem = _pressed_state(jacobian="dense", **CASES["elliptic"])
    system = _system(m, mem)
    before, _ = constraint_rows(m, d, system)
    first, dim = int(d.contact.efc_address[0]), int(d.contact.dim[0])
    assert d.ncon >= 2 and dim == 3 and first == 0 and len(before) == d.nefc
    cols = np.flatnonzero(system >= 0)[:10]
    d.efc_J[(first + 1) * m.nv + cols] = 0.01  # the first friction row now moves ten membrane dofs
    rows, left_py = constraint_rows(m, d, system)
    native, left_native = _native_rows(m, d, system)
    assert left_py == left_native == dim
    np.testing.assert_array_equal(rows, before[dim:])
    np.testing.assert_allclose(native, rows, rtol=1e-12, atol=1e-12 * np.abs(rows).max())


def _tendon_drum() -> str:
    """The small drum (6 x 6: 16 free vertices) with a fixed tendon over ten vertices' z slides, its limit violated."""
    m, _ = load_string(_drum(count=6, tip="ghost"))
    joints = [m.joint(j).name for j in range(m.njnt) if m.joint(j).name.endswith("/z")][:10]
    tendon = "".join(f'<joint joint="{j}" coef="1"/>' for j in joints)
    return _drum(count=6, tip="ghost").replace(
        "<actuator>", f'<tendon><fixed name="t" limited="true" range="0.01 0.02">{tendon}</fixed></tendon><actuator>'
    )


def test_a_row_moving_more_than_nine_membrane_dofs_is_left_out_and_counted_both_ways():
    """A tendon limit over ten vertices (ten membrane dofs in one row): left out by both readers, counted once."""
    m, mems = load_string(_tendon_drum())
    d = mujoco.MjData(m)
    mujoco.mj_forward(m, d)
    limits = np.flatnonzero(d.efc_type[: d.nefc] == mujoco.mjtConstraint.mjCNSTR_LIMIT_TENDON)
    assert len(limits) == 1 and not mujoco.mj_isSparse(m)
    system = _system(m, mems["drum"])
    rows, left_py = constraint_rows(m, d, system)
    native, left_native = _native_rows(m, d, system)
    assert left_py == left_native == 1 and len(rows) == len(native) == 0


def _static_rows(margin: float):
    """The sphere fixed in the world 0.5 mm into the drum, with a geom ``margin``: ``(model, data, membrane)``."""
    m, mems = load_string(_drum(tip="static", margin=margin))
    d = mujoco.MjData(m)
    mujoco.mj_forward(m, d)  # efc_aref of these rows (no callback installed, nothing else moves)
    assert d.ncon > 0
    return m, d, mems["drum"]


@pytest.mark.parametrize("margin", [0.0, 0.003])
def test_python_rows_reference_acceleration_is_mujocos(margin):
    """``a_ref`` of every row against MuJoCo's ``efc_aref`` of the same state (``-B J v - K I (r - margin)``).

    The other side of every row is the world (no acceleration), so the row's ``a_ref`` is MuJoCo's. With a
    contact margin MuJoCo's reference pushes to the margin, not to touching.
    """
    m, d, mem = _static_rows(margin)
    rows, _ = constraint_rows(m, d, _system(m, mem))
    assert len(rows) == d.nefc
    np.testing.assert_allclose(rows[:, CROW.aref], d.efc_aref[: d.nefc], rtol=1e-12)


@pytest.mark.parametrize(
    "margin",
    [0.0, 0.003],
)
def test_native_rows_reference_acceleration_is_mujocos(margin):
    """As above for :func:`read_rows`, which reads ``efc_margin`` too."""
    m, d, mem = _static_rows(margin)
    native, _ = _native_rows(m, d, _system(m, mem))
    assert len(native) == d.nefc
    np.testing.assert_allclose(native[:, CROW.aref], d.efc_aref[: d.nefc], rtol=1e-12)


def _press_to_rest(dt: float, implicit: bool, margin: float = 0.0, tilt: float = 0.0):
    """The 9 x 9 drum pressed 30 mm by the servo over 0.3 s, to 0.6 s: ``(contact force along the slide, depth)``."""
    m, mems = load_string(_drum(count=9, dt=dt, margin=margin, tilt=tilt))
    d, mem = mujoco.MjData(m), mems["drum"]
    with install_native(m, mems, implicit=implicit):
        while d.time < 0.6:
            d.ctrl[0] = -0.03 * min(d.time / 0.3, 1.0)
            mujoco.mj_step(m, d)
    assert d.ncon > 0 and d.warning[mujoco.mjtWarning.mjWARN_BADQACC].number == 0
    force = float(d.qfrc_constraint[mem.plan.dof][:, 2].sum())  # the drum frame's z is the slide's axis
    return force, float(mem.displacements(d)[:, 2].min())


@pytest.mark.parametrize(
    "margin, tilt",
    [
        (0.0, 0.0),
        (0.0, 30.0),
        (0.003, 0.0),
    ],
    ids=["touching", "tilted", "margin"],
)
def test_the_implicit_press_at_rest_is_the_explicit_one(margin, tilt):
    """At rest, implicit at 2 ms (about 10x the explicit limit) against explicit at 0.1 ms: contact force, depth.

    Lagged (before the rows were held) both agreed to four digits with and without a margin; the rows' own
    reference acceleration must keep that. Tilted 30 degrees: the rows' dofs are the vertices' slides in the
    membrane frame, whatever the frame's pose in the world.
    """
    ref_force, ref_depth = _press_to_rest(1e-4, False, margin, tilt)
    force, depth = _press_to_rest(2e-3, True, margin, tilt)
    assert force == pytest.approx(ref_force, rel=0.01)
    assert depth == pytest.approx(ref_depth, rel=0.01)


def _trajectory(model, data, mems, steps: int, forward: bool = False) -> np.ndarray:
    """``(steps, nq)`` positions of a press run through the installed callback; with ``mj_forward`` before each."""
    out = []
    for _ in range(steps):
        data.ctrl[0] = _press(data.time)
        if forward:
            mujoco.mj_forward(model, data)
        mujoco.mj_step(model, data)
        out.append(data.qpos.copy())
    return np.array(out)


def test_the_dense_native_step_follows_a_python_callback_of_the_same_rows():
    """Native callback against a Python one (``constraint_rows`` + the same native step) on the dense drum."""
    steps = 75  # contact from about 0.02 s
    m, mems = load_string(_drum(condim=3))
    assert not mujoco.mj_isSparse(m)
    d, mem = mujoco.MjData(m), mems["drum"]
    step = binding_from_membrane(m, mem, implicit=True).implicit
    plan, system = mem.plan, _system(m, mem)

    def python_callback(model, data):
        x = mem.mesh.vertices + mem.displacements(data)
        v = np.zeros_like(x)
        v[plan.free] = data.qvel[plan.dof]
        rows, _ = constraint_rows(model, data, system)
        known = mem.known_forces(model, data)  # the host's forces at this step, as the native callback takes them
        data.qfrc_passive[plan.dof] += step.effective_forces(x, v, model.opt.timestep, rows, known=known)[plan.free]

    mujoco.set_mjcb_passive(python_callback)
    try:
        ref = _trajectory(m, d, mems, steps)
    finally:
        mujoco.set_mjcb_passive(None)
    assert step.stats["constrained"] > 0
    m2, mems2 = load_string(_drum(condim=3))
    d2 = mujoco.MjData(m2)
    with install_native(m2, mems2, implicit=True) as installed:
        got = _trajectory(m2, d2, mems2, steps)
        assert installed.implicit_stats()["constrained"] == step.stats["constrained"]
    assert np.abs(got - ref).max() <= 1e-9


def test_forward_before_step_and_reset_leave_the_trajectory_alone():
    """``mj_forward`` before every ``mj_step`` (the ``same`` path) and a reset then a rerun: the same positions."""
    steps = 75
    m, mems = load_string(_drum(condim=3))
    d = mujoco.MjData(m)
    with install_native(m, mems, implicit=True) as installed:
        plain = _trajectory(m, d, mems, steps)
        held = installed.implicit_stats()["constrained"]
        assert held > 0
        mujoco.mj_resetData(m, d)
        again = _trajectory(m, d, mems, steps)
        mujoco.mj_resetData(m, d)
        forward = _trajectory(m, d, mems, steps, forward=True)
        assert installed.implicit_stats()["constrained"] == 3 * held  # the repeated call holds nothing twice
    assert np.abs(again - plain).max() <= 1e-12
    assert np.abs(forward - plain).max() <= 1e-9


def test_two_mjdata_keep_their_own_rows():
    """One ``mjData`` pressed, one not, stepped in turn under one context: each as when stepped alone."""
    steps = 75
    m, mems = load_string(_drum(condim=3))
    with install_native(m, mems, implicit=True):
        alone = _trajectory(m, mujoco.MjData(m), mems, steps)
        pressed, idle, both, other = mujoco.MjData(m), mujoco.MjData(m), [], []
        for _ in range(steps):
            pressed.ctrl[0] = _press(pressed.time)
            idle.ctrl[0] = 0.0
            mujoco.mj_step(m, pressed)
            mujoco.mj_step(m, idle)
            both.append(pressed.qpos.copy())
            other.append(idle.qpos.copy())
    assert pressed.ncon > 0 and idle.ncon == 0
    assert np.abs(np.array(both) - alone).max() <= 1e-12
    free = mujoco.MjData(m)
    with install_native(m, mems, implicit=True):
        for _ in range(steps):
            mujoco.mj_step(m, free)
    assert np.abs(other[-1] - free.qpos).max() <= 1e-12


def test_a_vertex_connected_to_a_moving_body_follows_the_explicit_run():
    """An equality ``connect`` of the centre vertex to a servoed body (10 mm, 5 Hz): implicit 2 ms, explicit 0.1 ms.

    The connect's rows are held two-sided in the step; the vertex's path stays within 15 % of its amplitude of
    the explicit one (measured 11 %: the step's O(h) phase error, as with the rows lagged).
    """

    def run(dt, implicit):
        m, mems = load_string(_drum(dt=dt, tip="ghost", connect=True))
        d, out = mujoco.MjData(m), []
        with install_native(m, mems, implicit=implicit) as installed:
            while d.time < 0.4 - 1e-9:
                d.ctrl[0] = 0.01 * np.sin(2 * np.pi * d.time / 0.2)
                mujoco.mj_step(m, d)
                out.append((d.time, mems["drum"].displacements(d)[12, 2]))
            stats = installed.implicit_stats() if implicit else None
        assert d.warning[mujoco.mjtWarning.mjWARN_BADQACC].number == 0
        return np.array(out), stats

    ref, _ = run(1e-4, False)
    got, stats = run(2e-3, True)
    assert stats["constrained"] > 0 and stats["negative_energy"] == 0
    amplitude = np.abs(ref[:, 1]).max()
    assert amplitude > 0.005  # the vertex is carried
    assert np.abs(np.interp(got[:, 0], ref[:, 0], ref[:, 1]) - got[:, 1]).max() < 0.15 * amplitude


def _plate_to_rest(dt: float, implicit: bool, cone: str, condim: int):
    """A 9 cm square plate servoed 10 mm into the 9 x 9 drum (about 100 contacts), to 0.3 s: ``(force, depth)``."""
    src = _drum(count=9, dt=dt, cone=cone, condim=condim)
    m, mems = load_string(src.replace(f'type="sphere" size="{TIP}"', 'type="box" size="0.045 0.045 0.012"'))
    d, mem = mujoco.MjData(m), mems["drum"]
    options = {"max_rows": 2048} if implicit else None  # condim 6: about 1,000 rows, more than the default
    with install_native(m, mems, implicit=implicit, implicit_options=options):
        while d.time < 0.3:
            d.ctrl[0] = _press(d.time)
            mujoco.mj_step(m, d)
    assert d.ncon > 40  # MuJoCo 4.2 makes 44-46 plate contacts here (4.1: over 50)
    return float(d.qfrc_constraint[mem.plan.dof][:, 2].sum()), float(mem.displacements(d)[:, 2].min())


@pytest.mark.slow
@pytest.mark.parametrize("cone, condim, dt", [("pyramidal", 3, 2e-3), ("pyramidal", 6, 2e-3), ("elliptic", 3, 1e-3)])
def test_a_plate_pressed_into_the_drum_rests_where_the_explicit_run_does(cone, condim, dt):
    """A plate on about 100 triangles at 2 ms against explicit at 0.1 ms: force within 5 %, depth within 2 %.

    Measured at 2 ms on MuJoCo 4.1: pyramidal condim 3 (404 rows) to four digits; on 4.2 (fewer contacts, a
    different sticking state) 4 % at 2 ms and 2e-5 at 0.5 ms. Condim 6 (1,010 rows) with ``max_rows`` above
    that, as the Python reference (no buffer), to four digits. Elliptic: its friction rows held two-sided (as
    sticking) ran away at the first contact (0.03 s), left out (lagged) at 0.19 s; held as the cone's one cost
    (``runtime.native.constraints``, "Elliptic cones") it rests as the explicit run does at 1 ms (2e-4). At 2 ms the 50
    g plate's side of the contacts, which the step takes from the last step's acceleration, makes the force
    alternate step by step (-2.9, -8.7, ... N about a mean 1.5 % off); a 0.5 kg plate rests (0.6 %, measured).
    """
    ref_force, ref_depth = _plate_to_rest(1e-4, False, cone, condim)
    force, depth = _plate_to_rest(dt, True, cone, condim)
    assert force == pytest.approx(ref_force, rel=0.05)  # MuJoCo 4.2 (44-46 contacts, sticking): 3-4 % at 2 ms
    assert depth == pytest.approx(ref_depth, rel=0.02)
    force, depth = _plate_to_rest(5e-4, True, cone, condim)  # and it converges on the explicit answer
    assert force == pytest.approx(ref_force, rel=1e-3) and depth == pytest.approx(ref_depth, rel=1e-3)


def test_rows_left_out_show_in_the_implicit_stats():
    """The plate on condim 6 makes more rows than a slot holds: the user sees how many were left out."""
    src = _drum(count=9, condim=6).replace(f'type="sphere" size="{TIP}"', 'type="box" size="0.045 0.045 0.012"')
    m, mems = load_string(src)
    d = mujoco.MjData(m)
    with install_native(m, mems, implicit=True) as installed:
        while d.time < 0.1:
            d.ctrl[0] = _press(d.time)
            mujoco.mj_step(m, d)
        rows, _ = constraint_rows(m, d, _system(m, mems["drum"]))
        assert len(rows) > installed.bindings[0].implicit.max_rows  # more than a slot holds
        assert installed.implicit_stats().get("dropped_rows", 0) > 0
