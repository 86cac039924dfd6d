"""Ray-traced rendering of the dotted specimen, seen through the cell.

A pixel's colour is found by following its ray from the camera (``camera.rays``),
through the cell wall into the water (``cell.trace``), to the *deformed* specimen
surface, and reading the membrane texture at the reference surface coordinates
``(theta0, Y0)`` of the point it hits (``Specimen.texture``).

The deformed surface is parametrised by its reference coordinates,
``X(theta0, Y0) = deformation([R sin(theta0), Y0, R cos(theta0)], t)``, so a ray
``o + lam d`` meets it where ``X(theta0, Y0) - o - lam d = 0``: three equations in
``(theta0, Y0, lam)``, solved by Newton's method with a finite-difference Jacobian of
the deformation (any callable ``deformation(xyz, t) -> xyz`` works; no inverse is
needed). The solution is converged to ``tol`` (default 1e-9 mm, about 1e-7 px).

Speed comes from doing the exact work only where the image changes:

1. a coarse pass traces the corners of ``block x block`` pixel blocks;
2. a block whose four corners have the same colour, each evaluated with a pixel
   footprint wider than the block (so that no dot, strip or specimen edge can come
   within a block of any corner), is filled with that colour;
3. every pixel of the other blocks is traced exactly (Newton from the interpolated
   corner solution) and coloured with a box-filter edge ramp over its footprint;
   pixels within ~1.5 px of an edge are supersampled ``supersample x supersample``
   with the local affine map pixel -> surface (from the traced neighbours), each
   sub-sample again ramp-filtered.

Rendering error
---------------
Stated bound: the intensity centroid of a noise-free rendered dot lies within
**0.005 px** of its exact image centroid, for dots within 60 degrees of the
camera's line of sight. "Exact" is computed independently of the renderer: the
dot's outline (a circle on the unrolled membrane) is deformed and projected point
by point (``camera.project`` in air, ``RefractiveCell.project`` through the cell)
and the polygon is integrated over square box-filter pixels (at full resolution its
plain area centroid, pixelisation being negligible there). Measured with the
defaults (``tests/test_synthetic_render.py``, ``supersample`` 4, or 8 below 800 px):

* 1/8 scale (dots ~6 px), through the cell: max 0.0019 px; in air (~5 px dots):
  0.0029 px; 1/4 scale: 0.0017 px;
* full resolution (dots ~47 px), through the cell, against the area centroid:
  max 0.0013 px;
* 10-15 % barrelling, lubricated drift, rigid rotation at 1/4 scale: max 0.0031 px;
* dots 60-75 degrees from the line of sight (near the silhouette): up to 0.012 px.

Supersampling matters: with ``supersample=1`` (ramp filter only) the error is
0.024 px. Perspective eccentricity (the image of a circle's centre is not the
centroid of its image: up to 0.3 px at full resolution) is *not* a rendering error;
:func:`image_truth` reports both the projected centre (``u, v``) and the outline
centroid (``u_centroid, v_centroid``).

Speed (``benchmarks/render.py``, 2 shared cores): a full-resolution 17.7 MP frame
of :meth:`Specimen.paper` through the cell costs about 3.5 s of CPU, 1/4 scale
about 0.45 s.
"""

from __future__ import annotations

import dataclasses
import logging
import math
from dataclasses import dataclass

import numpy as np

from ._scene import (
    BACKGROUND,  # noqa: F401 (the default colours, public here as before the split)
    PLATEN,  # noqa: F401
    RenderOptions,
    _intersect,
    _Scene,
    _wrap,
    surface_hits,
)

__all__ = [
    "RenderOptions",
    "RenderedSeries",
    "calibration_truth",
    "image_truth",
    "render",
    "render_calibration",
    "render_series",
    "surface_hits",
]

log = logging.getLogger(__name__)

_TWO_PI = 2.0 * math.pi

#: photo time of ``t = 0`` in rendered series
DEFAULT_START = np.datetime64("2026-01-05T09:00:00", "ms")


# --- rendering ---------------------------------------------------------------------


def _node_footprint(scene, th, Y, hit):
    """Conservative footprint (mm) at each coarse node, (nv, nu).

    1.6 times the largest surface distance to a neighbouring node, so a corner
    whose ramp-filtered colour is pure has no edge within 0.8 node spacings; every
    point of a block is within 0.71 spacings of one of its corners.
    """
    s = scene.R0 * th
    big = np.zeros(th.shape)
    for axis in (0, 1):
        ds = np.diff(s, axis=axis)
        ds = (ds + math.pi * scene.R0) % (_TWO_PI * scene.R0) - math.pi * scene.R0
        dist = np.hypot(ds, np.diff(Y, axis=axis))
        pad = [(0, 0), (0, 0)]
        pad[axis] = (1, 0)
        a = np.pad(dist, pad, constant_values=np.nan)
        pad[axis] = (0, 1)
        b = np.pad(dist, pad, constant_values=np.nan)
        big = np.fmax(big, np.fmax(a, b))
    valid = np.isfinite(big) & hit
    fallback = float(np.nanmax(big[valid])) if valid.any() else 1.0
    big = np.where(valid & (big > 0), big, fallback)
    return 1.6 * big


