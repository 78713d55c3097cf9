r"""Single-triangle study of MSMTN at finite strain: spring laws x slave condensations against StVK (issue 11).

One free triangle in its own plane, ``E = t = 1``, corners ``X (3, 2)`` moved homogeneously to ``x = F X``.
Every model keeps the MSMTN spring constants of :func:`msmtn_mj.elastic.identification.msmtn_constants`
(three edge springs ``k`` and one stiffness ``kc`` per slave on its three slave-corner springs), except C2,
which has its own identification. Everything here is self-contained numpy (it does not use ``SpringModel``)
and vectorised over a leading batch axis of ``N`` triangles.

The models (spring laws ``L1``-``L3``, condensations ``C1``-``C4``, the StVK reference) are
:mod:`msmtn_mj.elastic.strain_models`; their names are importable from here too.

This module is the protocol: the shapes, the load paths, the lateral search of the uniaxial path and
:func:`run_study`, which measures every model on them; ``msmtn-mj strain-study`` prints it (docs/strain_study.md).
"""

from __future__ import annotations

import numpy as np

from msmtn_mj.elastic.strain_models import (  # noqa: F401  (re-exported: the models' names, importable from here)
    CONDENSATIONS,
    LAWS,
    SLAVE_MAX_ITER,
    SLAVE_MAX_STEP,
    SLAVE_TOL,
    STRETCH_BASIS,
    Triangles,
    affine_constants,
    deformation_gradient,
    energy,
    exact_slaves,
    fd_hessian,
    green_voigt,
    make_triangles,
    slave_positions,
    spring_strain,
    stretch_hessian,
    stvk_energy,
)

PATHS = ("uniaxial", "equibiaxial", "compression", "shear", "combined")
#: Paths whose direction matters (the worst of several orientations is reported).
ORIENTED_PATHS = ("uniaxial", "shear", "combined")
SHAPES = ("equilateral", "right", "sliver20", "sliver5", "obtuse120", "obtuse170")
POISSON = (-0.5, 0.0, 0.3, 1.0 / 3.0, 0.45)
#: Stretch levels at which errors are reported (compression stops at 50 %).
LEVELS = (0.1, 0.5, 1.0)
COMPRESSION_MAX = 0.5
#: Lateral stretch of the uniaxial path: kept in this range, searched in a window of +- this around the last.
LATERAL_RANGE = (0.02, 3.0)
LATERAL_WINDOW = 0.25
#: A tangent is indefinite where its smallest eigenvalue is below -PSD_RTOL times its largest |eigenvalue|
#: (finite-difference noise of the 1e-4 step is about 1e-7 relative on the 170-degree triangle).
PSD_RTOL = 1e-5
#: Energies below -NEG_ATOL A E t count as negative (round-off of the largest springs stays far below).
NEG_ATOL = 1e-9
#: A C1 slave with a relative residual above this did not converge.
SLAVE_FAIL_TOL = 1e-8
_SAMPLES = (0.001, 0.005, 0.01, 0.02, 0.03, 0.05, 0.075, 0.1, 0.15, 0.2, 0.3, 0.4, 0.5, 0.6, 0.7, 0.8, 0.9, 1.0)


def shape_corners(name: str) -> np.ndarray:
    """``(3, 2)`` counter-clockwise corners of a named test shape (isosceles with the named apex angle)."""
    apex = {"equilateral": 60.0, "sliver20": 20.0, "sliver5": 5.0, "obtuse120": 120.0, "obtuse170": 170.0}
    if name == "right":
        return np.array([[0.0, 0.0], [1.0, 0.0], [0.0, 1.0]])
    if name not in apex:
        raise ValueError(f"shape must be one of {SHAPES}, got {name!r}")
    return np.array([[0.0, 0.0], [1.0, 0.0], [0.5, 0.5 / np.tan(np.radians(apex[name]) / 2.0)]])


def isotropic_D(nu: float) -> np.ndarray:
    """``(3, 3)`` plane-stress matrix of ``E = 1`` and Poisson ratio ``nu`` (written here, independent of Material)."""
    return np.array([[1.0, nu, 0.0], [nu, 1.0, 0.0], [0.0, 0.0, 0.5 * (1.0 - nu)]]) / (1.0 - nu * nu)


