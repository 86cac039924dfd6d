"""Numbering: region growing on the lattice from the reference basis (step 4).

Step 4 of :mod:`stereotriax.targets`, whose docstring describes the method.
"""

from __future__ import annotations

import logging
import math

import numpy as np
from scipy.spatial import cKDTree

from stereotriax.errors import DetectionError

log = logging.getLogger("stereotriax.targets")

_NO_LABEL = np.iinfo(np.int64).min
#: leave-one-out lattice residual (lattice units) above which a label is rejected
_FINAL_TOL = 0.12


def _lattice_xy(rows, cols, staggered: bool) -> np.ndarray:
    """Lattice coordinates (x = col [+ 0.5 on odd rows], y = row), (n, 2)."""
    x = cols.astype(np.float64)
    if staggered:
        x = x + 0.5 * (rows % 2)
    return np.stack([x, rows.astype(np.float64)], axis=-1)


def _nearest_site(q: np.ndarray, staggered: bool):
    """Nearest lattice site to fractional lattice coordinates (m, 2)."""
    r = np.rint(q[:, 1]).astype(np.int64)
    shift = 0.5 * (r % 2) if staggered else 0.0
    c = np.rint(q[:, 0] - shift).astype(np.int64)
    site = _lattice_xy(r, c, staggered)
    return r, c, np.linalg.norm(q - site, axis=1)


def _local_fit(P_lab, Q_lab, P_query, idx, dist, scale, *, sites=None, ridge=1e-2, newton=6):
    """Local weighted quadratic fits (lattice -> pixel) of neighbour sets, inverted.

    Parameters
    ----------
    P_lab, Q_lab : (L, 2)
        Pixel positions and lattice coordinates of the labelled points.
    P_query : (m, 2)
        Pixels whose fractional lattice coordinates are wanted.
    idx, dist : (m, k)
        Neighbour indices into the labelled set (``L`` for none) and distances.
    scale : (m,)
        Distance scale of the weights (local lattice step, pixels).

    sites : (m, 2), optional
        Lattice coordinates at which to also evaluate the fitted pixel position.

    Returns
    -------
    (m, 2)
        Fractional lattice coordinates; NaN where the neighbours are degenerate.
        With ``sites``, a second (m, 2) array: the fitted pixels at those sites.

    Notes
    -----
    ``p = a + M dq + N z(dq)``, ``dq = q - q_ref`` (the nearest neighbour's site),
    ``z = (dqx^2, dqx dqy, dqy^2)``; weights ``1 / (1 + (d/scale)^2)``. A ridge on
    ``N`` makes the fit fall back to affine where the neighbours do not span three
    sites along an axis, so extrapolating one step past the frontier follows the
    foreshortening of a curved surface. Inverted by Newton's method from the affine
    solution.
    """
    m, _k = idx.shape
    valid = idx < P_lab.shape[0]
    safe = np.where(valid, idx, 0)
    qref = Q_lab[safe[:, 0]]  # (m, 2)
    dq = Q_lab[safe] - qref[:, None, :]  # (m, k, 2)
    P = P_lab[safe]
    w = np.where(valid, 1.0 / (1.0 + (np.where(valid, dist, 0) / scale[:, None]) ** 2), 0.0)
    x, y = dq[..., 0], dq[..., 1]
    X = np.stack([np.ones_like(x), x, y, x * x, x * y, y * y], axis=2)  # (m, k, 6)
    XtW = X.transpose(0, 2, 1) * w[:, None, :]
    A = XtW @ X  # (m, 6, 6)
    B = XtW @ P  # (m, 6, 2)
    wsum = w.sum(axis=1)
    reg = np.zeros((6, 6))
    reg[3:, 3:] = np.eye(3)
    A = A + ridge * wsum[:, None, None] * reg
    # the affine part must be determined: three non-collinear sites
    A3 = A[:, :3, :3]
    good = (valid.sum(axis=1) >= 3) & (np.abs(np.linalg.det(A3)) > 1e-6 * wsum**3)
    out = np.full((m, 2), np.nan)
    fwd = np.full((m, 2), np.nan)
    if not good.any():
        return out if sites is None else (out, fwd)
    coef = np.linalg.solve(A[good], B[good])  # (g, 6, 2)
    if sites is not None:
        ds_ = sites[good] - qref[good]
        zs = np.stack([ds_[:, 0] ** 2, ds_[:, 0] * ds_[:, 1], ds_[:, 1] ** 2], axis=1)
        Xs = np.concatenate([np.ones((ds_.shape[0], 1)), ds_, zs], axis=1)  # (g, 6)
        fwd[good] = np.einsum("gi,gij->gj", Xs, coef)
    a0 = coef[:, 0, :]
    M = coef[:, 1:3, :].transpose(0, 2, 1)  # (g, 2, 2)
    N = coef[:, 3:, :].transpose(0, 2, 1)  # (g, 2, 3)
    ok = np.abs(np.linalg.det(M)) > 1e-9
    rhs = P_query[good] - a0
    q = np.zeros((good.sum(), 2))
    q[ok] = np.linalg.solve(M[ok], rhs[ok][..., None])[..., 0]
    for _ in range(newton):
        qx, qy = q[:, 0], q[:, 1]
        z = np.stack([qx * qx, qx * qy, qy * qy], axis=1)
        F = (M @ q[..., None])[..., 0] + (N @ z[..., None])[..., 0] - rhs
        dz = np.zeros((q.shape[0], 3, 2))
        dz[:, 0, 0] = 2 * qx
        dz[:, 1, 0] = qy
        dz[:, 1, 1] = qx
        dz[:, 2, 1] = 2 * qy
        J = M + N @ dz
        okj = ok & (np.abs(np.linalg.det(J)) > 1e-9)
        q[okj] -= np.linalg.solve(J[okj], F[okj][..., None])[..., 0]
    q[~ok] = np.nan
    out[good] = q + qref[good]
    return out if sites is None else (out, fwd)


