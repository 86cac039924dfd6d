"""Surface strains from the 3D target points: quad elements, Fig. 11 strains, regression.

A :class:`StrainMesh` groups four neighbouring targets of the dot grid into a quad
element (the paper's Fig. 11) from their grid labels ``(row, col)``; the same mesh is
evaluated on every face. :meth:`StrainMesh.strains` gives, per element and time,

* the paper's Fig. 11 strains (nominal, compression positive): axial strain from the
  two vertical node pairs, circumferential strain from the two horizontal chords in
  the X-Z plane, radial strain from the four node radii;
* strains from the surface deformation gradient of the bilinear quad, in the
  axial/circumferential tangent basis of the reference element: axial,
  circumferential and engineering shear strain, as nominal (Biot), logarithmic
  (Hencky) or Green-Lagrange strain.

Sign convention
---------------
Strain is a fraction, **compression positive** (soil mechanics): a shortening fibre
has a positive strain, a specimen that bulges has a *negative* radial and
circumferential strain. For a stretch ``lambda`` (current length / reference length)
the three measures are ``1 - lambda`` (nominal), ``-ln(lambda)`` (log) and
``-(lambda**2 - 1)/2`` (Green-Lagrange).

Node order (paper Fig. 11)
--------------------------
Nodes 1-2 and 3-4 are the vertical pairs, 1-3 and 2-4 the horizontal pairs::

    2 ---- 4        row r + dr
    |      |
    1 ---- 3        row r
   col c   col c + dc

For the ``"square"`` layout ``dr = 1`` and ``dc = 1``. Global column labels that wrap
round the perimeter (``0 .. n - 1``, as the synthetic ``Specimen``) need
``from_grid(..., n_columns=n)`` to close the ring. For the ``"staggered"`` layout
(alternate rows shifted by half a pitch) the quad joins rows ``r`` and ``r + 2``,
which share their columns, and the next column ``c + dc`` of the same row, where
``dc`` is the smallest column step found within one row (1 when each row numbers its
own columns, 2 when columns are counted in half pitches). Staggered quads of rows
``(r, r + 2)`` and ``(r + 1, r + 3)`` overlap by half their height: every element still
has exact vertical pairs and horizontal chords, which is what Fig. 11 needs. Elements
never bridge a gap in the grid (a hidden strip): a quad needs all four labels.
"""

from __future__ import annotations

import logging
from collections.abc import Mapping
from dataclasses import dataclass

import numpy as np
import pandas as pd
import xarray as xr

from stereotriax._validation import check_choice
from stereotriax.vocabulary import STATUS, annotate

__all__ = [
    "StrainMesh",
    "face_average",
    "fit_axis",
    "moving_average",
    "regression_axial_strain",
    "row_profile",
    "to_log_strain",
    "vertical_displacement",
]

logger = logging.getLogger(__name__)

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


# --------------------------------------------------------------------------------------
# axis fit
# --------------------------------------------------------------------------------------


def fit_axis(points: xr.Dataset, *, method: str = "circle", reference=0) -> xr.Dataset:
    """Fit the specimen axis in every frame from all visible targets.

    Parameters
    ----------
    points : xr.Dataset
        3D points over ``(time, face, target)`` (the points contract).
    method : {"circle", "rigid"}
        ``"circle"``: a vertical axis, the common centre of concentric least-squares
        circles in X-Z (one radius per face and row), fitted per frame; exact for a
        translating, barrelling or bulging specimen seen on any arc.
        ``"rigid"``: the best-fit rigid motion (Kabsch) of all visible targets from the
        reference state, applied to the cell axis; follows a tilting specimen, but a
        partial view of a non-uniform deformation leaks into it.
    reference : int or xr.Dataset
        Reference state for ``"rigid"`` (time index or points over (face, target)).

    Returns
    -------
    xr.Dataset over ``time``
        ``axis_x``, ``axis_z`` (mm, where the axis crosses the height of the targets'
        reference centroid), ``axis_tilt`` (rad), ``axis_rms`` (mm, rms residual),
        ``n_targets``.

    Notes
    -----
    The paper (Case L) found nominal radial strain corrupted by a translating
    specimen; radii about this fitted axis remove that (ALGORITHMS.md, strain).
    """
    points = _check_points(points)
    check_choice("method", method, _AXIS_METHODS)
    pos = _positions(points)
    t_, f_, n_, _ = pos.shape
    if method == "circle":
        group, ng = _axis_groups(points)
        a, b, rms, n = _circle_centres(pos.reshape(t_, f_ * n_, 3), group, ng)
        tilt = np.where(np.isfinite(a), 0.0, np.nan)
    else:
        p0 = _reference_positions(points, reference).reshape(f_ * n_, 3)
        r, c, c0, rms, n = _kabsch(p0, pos.reshape(t_, f_ * n_, 3))
        # cell axis (x = z = 0) at the reference centroid height, moved rigidly
        base = np.zeros_like(c0)
        base[:, 1] = c0[:, 1]
        pt = np.einsum("tij,tj->ti", r, base - c0) + c
        d = r[..., :, 1]
        s = (c0[:, 1] - pt[:, 1]) / d[:, 1]
        pt = pt + s[:, None] * d
        a, b = pt[:, 0], pt[:, 2]
        tilt = np.arctan2(np.hypot(d[:, 0], d[:, 2]), np.abs(d[:, 1]))
    ds = xr.Dataset(
        {
            "axis_x": ("time", a),
            "axis_z": ("time", b),
            "axis_tilt": ("time", tilt),
            "axis_rms": ("time", rms),
            "n_targets": ("time", n.astype(np.int64)),
        },
        coords={"time": points["time"]},
        attrs={"method": method},
    )
    return annotate(ds)


