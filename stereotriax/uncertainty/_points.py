"""The random part from pixels to points, and the systematic loadings of the points."""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import xarray as xr

from stereotriax.triangulate import triangulate
from stereotriax.uncertainty._parameters import (
    Generator,
    SystematicInputs,
    camera_from_vector,
    camera_vector,
    cell_from_vector,
    generators,
)
from stereotriax.vocabulary import annotate, error_name

# --- random: pixels to points -----------------------------------------------------------


def _cells(cell, n: int) -> list:
    return list(cell) if isinstance(cell, list | tuple) else [cell] * n


def _rays(camera, cell, uv):
    """Origins and unit directions ``(n, 3)`` of pixels ``(n, 2)`` (through ``cell``), ok mask."""
    if cell is None:
        o, d = camera.rays(uv)
        ok = np.isfinite(d).all(axis=-1)
    else:
        o, d, st = cell.trace_pixels(camera, uv)
        ok = (np.asarray(st) == 0) & np.isfinite(d).all(axis=-1)
    with np.errstate(invalid="ignore", divide="ignore"):
        d = d / np.linalg.norm(d, axis=-1, keepdims=True)
    return np.broadcast_to(o, d.shape), d, ok


def point_jacobian(
    cameras, uv, cell=None, *, points=None, refine: bool = False, step: float = 1e-3
):
    """The derivative of each triangulated point with respect to every camera's pixels.

    Parameters
    ----------
    cameras : sequence of PinholeCamera, N >= 2
    uv : (N, ..., 2)
        The pixels triangulated (NaN: view not used).
    cell : RefractiveCell, FlatWindow, sequence of N of them, or None
        As for :func:`~stereotriax.triangulate.triangulate`.
    points : (..., 3), optional
        The triangulated points (default: triangulated here).
    refine : bool
        The points are reprojection-optimal (``triangulate(refine=True)``) rather than
        the rays' least squares.
    step : float
        Finite-difference step: pixels (rays) or mm (projections).

    Returns
    -------
    (N, ..., 3, 2) float64
        ``d X / d (u, v)`` per camera (mm per pixel); zero for views not used, NaN
        where the point is.

    Notes
    -----
    Rays' least squares (paper Eq. 6): ``F = sum_k P_k (X - c_k) = 0`` with
    ``P_k = I - d_k d_k^T`` gives ``A dX = sum_k P_k dc_k + (dd_k d_k^T + d_k dd_k^T)
    (X - c_k)``, ``A = sum_k P_k``; the rays' derivatives ``dc_k``, ``dd_k`` with respect
    to the pixel come from central differences of the trace through the cell
    (refraction included). Reprojection-optimal points: ``dX/duv_k = (sum J^T J)^-1
    J_k^T`` with ``J_k`` the projection's Jacobian through the cell (central
    differences of the forward projection). :doc:`/uncertainty`.
    """
    cams = list(cameras)
    n_cam = len(cams)
    uv = np.asarray(uv, dtype=np.float64)
    shape = uv.shape[1:-1]
    flat = uv.reshape(n_cam, -1, 2)
    cells = _cells(cell, n_cam)
    if points is None:
        points = triangulate(cams, uv, cell, refine=refine).points
    x = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    n = x.shape[0]
    good = np.isfinite(x).all(axis=1)
    jac = np.zeros((n_cam, n, 3, 2))
    if refine:
        proj = []
        for cam, cl in zip(cams, cells, strict=True):
            jk = np.empty((n, 2, 3))
            for a in range(3):
                e = np.zeros(3)
                e[a] = step
                p1 = cam.project(x + e) if cl is None else cl.project(cam, x + e)[0]
                p0 = cam.project(x - e) if cl is None else cl.project(cam, x - e)[0]
                jk[:, :, a] = (np.asarray(p1) - np.asarray(p0)).reshape(n, 2) / (2 * step)
            proj.append(jk)
        used = np.isfinite(flat).all(axis=-1)  # (N, n)
        jp = np.where(used[..., None, None], np.stack(proj), 0.0)
        with np.errstate(invalid="ignore"):
            normal = np.einsum("knai,knaj->nij", jp, jp)
            inv = np.linalg.inv(np.where(good[:, None, None], normal, np.eye(3)))
            jac = np.einsum("nij,knaj->knia", inv, jp)
    else:
        area = np.zeros((n, 3, 3))
        rays = []
        for k, (cam, cl) in enumerate(zip(cams, cells, strict=True)):
            used = np.isfinite(flat[k]).all(axis=-1)
            uvk = np.where(used[:, None], flat[k], 0.0)
            o, d, ok = _rays(cam, cl, uvk)
            ok &= used
            deriv = []
            for a in range(2):
                e = np.zeros(2)
                e[a] = step
                op, dp, okp = _rays(cam, cl, uvk + e)
                om, dm, okm = _rays(cam, cl, uvk - e)
                ok &= okp & okm
                deriv.append(((op - om) / (2 * step), (dp - dm) / (2 * step)))
            d = np.where(ok[:, None], d, 0.0)
            area += ok[:, None, None] * (np.eye(3) - d[:, :, None] * d[:, None, :])
            rays.append((o, d, ok, deriv))
        with np.errstate(invalid="ignore"):
            inv = np.linalg.inv(np.where(good[:, None, None], area, np.eye(3)))
        for k, (o, d, ok, deriv) in enumerate(rays):
            arm = np.where(ok[:, None], x - o, 0.0)
            proj = np.eye(3) - d[:, :, None] * d[:, None, :]
            for a, (dc, dd) in enumerate(deriv):
                dc = np.where(ok[:, None], dc, 0.0)
                dd = np.where(ok[:, None], dd, 0.0)
                rhs = np.einsum("nij,nj->ni", proj, dc)
                rhs += dd * np.einsum("ni,ni->n", d, arm)[:, None]
                rhs += d * np.einsum("ni,ni->n", dd, arm)[:, None]
                jac[k, :, :, a] = np.einsum("nij,nj->ni", inv, rhs)
    jac[:, ~good] = np.nan
    return jac.reshape(n_cam, *shape, 3, 2)