def _gap_is_empty(Pl, Ql, P, free, cand, q, idx, dist, step_l, staggered):
    """For jump candidates: no free blob sits on a site between them and the labels."""
    ok = np.isfinite(q).all(axis=1)
    out = ok.copy()
    if not ok.any():
        return out
    r, c, _ = _nearest_site(np.where(ok[:, None], q, 0.0), staggered)
    s1 = _lattice_xy(r, c, staggered)
    s0 = Ql[idx[:, 0]]
    delta = s1 - s0
    n = np.maximum(np.rint(np.abs(delta).max(axis=1) * (2 if staggered else 1)), 1)
    free_tree = cKDTree(P[free]) if free.any() else None
    if free_tree is None:
        return out
    nmax = int(n[ok].max())
    for kstep in range(1, nmax):
        frac = kstep / n
        mid = s0 + frac[:, None] * delta
        r2, c2, e2 = _nearest_site(mid, staggered)
        site = _lattice_xy(r2, c2, staggered)
        active = ok & (kstep < n) & (e2 < 0.26)
        if not active.any():
            continue
        _, pix = _local_fit(Pl, Ql, P[cand], idx, dist, step_l[idx[:, 0]], sites=site)
        dd, _ = free_tree.query(np.where(np.isfinite(pix), pix, 1e12), k=1)
        blocked = active & (dd < 0.35 * step_l[idx[:, 0]])
        out &= ~blocked
    return out


