"""Assertion helpers shared by the tests."""

import numpy as np


def assert_close(actual, expected, rtol, what=""):
    """Max-norm agreement relative to the largest entry of ``expected``: one helper for every comparison."""
    actual, expected = np.asarray(actual, float), np.asarray(expected, float)
    assert actual.shape == expected.shape, f"{what}: shape {actual.shape} != {expected.shape}"
    scale = max(float(np.abs(expected).max()), 1e-300)
    err = float(np.abs(actual - expected).max()) / scale
    assert err <= rtol, f"{what}: relative error {err:.3e} > {rtol:.1e}"


def dense_envelope(env, values):
    """The symmetric matrix held in an envelope's ``values``, in system numbering (rebuilt entry by entry)."""
    n = len(env.first)
    a = np.zeros((n, n))
    for r in range(n):
        for j, c in enumerate(range(env.first[r], r + 1)):
            a[r, c] = a[c, r] = values[env.rowptr[r] + j]
    return a[np.ix_(env.perm, env.perm)]
