"""Input checks and the pure NumPy strain kernels (vectorised over elements).

The kernels of :mod:`stereotriax.strain`: Fig. 11 strains, the bilinear quad's
surface deformation gradient in its tangent basis, the strain measures, Kabsch and
the circle centres of the axis fit; shapes in each docstring.
"""

from __future__ import annotations

import logging
from collections.abc import Mapping

import numpy as np
import xarray as xr

from stereotriax.vocabulary import STATUS

logger = logging.getLogger("stereotriax.strain")

_LAYOUTS = ("square", "staggered")
_MEASURES = ("nominal", "log", "green")
_AXES = ("cell", "fitted", "rigid")
_AXIS_METHODS = ("circle", "rigid")
_DOMAINS = ("whole", "middle_third")
_SF = STATUS["strain"]
_CHUNK = 20000  # quads per vectorised block in StrainMesh.strains


# --------------------------------------------------------------------------------------
# input handling
# --------------------------------------------------------------------------------------


def _check_points(points, name: str = "points") -> xr.Dataset:
    """Check the 3D-points contract: dims (time, face, target), x/y/z, row/col."""
    if not isinstance(points, xr.Dataset):
        raise TypeError(
            f"{name} must be an xarray.Dataset of 3D points over (time, face, target); "
            f"got {type(points).__name__}"
        )
    missing = [v for v in ("x", "y", "z") if v not in points.variables]
    if missing:
        raise ValueError(f"{name} lacks the variables {missing}; it needs x, y, z in mm")
    for v in ("x", "y", "z"):
        if set(points[v].dims) != {"time", "face", "target"}:
            raise ValueError(
                f"{name}[{v!r}] must have dims ('time', 'face', 'target'); got "
                f"{points[v].dims}. Add a missing dim with .expand_dims(...)"
            )
        if np.isinf(points[v].values).any():
            raise ValueError(
                f"{name}[{v!r}] contains inf; mark targets that were not measured with NaN"
            )
    for c in ("row", "col"):
        if c not in points.coords or points[c].dims != ("target",):
            raise ValueError(f"{name} needs the integer coordinate {c!r} over 'target'")
    return points


def _xyz(ds: xr.Dataset, dims: tuple[str, ...]) -> np.ndarray:
    """Stack x, y, z of ``ds`` over ``dims`` into a float array ``(*dims, 3)``."""
    return np.stack([ds[v].transpose(*dims).values.astype(np.float64) for v in "xyz"], axis=-1)


def _positions(points: xr.Dataset) -> np.ndarray:
    """``(time, face, target, 3)`` positions in mm."""
    return _xyz(points, ("time", "face", "target"))


def _reference_positions(points: xr.Dataset, reference) -> np.ndarray:
    """Reference positions ``(face, target, 3)`` from a time index or a Dataset."""
    if isinstance(reference, xr.Dataset):
        ref = reference
        if "time" in ref.dims:
            if ref.sizes["time"] != 1:
                raise ValueError(
                    "reference Dataset must hold one state; got "
                    f"{ref.sizes['time']} times. Select one with .isel(time=k)"
                )
            ref = ref.isel(time=0)
        for v in ("x", "y", "z"):
            if v not in ref or set(ref[v].dims) != {"face", "target"}:
                raise ValueError(f"reference Dataset needs {v!r} over ('face', 'target') (mm)")
        try:
            ref = ref.reindex(face=points.face, target=points.target)
        except (KeyError, ValueError) as exc:
            raise ValueError(
                "reference Dataset must share the face and target labels of points"
            ) from exc
        return _xyz(ref, ("face", "target"))
    if isinstance(reference, bool) or not isinstance(reference, (int, np.integer)):
        raise TypeError(
            "reference must be a time index (int) or a Dataset of reference points; "
            f"got {type(reference).__name__}"
        )
    n = points.sizes["time"]
    if not -n <= reference < n:
        raise ValueError(f"reference={reference} is out of range for {n} times")
    return _xyz(points.isel(time=int(reference)), ("face", "target"))