def point_covariance(jacobian, uv_covariance) -> np.ndarray:
    """``(..., 3, 3)``: the points' covariance from their views' ``(u, v)`` covariances.

    ``jacobian (N, ..., 3, 2)`` (:func:`point_jacobian`), ``uv_covariance
    (N, ..., 2, 2)`` pixel^2 -> ``sum_k J_k C_k J_k^T`` (mm^2): the views' errors are
    independent (different photos). NaN where a view in use has no covariance.
    """
    jac = np.asarray(jacobian, dtype=np.float64)
    cov = np.asarray(uv_covariance, dtype=np.float64)
    unused = np.all(jac == 0, axis=(-2, -1))
    cov = np.where(unused[..., None, None], 0.0, cov)
    return np.einsum("k...ia,k...ab,k...jb->...ij", jac, cov, jac)


# --- one face's views, and the propagation of a run ---------------------------------------


@dataclass(frozen=True, eq=False)
class FaceViews:
    """What one face measured, as :func:`points_uncertainty` needs it.

    ``name``; ``cameras`` (dict name -> PinholeCamera, the order of ``uv``); ``cell``;
    ``labels`` (pandas MultiIndex of ``(row, col)``, the face's targets); ``uv``
    ``(N, T, n, 2)`` the pixels triangulated (eccentricity-corrected);
    ``uv_covariance (N, T, n, 2, 2)`` their random covariance (NaN: unknown);
    ``duv_ddiameter (N, n, 2)`` the pixels' change per mm of membrane dot diameter
    (None: no eccentricity correction).
    """

    name: str
    cameras: dict
    cell: object
    labels: object
    uv: np.ndarray
    uv_covariance: np.ndarray
    duv_ddiameter: np.ndarray | None = None