def _grow(
    P: np.ndarray,
    seeds: dict[int, tuple[int, int]],
    *,
    staggered: bool,
    tolerance: float,
    max_gap: int,
    area: np.ndarray | None = None,
    area_jump: float = 2.0,
    excluded: np.ndarray | None = None,
    k: int = 12,
    max_iter: int = 10000,
):
    """Region-growing lattice labelling. Returns rows, cols (int64, _NO_LABEL), residual.

    ``seeds`` maps point indices (into ``P`` (n, 2)) to (row, col). A candidate is
    accepted when its fractional lattice coordinates are within ``tolerance`` of a
    free site next to a labelled one (or, one at a time, up to ``max_gap`` empty
    sites further: a jump) and, given ``area`` (n,), its
    area is within a factor ``area_jump`` of its labelled neighbours' median (dot
    size changes slowly over the surface; spurious blobs rarely match it). See the
    module docstring.
    """
    n = P.shape[0]
    rows = np.full(n, _NO_LABEL, dtype=np.int64)
    cols = np.full(n, _NO_LABEL, dtype=np.int64)
    resid = np.full(n, np.inf)
    for i, (r, c) in seeds.items():
        rows[i], cols[i], resid[i] = r, c, 0.0
    fixed = np.zeros(n, dtype=bool)
    fixed[list(seeds)] = True
    site_owner: dict[tuple[int, int], int] = {(r, c): i for i, (r, c) in seeds.items()}
    reach_steps = 1.6
    for _ in range(max_iter):
        lab = np.flatnonzero(rows != _NO_LABEL)
        free = rows == _NO_LABEL
        if excluded is not None:
            free &= ~excluded
        unl = np.flatnonzero(free)
        if unl.size == 0:
            break
        Ql = _lattice_xy(rows[lab], cols[lab], staggered)
        Pl = P[lab]
        tree = cKDTree(Pl)
        # local step: distance from each labelled point to its nearest labelled neighbour
        # and the reach scale: distance to its 3rd nearest (a step in both lattice
        # directions, also where foreshortening squeezes one of them)
        if lab.size >= 2:
            kq = min(4, lab.size)
            dd, _ = tree.query(Pl, k=kq)
            step_l = dd[:, 1]
            reach_l = dd[:, kq - 1]
        else:
            step_l = reach_l = np.full(1, np.inf)
        d1, i1 = tree.query(P[unl], k=1)
        ratio = d1 / reach_l[i1]
        cand = unl[ratio <= reach_steps]
        if cand.size == 0:
            if reach_steps < max_gap + 1.6 and np.isfinite(ratio).any():
                reach_steps = max_gap + 1.6
                continue
            break
        kk = min(k, lab.size)
        dist, idx = tree.query(P[cand], k=kk)
        if kk == 1:
            dist, idx = dist[:, None], idx[:, None]
        q = _local_fit(Pl, Ql, P[cand], idx, dist, step_l[idx[:, 0]])
        fin = np.isfinite(q).all(axis=1)
        if area is not None:
            nb = np.where(idx[:, : min(3, kk)] < lab.size, idx[:, : min(3, kk)], 0)
            ref_area = np.median(area[lab][nb], axis=1)
            fin &= np.abs(np.log(area[cand] / ref_area)) <= math.log(area_jump)
        jumping = reach_steps > 1.6
        if jumping and fin.any():
            # a jump may only cross empty sites: a blob on an intermediate site is a
            # dot that failed to fit, and jumping over it would miscount
            fin &= _gap_is_empty(Pl, Ql, P, free, cand, q, idx, dist, step_l, staggered)
        accepted = 0
        if fin.any():
            # normal growth: the site must neighbour a labelled site (lattice distance
            # <= 1.5); a jump may reach max_gap sites further
            near = _site_reach(q, fin, idx, Ql, staggered)
            fin &= near <= (max_gap + 1.5 if jumping else 1.5)
        if fin.any():
            state = (rows, cols, resid, fixed, site_owner)
            accepted = _assign(cand[fin], q[fin], state, staggered, tolerance, jumping)
        if accepted:
            reach_steps = 1.6
        elif reach_steps < max_gap + 1.6:
            reach_steps = max_gap + 1.6
        else:
            break
    return rows, cols, resid


def _site_reach(q, fin, idx, Ql, staggered):
    """Lattice distance from each candidate's nearest site to its labelled neighbours, (m,).

    ``q`` (m, 2) fractional lattice coordinates of the candidates, ``fin`` (m,) the
    usable ones, ``idx`` (m, k) their neighbours among the ``Ql`` (l, 2) labelled sites
    (``l`` marks a missing neighbour).
    """
    r_all, c_all, _ = _nearest_site(np.where(fin[:, None], q, 0.0), staggered)
    s1 = _lattice_xy(r_all, c_all, staggered)
    valid_nb = idx < Ql.shape[0]
    sl = Ql[np.where(valid_nb, idx, 0)]
    lat = np.where(valid_nb, np.linalg.norm(sl - s1[:, None, :], axis=2), np.inf)
    return lat.min(axis=1)


def _assign(cf, q, state, staggered, tolerance, jumping) -> int:
    """Label candidates ``cf`` (m,) at their nearest sites of ``q`` (m, 2), best first.

    ``state`` is ``(rows, cols, resid, fixed, site_owner)`` of :func:`_grow`, updated in
    place: a site already owned changes hands when the owner is not a seed and fits at
    least twice worse. While ``jumping``, only one candidate is accepted (gap crossing:
    one lattice-consistent jump at a time). Returns the number accepted.
    """
    rows, cols, resid, fixed, site_owner = state
    r, c, e = _nearest_site(q, staggered)
    accepted = 0
    for j in np.argsort(e):
        if e[j] > tolerance:
            break
        site = (int(r[j]), int(c[j]))
        i = int(cf[j])
        owner = site_owner.get(site)
        if owner is not None:
            if fixed[owner] or resid[owner] <= e[j] * 2:
                continue
            rows[owner] = cols[owner] = _NO_LABEL
            resid[owner] = np.inf
        rows[i], cols[i], resid[i] = site[0], site[1], e[j]
        site_owner[site] = i
        accepted += 1
        if jumping:
            break
    return accepted