def _one_axis(spec, where: str) -> tuple[np.ndarray, np.ndarray]:
    if hasattr(spec, "axis_point") and hasattr(spec, "axis_direction"):
        spec = (spec.axis_point, spec.axis_direction)
    try:
        point, direction = spec
        point = np.asarray(point, dtype=float).reshape(3)
        direction = np.asarray(direction, dtype=float).reshape(3)
    except (TypeError, ValueError):
        raise ValueError(
            f"{where} must be a RefractiveCell or a (point, direction) pair of 3-vectors; "
            f"got {spec!r}"
        ) from None
    norm = np.linalg.norm(direction)
    if not (np.isfinite(point).all() and np.isfinite(norm) and norm > 0):
        raise ValueError(f"{where} needs a finite point and a non-zero finite direction")
    return point, direction / norm


def _cell_axes(cell_axis, faces) -> tuple[np.ndarray, np.ndarray]:
    """Axis point and unit direction per face, ``(F, 3)`` each."""
    if cell_axis is None:
        cell_axis = ((0.0, 0.0, 0.0), (0.0, 1.0, 0.0))
    if isinstance(cell_axis, Mapping):
        missing = [f for f in faces if f not in cell_axis]
        if missing:
            raise ValueError(f"cell_axis has no axis for face(s) {missing}")
        pairs = [_one_axis(cell_axis[f], f"cell_axis[{f!r}]") for f in faces]
    else:
        pairs = [_one_axis(cell_axis, "cell_axis")] * len(faces)
    return np.stack([p for p, _ in pairs]), np.stack([d for _, d in pairs])


def _distance_to_line(p: np.ndarray, point: np.ndarray, direction: np.ndarray) -> np.ndarray:
    """Distance of points ``(..., F, N, 3)`` from per-face lines ``(F, 3)`` -> ``(..., F, N)``."""
    d = p - point[:, None, :]
    along = np.sum(d * direction[:, None, :], axis=-1, keepdims=True)
    return np.linalg.norm(d - along * direction[:, None, :], axis=-1)


def to_log_strain(eps):
    """Convert nominal strain to logarithmic strain, both compression positive.

    ``eps_log = -ln(1 - eps)`` (the stretch is ``1 - eps``).

    Parameters
    ----------
    eps : array-like or xarray object
        Nominal strain, compression positive.

    Returns
    -------
    Same type as ``eps``.

    Examples
    --------
    >>> round(float(to_log_strain(0.1)), 6)
    0.105361
    """
    return -np.log1p(-eps)


# --------------------------------------------------------------------------------------
# kernels (pure NumPy, vectorised)
# --------------------------------------------------------------------------------------


def _fig11(p: np.ndarray, p0: np.ndarray, r: np.ndarray, r0: np.ndarray):
    """Paper Fig. 11 nominal strains, compression positive.

    ``p`` ``(..., 4, 3)`` node positions, ``p0`` reference (broadcastable), ``r``/``r0``
    ``(..., 4)`` node radii. Returns ``eps_a, eps_theta, eps_r`` each ``(...)``.
    """

    def dy(q, i, j):
        return q[..., j, 1] - q[..., i, 1]

    def chord(q, i, j):
        return np.hypot(q[..., i, 0] - q[..., j, 0], q[..., i, 2] - q[..., j, 2])

    # vertical pairs (1,2), (3,4); horizontal chords (1,3), (2,4) in the X-Z plane
    eps_a = 0.0
    eps_t = 0.0
    for i, j in ((0, 1), (2, 3)):
        d0 = dy(p0, i, j)
        eps_a = eps_a - 0.5 * (dy(p, i, j) - d0) / d0
    for i, j in ((0, 2), (1, 3)):
        c0 = chord(p0, i, j)
        eps_t = eps_t - 0.5 * (chord(p, i, j) - c0) / c0
    eps_r = -0.25 * np.sum((r - r0) / r0, axis=-1)
    return eps_a, eps_t, eps_r


