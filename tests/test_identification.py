"""Tests for identification.py."""

import math

import numpy as np
import pytest

from msmtn_mj import Material, Mesh
from msmtn_mj.elastic.fem import cst_stiffness
from msmtn_mj.elastic.identification import (
    EDGES,
    identification_condition,
    lloyd_constants,
    msmtn_constants,
    slave_rest_positions,
    spring_constants,
    vangelder_constants,
)
from msmtn_mj.material import isotropic_matrix

#: Condensed MSMTN vs CST: the 6x6 identification solve and the 12x12 condensation lose at most
#: cond ~ 1e6 (5-degree slivers) times round-off, far inside the required 1e-9.
EQUIV_RTOL = 1e-9
#: Values quoted from ERRATA.md / the paper are given to 5 significant digits.
QUOTED_RTOL = 5e-5


def _triangle(alpha, beta):
    return np.array([[[0.0, 0.0], [1.0, 0.0], [alpha, beta]]])


def _unit(v):
    return v / np.linalg.norm(v)


def condensed_stiffness_by_assembly(rest, edge_k, slave_k):
    """Assemble one triangle's 12x12 spring stiffness (3 corners + 3 slaves, 2D) and condense the slaves.

    Written independently of the library: one spring at a time, then K_mm - K_ms K_ss^-1 K_sm (eq. 3).
    """
    nodes = np.vstack([rest, slave_rest_positions(rest[None])[0]])
    k = np.zeros((12, 12))

    def add_spring(a, b, stiff):
        e = _unit(nodes[b] - nodes[a])
        ee = stiff * np.outer(e, e)
        for p, q, sign in ((a, a, 1), (b, b, 1), (a, b, -1), (b, a, -1)):
            k[2 * p : 2 * p + 2, 2 * q : 2 * q + 2] += sign * ee

    for s, (a, b) in enumerate(EDGES):
        add_spring(a, b, edge_k[s])
    active = [s for s in range(3) if slave_k[s] != 0.0]
    for s in active:
        for a in range(3):
            add_spring(a, 3 + s, slave_k[s])
    keep = list(range(6)) + [d for s in active for d in (6 + 2 * s, 7 + 2 * s)]
    k = k[np.ix_(keep, keep)]
    kmm, kms, kss = k[:6, :6], k[:6, 6:], k[6:, 6:]
    return kmm - kms @ np.linalg.solve(kss, kms.T) if len(keep) > 6 else kmm


def _random_triangles(rng, count, min_angle_deg):
    """Random triangles, normalised to ij = (0,0)-(1,0), with every angle above ``min_angle_deg``."""
    out = []
    while len(out) < count:
        p = rng.uniform(-1.0, 1.0, (3, 2))
        d = [p[1] - p[0], p[2] - p[1], p[0] - p[2]]
        ang = [math.degrees(math.acos(np.clip(np.dot(_unit(-d[i - 1]), _unit(d[i])), -1, 1))) for i in range(3)]
        if min(ang) >= min_angle_deg:
            cross = (p[1, 0] - p[0, 0]) * (p[2, 1] - p[0, 1]) - (p[1, 1] - p[0, 1]) * (p[2, 0] - p[0, 0])
            out.append(p if cross > 0 else p[[0, 2, 1]])  # counter-clockwise, as mesh rest frames are
    return np.array(out)


def _sliver_and_obtuse_triangles():
    """Deliberate extremes: minimum angles 5-10 degrees, and obtuse apexes up to 165 degrees."""
    tris = []
    for small in (5.0, 6.0, 8.0, 10.0):
        for other in (small, 30.0, 60.0, 90.0, 120.0, 180.0 - 2 * small - 1.0):
            third = 180.0 - small - other
            if third < small:
                continue
            a, b = math.radians(small), math.radians(other)
            # law of sines: side ij = 1, angle at i = small, angle at j = other
            lik = math.sin(b) / math.sin(math.radians(third))
            tris.append([[0.0, 0.0], [1.0, 0.0], [lik * math.cos(a), lik * math.sin(a)]])
    for obtuse in (120.0, 150.0, 165.0):
        rest = (180.0 - obtuse) / 2.0
        h = 0.5 * math.tan(math.radians(rest))
        tris.append([[0.0, 0.0], [1.0, 0.0], [0.5, h]])
    return np.array(tris)