@dataclass(frozen=True, eq=False)
class Propagation:
    """The systematic part of a run, kept in memory for the analysis after the points.

    ``labels`` the generators' (:class:`Generator`); ``points`` ``(G, T, F, N, 3)``
    float32, each point's change (mm) along each generator at one standard deviation;
    ``covers`` what the systematic part includes (the results' ``uncertainty_covers``
    attribute). Not written to the results file: a run opened again carries its
    systematic errors as variables, but re-analysing it with other regression domains
    gives NaN systematic errors there.
    """

    labels: tuple[str, ...]
    points: np.ndarray
    covers: str
    #: per face-averaged element strain (and ``eps_lat``): its random target gradients
    #: ``(T, F, N, 3)`` and systematic loadings ``(G, T)`` (:func:`strains_uncertainty`)
    average: dict = dataclasses.field(default_factory=dict)


def matched_covariance(tracks: Sequence[xr.Dataset], labels) -> np.ndarray:
    """The tracks' ``(u, v)`` random covariances at ``labels`` (``rig.match_views``'s).

    ``-> (n_camera, n_time, n_label, 2, 2)``; NaN where a camera has none or does not see
    the target.
    """
    import pandas as pd

    n_time = tracks[0].sizes["time"]
    out = np.full((len(tracks), n_time, len(labels), 2, 2), np.nan)
    for i, tr in enumerate(tracks):
        su, sv = error_name("u", "random"), error_name("v", "random")
        if su not in tr:
            continue
        pos = labels.get_indexer(pd.MultiIndex.from_arrays([tr["row"].values, tr["col"].values]))
        ok = pos >= 0
        a, b = tr[su].values[:, ok], tr[sv].values[:, ok]
        r = tr["uv_random_correlation"].values[:, ok]
        out[i][:, pos[ok], 0, 0] = a * a
        out[i][:, pos[ok], 1, 1] = b * b
        out[i][:, pos[ok], 0, 1] = out[i][:, pos[ok], 1, 0] = r * a * b
    return out


def _perturbed_face(face: FaceViews, gen: Generator, sign: float):
    """The face's cameras, cell and pixels moved ``sign`` standard deviations along ``gen``.

    None when ``gen`` does not touch the face.
    """
    cams = dict(face.cameras)
    touched = False
    for name in set(gen.cameras) & set(cams):
        names, dx = gen.cameras[name]
        cam = cams[name]
        cams[name] = camera_from_vector(cam, names, camera_vector(cam, names) + sign * dx)
        touched = True
    cell = face.cell
    if (
        gen.cell is not None
        and hasattr(cell, "axis_point")
        and (gen.faces is None or face.name in gen.faces)
    ):
        cell = cell_from_vector(cell, gen.cell[0], sign * gen.cell[1])
        touched = True
    uv = face.uv
    if gen.pixels and face.duv_ddiameter is not None:
        uv = uv + sign * gen.pixels * face.duv_ddiameter[:, None]
        touched = True
    return (list(cams.values()), uv, cell) if touched else None


def _union_index(points: xr.Dataset, labels) -> np.ndarray:
    import pandas as pd

    union = pd.MultiIndex.from_arrays([points["row"].values, points["col"].values])
    return union.get_indexer(labels)