def _jacobian(s, Y, hit):
    """Per-pixel Jacobian of ``(s, Y)`` w.r.t. ``(u, v)`` in blocks (n, B, B).

    Central differences inside, one-sided at block edges; NaN where neighbours miss.
    """
    s = np.where(hit, s, np.nan)
    Y = np.where(hit, Y, np.nan)
    su = np.gradient(s, axis=2)
    sv = np.gradient(s, axis=1)
    Yu = np.gradient(Y, axis=2)
    Yv = np.gradient(Y, axis=1)
    return su, sv, Yu, Yv


def render(
    camera,
    specimen,
    deformation=None,
    t: float = 0.0,
    *,
    cell=None,
    window: tuple[int, int, int, int] | None = None,
    options: RenderOptions | None = None,
) -> np.ndarray:
    """Render a camera's noise-free view of the (deformed) specimen.

    Parameters
    ----------
    camera : PinholeCamera
        Must have ``size`` (width, height).
    specimen : Specimen
        Or anything with ``radius``, ``height`` and ``texture(theta, Y, footprint)``
        (e.g. a calibration sheet from :func:`stereotriax.synthetic.rig.calibration_sheet`).
    deformation : callable ``(xyz, t) -> xyz`` or None
        Maps reference surface points to current ones; None: undeformed.
    t : float
        Time or stage parameter passed to ``deformation``.
    cell : RefractiveCell, FlatWindow or None
        The wall and water between camera and specimen; None renders in air.
    window : (u0, v0, u1, v1), optional
        Render only pixels ``u0 <= u < u1``, ``v0 <= v < v1`` (a crop); default the
        whole image.
    options : RenderOptions, optional
        Supersampling, block size, colours, tolerances.

    Returns
    -------
    numpy.ndarray
        ``(height, width, 3)`` float32 linear RGB in [0, 1] (or the window's shape),
        indexed ``img[v, u]``.

    Notes
    -----
    See the module docstring for the method and the stated rendering-error bound.
    """
    opts = options or RenderOptions()
    if camera.size is None:
        raise ValueError("camera.size is None: give the camera an image size (width, height)")
    W, Himg = camera.size
    u0, v0, u1, v1 = (0, 0, W, Himg) if window is None else (int(x) for x in window)
    if not (0 <= u0 < u1 <= W and 0 <= v0 < v1 <= Himg):
        raise ValueError(f"window must satisfy 0 <= u0 < u1 <= {W}, 0 <= v0 < v1 <= {Himg}")
    B = opts.block or (8 if min(W, Himg) >= 2000 else 4)
    scene = _Scene(camera, specimen, deformation, t, cell, opts)
    scene.supersample = opts.supersample or (4 if min(W, Himg) >= 800 else 8)
    nbu = -(-(u1 - u0) // B)
    nbv = -(-(v1 - v0) // B)

    # 1. coarse pass on block corners
    nu_ = u0 + B * np.arange(nbu + 1)
    nv_ = v0 + B * np.arange(nbv + 1)
    NU, NV = np.meshgrid(nu_.astype(np.float64), nv_.astype(np.float64))
    o, d, ok = scene.rays(np.stack([NU.ravel(), NV.ravel()], axis=-1))
    th0, Y0s, lam0, may = scene.start(np.nan_to_num(o), np.nan_to_num(d))
    th, Yn, hit = _intersect(scene, o, d, th0, Y0s, lam0, ok & may)
    shape_n = NU.shape
    th = th.reshape(shape_n)
    Yn = Yn.reshape(shape_n)
    hit = hit.reshape(shape_n)
    fp = _node_footprint(scene, th, Yn, hit)
    col = np.broadcast_to(scene.background, (*shape_n, 3)).copy()
    if hit.any():
        col[hit] = scene.texture(th[hit], Yn[hit], fp[hit])

    # 2. classify blocks
    c00, c01, c10, c11 = col[:-1, :-1], col[:-1, 1:], col[1:, :-1], col[1:, 1:]
    # (a silhouette shows as a colour change; rays missing the surface beyond the
    # platens have the background colour on both sides, so hit status is not compared)
    same = (
        (np.abs(c00 - c01).max(-1) < 1e-12)
        & (np.abs(c00 - c10).max(-1) < 1e-12)
        & (np.abs(c00 - c11).max(-1) < 1e-12)
    )
    img = np.empty((nbv * B, nbu * B, 3), dtype=np.float32)
    img.reshape(nbv, B, nbu, B, 3)[:] = c00[:, None, :, None, :]
    mixed = np.argwhere(~same)  # (n, 2): block row, block col
    log.debug("render: %d of %d blocks traced per pixel", len(mixed), same.size)

    if len(mixed):
        _render_blocks(scene, img, mixed, B, u0, v0, th, Yn, hit)

    return img[: v1 - v0, : u1 - u0]


def _colour_key(rgb):
    """Integer key of colours (..., 3) quantised to 2**-20 (exact-colour lookup)."""
    q = np.rint(np.asarray(rgb) * (1 << 20)).astype(np.int64)
    return (q[..., 0] << 42) | (q[..., 1] << 21) | q[..., 2]


def _is_pure(rgb, pure):
    """Whether colours (n, 3) equal one of the pure colours (k, 3) (to 2**-20)."""
    return np.isin(_colour_key(rgb), _colour_key(pure))


def _catmull_rom(B):
    """Catmull-Rom weights (B, 4) for nodes -1, 0, 1, 2 at offsets ``k / B``."""
    t = np.arange(B) / B
    t2, t3 = t * t, t * t * t
    return 0.5 * np.stack(
        [-t3 + 2 * t2 - t, 3 * t3 - 5 * t2 + 2, -3 * t3 + 4 * t2 + t, t3 - t2], axis=-1
    )


def _pixel_params(scene, mixed, B, u0, v0, th_n, Y_n, hit_n):
    """Reference coordinates of every pixel of the mixed blocks, (n, B, B) each.

    Blocks whose 4 x 4 node neighbourhood all hit the surface interpolate the exact
    node solutions with Catmull-Rom splines (error of order B^3 times the third
    derivatives of the smooth pixel -> surface map; measured below 1e-4 px); the
    others (at the silhouette) are traced pixel by pixel with Newton's method.
    """
    n = len(mixed)
    by, bx = mixed[:, 0], mixed[:, 1]
    nv, nu = th_n.shape
    # angles relative to a reference so a face never straddles the +-pi seam
    ref = float(np.angle(np.nanmean(np.exp(1j * th_n[hit_n])))) if hit_n.any() else 0.0
    rel = np.where(hit_n, _wrap(th_n - ref), np.nan)
    off = np.arange(-1, 3)
    rows = by[:, None] + off[None, :]  # (n, 4)
    cols = bx[:, None] + off[None, :]
    inside = (rows.min(1) >= 0) & (rows.max(1) < nv) & (cols.min(1) >= 0) & (cols.max(1) < nu)
    rr = np.clip(rows, 0, nv - 1)
    cc = np.clip(cols, 0, nu - 1)
    nb_hit = hit_n[rr[:, :, None], cc[:, None, :]].all(axis=(1, 2)) & inside
    if nb_hit.any():
        # interpolation error estimate: third differences of the node values over
        # the first differences, in pixels (Catmull-Rom reproduces quadratics)
        r4 = rr[nb_hit][:, :, None]
        c4 = cc[nb_hit][:, None, :]
        m = int(nb_hit.sum())
        d1 = np.zeros(m)
        d3 = np.zeros(m)
        for vals in (scene.R0 * rel[r4, c4], Y_n[r4, c4]):  # (m, 4, 4) mm
            for ax in (1, 2):
                d1 = np.fmax(d1, np.abs(np.diff(vals, axis=ax)).max(axis=(1, 2)))
                d3 = np.fmax(d3, np.abs(np.diff(vals, n=3, axis=ax)).max(axis=(1, 2)))
        # Catmull-Rom's error on a cubic is at most ~0.008 h^3 f''', i.e. about
        # B * d3 / (125 * d1) pixels: the bound below keeps it under ~3e-4 px
        with np.errstate(divide="ignore", invalid="ignore"):
            worst = B * d3 / (16.0 * d1)
        smooth = worst < 2e-3
        nb_hit[np.flatnonzero(nb_hit)[~smooth]] = False
    if scene.opts.exact:
        nb_hit[:] = False
    th = np.full((n, B, B), np.nan)
    Y = np.full((n, B, B), np.nan)
    hit = np.zeros((n, B, B), dtype=bool)
    if nb_hit.any():
        w = _catmull_rom(B)
        r4 = rr[nb_hit][:, :, None]
        c4 = cc[nb_hit][:, None, :]
        th[nb_hit] = ref + np.einsum("ai,bj,nij->nab", w, w, rel[r4, c4])
        Y[nb_hit] = np.einsum("ai,bj,nij->nab", w, w, Y_n[r4, c4])
        hit[nb_hit] = True
    exact = ~nb_hit
    if exact.any():
        k = np.arange(B)
        ex_by, ex_bx = by[exact], bx[exact]
        U = (u0 + ex_bx * B)[:, None, None] + k[None, None, :] + 0 * k[None, :, None]
        V = (v0 + ex_by * B)[:, None, None] + k[None, :, None] + 0 * k[None, None, :]
        uv = np.stack([U.ravel(), V.ravel()], axis=-1).astype(np.float64)
        o, d, ok = scene.rays(uv)
        t_s, Y_s, lam_s, may = scene.start(np.nan_to_num(o), np.nan_to_num(d))
        # blocks whose four corners hit: start from the corners' bilinear interpolant
        cr = np.stack([ex_by, ex_by, ex_by + 1, ex_by + 1], axis=-1)
        cc_ = np.stack([ex_bx, ex_bx + 1, ex_bx, ex_bx + 1], axis=-1)
        four = hit_n[cr, cc_].all(axis=-1)
        if four.any():
            f = k / B
            fu, fv = f[None, None, :], f[:, None][None]
            wts = [(1 - fu) * (1 - fv), fu * (1 - fv), (1 - fu) * fv, fu * fv]
            ct, cy = rel[cr[four], cc_[four]], Y_n[cr[four], cc_[four]]
            bt = sum(w * ct[:, j, None, None] for j, w in enumerate(wts))
            bY = sum(w * cy[:, j, None, None] for j, w in enumerate(wts))
            sel = np.repeat(four, B * B)
            t_s[sel] = _wrap(ref + bt.ravel())
            Y_s[sel] = bY.ravel()
            Xs = scene.X(t_s[sel], Y_s[sel])
            lam_s[sel] = np.einsum("ij,ij->i", Xs - o[sel], d[sel])
            may = may | sel
        t_e, Y_e, h_e = _intersect(scene, o, d, t_s, Y_s, lam_s, ok & may)
        shape = (int(exact.sum()), B, B)
        th[exact] = t_e.reshape(shape)
        Y[exact] = Y_e.reshape(shape)
        hit[exact] = h_e.reshape(shape)
    return th, Y, hit


def _render_blocks(scene, img, mixed, B, u0, v0, th_n, Y_n, hit_n):
    """Colour every pixel of the mixed blocks and write them into ``img``."""
    S = scene.supersample
    n = len(mixed)
    by, bx = mixed[:, 0], mixed[:, 1]
    th, Y, hit = _pixel_params(scene, mixed, B, u0, v0, th_n, Y_n, hit_n)
    shape = (n, B, B)
    s = scene.R0 * (th[:, :, :1] + _wrap(th - th[:, :, :1]))
    s = np.where(hit, s, np.nan)
    su, sv, Yu, Yv = _jacobian(s, Y, hit)
    fp = np.sqrt(np.abs(su * Yv - sv * Yu))  # isotropic footprint, mm per pixel
    extent = np.hypot(su, Yu) + np.hypot(sv, Yv)  # >= pixel width along any direction
    bad_j = ~np.isfinite(fp)
    fin = np.isfinite(extent).reshape(n, -1)
    big = np.where(fin, extent.reshape(n, -1), 0.0).max(axis=1)  # block's largest
    fp = np.where(bad_j, big[:, None, None] / 2, fp)
    extent = np.where(bad_j, big[:, None, None], extent)

    out = np.broadcast_to(scene.background, (*shape, 3)).copy()
    th_h, Y_h = th[hit], Y[hit]
    # edge pixels: an edge crosses the pixel when the ramp over 1.1 x its largest
    # extent is not a pure colour (a blend of two of the scene's colours)
    col_h = scene.texture(th_h, Y_h, 1.1 * extent[hit])
    near = ~_is_pure(col_h, scene.pure_colours)
    ramp_only = near & (bad_j[hit] if S > 1 else True)  # the others are supersampled
    if ramp_only.any():
        col_h[ramp_only] = scene.texture(th_h[ramp_only], Y_h[ramp_only], fp[hit][ramp_only])
    out[hit] = col_h

    if S > 1:
        edge = np.zeros(shape, dtype=bool)
        edge[hit] = near
        edge &= ~bad_j
        if edge.any():
            off = (np.arange(S) + 0.5) / S - 0.5
            du, dv = np.meshgrid(off, off)
            du = du.ravel()[None, :]
            dv = dv.ravel()[None, :]
            ss = s[edge][:, None] + su[edge][:, None] * du + sv[edge][:, None] * dv
            YY = Y[edge][:, None] + Yu[edge][:, None] * du + Yv[edge][:, None] * dv
            fpe = np.broadcast_to((fp[edge] / S)[:, None], ss.shape)
            sub = scene.texture(_wrap(ss / scene.R0).ravel(), YY.ravel(), fpe.ravel())
            out[edge] = sub.reshape(-1, S * S, 3).mean(axis=1)

    nbv, nbu = img.shape[0] // B, img.shape[1] // B
    img.reshape(nbv, B, nbu, B, 3)[by, :, bx, :] = out


# --- series, ground truth and calibration frames -----------------------------------


def _project(camera, xyz, cell):
    """Pixels of points (..., 3) seen by ``camera`` (through ``cell`` if given).

    NaN where the projection fails or falls outside the image.
    """
    xyz = np.asarray(xyz, dtype=np.float64)
    if cell is None:
        uv = camera.project(xyz)
    else:
        uv, status = cell.project(camera, xyz)
        uv = np.where((status == 0)[..., None], uv, np.nan)
    if camera.size is not None:
        w, h = camera.size
        with np.errstate(invalid="ignore"):
            out = (uv[..., 0] < -0.5) | (uv[..., 0] > w - 0.5)
            out |= (uv[..., 1] < -0.5) | (uv[..., 1] > h - 0.5)
        uv = np.where(out[..., None], np.nan, uv)
    return uv


def _outline_centroids(camera, cell, surface, deformation, t, theta0, Y0, n_outline):
    """Area centroids (n, 2) of the projected outlines of dots at (theta0, Y0) (n,)."""
    phi = np.linspace(0.0, _TWO_PI, n_outline, endpoint=False)
    r = 0.5 * float(surface.dot_diameter)
    th = theta0[:, None] + (r / surface.radius) * np.cos(phi)[None, :]
    Y = Y0[:, None] + r * np.sin(phi)[None, :]
    ref = np.stack([surface.radius * np.sin(th), Y, surface.radius * np.cos(th)], axis=-1)
    cur = ref if deformation is None else np.asarray(deformation(ref, t))
    uv = _project(camera, cur, cell)  # (n, m, 2)
    x, y = uv[..., 0], uv[..., 1]
    x1, y1 = np.roll(x, -1, axis=1), np.roll(y, -1, axis=1)
    cr = x * y1 - x1 * y
    A = 0.5 * cr.sum(axis=1)
    with np.errstate(invalid="ignore", divide="ignore"):
        cu = ((x + x1) * cr).sum(axis=1) / (6 * A)
        cv = ((y + y1) * cr).sum(axis=1) / (6 * A)
    return np.stack([cu, cv], axis=-1)


def image_truth(
    rig,
    points,
    *,
    specimen=None,
    deformation=None,
    centroids: bool = False,
    n_outline: int = 96,
    noise=None,
    cells=None,
):
    """Add each camera's true image positions to 3D ground truth.

    Parameters
    ----------
    rig : Rig
    points : xarray.Dataset
        3D ground truth over ``(time, face, target)`` with ``x, y, z`` (mm), e.g.
        :func:`stereotriax.synthetic.stages.ground_truth`; ``time`` in s.
    specimen, deformation
        Needed with ``centroids=True`` (the dot outlines).
    centroids : bool
        Also give ``u_centroid, v_centroid``: the area centroid of each dot's
        projected outline, which differs from the projected centre by the
        perspective (and refraction) eccentricity.
    n_outline : int
        Outline points per dot for the centroids.
    noise : CameraNoise, optional
        Its drift is included in ``u, v`` and reported as ``drift_u, drift_v``.
    cells : sequence, optional
        The cell of each time (e.g. a laboratory's
        :meth:`~stereotriax.synthetic.laboratory.Laboratory.test_cell`); default
        ``rig.cell`` throughout.

    Returns
    -------
    xarray.Dataset
        ``points`` plus ``u, v`` (and optionally ``u_centroid, v_centroid``) over
        ``(time, camera, target)``: pixels (NaN where the camera's face does not see
        the target, the projection fails or falls outside the image), including
        drift; ``drift_u, drift_v`` over ``(time, camera)``; coordinate
        ``camera_face(camera)``.
    """
    from .. import vocabulary

    names = list(rig.cameras)
    faces = list(points["face"].values)
    times = np.asarray(points["time"].values, dtype=np.float64)
    nT, nK = times.size, points.sizes["target"]
    uv = np.full((nT, len(names), nK, 2), np.nan)
    cen = np.full((nT, len(names), nK, 2), np.nan) if centroids else None
    drift = np.zeros((nT, len(names), 2))
    if centroids and specimen is None:
        raise ValueError("centroids=True needs the specimen (dot outlines)")
    cells = [rig.cell] * nT if cells is None else list(cells)
    if len(cells) != nT:
        raise ValueError(f"cells must give one cell per time ({nT}); got {len(cells)}")
    for c, name in enumerate(names):
        face = rig.camera_face[name]
        if face not in faces:
            continue
        fi = faces.index(face)
        for i, t in enumerate(times):
            cam = rig.cameras[name]
            if noise is not None:
                drift[i, c] = noise.drift(t)
                cam = noise.drifted(cam, t)
            xyz = np.stack(
                [points[k].values[i, fi] for k in ("x", "y", "z")], axis=-1
            )  # (target, 3)
            seen = np.isfinite(xyz).all(axis=-1)
            if not seen.any():
                continue
            uv[i, c, seen] = _project(cam, xyz[seen], cells[i])
            if centroids:
                th0 = points["theta0"].values[fi, seen]
                Y0 = points["Y0"].values[fi, seen]
                cen[i, c, seen] = _outline_centroids(
                    cam, cells[i], specimen, deformation, t, th0, Y0, n_outline
                )
    dims = ("time", "camera", "target")
    ds = points.assign(
        u=(dims, uv[..., 0]),
        v=(dims, uv[..., 1]),
        drift_u=(("time", "camera"), drift[..., 0]),
        drift_v=(("time", "camera"), drift[..., 1]),
    )
    if centroids:
        ds = ds.assign(u_centroid=(dims, cen[..., 0]), v_centroid=(dims, cen[..., 1]))
    ds = ds.assign_coords(
        camera=names, camera_face=("camera", [rig.camera_face[n] for n in names])
    )
    return vocabulary.annotate(ds)


def calibration_truth(rig, sheet, *, min_cos: float = 0.25):
    """Known coordinates of the calibration sheet's targets and their pixels.

    Parameters
    ----------
    rig : Rig
    sheet : Specimen
        From :func:`stereotriax.synthetic.rig.calibration_sheet` (on the cell's
        outer surface, seen in air).
    min_cos : float
        A target counts as seen by a camera when the cosine between the sheet's
        outward normal and the direction to the camera exceeds this.

    Returns
    -------
    xarray.Dataset
        Over ``target``: ``x, y, z`` (mm), ``row``, ``col``, ``kind``; over
        ``(camera, target)``: ``u, v`` = ``camera.project(xyz)`` (no refraction:
        the sheet is outside the cell), NaN where unseen or outside the image.
    """
    import xarray as xr

    from .. import vocabulary

    tg = sheet.targets()
    xyz = np.stack([tg[k].values for k in ("x", "y", "z")], axis=-1)
    normal = np.stack([tg["x"].values, np.zeros(xyz.shape[0]), tg["z"].values], axis=-1)
    normal /= np.linalg.norm(normal, axis=-1, keepdims=True)
    visible = ~tg["hidden"].values
    names = list(rig.cameras)
    uv = np.full((len(names), xyz.shape[0], 2), np.nan)
    for c, name in enumerate(names):
        cam = rig.cameras[name]
        to_cam = cam.center - xyz
        to_cam /= np.linalg.norm(to_cam, axis=-1, keepdims=True)
        seen = visible & (np.einsum("ij,ij->i", normal, to_cam) > min_cos)
        uv[c, seen] = _project(cam, xyz[seen], None)
    ds = xr.Dataset(
        {
            "x": ("target", xyz[:, 0]),
            "y": ("target", xyz[:, 1]),
            "z": ("target", xyz[:, 2]),
            "u": (("camera", "target"), uv[..., 0]),
            "v": (("camera", "target"), uv[..., 1]),
        },
        coords={
            "camera": names,
            "camera_face": ("camera", [rig.camera_face[n] for n in names]),
            "target": tg["target"].values,
            "row": ("target", tg["row"].values),
            "col": ("target", tg["col"].values),
            "kind": ("target", tg["kind"].values),
        },
        attrs={"source": "stereotriax.synthetic calibration sheet", "radius": sheet.radius},
    )
    return vocabulary.annotate(ds)


def _to_uint8_frame(clean, noise, rng, t, *, jpeg_in_memory):
    """Apply ``noise`` (or plain quantisation) to a clean rendering."""
    from .noise import CameraNoise

    model = noise or CameraNoise.none()
    if not jpeg_in_memory and model.jpeg_quality is not None:
        model = model.replace(jpeg_quality=None)  # compressed once, when written
    return model.apply(clean, rng=rng, time=t)


@dataclass(frozen=True, eq=False)
class RenderedSeries:
    """Result of :func:`render_series` and :func:`render_calibration`.

    Attributes
    ----------
    frames : dict of str to numpy.ndarray or None
        Per camera, ``(time, height, width, 3)`` uint8 RGB (None when written to
        files without ``keep_frames``).
    paths : dict of str to list of pathlib.Path or None
        Per camera, the JPEG files written (one folder per camera).
    truth : xarray.Dataset
        Ground truth (see :func:`image_truth` / :func:`calibration_truth`).
    """

    frames: dict | None
    paths: dict | None
    truth: object

    def __repr__(self) -> str:
        cams = list((self.frames or self.paths or {}).keys())
        return f"RenderedSeries(cameras={cams}, truth={dict(self.truth.sizes)})"


def render_series(
    rig,
    specimen,
    deformation,
    times,
    *,
    rng: np.random.Generator,
    noise=None,
    out_dir=None,
    cameras=None,
    start=None,
    quality: int = 95,
    keep_frames: bool | None = None,
    centroids: bool = False,
    half_angle: float = math.radians(50.0),
    options: RenderOptions | None = None,
    laboratory=None,
    cell_pressure=None,
) -> RenderedSeries:
    """Render an image series of a deforming specimen from every camera of a rig.

    Parameters
    ----------
    rig : Rig
        Cameras and cell (e.g. :func:`stereotriax.synthetic.rig.paper_rig`).
    specimen : Specimen
    deformation : Deformation or None
        ``deformation(xyz, t)`` at each of ``times`` (None: the specimen at rest).
    times : array_like
        (n,) times in s (or stage parameters) of the frames.
    rng : numpy.random.Generator
        All noise comes from it (frames are drawn time by time, camera by camera).
    noise : CameraNoise, optional
        Camera noise model; None gives noise-free 8-bit frames (or the
        laboratory's camera noise). Its drift shifts the principal point exactly
        before rendering.
    out_dir : path, optional
        Write JPEG files ``out_dir/<camera>/<camera>_<i>.jpg`` carrying EXIF
        DateTimeOriginal ``start + time`` (via :func:`stereotriax.io.write_jpeg`,
        at ``noise.jpeg_quality`` or else ``quality``), one folder per camera.
    cameras : sequence of str, optional
        Subset of the rig's cameras.
    start : numpy.datetime64, optional
        Photo time of ``times == 0`` (default :data:`DEFAULT_START`).
    quality : int
        JPEG quality for files when ``noise`` has none.
    keep_frames : bool, optional
        Keep the arrays in memory too (default: only when not writing files).
    centroids : bool
        Also compute the dots' outline centroids (see :func:`image_truth`).
    half_angle : float
        Targets seen by a face (rad from its centre), for the ground truth.
    options : RenderOptions, optional
    laboratory : Laboratory, optional
        The actual laboratory (:class:`~stereotriax.synthetic.laboratory.Laboratory`):
        ``rig`` is then the nominal one, and the photos (and the truth's pixels)
        are of the actual cameras and the actual cell of each frame, lit and
        stamped as the laboratory says. None: ``rig`` as it is (the ideal
        laboratory, bit for bit).
    cell_pressure : array_like, optional
        (n,) cell pressure at each of ``times``, kPa (the wall under pressure of a
        laboratory with ``wall_modulus``); default 0.

    Returns
    -------
    RenderedSeries
        ``frames``, ``paths`` and ``truth``: the 3D ground truth over
        ``(time, face, target)`` (:func:`stereotriax.synthetic.stages.ground_truth`)
        plus ``u, v`` over ``(time, camera, target)`` and coordinate
        ``datetime(time)``.
    """
    from pathlib import Path

    from ..io import write_jpeg
    from .deform import Identity
    from .stages import ground_truth

    names = _camera_names(rig, cameras, rng)
    times = np.atleast_1d(np.asarray(times, dtype=np.float64))
    keep = (out_dir is None) if keep_frames is None else bool(keep_frames)
    dfm = Identity() if deformation is None else deformation
    faces = [f for f in rig.face_names if any(rig.camera_face[n] == f for n in names)]
    pts = ground_truth(specimen, dfm, times, faces, half_angle=half_angle)
    lab = laboratory
    pressure = np.zeros(times.size) if cell_pressure is None else np.asarray(cell_pressure, float)
    if pressure.shape != times.shape:
        raise ValueError(f"cell_pressure must give one value per time ({times.size})")
    cells = [rig.cell] * times.size
    if lab is not None:
        noise = lab.camera_noise if noise is None else noise
        rig = lab.actual_rig(rig)
        cells = [lab.test_cell(rig.cell, t, p) for t, p in zip(times, pressure, strict=True)]
    sub_rig = _sub_rig(rig, names)
    truth = image_truth(
        sub_rig, pts, specimen=specimen, deformation=dfm, centroids=centroids, noise=noise,
        cells=cells,
    )  # fmt: skip
    start = DEFAULT_START if start is None else start
    stamps = np.datetime64(start, "ms") + np.round(times * 1000).astype("timedelta64[ms]")
    truth = truth.assign_coords(datetime=("time", stamps.astype("datetime64[ns]")))
    frames = {n: [] for n in names} if keep else None
    paths = {n: [] for n in names} if out_dir is not None else None
    q = int(noise.jpeg_quality) if noise is not None and noise.jpeg_quality else int(quality)
    for i, t in enumerate(times):
        for n in names:
            cam = rig.cameras[n]
            if noise is not None:
                cam = noise.drifted(cam, t)
            clean = render(cam, specimen, deformation, t, cell=cells[i], options=options)
            if lab is not None:
                clean = lab.light(clean, rig.cameras[n], t, cell=cells[i])
            frame = _to_uint8_frame(clean, noise, rng, t, jpeg_in_memory=out_dir is None)
            if out_dir is not None:
                path = Path(out_dir) / n / f"{n}_{i:05d}.jpg"
                path.parent.mkdir(parents=True, exist_ok=True)
                stamp = _stamp(stamps[i], lab, n)
                paths[n].append(write_jpeg(path, frame, quality=q, time=stamp))
                if keep:
                    from ..io import read_image

                    frame = read_image(path, grey=False)
            if keep:
                frames[n].append(frame)
    if keep:
        frames = {n: np.stack(f) for n, f in frames.items()}
    return RenderedSeries(frames, paths, truth)


def _stamp(stamp, laboratory, name):
    """The EXIF time of a photo taken at ``stamp`` by camera ``name``: its clock's."""
    if laboratory is None:
        return stamp
    return stamp + np.timedelta64(round(laboratory.clock_offset(name) * 1000.0), "ms")


def _camera_names(rig, cameras, rng) -> list[str]:
    """The rig's cameras to render (``cameras`` checked against it); ``rng`` checked."""
    if not isinstance(rng, np.random.Generator):
        raise TypeError(f"rng must be a numpy.random.Generator; got {type(rng).__name__}")
    names = list(rig.cameras) if cameras is None else list(cameras)
    for n in names:
        if n not in rig.cameras:
            raise ValueError(f"camera {n!r} is not in the rig; cameras are {list(rig.cameras)}")
    return names


def _sub_rig(rig, names):
    """The rig restricted to cameras ``names`` (faces without cameras dropped)."""
    from .rig import Face, Rig

    faces = []
    for f in rig.faces:
        cams = {n: c for n, c in f.cameras.items() if n in names}
        if cams:
            faces.append(Face(name=f.name, cameras=cams))
    return Rig(faces=tuple(faces), cell=rig.cell, scale=rig.scale)


def render_calibration(
    rig,
    sheet,
    *,
    rng: np.random.Generator,
    noise=None,
    out_dir=None,
    cameras=None,
    time=None,
    quality: int = 95,
    options: RenderOptions | None = None,
    laboratory=None,
) -> RenderedSeries:
    """Photograph the calibration sheet on the cell's outer surface with every camera.

    The sheet is outside the cell, so it is rendered in air (no refraction) and its
    targets land at ``camera.project(xyz)`` (paper Fig. 3c; Eq. 3 applies).

    Parameters
    ----------
    rig : Rig
        The cameras (e.g. :func:`stereotriax.synthetic.rig.paper_rig`).
    sheet : SheetSurface or Specimen
        From :func:`stereotriax.synthetic.rig.calibration_sheet` (on the cell's outer
        surface).
    rng, noise, out_dir, cameras, quality
        As :func:`render_series`.
    time : numpy.datetime64, optional
        EXIF time of the calibration photos (default an hour before
        :data:`DEFAULT_START`).
    options : RenderOptions, optional
        Rendering settings (default: no platens).
    laboratory : Laboratory, optional
        The actual laboratory: its cameras (lens distortion, vignetting, clocks,
        camera noise when ``noise`` is None) photograph the sheet wrapped on the
        actual outer radius (:meth:`~stereotriax.synthetic.laboratory.Laboratory.wrapped_sheet`);
        ``truth`` is that sheet's. None: ``rig`` as it is.

    Returns
    -------
    RenderedSeries
        One frame per camera (``frames[name]`` of shape ``(1, h, w, 3)``) and
        ``truth`` from :func:`calibration_truth`.

    Raises
    ------
    ValueError
        For a camera name not in the rig.
    """
    from pathlib import Path

    from ..io import read_image, write_jpeg

    names = _camera_names(rig, cameras, rng)
    lab = laboratory
    if lab is not None:
        from .rig import SheetSurface

        noise = lab.camera_noise if noise is None else noise
        rig = lab.actual_rig(rig)
        if isinstance(sheet, SheetSurface):
            sheet = dataclasses.replace(sheet, sheet=lab.wrapped_sheet(sheet.sheet))
        elif lab.outer_radius_error:
            raise ValueError(
                "a laboratory with outer_radius_error wraps a printed sheet "
                "(calibration_sheet(sheet=CalibrationSheet(...))), not an all-round Specimen"
            )
    truth = calibration_truth(_sub_rig(rig, names), sheet)
    opts = options or RenderOptions(platen_extent=0.0)
    frames, paths = {}, ({} if out_dir is not None else None)
    q = int(noise.jpeg_quality) if noise is not None and noise.jpeg_quality else int(quality)
    for n in names:
        clean = render(rig.cameras[n], sheet, None, 0.0, cell=None, options=opts)
        if lab is not None:
            clean = lab.light(clean, rig.cameras[n], 0.0, test=False)
        frame = _to_uint8_frame(clean, noise, rng, 0.0, jpeg_in_memory=out_dir is None)
        if out_dir is not None:
            path = Path(out_dir) / n / f"{n}_calibration.jpg"
            path.parent.mkdir(parents=True, exist_ok=True)
            stamp = DEFAULT_START - np.timedelta64(1, "h") if time is None else time
            paths[n] = [write_jpeg(path, frame, quality=q, time=_stamp(stamp, lab, n))]
            frame = read_image(path, grey=False)
        frames[n] = frame[None]
    return RenderedSeries(frames, paths, truth)


for _f in (RenderOptions, surface_hits):
    _f.__module__ = __name__  # documented and imported here
del _f