def _random_materials(rng, count):
    mats = []
    for i in range(count):
        if i % 3 == 2:
            e1, e2 = rng.uniform(0.5, 5.0, 2)
            nu12 = rng.uniform(-0.3, 0.45) * math.sqrt(e1 / e2)
            nu12 = float(np.clip(nu12, -0.9 * math.sqrt(e1 / e2), 0.9 * math.sqrt(e1 / e2)))
            mats.append(Material.orthotropic(e1, e2, rng.uniform(0.2, 2.0), nu12, rng.uniform(0, math.pi), 0.01))
        else:
            mats.append(Material(rng.uniform(1.0, 1e6), rng.uniform(-0.95, 0.49), rng.uniform(1e-4, 1.0)))
    return mats


def test_condensed_msmtn_equals_cst_for_random_triangles_and_materials():
    """The slave-condensed MSMTN stiffness equals the CST stiffness for any triangle and material."""
    rng = np.random.default_rng(0)
    tris = np.concatenate([_random_triangles(rng, 1000, 5.0), _sliver_and_obtuse_triangles()])
    mats = _random_materials(rng, len(tris))
    worst = 0.0
    for rest, mat in zip(tris, mats):
        edge_k, slave_k = msmtn_constants(rest[None], mat.D, mat.thickness)
        k_msm = condensed_stiffness_by_assembly(rest, edge_k[0], slave_k[0])
        k_fem = cst_stiffness(rest[None], mat.D, mat.thickness)[0]
        worst = max(worst, np.linalg.norm(k_msm - k_fem) / np.linalg.norm(k_fem))
    assert worst < EQUIV_RTOL


def test_equilateral_at_one_third_gives_lloyds_springs_and_no_slaves():
    """Equilateral triangle, nu = 1/3: edge springs sqrt(3)/4 E t and zero slave springs (paper, sec. 2.3)."""
    mat = Material(100.0, 1.0 / 3.0, 0.5)
    edge_k, slave_k = msmtn_constants(_triangle(0.5, math.sqrt(3) / 2), mat.D, mat.thickness)
    np.testing.assert_allclose(edge_k, math.sqrt(3) / 4 * 100.0 * 0.5, rtol=1e-12)
    assert np.abs(slave_k).max() < 1e-12 * edge_k.max()


@pytest.mark.parametrize(
    "alpha, beta, nu, edges, slaves",
    [
        # ERRATA.md, "Table 2 edge springs are three times too large", E t = 100.
        (0.5, math.sqrt(3) / 2, 0.25, (48.754, 48.754, 48.754), (-12.830, -12.830, -12.830)),
        (0.7, 0.6, 0.4, (153.356, 24.678, 23.189), (-338.90, 167.63, 65.449)),
    ],
)
def test_table2_elements_as_corrected_in_errata(alpha, beta, nu, edges, slaves):
    """The paper's Table 2 elements reproduce ERRATA.md's independently computed springs."""
    edge_k, slave_k = msmtn_constants(_triangle(alpha, beta), isotropic_matrix(100.0, nu), 1.0)
    np.testing.assert_allclose(edge_k[0], edges, rtol=QUOTED_RTOL)
    np.testing.assert_allclose(slave_k[0], slaves, rtol=QUOTED_RTOL)


def test_table2_as_printed_edges_are_three_times_ours_and_kc_agree():
    """Paper Table 2 (E t = 100): printed k are 3x the exact ones, printed kc (3 digits) agree."""
    rtol_3_digits = 5e-3
    printed = {
        (0.5, math.sqrt(3) / 2, 0.25): ((146, 146, 146), (-12.8, -12.8)),
        (0.7, 0.6, 0.4): ((460, 74.0, 69.6), (-339, 168)),
    }
    for (alpha, beta, nu), (k_printed, kc_printed) in printed.items():
        edge_k, slave_k = msmtn_constants(_triangle(alpha, beta), isotropic_matrix(100.0, nu), 1.0)
        np.testing.assert_allclose(3 * edge_k[0], k_printed, rtol=rtol_3_digits)
        np.testing.assert_allclose(slave_k[0, :2], kc_printed, rtol=rtol_3_digits)