def path_gradient(path: str, s: np.ndarray, angle: np.ndarray, lateral: np.ndarray | None = None) -> np.ndarray:
    """``(P, 2, 2)`` deformation gradients of a path at stretches ``s (P,)``, the load direction at ``angle (P,)``.

    uniaxial ``diag(1 + s, lateral)``; equibiaxial ``(1 + s) I``; compression ``(1 - s) I``; shear
    ``[[1, s], [0, 1]]``; combined ``[[1 + s, s / 2], [0, 1 + s / 2]]``; each turned to ``Q F Q^T``.
    """
    s = np.asarray(s, dtype=np.float64)
    one, zero = np.ones_like(s), np.zeros_like(s)
    if path == "uniaxial":
        f = [[1 + s, zero], [zero, lateral]]
    elif path == "equibiaxial":
        f = [[1 + s, zero], [zero, 1 + s]]
    elif path == "compression":
        f = [[1 - s, zero], [zero, 1 - s]]
    elif path == "shear":
        f = [[one, s], [zero, one]]
    elif path == "combined":
        f = [[1 + s, 0.5 * s], [zero, 1 + 0.5 * s]]
    else:
        raise ValueError(f"path must be one of {PATHS}, got {path!r}")
    f = np.moveaxis(np.array(f), (0, 1), (-2, -1))
    c, sn = np.cos(angle), np.sin(angle)
    q = np.moveaxis(np.array([[c, -sn], [sn, c]]), (0, 1), (-2, -1))
    return q @ f @ np.swapaxes(q, -1, -2)


def _model_energy(model, tri, x, start=None):
    if model == "StVK":
        return stvk_energy(tri, x), np.zeros(len(x))
    law, cond = model.split("+")
    return energy(law, cond, tri, x, start)


def _deform(F, tri):
    return np.einsum("nij,naj->nai", F, tri.rest)


def _golden(fun, lo, hi, iterations=24):
    """Vectorised golden-section minimum of ``fun: (P,) -> (P,)`` on ``[lo, hi]`` ``(P,)``."""
    ratio = 0.5 * (np.sqrt(5.0) - 1.0)
    a, b = hi - ratio * (hi - lo), lo + ratio * (hi - lo)
    fa, fb = fun(a), fun(b)
    for _ in range(iterations):
        left = fa < fb  # the minimum is in [lo, b]: b becomes a
        lo, hi = np.where(left, lo, a), np.where(left, b, hi)
        a, b = np.where(left, hi - ratio * (hi - lo), b), np.where(left, a, lo + ratio * (hi - lo))
        f_new = fun(np.where(left, a, b))
        fa, fb = np.where(left, f_new, fb), np.where(left, fa, f_new)
    return 0.5 * (lo + hi)


def _lateral_path(model, tri, s, angle, n_samples):
    """Lateral stretch ``(P,)`` of the uniaxial path: the local energy minimum followed from 1 by continuation.

    Points are ordered ``(case, sample)`` with samples ascending. At each sample the minimum is bracketed on a
    window of :data:`LATERAL_WINDOW` around the previous one (the interior local minimum nearest to it), then
    refined by golden section. Returns ``(lateral (P,), lost (P,) bool)``: ``lost`` where the window held no
    interior minimum (the energy keeps falling: the lateral direction has lost stability).
    """
    idx = np.arange(len(s)).reshape(-1, n_samples)
    prev = np.ones(len(idx))
    lateral, lost = np.zeros(idx.shape), np.zeros(idx.shape, dtype=bool)
    offsets = np.linspace(-LATERAL_WINDOW, LATERAL_WINDOW, 11)
    for j in range(n_samples):
        sub, sj, aj = tri.take(idx[:, j]), s[idx[:, j]], angle[idx[:, j]]

        def at(lv, sub=sub, sj=sj, aj=aj):
            return _model_energy(model, sub, _deform(path_gradient("uniaxial", sj, aj, lv), sub))[0]

        grid = np.clip(prev[:, None] + offsets, *LATERAL_RANGE)  # (G, 11)
        rep = np.repeat(np.arange(len(idx)), len(offsets))
        big = tri.take(idx[rep, j])
        F = path_gradient("uniaxial", s[idx[rep, j]], angle[idx[rep, j]], grid.ravel())
        w = _model_energy(model, big, _deform(F, big))[0].reshape(grid.shape)
        w = np.where(np.isfinite(w), w, np.inf)
        interior = np.zeros_like(w, dtype=bool)
        interior[:, 1:-1] = (w[:, 1:-1] <= w[:, :-2]) & (w[:, 1:-1] <= w[:, 2:])
        centre = len(offsets) // 2
        dist = np.where(interior, np.abs(np.arange(len(offsets)) - centre), len(offsets))
        best = np.where(interior.any(axis=1), np.argmin(dist, axis=1), np.argmin(w, axis=1))
        lost[:, j] = ~interior.any(axis=1)
        rows = np.arange(len(idx))
        lo = grid[rows, np.maximum(best - 1, 0)]
        hi = grid[rows, np.minimum(best + 1, len(offsets) - 1)]
        prev = lateral[:, j] = _golden(at, lo, hi)
    return lateral.ravel(), lost.ravel()