# --------------------------------------------------------------------------------------
# the mesh
# --------------------------------------------------------------------------------------


@dataclass(frozen=True, kw_only=True)
class StrainMesh:
    """Quad elements of four neighbouring grid targets (paper Fig. 11).

    Parameters
    ----------
    nodes : (n_element, 4) int array
        Target labels (values of the ``target`` coordinate) of nodes 1-4 of each
        element; 1-2 and 3-4 are vertical pairs, 1-3 and 2-4 horizontal pairs.
    row, col : (n_element,) int arrays
        Grid labels of node 1 (the element's lower-row, first-column corner).
    layout : {"square", "staggered"}

    Examples
    --------
    >>> import numpy as np, xarray as xr
    >>> rc = np.array([(r, c) for r in range(3) for c in range(4)])
    >>> grid = xr.Dataset(coords={"target": np.arange(12), "row": ("target", rc[:, 0]),
    ...                           "col": ("target", rc[:, 1])})
    >>> StrainMesh.from_grid(grid).n_elements
    6
    """

    nodes: np.ndarray
    row: np.ndarray
    col: np.ndarray
    layout: str = "square"

    def __post_init__(self):
        check_choice("layout", self.layout, _LAYOUTS)
        nodes = np.asarray(self.nodes)
        if nodes.ndim != 2 or nodes.shape[1] != 4:
            raise ValueError(f"nodes must have shape (n_element, 4); got {nodes.shape}")
        if not np.issubdtype(nodes.dtype, np.integer):
            raise TypeError("nodes must hold integer target labels")
        row = np.asarray(self.row)
        col = np.asarray(self.col)
        if row.shape != (nodes.shape[0],) or col.shape != (nodes.shape[0],):
            raise ValueError("row and col must have shape (n_element,) matching nodes")
        for name, v in (("nodes", nodes), ("row", row), ("col", col)):
            v = v.copy()
            v.setflags(write=False)
            object.__setattr__(self, name, v)

    @property
    def n_elements(self) -> int:
        """Number of elements."""
        return int(self.nodes.shape[0])

    @classmethod
    def from_grid(
        cls, points, *, layout: str = "square", n_columns: int | None = None
    ) -> StrainMesh:
        """Build the quads from the ``row``/``col`` coordinates over ``target``.

        Parameters
        ----------
        points : xr.Dataset or xr.DataArray
            Anything with integer coordinates ``row(target)``, ``col(target)`` and a
            ``target`` coordinate (3D points, detections, ``Specimen.targets()``).
        layout : {"square", "staggered"}
            See the module docstring for the staggered quad.
        n_columns : int, optional
            Number of column labels round the whole perimeter when ``col`` is a global
            label that wraps (``0 .. n_columns - 1``, as ``Specimen.targets()``): the
            quads between the last and the first column are then built too. Default:
            no wrap.

        Returns
        -------
        StrainMesh
            Elements ordered by (row, col) of node 1.
        """
        check_choice("layout", layout, _LAYOUTS)
        for c in ("row", "col"):
            if c not in points.coords or points[c].dims != ("target",):
                raise ValueError(f"points needs the integer coordinate {c!r} over 'target'")
        labels = np.asarray(points["target"].values)
        rows = np.asarray(points["row"].values)
        cols = np.asarray(points["col"].values)
        if not (np.issubdtype(rows.dtype, np.integer) and np.issubdtype(cols.dtype, np.integer)):
            raise TypeError("row and col must be integer grid labels")
        key = pd.MultiIndex.from_arrays([rows, cols])
        if key.has_duplicates:
            raise ValueError("two targets share one (row, col) label; labels must be unique")
        if layout == "square":
            dr, dc = 1, 1
        else:
            dr = 2
            order = np.lexsort((cols, rows))
            same_row = np.diff(rows[order]) == 0
            steps = np.diff(cols[order])[same_row]
            dc = int(steps.min()) if steps.size else 1
        if n_columns is not None:
            if isinstance(n_columns, bool) or not isinstance(n_columns, (int, np.integer)):
                raise TypeError(f"n_columns must be an integer or None; got {n_columns!r}")
            if n_columns < 2 or cols.min() < 0 or cols.max() >= n_columns:
                raise ValueError(
                    f"n_columns={n_columns} needs column labels in 0..n_columns-1; got "
                    f"{cols.min()}..{cols.max()}"
                )
        r, c = rows, cols
        cn = c + dc if n_columns is None else (c + dc) % n_columns
        cand = [(r, c), (r + dr, c), (r, cn), (r + dr, cn)]
        idx = np.stack(
            [key.get_indexer(pd.MultiIndex.from_arrays([rr, cc])) for rr, cc in cand], axis=1
        )
        keep = (idx >= 0).all(axis=1)
        if not keep.any():
            other = "staggered" if layout == "square" else "square"
            raise ValueError(
                f"no quad of four neighbouring targets found with layout={layout!r}; "
                f"check the row/col labels or try layout={other!r}"
            )
        idx = idx[keep]
        order = np.lexsort((c[keep], r[keep]))
        idx = idx[order]
        return cls(
            nodes=labels[idx].astype(np.int64),
            row=r[keep][order].astype(np.int64),
            col=c[keep][order].astype(np.int64),
            layout=layout,
        )

    # ---------------------------------------------------------------------------------

    def _node_index(self, points: xr.Dataset) -> np.ndarray:
        index = pd.Index(np.asarray(points["target"].values))
        pos = index.get_indexer(self.nodes.ravel())
        if (pos < 0).any():
            missing = np.unique(self.nodes.ravel()[pos < 0])[:10]
            raise ValueError(
                f"points lacks the mesh's target labels {missing.tolist()}; build the mesh "
                "from the same grid with StrainMesh.from_grid(points)"
            )
        return pos.reshape(self.nodes.shape)

    def strains(
        self,
        points: xr.Dataset,
        *,
        reference=0,
        measure: str = "nominal",
        axis: str = "cell",
        cell_axis=None,
    ) -> xr.Dataset:
        """Strains of every element, face and time.

        Parameters
        ----------
        points : xr.Dataset
            3D points over ``(time, face, target)``: ``x``, ``y``, ``z`` (mm), NaN
            where a face does not see a target; coordinates ``row``, ``col`` and, if
            present, ``Y0(face, target)``.
        reference : int or xr.Dataset
            Reference state: a time index (default the first frame: the stage start)
            or a Dataset of points over ``(face, target)``.
        measure : {"nominal", "log", "green"}
            Strain measure of the deformation-gradient strains
            (``eps_a_surface``, ``eps_theta_surface``, ``gamma``). The Fig. 11 strains
            are nominal by definition; convert with :func:`to_log_strain`.
        axis : {"cell", "fitted", "rigid"}
            Frame of the Fig. 11 strains. ``"cell"``: world frame, radii about the cell
            axis (``cell_axis``; default x = z = 0). ``"fitted"``: radii about the
            vertical axis fitted per frame (:func:`fit_axis` ``method="circle"``), so
            a translating specimen shows no radial strain. ``"rigid"``: all Fig. 11
            strains in the specimen frame that follows the best-fit rigid motion from
            the reference (translation and rotation about any axis removed).
        cell_axis : optional
            The cell axis for ``axis="cell"`` and ``"rigid"``: a
            :class:`~stereotriax.refraction.RefractiveCell` (its ``axis_point`` and
            ``axis_direction``), a pair ``(point, direction)`` of 3-vectors in mm, or a
            mapping of face name to either. Default: the world ``y`` axis through
            x = z = 0. Radii are distances from this line.

        Returns
        -------
        xr.Dataset over ``(time, face, element)``
            ``eps_a``, ``eps_theta``, ``eps_r``: Fig. 11 nominal strains (1);
            ``eps_a_surface``, ``eps_theta_surface``, ``gamma``: deformation-gradient
            strains (1) in ``measure``; ``status`` (int8, ``STATUS["strain"]``).
            Coordinates ``Y0(face, element)`` (mm), ``theta0(face, element)`` (rad),
            ``row(element)``, ``col(element)``, ``face``, ``time``.

        Notes
        -----
        Fig. 11 (paper), compression positive, nodes as in the module docstring::

            eps_a     = -1/2 sum_{(1,2),(3,4)} (dY - dY0) / dY0
            eps_theta = -1/2 sum_{(1,3),(2,4)} (c - c0) / c0,  c = chord in X-Z
            eps_r     = -1/4 sum_i (r_i - r0_i) / r0_i

        The deformation gradient is that of the bilinear quad at its centre,
        ``F = J A^-1`` with ``J`` the current centre Jacobian and ``A`` the reference
        one in the (axial, circumferential) tangent basis of the reference quad; from
        ``C = F^T F``: nominal = Biot ``U - I``, log = ``ln U``, green = ``(C - I)/2``,
        all negated (compression positive). ``gamma`` is twice the off-diagonal
        component of that negated tensor. These are invariant to any rigid motion.
        ``eps_theta`` is invariant to horizontal translation and rotation about a
        vertical axis; ``eps_r`` about the cell axis is not invariant to translation
        (use ``axis="fitted"``).
        """
        points = _check_points(points)
        check_choice("measure", measure, _MEASURES)
        check_choice("axis", axis, _AXES)
        pos = _positions(points)  # (T, F, N, 3)
        ref = _reference_positions(points, reference)  # (F, N, 3)
        t_, f_, n_, _ = pos.shape
        idx = self._node_index(points)  # (E, 4)

        if axis == "rigid":
            r, c, c0, _, _ = _kabsch(ref.reshape(f_ * n_, 3), pos.reshape(t_, f_ * n_, 3))
            # p' = R^T (p - c) + c0 ~ p0 (row vectors: (p - c) @ R)
            frame = np.einsum("tfnj,tji->tfni", pos - c[:, None, None, :], r)
            frame = frame + c0[:, None, None, :]
        else:
            frame = pos
        if axis == "fitted":
            group, ng = _axis_groups(points)
            a, b, _, _ = _circle_centres(pos.reshape(t_, f_ * n_, 3), group, ng)
            a0, b0, _, _ = _circle_centres(ref.reshape(1, f_ * n_, 3), group, ng)
            rad = np.hypot(pos[..., 0] - a[:, None, None], pos[..., 2] - b[:, None, None])
            rad0 = np.hypot(ref[..., 0] - a0[0], ref[..., 2] - b0[0])
        else:
            a_pt, a_dir = _cell_axes(cell_axis, points["face"].values)
            rad = _distance_to_line(frame, a_pt, a_dir)
            rad0 = _distance_to_line(ref, a_pt, a_dir)

        p0 = ref[:, idx, :]  # (F, E, 4, 3)
        r0 = rad0[:, idx]  # (F, E, 4)
        with np.errstate(invalid="ignore", divide="ignore"):
            a_ref, degenerate = _tangent_basis(p0)
            a_inv = _inverse_2x2(a_ref)
            out = np.empty((6, t_, f_, self.n_elements))
            # chunks over time keep the (time, face, element, node, 3) gathers small
            step = max(1, _CHUNK // max(1, f_ * self.n_elements))
            for t0 in range(0, t_, step):
                sl = slice(t0, min(t_, t0 + step))
                p = frame[sl][:, :, idx, :]
                out[0:3, sl] = _fig11(p, p0[None], rad[sl][:, :, idx], r0[None])
                if axis == "rigid":
                    p = pos[sl][:, :, idx, :]
                e_aa, e_at, e_tt = _strain_tensor(*_right_cauchy_green(p, a_inv[None]), measure)
                out[3, sl], out[4, sl], out[5, sl] = -e_aa, -e_tt, -2.0 * e_at
        eps_a, eps_t, eps_r, eps_as, eps_ts, gam = out

        seen = np.isfinite(pos).all(-1)[:, :, idx].all(-1)  # (T, F, E)
        seen0 = np.isfinite(ref).all(-1)[:, idx].all(-1)  # (F, E)
        missing = ~(seen & seen0[None])
        degenerate = np.broadcast_to(degenerate[None], missing.shape) & ~missing
        # a failed axis fit or a collapsed node pair also leaves non-finite values
        nonfinite = ~np.isfinite(out).all(axis=0) & ~missing
        degenerate = degenerate | nonfinite
        bad = missing | degenerate
        status = np.full(missing.shape, _SF.ok, dtype=np.int8)
        status[missing] = _SF.missing_node
        status[degenerate] = _SF.degenerate

        def clean(v):
            return np.where(bad, np.nan, v)

        if "Y0" in points.coords and set(points["Y0"].dims) == {"face", "target"}:
            y0n = points["Y0"].transpose("face", "target").values[:, idx]
        else:
            y0n = ref[..., 1][:, idx]
        if "theta0" in points.coords and set(points["theta0"].dims) == {"face", "target"}:
            th0n = points["theta0"].transpose("face", "target").values[:, idx]
        else:
            th0n = np.arctan2(ref[..., 0], ref[..., 2])[:, idx]
        with np.errstate(invalid="ignore"):
            y0 = np.where(seen0, y0n.mean(-1), np.nan)
            th0 = np.where(seen0, np.arctan2(np.sin(th0n).mean(-1), np.cos(th0n).mean(-1)), np.nan)

        dims = ("time", "face", "element")
        ds = xr.Dataset(
            {
                "eps_a": (dims, clean(eps_a)),
                "eps_theta": (dims, clean(eps_t)),
                "eps_r": (dims, clean(eps_r)),
                "eps_a_surface": (dims, clean(eps_as)),
                "eps_theta_surface": (dims, clean(eps_ts)),
                "gamma": (dims, clean(gam)),
                "status": (dims, status),
            },
            coords={
                "time": points["time"],
                "face": points["face"],
                "element": np.arange(self.n_elements),
                "row": ("element", self.row),
                "col": ("element", self.col),
                "Y0": (("face", "element"), y0),
                "theta0": (("face", "element"), th0),
            },
            attrs={"measure": measure, "axis": axis, "layout": self.layout},
        )
        ds = annotate(ds, status=_SF)
        for v in ("eps_a", "eps_theta", "eps_r"):
            ds[v].attrs["description"] = "paper Fig. 11, nominal, compression positive"
        for v in ("eps_a_surface", "eps_theta_surface", "gamma"):
            ds[v].attrs["measure"] = measure
        return ds


# --------------------------------------------------------------------------------------
# regression axial strain, averages, profiles
# --------------------------------------------------------------------------------------


def vertical_displacement(points: xr.Dataset, *, reference=0, relative_to=None) -> xr.Dataset:
    """Vertical displacement of every target from the reference state.

    Parameters
    ----------
    points : xr.Dataset
        3D points over ``(time, face, target)``.
    reference : int or xr.Dataset
        Reference state (time index or points over (face, target)).
    relative_to : int, optional
        Target label whose displacement is subtracted on each face (a chosen reference
        target, as the paper's Fig. 16 profiles); NaN where that face lacks it.

    Returns
    -------
    xr.Dataset over ``(time, face, target)``
        ``dy`` (mm, up positive) with coordinate ``Y0(face, target)`` = reference
        height (mm).
    """
    points = _check_points(points)
    pos = _positions(points)
    ref = _reference_positions(points, reference)
    dy = pos[..., 1] - ref[None, :, :, 1]
    if relative_to is not None:
        where = np.flatnonzero(np.asarray(points["target"].values) == relative_to)
        if where.size != 1:
            raise ValueError(f"relative_to={relative_to!r} is not a target label of points")
        dy = dy - dy[:, :, where[0]][:, :, None]
    ds = xr.Dataset(
        {"dy": (("time", "face", "target"), dy)},
        coords={
            "time": points["time"],
            "face": points["face"],
            "target": points["target"],
            "row": points["row"],
            "col": points["col"],
            "Y0": (("face", "target"), ref[..., 1]),
        },
    )
    if relative_to is not None:
        ds["dy"].attrs["relative_to"] = int(relative_to)
    return annotate(ds)


def regression_axial_strain(
    points: xr.Dataset,
    *,
    reference=0,
    domain: str = "whole",
    height: tuple[float, float] | None = None,
    specimen_height: float | None = None,
    mid_height: float | None = None,
) -> xr.Dataset:
    """Axial strain by linear regression of vertical displacement on initial height.

    Parameters
    ----------
    points : xr.Dataset
        3D points over ``(time, face, target)``.
    reference : int or xr.Dataset
        Reference state (the stage start).
    domain : {"whole", "middle_third"}
        Targets used: all those between the specimen ends, or those whose reference
        height lies in the middle third between them (the paper's ``H/3``).
    height : (bottom, top), optional
        Specimen ends in mm (world ``y``), when known.
    specimen_height : float, optional
        The specimen's initial height ``H0`` (mm), used when ``height`` is not given:
        the ends are ``mid_height -/+ H0/2``.
    mid_height : float, optional
        World ``y`` (mm) of the specimen's mid-height, with ``specimen_height``;
        default the middle of the span the targets cover (a target grid printed
        symmetric about mid-height, as the paper's and :mod:`stereotriax.synthetic`'s).

    Without ``height`` or ``specimen_height`` the ends are the lowest and highest
    target: the middle third is then a third of the span the targets cover, not of
    the specimen (the paper's ``H/3`` is of the specimen).

    Returns
    -------
    xr.Dataset over ``(time, face)``
        ``eps_a`` (1, compression positive) = minus the slope of ``dy`` against
        ``Y0``; ``dy0`` (mm) the intercept at ``Y0 = 0``; ``n_targets``. Attribute
        ``height``: the (bottom, top) ends used.

    Notes
    -----
    The paper's small-strain method (section "Material, testing method and strain
    calculation"): regression to the ``dY - Y`` profile over ``H`` or ``H/3``. The
    slope is independent of the displacement reference target.
    """
    points = _check_points(points)
    check_choice("domain", domain, _DOMAINS)
    dyds = vertical_displacement(points, reference=reference)
    dy = dyds["dy"].values  # (T, F, N)
    y0 = dyds["Y0"].values  # (F, N)
    if height is not None:
        lo, hi = (float(h) for h in height)
        if not hi > lo:
            raise ValueError(f"height must be (bottom, top) with top > bottom; got {height}")
    elif not np.isfinite(y0).any():  # no target at all: every regression is NaN
        lo, hi = np.nan, np.nan
    elif specimen_height is not None:
        h0 = float(specimen_height)
        if not (np.isfinite(h0) and h0 > 0):
            raise ValueError(
                f"specimen_height must be a positive height H0 in mm; got {specimen_height!r}"
            )
        if mid_height is None:
            mid = 0.5 * (np.nanmin(y0) + np.nanmax(y0))
        else:
            mid = float(mid_height)
            if not np.isfinite(mid):
                raise ValueError(f"mid_height must be a finite y in mm; got {mid_height!r}")
        lo, hi = mid - 0.5 * h0, mid + 0.5 * h0
    else:
        lo, hi = np.nanmin(y0), np.nanmax(y0)
    inside = np.isfinite(y0) & (y0 >= lo) & (y0 <= hi)
    if domain == "middle_third":
        third = (hi - lo) / 3.0
        inside &= (y0 >= lo + third) & (y0 <= hi - third)
    w = (np.isfinite(dy) & inside[None]).astype(float)
    xz = np.where(w > 0, y0[None], 0.0)
    yz = np.where(w > 0, dy, 0.0)
    n = w.sum(-1)
    nsafe = np.where(n > 0, n, 1.0)
    mx = (w * xz).sum(-1) / nsafe
    my = (w * yz).sum(-1) / nsafe
    sxx = (w * (xz - mx[..., None]) ** 2).sum(-1)
    sxy = (w * (xz - mx[..., None]) * (yz - my[..., None])).sum(-1)
    ok = (n >= 2) & (sxx > 0)
    slope = np.where(ok, sxy / np.where(ok, sxx, 1.0), np.nan)
    icpt = np.where(ok, my - slope * mx, np.nan)
    ds = xr.Dataset(
        {
            "eps_a": (("time", "face"), -slope),
            "dy0": (("time", "face"), icpt),
            "n_targets": (("time", "face"), n.astype(np.int64)),
        },
        coords={"time": points["time"], "face": points["face"]},
        attrs={"domain": domain, "height": (float(lo), float(hi))},
    )
    ds = annotate(ds)
    ds["eps_a"].attrs["description"] = f"regression of dy on Y0 over the {domain} height"
    return ds


def _nanmean(v: np.ndarray, axis) -> np.ndarray:
    ok = np.isfinite(v)
    n = ok.sum(axis=axis)
    s = np.where(ok, v, 0.0).sum(axis=axis)
    return np.where(n > 0, s / np.where(n > 0, n, 1), np.nan)


def face_average(ds: xr.Dataset, *, faces=None) -> xr.Dataset:
    """Average every float variable with a ``face`` dim over faces (and elements).

    Parameters
    ----------
    ds : xr.Dataset
        A strain Dataset over ``(time, face, element)`` or a regression Dataset over
        ``(time, face)``.
    faces : sequence of str, optional
        Faces to include (e.g. ``["front", "rear"]``); default all.

    Returns
    -------
    xr.Dataset over ``time``
        NaN-skipping means of the float variables, same names and attrs.
    """
    if "face" not in ds.dims:
        raise ValueError("ds has no 'face' dim to average over")
    if faces is not None:
        ds = ds.sel(face=list(faces))
    out = {}
    for name, var in ds.data_vars.items():
        if "face" not in var.dims or not np.issubdtype(var.dtype, np.floating):
            continue
        red = [d for d in var.dims if d in ("face", "element")]
        keep = [d for d in var.dims if d not in red]
        arr = var.transpose(*keep, *red).values
        arr = arr.reshape(*arr.shape[: len(keep)], -1)
        out[name] = (keep, _nanmean(arr, -1), var.attrs)
    coords = {d: ds[d] for d in ("time",) if d in ds.coords}
    return xr.Dataset(out, coords=coords, attrs=dict(ds.attrs))


def row_profile(strains: xr.Dataset) -> xr.Dataset:
    """Row-wise averages of element strains against initial height (Figs. 13, 19).

    Parameters
    ----------
    strains : xr.Dataset
        Output of :meth:`StrainMesh.strains` over ``(time, face, element)``.

    Returns
    -------
    xr.Dataset over ``(time, face, row)``
        Means of the float strain variables over the elements of each row, with
        coordinate ``Y0(face, row)`` (mean element height, mm).
    """
    for d in ("time", "face", "element"):
        if d not in strains.dims:
            raise ValueError(f"strains must have dims (time, face, element); lacks {d!r}")
    rows = np.asarray(strains["row"].values)
    urow, inv = np.unique(rows, return_inverse=True)
    g = np.zeros((rows.size, urow.size))
    g[np.arange(rows.size), inv] = 1.0

    def grouped(v):
        ok = np.isfinite(v)
        n = ok.astype(float) @ g
        s = np.where(ok, v, 0.0) @ g
        return np.where(n > 0, s / np.where(n > 0, n, 1.0), np.nan)

    out = {}
    for name, var in strains.data_vars.items():
        if var.dims != ("time", "face", "element") or not np.issubdtype(var.dtype, np.floating):
            continue
        out[name] = (("time", "face", "row"), grouped(var.values), var.attrs)
    y0 = grouped(strains["Y0"].transpose("face", "element").values)
    ds = xr.Dataset(
        out,
        coords={
            "time": strains["time"],
            "face": strains["face"],
            "row": urow,
            "Y0": (("face", "row"), y0),
        },
        attrs=dict(strains.attrs),
    )
    return annotate(ds)


def moving_average(obj, *, n: int = 5, dim: str = "time"):
    """Centred ``n``-point moving average over ``dim`` (NaN where the window is short).

    Parameters
    ----------
    obj : xr.Dataset or xr.DataArray
    n : int
        Window length (the paper uses 5 points).
    dim : str

    Returns
    -------
    Same type, attrs kept. Non-float variables of a Dataset (``status``, counts) are
    dropped: a window mean of flags means nothing.
    """
    if isinstance(n, bool) or not isinstance(n, (int, np.integer)) or n < 1:
        raise ValueError(f"n must be a positive integer; got {n!r}")
    if dim not in obj.dims:
        raise ValueError(f"obj has no dim {dim!r}; dims are {tuple(obj.dims)}")
    if isinstance(obj, xr.Dataset):
        drop = [k for k, v in obj.data_vars.items() if not np.issubdtype(v.dtype, np.floating)]
        obj = obj.drop_vars(drop)
    return obj.rolling({dim: int(n)}, center=True, min_periods=int(n)).mean(keep_attrs=True)