def test_eq8_with_errata_k0_gives_edge_ij():
    """Paper eq. (8) with k0 = E t / (108 beta^3 (1 - nu^2)) equals the identified k1 on random shapes."""
    rng = np.random.default_rng(1)
    for _ in range(200):
        alpha, beta, nu = rng.uniform(-0.5, 1.5), rng.uniform(0.2, 1.5), rng.uniform(-0.9, 0.49)
        k0 = 1.0 / (108 * beta**3 * (1 - nu**2))
        k1 = (
            9
            * (
                -12 * alpha**3
                + 6 * alpha**4
                + 12 * alpha**2 * (-2 + beta**2)
                - 6 * alpha * (-5 + 2 * beta**2)
                + beta**2 * (-5 + 6 * beta**2 - 9 * nu)
            )
            * k0
        )
        edge_k, _ = msmtn_constants(_triangle(alpha, beta), isotropic_matrix(1.0, nu), 1.0)
        assert edge_k[0, 0] == pytest.approx(k1, rel=1e-9, abs=1e-12)


def test_springs_are_scale_rotation_and_orientation_invariant():
    """Spring constants (force per length) do not change when a triangle is scaled, rotated or reversed."""
    rng = np.random.default_rng(2)
    rest = _random_triangles(rng, 20, 15.0)
    d = isotropic_matrix(7.0, 0.3)
    base = np.concatenate(msmtn_constants(rest, d, 0.1), axis=1)
    c, s = math.cos(0.7), math.sin(0.7)
    rot = np.array([[c, -s], [s, c]])
    np.testing.assert_allclose(np.concatenate(msmtn_constants(3.5 * rest @ rot.T, d, 0.1), axis=1), base, rtol=1e-9)
    reversed_ = rest[:, [1, 0, 2]]  # same triangle, ij swapped: edge ij stays, jk <-> ki, c2 <-> c3
    ek, sk = msmtn_constants(reversed_, d, 0.1)
    np.testing.assert_allclose(ek[:, [0, 2, 1]], base[:, :3], rtol=1e-9)
    np.testing.assert_allclose(sk[:, [0, 2, 1]], base[:, 3:], rtol=1e-9, atol=1e-12)


def test_spring_constants_of_a_mesh_match_per_triangle_solution():
    """``spring_constants`` on a 3D-placed mesh equals the 2D solution of each triangle."""
    mesh = Mesh.grid(2.0, 1.0, 3, 2, diagonal="alternate")
    mat = Material(50.0, 0.2, 0.01)
    edge_k, slave_k = spring_constants(mesh, mat)
    ref_e, ref_s = msmtn_constants(mesh.rest_coordinates(), mat.D, mat.thickness)
    np.testing.assert_allclose(edge_k, ref_e)
    # right-isosceles triangles at nu = 0.4 have two negative edge springs (ERRATA.md)
    e2, _ = spring_constants(Mesh.grid(1.0, 1.0, 1, 1), Material(1.0, 0.4, 1.0))
    assert np.all(np.sum(e2 < 0, axis=1) == 2)
    assert slave_k.shape == (mesh.n_triangles, 3)


def test_classical_springs_on_the_equilateral_triangle():
    """Lloyd's closed form sqrt(3)/4 E t at nu = 1/3; Van Gelder's E t |T| / |c|^2 on one triangle."""
    mesh = Mesh([[0, 0, 0], [2, 0, 0], [1, math.sqrt(3), 0]], [[0, 1, 2]])
    mat = Material(10.0, 1.0 / 3.0, 0.2)
    np.testing.assert_allclose(lloyd_constants(mesh, mat), math.sqrt(3) / 4 * 10.0 * 0.2, rtol=1e-12)
    area = math.sqrt(3)
    np.testing.assert_allclose(vangelder_constants(mesh, mat), 10.0 * 0.2 * area / 4.0, rtol=1e-12)


def test_conditioning_grows_as_the_minimum_angle_falls():
    """The identification's condition number grows monotonically as an isosceles sliver gets thinner.

    Base 1 and apex angle ``a`` (the minimum angle): apex height ``0.5 / tan(a / 2)``.
    """
    conds = identification_condition(
        np.concatenate([_triangle(0.5, 0.5 / math.tan(math.radians(a) / 2)) for a in (30, 10, 5, 2, 1)])
    )
    assert np.all(np.diff(conds) > 0)
    assert conds[0] < 1e3 and conds[-1] > 1e6  # roughly (min angle)^-3: a 30x thinner sliver, >1e3x worse