def _evaluate(model, path, tri, s, angle, n_samples):
    """Energy, tangent ratio ``lambda_min / max|lambda|``, slave residual and lateral loss, each ``(P,)``."""
    lateral, lost = _lateral_path(model, tri, s, angle, n_samples) if path == "uniaxial" else (None, None)
    F = path_gradient(path, s, angle, lateral)
    x = _deform(F, tri)
    w, residual = _model_energy(model, tri, x)
    start_bary = None
    if model.endswith("C1"):  # warm-start the stencil's slaves from the base solution, in barycentric terms
        y = slave_positions("C1", model[:2], tri, x)[0]
        dX = np.stack([x[:, 1] - x[:, 0], x[:, 2] - x[:, 0]], axis=-1)
        st = np.einsum("nij,nsj->nsi", np.linalg.inv(dX), y - x[:, None, 0])
        start_bary = np.concatenate([1.0 - st.sum(axis=-1, keepdims=True), st], axis=-1)
    stencil_residual = np.zeros(len(s))

    def fn(index, sub, xs):
        start = None if start_bary is None else np.einsum("nsa,nad->nsd", start_bary[index], xs)
        energy_value, res = _model_energy(model, sub, xs, start)
        np.maximum.at(stencil_residual, index, res)  # C1 slaves of the Hessian's stencil count as well
        return energy_value

    eig = np.linalg.eigvalsh(stretch_hessian(fn, tri, F))
    ratio = eig[:, 0] / np.maximum(np.abs(eig).max(axis=1), 1e-300)
    residual = np.maximum(residual, stencil_residual)
    return w, ratio, residual, np.zeros(len(s), dtype=bool) if lost is None else lost


