"""Neighbour consistency of tracked targets: local affine fits of their displacements.

The tracker (:mod:`stereotriax.tracking`) checks each target's displacement against the
local affine motion of its nearest neighbours (:func:`mistracks`), searches the
mis-tracks and failed matches again from that motion (:func:`search_again`), and
starts the shape of the dots and the seeds of a reseeded chunk from the same fit.
"""

from __future__ import annotations

import logging

import numpy as np

from stereotriax.vocabulary import STATUS

log = logging.getLogger("stereotriax.tracking")
_T = STATUS["tracking"]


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


#: A target whose last position is no fresh measurement is its own dot again when it
#: lies within this fraction of the distance to its nearest neighbour (frame 0) of
#: where the fresh neighbours' motion since frame 0 puts it (:func:`check_motion`).
REACQUIRE = 0.1


def check_motion(last, pos, good, nbr, cfg):
    """The neighbour check of one frame.

    ``last`` is ``(measured (n,), pos0 (n, 2), prev (n, 2), gap (n,))``: whether each
    target's last position is a measurement (not the neighbours' estimate), its
    positions in frame 0 and in its last frame, and the frames since; ``pos (n, 2)``
    the positions matched now (NaN where not), ``good (n,)`` which; ``nbr (n, k)``
    the neighbours; ``cfg`` the tracker (``mistrack_tol``). Returns ``(outlier,
    predicted displacement since prev (n, 2), valid, tol (pixel), late)``, all
    ``(n,)`` but the displacement.

    A target is fresh when its last position was measured at the most recent frame
    any target was: its displacement covers the same interval as the others' and
    starts from a measurement. Only fresh targets make the neighbours' fits, and a
    fresh target is held to ``mistrack_tol`` against its neighbours' motion over that
    step (:func:`mistracks`; a correct match departs by the step's second-order motion
    across the neighbourhood, hundredths of a pixel). Any other target is ``late``:
    ``predicted`` last (its last position the neighbours' estimate, half a pixel off
    where their fit extrapolated) or lost for frames (its displacement spanning other,
    maybe unequal, steps), so that against the last step it would stay an outlier for
    ever. It is judged instead by where the fresh neighbours' displacement since frame
    0 puts it, within ``REACQUIRE`` times its distance to its nearest neighbour (more
    than that displacement's own second-order part, 0.5 px at the grid's edge at 15 %
    axial strain at 1/4 scale, far less than the distance to another dot); where no
    fresh neighbour can say (``valid`` False), the caller does not take it.
    """
    measured, pos0, prev, gap = last
    fresh = measured & (gap == (gap[measured].min() if measured.any() else 1))
    spacing = np.linalg.norm(pos0[nbr[:, 0]] - pos0, axis=1)
    tol = np.where(fresh, cfg.mistrack_tol, np.maximum(cfg.mistrack_tol, REACQUIRE * spacing))
    basis = good & fresh
    g = gap[:, None]
    out, rpred, valid = mistracks(prev, (pos - prev) / g, good, nbr, tol / gap, basis)
    dpred = rpred * g
    late = ~fresh
    if late.any():
        total, tvalid = neighbour_prediction(pos0, pos - pos0, basis, nbr)
        dpred[late] = (pos0 + total - prev)[late]
        valid[late] = tvalid[late]
        with np.errstate(invalid="ignore"):
            away = np.linalg.norm(pos - pos0 - total, axis=1) > tol
        out[late] = (good & tvalid & away)[late]
    return out, dpred, valid, tol, late


