"""Neighbour consistency of tracked targets: local affine fits of their displacements.

The tracker (:mod:`stereotriax.tracking`) checks each target's displacement against the
local affine motion of its nearest neighbours (mis-tracks are searched again), and
starts the shape of the dots and the seeds of a reseeded chunk from the same fit.
"""

from __future__ import annotations

import numpy as np


def neighbour_prediction(pos, disp, good, nbr):
    """Local affine fit of the neighbours' displacements, evaluated at each target.

    ``pos (n, 2), disp (n, 2), good (n,), nbr (n, k) -> prediction (n, 2), valid (n,)``.
    Weighted least squares of ``d = a + B (x_j - x_i)`` over the good neighbours, with
    a tiny ridge on ``B`` so that collinear neighbours (a single row of dots) still
    give the intercept.
    """
    coef, valid = neighbour_affine(pos, disp, good, nbr)
    pred = coef[:, 0, :]
    pred[~valid] = np.nan
    return pred, valid


def neighbour_affine(pos, disp, good, nbr):
    """Coefficients ``(n, 3, 2)`` of ``d = a + B (x_j - x_i)`` (rows a, B) and valid."""
    dx = pos[nbr] - pos[:, None, :]  # (n, k, 2)
    w = good[nbr].astype(np.float64)
    dj = np.where(good[nbr][..., None], disp[nbr], 0.0)
    x = np.concatenate([np.ones((*dx.shape[:2], 1)), dx], axis=2)  # (n, k, 3)
    a = np.einsum("nk,nki,nkj->nij", w, x, x)
    scale = np.einsum("nk,nki->n", w, dx**2) + 1.0
    a[:, 1, 1] += 1e-6 * scale
    a[:, 2, 2] += 1e-6 * scale
    b = np.einsum("nk,nki,nkj->nij", w, x, dj)
    valid = w.sum(axis=1) >= 3
    a[~valid] = np.eye(3)
    return np.linalg.solve(a, b), valid


def masked_median(x, mask):
    """Median over axis 1 of ``x (n, k, c)`` where ``mask (n, k)``; NaN where none."""
    xs = np.sort(np.where(mask[..., None], x, np.inf), axis=1)
    cnt = mask.sum(axis=1)
    lo = np.clip((cnt - 1) // 2, 0, None)
    hi = np.clip(cnt // 2, 0, x.shape[1] - 1)
    take = np.take_along_axis
    med = 0.5 * (take(xs, lo[:, None, None], 1)[:, 0] + take(xs, hi[:, None, None], 1)[:, 0])
    med[cnt == 0] = np.nan
    return med


def mistracks(pos, disp, good, nbr, tol):
    """Targets whose displacement departs from their neighbours' by more than ``tol``.

    Returns ``(outlier (n,), predicted displacement (n, 2), valid (n,))``. First a
    robust screen against the median of the neighbours' displacements (a threshold of
    ``tol`` + 3 MAD, so a strain gradient across the neighbourhood is not an outlier)
    removes gross mis-tracks without condemning their innocent neighbours; then a
    local affine fit without them gives the prediction and the final test.
    """
    dn = disp[nbr]
    gn = good[nbr]
    med = masked_median(dn, gn)
    mad = masked_median(np.abs(dn - med[:, None, :]), gn)
    with np.errstate(invalid="ignore"):
        gross = good & (
            np.linalg.norm(disp - med, axis=1) > tol + 3 * 1.4826 * np.linalg.norm(mad, axis=1)
        )
    pred, valid = neighbour_prediction(pos, disp, good & ~gross, nbr)
    res = np.linalg.norm(disp - pred, axis=1)
    with np.errstate(invalid="ignore"):
        out = good & (gross | (valid & (res > tol)))
    return out, pred, valid