def run_study(*, full: bool = False, laws=LAWS, condensations=CONDENSATIONS, shapes=SHAPES, poisson=POISSON) -> dict:
    """Run the single-triangle protocol for every law x condensation against StVK.

    Args:
        full: 12 orientations of the oriented paths instead of 4 (about three times longer).
        laws: the laws to run (subset of :data:`LAWS`).
        condensations: subset of :data:`CONDENSATIONS`.
        shapes: subset of :data:`SHAPES`.
        poisson: Poisson ratios.

    Returns:
        ``{"models": [record per model and path], "shapes": [record per model and shape, worst over paths],
        "paths": [StVK's own first loss per path], "affine_misfit": {nu: worst C2 misfit}, "settings": {...}}``;
        errors are relative energy errors against StVK, the worst
        (by magnitude) over shapes, nu and orientations, with the case that gave it.
    """
    for name, given, allowed in (("laws", laws, LAWS), ("condensations", condensations, CONDENSATIONS)):
        if not given or any(v not in allowed for v in given):
            raise ValueError(f"{name} must be a non-empty subset of {allowed}, got {given!r}")
    if not shapes or any(v not in SHAPES for v in shapes):
        raise ValueError(f"shapes must be a non-empty subset of {SHAPES}, got {shapes!r}")
    if not poisson or not all(-1.0 < float(v) < 0.5 for v in poisson):
        raise ValueError(f"poisson must be a non-empty list of ratios in (-1, 0.5), got {poisson!r}")
    cells = [(sh, float(nu)) for sh in shapes for nu in poisson]
    tri0 = make_triangles(
        np.array([shape_corners(sh) for sh, _ in cells]), np.array([isotropic_D(nu) for _, nu in cells])
    )
    n_angle = 12 if full else 4
    models = [f"{law}+{cond}" for law in laws for cond in condensations]
    records, path_records = [], []
    per_shape = {(m, sh): {"model": m, "shape": sh, "err@0.1": 0.0, "err@0.5": 0.0, "negative": False,
                           "first_indefinite": None} for m in models for sh in shapes}  # fmt: skip
    for path in PATHS:
        samples = np.array([v for v in _SAMPLES if path != "compression" or v <= COMPRESSION_MAX])
        angles = np.arange(n_angle) * np.pi / n_angle if path in ORIENTED_PATHS else np.zeros(1)
        cell, ang, s = (a.ravel() for a in np.meshgrid(np.arange(len(cells)), angles, samples, indexing="ij"))
        tri = tri0.take(cell)
        w_ref, ratio_ref, _, lost_ref = _evaluate("StVK", path, tri, s, ang, len(samples))
        ref_ok = ratio_ref >= -PSD_RTOL
        label = [f"{cells[c][0]} nu={cells[c][1]:.3g} {np.degrees(a):.0f}deg" for c, a in zip(cell, ang)]
        lost = np.nonzero(~ref_ok)[0]
        path_records.append(
            {
                "path": path,
                "stvk_first_indefinite": float(s[lost].min()) if len(lost) else None,
                "stvk_lateral_lost": int(np.sum(lost_ref)),
            }
        )
        for model in models:
            w, ratio, residual, lost = _evaluate(model, path, tri, s, ang, len(samples))
            rel = (w - w_ref) / np.abs(w_ref)
            rec = {"model": model, "law": model[:2], "condensation": model[3:], "path": path}
            for level in LEVELS:
                at = np.nonzero(np.isclose(s, level))[0]
                if len(at):
                    worst = at[np.argmax(np.where(np.isfinite(rel[at]), np.abs(rel[at]), np.inf))]
                    rec[f"err@{level:g}"], rec[f"case@{level:g}"] = float(rel[worst]), label[worst]
            lowest = int(np.nanargmin(w / tri.area))
            rec["min_energy"] = float(w[lowest] / tri.area[lowest])
            rec["negative"] = bool(rec["min_energy"] < -NEG_ATOL or not np.all(np.isfinite(w)))
            rec["negative_case"] = f"{label[lowest]} s={s[lowest]:g}" if rec["negative"] else None
            bad = np.nonzero((ratio < -PSD_RTOL) & ref_ok)[0]
            first = bad[np.argmin(s[bad])] if len(bad) else None
            rec["first_indefinite"] = None if first is None else float(s[first])
            rec["indefinite_case"] = None if first is None else label[first]
            rec["slave_unconverged"] = int(np.sum(residual > SLAVE_FAIL_TOL))
            rec["lateral_lost"] = int(np.sum(lost & ~lost_ref))  # lost where StVK keeps its lateral minimum
            records.append(rec)
            shape_of = np.array([cells[c][0] for c in cell])
            for sh in shapes:
                row, mine = per_shape[(model, sh)], shape_of == sh
                for level in (0.1, 0.5):
                    at = mine & np.isclose(s, level)
                    row[f"err@{level:g}"] = max(row[f"err@{level:g}"], float(np.nanmax(np.abs(rel[at]))))
                row["negative"] |= bool(np.any(w[mine] / tri.area[mine] < -NEG_ATOL))
                hits = s[mine & (ratio < -PSD_RTOL) & ref_ok]
                if len(hits) and (row["first_indefinite"] is None or hits.min() < row["first_indefinite"]):
                    row["first_indefinite"] = float(hits.min())
    misfit = {
        f"{nu:.4g}": float(tri0.affine_misfit[[i for i, c in enumerate(cells) if c[1] == nu]].max()) for nu in poisson
    }
    return {
        "models": records,
        "shapes": list(per_shape.values()),
        "paths": path_records,
        "affine_misfit": misfit,
        "settings": {"full": full, "orientations": n_angle, "shapes": list(shapes), "poisson": list(poisson),
                     "samples": list(_SAMPLES), "compression_max": COMPRESSION_MAX, "psd_rtol": PSD_RTOL},
    }  # fmt: skip