def _quad_jacobian(p: np.ndarray):
    """Centre derivatives of the bilinear quad ``(..., 4, 3) -> (..., 3), (..., 3)``.

    Parametric coordinates: xi along the columns (nodes 1, 2 at xi = -1; 3, 4 at +1),
    eta along the rows (nodes 1, 3 at eta = -1; 2, 4 at +1).
    """
    j_xi = (p[..., 2, :] + p[..., 3, :] - p[..., 0, :] - p[..., 1, :]) / 4.0
    j_eta = (p[..., 1, :] + p[..., 3, :] - p[..., 0, :] - p[..., 2, :]) / 4.0
    return j_xi, j_eta


def _tangent_basis(p0: np.ndarray):
    """Reference axial/circumferential tangent basis of each quad.

    ``p0`` ``(..., 4, 3)``. Returns ``a`` ``(..., 2, 2)`` (the reference Jacobian in
    the basis, rows = (axial, circumferential), columns = (xi, eta)) and a boolean
    ``(...)`` mask of degenerate quads. The axial unit vector is world ``y`` projected
    on the quad's tangent plane; the circumferential one completes it, oriented towards
    increasing theta = atan2(x, z).
    """
    j_xi, j_eta = _quad_jacobian(p0)
    n = np.cross(j_xi, j_eta)
    nn = np.linalg.norm(n, axis=-1, keepdims=True)
    scale = np.maximum(np.linalg.norm(j_xi, axis=-1), np.linalg.norm(j_eta, axis=-1))
    degenerate = ~(nn[..., 0] > 1e-9 * scale**2)
    n = n / np.where(nn > 0, nn, 1.0)
    ey = np.array([0.0, 1.0, 0.0])
    ea = ey - np.sum(n * ey, axis=-1, keepdims=True) * n
    na = np.linalg.norm(ea, axis=-1, keepdims=True)
    degenerate |= ~(na[..., 0] > 1e-6)
    ea = ea / np.where(na > 0, na, 1.0)
    et = np.cross(ea, n)
    c = p0.mean(axis=-2)
    th = np.arctan2(c[..., 0], c[..., 2])
    e_theta = np.stack([np.cos(th), np.zeros_like(th), -np.sin(th)], axis=-1)
    flip = np.sum(et * e_theta, axis=-1, keepdims=True) < 0
    et = np.where(flip, -et, et)
    a = np.stack(
        [
            np.stack([np.sum(ea * j_xi, -1), np.sum(ea * j_eta, -1)], -1),
            np.stack([np.sum(et * j_xi, -1), np.sum(et * j_eta, -1)], -1),
        ],
        axis=-2,
    )
    det = a[..., 0, 0] * a[..., 1, 1] - a[..., 0, 1] * a[..., 1, 0]
    degenerate |= ~(np.abs(det) > 1e-9 * scale**2)
    return a, degenerate


def _inverse_2x2(a: np.ndarray) -> np.ndarray:
    """Inverse of ``(..., 2, 2)`` matrices (NaN where singular)."""
    det = a[..., 0, 0] * a[..., 1, 1] - a[..., 0, 1] * a[..., 1, 0]
    det = np.where(det == 0, np.nan, det)
    inv = np.empty_like(a)
    inv[..., 0, 0] = a[..., 1, 1]
    inv[..., 0, 1] = -a[..., 0, 1]
    inv[..., 1, 0] = -a[..., 1, 0]
    inv[..., 1, 1] = a[..., 0, 0]
    return inv / det[..., None, None]