def mistracks(pos, disp, good, nbr, tol, basis=None):
    """Targets whose displacement departs from their neighbours' by more than ``tol``.

    Returns ``(outlier (n,), predicted displacement (n, 2), valid (n,))``; ``tol`` a
    scalar or ``(n,)``, the neighbours' motion taken from the ``basis`` targets (default
    ``good``; :func:`check_motion`). First a robust screen against the median of the
    neighbours' displacements (a threshold of ``tol`` + 3 MAD, so a strain gradient
    across the neighbourhood is not an outlier) removes gross mis-tracks without
    condemning their innocent neighbours; then a local affine fit without them gives
    the prediction and the final test.
    """
    basis = good if basis is None else basis & good
    dn = disp[nbr]
    gn = basis[nbr]
    med = masked_median(dn, gn)
    mad = masked_median(np.abs(dn - med[:, None, :]), gn)
    with np.errstate(invalid="ignore"):
        gross = good & (
            np.linalg.norm(disp - med, axis=1) > tol + 3 * 1.4826 * np.linalg.norm(mad, axis=1)
        )
    pred, valid = neighbour_prediction(pos, disp, basis & ~gross, nbr)
    res = np.linalg.norm(disp - pred, axis=1)
    with np.errstate(invalid="ignore"):
        out = good & (gross | (valid & (res > tol)))
    return out, pred, valid


def search_again(measure, img, t, last, retry, pred, check, out):
    """Search the flagged targets ``retry`` again, writing into ``out``.

    ``measure`` is the tracker's ``_measure`` (PTV estimate + correlation), ``last (n,
    2)`` the positions of the last frame, ``pred`` the tracker's own predictions,
    ``check`` the neighbour check's ``(predicted displacement, valid, tol, late)``
    (:func:`check_motion`) and ``out`` the frame's ``(pos, zncc, aff, status)``,
    changed in place. Where the neighbours predict a position, the best
    start there is, the target is correlated from it first, with the PTV estimate only
    on demand (a PTV estimate first could lead back to the blob that misled the first
    pass). A match consistent with the neighbours is ``corrected`` (without a
    neighbours' prediction, one of a fresh target is); else the target is
    ``predicted`` at the neighbours' position, or ``lost`` without one.

    At DEBUG level each frame's re-searched targets are logged with the record
    ``research`` (logging's ``extra``): ``target``, the first match ``match_u``,
    ``match_v`` (NaN where it was rejected) and its ``zncc``, the neighbours'
    prediction ``pred_u``, ``pred_v``, the ``departure`` of the match from it (pixel,
    against the ``tolerance``), the second match ``rematch_u``, ``rematch_v`` and its
    ``rezncc``, and the final ``status`` (``STATUS["tracking"]``).
    """
    pos, zncc, aff, status = out
    dpred, valid, tol, late = check
    first = pos[retry].copy(), zncc[retry].copy()
    guess = np.where(valid[retry, None], last[retry] + dpred[retry], pred[retry])
    p2, z2, ok2, _, a2, _, _ = measure(img, guess, retry, ptv=~valid[retry])
    dev = np.linalg.norm(p2 - last[retry] - dpred[retry], axis=1)
    good2 = ok2 & np.where(valid[retry], dev <= tol[retry], ~late[retry])
    fixed = retry[good2]
    pos[fixed], zncc[fixed], aff[fixed] = p2[good2], z2[good2], a2[good2]
    status[fixed] = _T.corrected
    failed = retry[~good2]
    predicted = failed[valid[failed]]
    status[predicted] = _T.predicted
    pos[predicted] = last[predicted] + dpred[predicted]
    lost = failed[~valid[failed]]
    status[lost] = _T.lost
    pos[lost] = np.nan
    zncc[failed] = np.nan
    if fixed.size or failed.size:
        log.info("frame %d: %d targets re-searched, %d corrected", t, retry.size, fixed.size)
    if log.isEnabledFor(logging.DEBUG):
        at = np.where(valid[retry, None], guess, np.nan)
        rec = {
            "target": retry,
            "match_u": first[0][:, 1],
            "match_v": first[0][:, 0],
            "zncc": first[1],
            "pred_u": at[:, 1],
            "pred_v": at[:, 0],
            "departure": np.linalg.norm(first[0] - at, axis=1),
            "tolerance": tol[retry],
            "rematch_u": p2[:, 1],
            "rematch_v": p2[:, 0],
            "rezncc": z2,
            "status": status[retry],
        }
        log.debug("frame %d: targets %s re-searched", t, retry.tolist(), extra={"research": rec})