def _loo_residual(P, rows, cols, staggered, k=12):
    """Leave-one-out residual of every labelled point, (n,) (inf unlabelled).

    Each labelled point's own site is mapped to pixels by the local fit of its ``k``
    nearest labelled neighbours (itself excluded); the residual is the pixel
    distance to the blob divided by the local lattice step (the smaller of its own
    and its neighbours' nearest-neighbour distances; isotropic, so a blob pulled
    off its site along the longer lattice step counts
    as much as along the shorter one).
    """
    n = P.shape[0]
    out = np.full(n, np.inf)
    lab = np.flatnonzero(rows != _NO_LABEL)
    if lab.size < 4:
        return out
    Ql = _lattice_xy(rows[lab], cols[lab], staggered)
    tree = cKDTree(P[lab])
    kk = min(k + 1, lab.size)
    dist, idx = tree.query(P[lab], k=kk)
    dist, idx = dist[:, 1:], idx[:, 1:]
    _, pred = _local_fit(P[lab], Ql, P[lab], idx, dist, dist[:, 0], sites=Ql)
    own = dist[:, 0]
    scale = np.minimum(own, np.median(own[idx[:, : min(4, idx.shape[1])]], axis=1))
    out[lab] = np.linalg.norm(pred - P[lab], axis=1) / scale
    out[lab[~np.isfinite(out[lab])]] = np.inf
    return out


def _seed_from_basis(P, i0, A, B, staggered, tolerance):
    """Origin and its first ring of neighbours labelled with the basis (A, B)."""
    M = np.stack([A, B], axis=1)  # p - p0 = M q
    q = np.linalg.solve(M, (P - P[i0]).T).T
    r, c, e = _nearest_site(q, staggered)
    near = (np.abs(q[:, 0]) <= 1.6) & (np.abs(q[:, 1]) <= 1.6) & (e <= tolerance)
    seeds = {int(i0): (0, 0)}
    taken = {(0, 0)}
    for i in np.flatnonzero(near)[np.argsort(e[near])]:
        s = (int(r[i]), int(c[i]))
        if s in taken:
            continue
        seeds[int(i)] = s
        taken.add(s)
    return seeds


def _basis_at(P, i0, hint_a, hint_b, staggered):
    """Lattice vectors (A: next column, B: next row) at point i0 from its neighbours.

    ``hint_a``/``hint_b`` are unit directions in the image (u, v) the vectors should
    roughly follow. A neighbour vector ``w`` counts only if the lattice confirms it
    (a blob at ``p0 - w`` or ``p0 + 2 w``), so a spurious blob next to the origin
    cannot become a lattice vector. For a staggered grid B is the mean of the two
    next-row neighbours (at ``+-A/2 + B``).
    """
    tree = cKDTree(P)
    k = min(17, P.shape[0])
    d, idx = tree.query(P[i0], k=k)
    d, idx = d[1:], idx[1:]
    if d.size < 2:
        raise DetectionError("too few dots around the reference intersection to number the grid")
    vec = P[idx] - P[i0]
    norm = np.linalg.norm(vec, axis=1)
    dirs = vec / norm[:, None]

    def confirmed(w):
        dd, _ = tree.query(np.stack([P[i0] - w, P[i0] + 2 * w]), k=1)
        return bool((dd <= 0.2 * np.linalg.norm(w)).any())

    conf = np.array([confirmed(w) for w in vec])
    if not conf.any():
        raise DetectionError(
            "no regular lattice around the reference intersection (no neighbour "
            "repeats); check the origin seed and that the dots form a grid"
        )
    dmin = norm[conf].min()
    near = conf & (norm <= 2.2 * dmin)

    def pick(hint, max_angle, exclude=None):
        c = dirs @ hint
        ok = near & (c >= math.cos(math.radians(max_angle)))
        if exclude is not None:
            ok &= np.abs(dirs @ exclude) < math.cos(math.radians(30))
        if not ok.any():
            return None
        # the shortest confirmed vector within the cone, ties by alignment
        j = np.flatnonzero(ok)
        return vec[j[np.argmin(norm[j] * (2.0 - c[j]))]]

    A = pick(hint_a, 35)
    if A is None:
        raise DetectionError(
            "no neighbour of the reference intersection along the column direction "
            f"{tuple(np.round(hint_a, 2))}; check the seed directions"
        )
    if not staggered:
        Bv = pick(hint_b, 40, exclude=A / np.linalg.norm(A))
        if Bv is None:
            raise DetectionError(
                "no neighbour of the reference intersection along the row direction"
            )
        return A, Bv
    best, Bv = -np.inf, None
    cand = np.flatnonzero(norm <= 2.2 * dmin)
    for i in cand:
        for j in cand:
            if i == j or np.linalg.norm(vec[i] - vec[j] - A) > 0.2 * np.linalg.norm(A):
                continue
            mid = 0.5 * (vec[i] + vec[j])
            s = mid @ hint_b / (np.linalg.norm(mid) + 1e-12)
            if s > best:
                best, Bv = s, mid
    if Bv is None or best < math.cos(math.radians(40)):
        raise DetectionError(
            "could not find the two next-row neighbours of the reference intersection "
            "(staggered grid); check layout='staggered'"
        )
    return A, Bv