def _right_cauchy_green(p: np.ndarray, a_inv: np.ndarray):
    """Surface right Cauchy-Green tensor in the reference tangent basis.

    ``F = J A^-1`` maps reference tangent vectors (axial, circumferential components)
    to current 3D vectors; ``C = F^T F``. ``p`` ``(..., 4, 3)`` current nodes,
    ``a_inv`` ``(..., 2, 2)`` inverse reference Jacobian. Returns the components
    ``C_aa, C_at, C_tt`` each ``(...)``.
    """
    j_xi, j_eta = _quad_jacobian(p)
    f_a = j_xi * a_inv[..., 0, 0, None] + j_eta * a_inv[..., 1, 0, None]
    f_t = j_xi * a_inv[..., 0, 1, None] + j_eta * a_inv[..., 1, 1, None]
    return (
        np.einsum("...i,...i->...", f_a, f_a),
        np.einsum("...i,...i->...", f_a, f_t),
        np.einsum("...i,...i->...", f_t, f_t),
    )


def _log1p_ratio(x: np.ndarray) -> np.ndarray:
    """``log1p(x)/x`` accurate near 0 (``x >= 0``)."""
    small = x < 1e-4
    xs = np.where(small, 1.0, x)
    series = 1.0 - x / 2.0 + x**2 / 3.0 - x**3 / 4.0
    return np.where(small, series, np.log1p(xs) / xs)


def _strain_tensor(caa, cat, ctt, measure: str):
    """Material strain tensor components from ``C`` (tension positive).

    ``caa, cat, ctt`` ``(...)`` -> ``e_aa, e_at, e_tt`` ``(...)``. nominal: Biot
    ``U - I`` with ``U = (C + sqrt(det C) I)/sqrt(tr C + 2 sqrt(det C))``; log:
    Hencky ``ln U = (ln l- I + beta (C - l- I))/2`` with the eigenvalues ``l+-`` and
    ``beta = (ln l+ - ln l-)/(l+ - l-)``; green: ``(C - I)/2``. Closed forms for 2x2
    symmetric tensors, written so that ``C = I`` gives exact zeros.
    """
    if measure == "green":
        return 0.5 * (caa - 1.0), 0.5 * cat, 0.5 * (ctt - 1.0)
    with np.errstate(invalid="ignore"):
        if measure == "nominal":
            s = np.sqrt(caa * ctt - cat**2)
            t = np.sqrt(caa + ctt + 2.0 * s)
            k = s + 1.0 - t  # U - I = (C - I + (s + 1 - t) I) / t
            return (caa - 1.0 + k) / t, cat / t, (ctt - 1.0 + k) / t
        m1 = 0.5 * ((caa - 1.0) + (ctt - 1.0))  # mean eigenvalue - 1
        r = np.hypot(0.5 * (caa - ctt), cat)
        lmin1 = m1 - r  # smaller eigenvalue - 1
        lmin = 1.0 + lmin1
        beta = _log1p_ratio(2.0 * r / lmin) / lmin
        llog = np.log1p(lmin1)
        return (
            0.5 * (llog + beta * (caa - lmin)),
            0.5 * beta * cat,
            0.5 * (llog + beta * (ctt - lmin)),
        )


def _kabsch(p0: np.ndarray, p: np.ndarray):
    """Best rigid motion per frame ``p ~ R (p0 - c0) + c``.

    ``p0`` ``(M, 3)``, ``p`` ``(T, M, 3)``, NaN = not seen. Returns ``R`` ``(T, 3, 3)``,
    ``c`` ``(T, 3)``, ``c0`` ``(T, 3)``, ``rms`` ``(T,)``, ``n`` ``(T,)``.
    """
    w = (np.isfinite(p).all(-1) & np.isfinite(p0).all(-1)).astype(float)  # (T, M)
    n = w.sum(-1)
    pz = np.where(w[..., None] > 0, p, 0.0)
    p0z = np.where(w[..., None] > 0, p0, 0.0)
    nsafe = np.where(n > 0, n, 1.0)[:, None]
    c = pz.sum(-2) / nsafe
    c0 = p0z.sum(-2) / nsafe
    a = (p0z - c0[:, None, :]) * w[..., None]
    b = (pz - c[:, None, :]) * w[..., None]
    h = np.swapaxes(a, -1, -2) @ b  # (T, 3, 3)
    u, _, vt = np.linalg.svd(h)
    d = np.sign(np.linalg.det(np.swapaxes(vt, -1, -2) @ np.swapaxes(u, -1, -2)))
    dm = np.zeros_like(h)
    dm[..., 0, 0] = 1
    dm[..., 1, 1] = 1
    dm[..., 2, 2] = d
    r = np.swapaxes(vt, -1, -2) @ dm @ np.swapaxes(u, -1, -2)
    res = b - a @ np.swapaxes(r, -1, -2)
    rms = np.sqrt(np.sum(res**2 * w[..., None], axis=(-1, -2)) / nsafe[:, 0])
    bad = n < 3
    r[bad] = np.nan
    c[bad] = np.nan
    return r, c, c0, np.where(bad, np.nan, rms), n