def points_uncertainty(
    points: xr.Dataset,
    faces: Sequence[FaceViews],
    inputs: SystematicInputs | None = None,
    *,
    refine: bool = False,
) -> tuple[xr.Dataset, Propagation]:
    """The random and systematic errors of every point and frame.

    Parameters
    ----------
    points : xarray.Dataset
        The run's points over ``(time, face, target)`` (:meth:`Test.measure`).
    faces : sequence of FaceViews
        Per face, its cameras, cell, pixels and their covariances.
    inputs : SystematicInputs, optional
        The systematic part's inputs; None: none (random part only).
    refine : bool
        The points are reprojection-optimal.

    Returns
    -------
    points : xarray.Dataset
        With ``x_random_error``, ``y_random_error``, ``z_random_error`` (mm; zero in the
        reference photo, frame 0), ``xy_random_correlation``, ``xz_...``, ``yz_...``,
        ``x_systematic_error``, ... (mm, absolute positions) and ``dx_systematic_error``,
        ... (mm, the displacement from frame 0), linked by ``ancillary_variables``.
    propagation : Propagation
        The systematic loadings, for the strains and the analysis.
    """
    inputs = inputs or SystematicInputs()
    names = [c for f in faces for c in f.cameras]
    gens = generators(names, inputs, cell_faces=[f.name for f in faces if f.cell is not None])
    t_, f_, n_ = points.sizes["time"], points.sizes["face"], points.sizes["target"]
    cov = np.full((t_, f_, n_, 3, 3), np.nan)
    load = np.zeros((len(gens), t_, f_, n_, 3), dtype=np.float32)
    xyz = np.stack([points[v].transpose("time", "face", "target").values for v in "xyz"], -1)
    faces_of = list(np.asarray(points["face"].values))
    for face in faces:
        fi = faces_of.index(face.name)
        pos = _union_index(points, face.labels)
        x = xyz[:, fi, pos]  # (T, n, 3)
        cams = list(face.cameras.values())
        jac = point_jacobian(cams, face.uv, face.cell, points=x, refine=refine)
        cov[:, fi, pos] = point_covariance(jac, face.uv_covariance)
        for g, gen in enumerate(gens):
            plus, minus = _perturbed_face(face, gen, 1.0), _perturbed_face(face, gen, -1.0)
            if plus is None:
                continue
            d = (
                triangulate(*plus, refine=refine).points
                - triangulate(*minus, refine=refine).points
            )
            load[g, :, fi][:, pos] = np.where(np.isfinite(x), 0.5 * d, 0.0)
    out = _attach_point_errors(points, cov, load)
    covers = _covers(gens)
    out.attrs["uncertainty_covers"] = covers
    return out, Propagation(labels=tuple(g.label for g in gens), points=load, covers=covers)


def _covers(gens) -> str:
    """What the errors include, for the results' ``uncertainty_covers`` attribute."""
    kinds = sorted({g.label.rsplit(" #", 1)[0] for g in gens})
    return "random: the photos' noise through the correlation matches; systematic: " + (
        ", ".join(kinds) if kinds else "nothing stated"
    )


def _attach_point_errors(points, cov, load) -> xr.Dataset:
    dims = ("time", "face", "target")
    data = {}
    with np.errstate(invalid="ignore", divide="ignore"):
        sd = np.sqrt(np.diagonal(cov, axis1=-2, axis2=-1))
        for i, v in enumerate("xyz"):
            data[error_name(v, "random")] = (dims, sd[..., i])
        for i, j in ((0, 1), (0, 2), (1, 2)):
            rho = np.where(
                sd[..., i] * sd[..., j] > 0, cov[..., i, j] / (sd[..., i] * sd[..., j]), 0.0
            )
            data[f"{'xyz'[i]}{'xyz'[j]}_random_correlation"] = (
                dims,
                np.where(np.isfinite(sd[..., i]), rho, np.nan),
            )
        sys = np.sqrt((load.astype(np.float64) ** 2).sum(axis=0))
        disp = load.astype(np.float64) - load[:, :1].astype(np.float64)
        sys_d = np.sqrt((disp**2).sum(axis=0))
    base = np.isfinite(np.stack([points[v].transpose(*dims).values for v in "xyz"], -1))
    for i, v in enumerate("xyz"):
        data[error_name(v, "systematic")] = (dims, np.where(base[..., i], sys[..., i], np.nan))
        data[error_name(f"d{v}", "systematic")] = (
            dims,
            np.where(base[..., i], sys_d[..., i], np.nan),
        )
    return annotate(points.assign(data))


def point_random_covariance(points: xr.Dataset) -> np.ndarray:
    """``(T, F, N, 3, 3)`` random covariance of the points from their error variables."""
    dims = ("time", "face", "target")
    sd = np.stack([points[error_name(v, "random")].transpose(*dims).values for v in "xyz"], -1)
    cov = sd[..., :, None] * sd[..., None, :]
    for i, j in ((0, 1), (0, 2), (1, 2)):
        rho = points[f"{'xyz'[i]}{'xyz'[j]}_random_correlation"].transpose(*dims).values
        cov[..., i, j] *= rho
        cov[..., j, i] *= rho
    return cov