def _circle_centres(p: np.ndarray, group: np.ndarray, n_groups: int):
    """Least-squares common centre of concentric circles in X-Z, per frame.

    ``p`` ``(T, M, 3)`` (NaN = not seen), ``group`` ``(M,)`` int labels (one radius per
    group, e.g. one per face and row). Minimises the algebraic residual
    ``sum (x^2 + z^2 - 2 a x - 2 b z - c_g)^2`` over ``a, b`` and the per-group ``c_g``
    (Kasa fit with group radii): exact for points on concentric circles however short
    the arcs. Returns ``a, b, rms`` each ``(T,)`` (rms of radius residuals, mm) and
    ``n`` ``(T,)``.
    """
    w = np.isfinite(p).all(-1).astype(float)  # (T, M)
    x = np.where(w > 0, p[..., 0], 0.0)
    z = np.where(w > 0, p[..., 2], 0.0)
    n = w.sum(-1)
    nsafe = np.where(n > 0, n, 1.0)
    mx = (w * x).sum(-1) / nsafe  # conditioning shift
    mz = (w * z).sum(-1) / nsafe
    x = (x - mx[:, None]) * w
    z = (z - mz[:, None]) * w
    q = x**2 + z**2
    g = np.zeros((group.size, n_groups))
    g[np.arange(group.size), group] = 1.0
    cnt = w @ g
    cs = np.where(cnt > 0, cnt, 1.0)

    def demean(v):
        return (v - ((v @ g) / cs) @ g.T) * w

    xt, zt, qt = demean(x), demean(z), demean(q)
    sxx = (xt * xt).sum(-1)
    szz = (zt * zt).sum(-1)
    sxz = (xt * zt).sum(-1)
    sxq = (xt * qt).sum(-1)
    szq = (zt * qt).sum(-1)
    det = sxx * szz - sxz**2
    ok = det > 1e-12 * np.maximum(sxx * szz, 1e-300)
    dets = np.where(ok, det, 1.0)
    a = 0.5 * (szz * sxq - sxz * szq) / dets
    b = 0.5 * (sxx * szq - sxz * sxq) / dets
    rad = np.sqrt((x - a[:, None]) ** 2 + (z - b[:, None]) ** 2) * w
    rg = (rad @ g) / cs
    res = (rad - rg @ g.T) * w
    rms = np.sqrt((res**2).sum(-1) / nsafe)
    a = np.where(ok, a + mx, np.nan)
    b = np.where(ok, b + mz, np.nan)
    return a, b, np.where(ok, rms, np.nan), n


def _axis_groups(points: xr.Dataset) -> tuple[np.ndarray, int]:
    """Group index ``(face * target,)`` = one group per (face, row)."""
    rows = np.asarray(points["row"].values)
    _, rank = np.unique(rows, return_inverse=True)
    n_rows = int(rank.max()) + 1 if rank.size else 1
    nf = points.sizes["face"]
    group = (np.arange(nf)[:, None] * n_rows + rank[None, :]).ravel()
    return group, nf * n_rows
