"""The scene of :mod:`stereotriax.synthetic.render`: options, rays, surface, texture.

A :class:`_Scene` follows a pixel's ray through the cell to the deformed specimen
surface (:func:`_intersect`: a Newton solve, with a bracketing march where it fails)
and reads the membrane texture there; :func:`surface_hits` is its public face.
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass

import numpy as np

from ..errors import GeometryError

log = logging.getLogger("stereotriax.synthetic.render")

_TWO_PI = 2.0 * math.pi

#: default colours (linear RGB in [0, 1])
BACKGROUND = (0.03, 0.03, 0.035)
PLATEN = (0.55, 0.56, 0.58)


def _wrap(a):
    return (a + math.pi) % _TWO_PI - math.pi


def _ramp(d, fp):
    """Box-filter coverage ``clip(0.5 + d / fp, 0, 1)`` (``d`` positive inside)."""
    with np.errstate(divide="ignore", invalid="ignore"):
        soft = np.clip(0.5 + d / fp, 0.0, 1.0)
    return np.where(fp > 0, soft, (d > 0).astype(np.float64))


@dataclass(frozen=True, kw_only=True)
class RenderOptions:
    """Settings of :func:`render`.

    Parameters
    ----------
    supersample : int or None
        Sub-samples per axis in edge pixels (1 = ramp filter only); None (default):
        4 for images of 800 px or more on the short side, else 8 (small dots).
    block : int or None
        Coarse block size, pixels; None: 8 for images of 2000 px or more on the
        short side, else 4.
    tol : float
        Newton tolerance on the ray-surface residual, mm.
    max_iter : int
        Newton iteration limit.
    background, platen : RGB in [0, 1]
        Colour behind the specimen (rays that miss it) and of the platens (the
        surface continued beyond ``0 <= Y0 <= height``, up to ``platen_extent``).
    platen_extent : float
        How far the platens reach beyond the specimen ends, mm (0: no platens).
    exact : bool
        Trace every pixel of the non-uniform blocks with Newton's method instead of
        interpolating the block corners' exact solutions (slower; for checks).
    """

    supersample: int | None = None
    block: int | None = None
    tol: float = 1e-9
    max_iter: int = 30
    background: tuple[float, float, float] = BACKGROUND
    platen: tuple[float, float, float] = PLATEN
    platen_extent: float = 25.0
    exact: bool = False

    def __post_init__(self):
        ss = self.supersample
        if ss is not None and (int(ss) != ss or ss < 1):
            raise ValueError(f"supersample must be a positive integer or None; got {ss!r}")
        b = self.block
        if b is not None and (int(b) != b or not 2 <= b <= 64):
            raise ValueError(f"block must be an integer in 2..64 pixels or None; got {b!r}")
        if not self.tol > 0:
            raise ValueError(f"tol must be positive (mm); got {self.tol!r}")
        if int(self.max_iter) < 1:
            raise ValueError(f"max_iter must be >= 1; got {self.max_iter!r}")
        if self.platen_extent < 0:
            raise ValueError(f"platen_extent must be >= 0 mm; got {self.platen_extent!r}")
        for name in ("background", "platen"):
            c = np.asarray(getattr(self, name), dtype=np.float64)
            if c.shape != (3,) or c.min() < 0 or c.max() > 1:
                raise ValueError(f"{name} must be an RGB triple in [0, 1]; got {c!r}")
            object.__setattr__(self, name, tuple(float(v) for v in c))


# --- the scene: rays, surface, texture ---------------------------------------------


class _Scene:
    """Everything one rendering needs; private, built by :func:`render`."""

    def __init__(self, camera, surface, deformation, t, cell, opts: RenderOptions):
        self.camera = camera
        self.surface = surface
        self.deformation = deformation
        self.t = float(t)
        self.cell = cell
        self.opts = opts
        self.R0 = float(surface.radius)
        self.H = float(surface.height)
        self.background = np.asarray(opts.background)
        self.platen = np.asarray(opts.platen)
        self._fit_current_cylinder()
        pure = [self.background, self.platen]
        for name in ("membrane_colour", "strip_colour", "tube_colour"):
            if hasattr(surface, name):
                pure.append(np.asarray(getattr(surface, name), dtype=np.float64))
        if hasattr(surface, "_kind_colours"):
            pure.extend(np.asarray(surface._kind_colours(), dtype=np.float64))
        self.pure_colours = np.unique(np.array(pure), axis=0)

    # rays in the medium of the surface
    def rays(self, uv):
        o, d = self.camera.rays(uv)
        if self.cell is None:
            ok = np.isfinite(d).all(axis=-1)
            return o, d, ok
        p, dw, status = self.cell.trace(o, d)
        return p, dw, status == 0

    def X(self, theta, Y):
        """Current surface points of reference coordinates, ``(...), (...) -> (..., 3)``."""
        ref = np.stack([self.R0 * np.sin(theta), Y, self.R0 * np.cos(theta)], axis=-1)
        if self.deformation is None:
            return ref
        return np.asarray(self.deformation(ref, self.t), dtype=np.float64)

    def _fit_current_cylinder(self):
        """Mean axis, radius and height map of the current surface (Newton's start)."""
        levels = np.linspace(0.0, self.H, 9)
        ang = np.linspace(-math.pi, math.pi, 16, endpoint=False)
        th, yy = np.meshgrid(ang, levels)
        P = self.X(th, yy)  # (9, 16, 3)
        c = P.mean(axis=1)  # (9, 3)
        r = np.hypot(P[..., 0] - c[:, None, 0], P[..., 2] - c[:, None, 2])
        self.axis_xz = (float(c[:, 0].mean()), float(c[:, 2].mean()))
        self.r_mean = float(r.mean())
        self.r_max = float(r.max())
        self.level_Y0 = levels
        self.level_y = c[:, 1]
        if np.any(np.diff(self.level_y) <= 0):
            raise GeometryError(
                "the deformation does not keep the specimen's height order "
                "(current heights of reference rings are not increasing)"
            )

    def start(self, o, d):
        """Initial ``(theta, Y, lam)`` and a 'may hit' mask for rays ``(n, 3)``."""
        cx, cz = self.axis_xz
        ox = o[:, 0] - cx
        oz = o[:, 2] - cz
        a = d[:, 0] ** 2 + d[:, 2] ** 2
        b = ox * d[:, 0] + oz * d[:, 2]
        with np.errstate(invalid="ignore", divide="ignore"):
            closest = ox * ox + oz * oz - b * b / a  # squared distance of closest approach
            r_big = 1.05 * self.r_max + 0.5
            may_hit = closest < r_big * r_big
            c = ox * ox + oz * oz - self.r_mean**2
            disc = np.maximum(b * b - a * c, 0.0)
            lam = (-b - np.sqrt(disc)) / a
        p = o + lam[:, None] * d
        theta = np.arctan2(p[:, 0] - cx, p[:, 2] - cz)
        # heights: invert the mean height map (linear beyond the ends)
        ly, lY = self.level_y, self.level_Y0
        slope_lo = (lY[1] - lY[0]) / (ly[1] - ly[0])
        slope_hi = (lY[-1] - lY[-2]) / (ly[-1] - ly[-2])
        y = p[:, 1]
        Y = np.interp(y, ly, lY)
        Y = np.where(y < ly[0], lY[0] + (y - ly[0]) * slope_lo, Y)
        Y = np.where(y > ly[-1], lY[-1] + (y - ly[-1]) * slope_hi, Y)
        ext = self.opts.platen_extent
        may_hit &= np.isfinite(lam) & (-ext - 20.0 < Y) & (self.H + ext + 20.0 > Y)
        return theta, Y, lam, may_hit

    def texture(self, theta, Y, fp):
        """Colour at reference coordinates with footprint ``fp`` (mm), (n, 3)."""
        rgb = self.surface.texture(theta, Y, fp)
        fp = np.broadcast_to(fp, np.shape(Y))
        inside = np.minimum(Y, self.H - Y)  # > 0 on the specimen
        ends = inside < 0.5 * fp
        if ends.any():
            ext = self.opts.platen_extent
            sub = rgb[ends]
            ins, f = inside[ends], fp[ends]
            if ext > 0:
                sub = sub + _ramp(-ins, f)[:, None] * (self.platen - sub)
            sub = sub + _ramp(-(ins + ext), f)[:, None] * (self.background - sub)
            rgb[ends] = sub
        return rgb


def _solve(scene: _Scene, o, d, theta, Y, lam, active):
    """Newton's method for ``X(theta, Y) = o + lam d``; rays (n, 3).

    Returns ``theta, Y, hit`` where ``hit`` marks converged, front-facing solutions
    in front of the ray origin.
    """
    tol = scene.opts.tol
    n = theta.shape[0]
    theta = theta.copy()
    Y = Y.copy()
    lam = lam.copy()
    hit = np.zeros(n, dtype=bool)
    idx = np.flatnonzero(active)
    ht = 1e-7
    hy = 1e-6 * max(scene.H, 1.0) / 150.0
    for _ in range(scene.opts.max_iter):
        if idx.size == 0:
            break
        th, yy, la = theta[idx], Y[idx], lam[idx]
        oo, dd = o[idx], d[idx]
        three_t = np.concatenate([th, th + ht, th])
        three_y = np.concatenate([yy, yy, yy + hy])
        P = scene.X(three_t, three_y)
        m = idx.size
        X0, Xt, Xy = P[:m], (P[m : 2 * m] - P[:m]) / ht, (P[2 * m :] - P[:m]) / hy
        F = X0 - oo - la[:, None] * dd
        err = np.sqrt(np.einsum("ij,ij->i", F, F))
        done = err < tol
        if done.any():
            # front-facing: outward normal Xt x Xy against the ray; in front: lam > 0
            nrm = np.cross(Xt[done], Xy[done])
            ok = (np.einsum("ij,ij->i", nrm, dd[done]) < 0) & (la[done] > 0)
            hit[idx[done][ok]] = True
        keep = ~done
        if not keep.any():
            idx = idx[:0]
            break
        a, b, c, F = Xt[keep], Xy[keep], -dd[keep], -F[keep]
        bc = np.cross(b, c)
        det = np.einsum("ij,ij->i", a, bc)
        with np.errstate(divide="ignore", invalid="ignore"):
            s1 = np.einsum("ij,ij->i", F, bc) / det
            s2 = np.einsum("ij,ij->i", a, np.cross(F, c)) / det
            s3 = np.einsum("ij,ij->i", a, np.cross(b, F)) / det
        # damped steps keep far starts on the near sheet of the surface
        s1 = np.clip(s1, -0.25, 0.25)
        s2 = np.clip(s2, -25.0, 25.0)
        ik = idx[keep]
        theta[ik] = _wrap(th[keep] + s1)
        Y[ik] = yy[keep] + s2
        lam[ik] = la[keep] + s3
        good = np.isfinite(s1) & np.isfinite(s2) & np.isfinite(s3)
        idx = ik[good]
    theta[~hit] = np.nan
    Y[~hit] = np.nan
    return theta, Y, hit


def _march(scene: _Scene, o, d, *, n_samples=32, n_bisect=40):
    """Robust first intersection by marching along rays with the inverse map.

    ``g(lam) = r_ref(inverse(o + lam d)) - R`` is negative inside the reference
    cylinder; the first sign change between samples in the bounding cylinder is
    bisected. Needs ``deformation.inverse`` (all presets have one); returns
    ``theta, Y, lam, found`` (found False where no crossing or no inverse).
    """
    m = o.shape[0]
    found = np.zeros(m, dtype=bool)
    nan = np.full(m, np.nan)
    dfm = scene.deformation
    if dfm is None:
        inv = None
    else:
        inv = getattr(dfm, "inverse", None)
        if inv is None:
            return nan, nan.copy(), nan.copy(), found
    if m == 0:
        return nan, nan.copy(), nan.copy(), found

    def g(lam):
        if lam.ndim == 2:
            p = o[:, None, :] + lam[..., None] * d[:, None, :]
        else:
            p = o + lam[:, None] * d
        if inv is not None:
            try:
                p = inv(p, scene.t)
            except NotImplementedError:
                return None
        return np.hypot(p[..., 0], p[..., 2]) - scene.R0, p

    cx, cz = scene.axis_xz
    ox, oz = o[:, 0] - cx, o[:, 2] - cz
    a = d[:, 0] ** 2 + d[:, 2] ** 2
    b = ox * d[:, 0] + oz * d[:, 2]
    r_big = 1.05 * scene.r_max + 0.5
    c = ox * ox + oz * oz - r_big * r_big
    with np.errstate(invalid="ignore", divide="ignore"):
        root = np.sqrt(np.maximum(b * b - a * c, 0.0))
        l0 = np.maximum((-b - root) / a, 0.0)
        l1 = (-b + root) / a
    f = np.linspace(0.0, 1.0, n_samples)
    lam = l0[:, None] + f[None, :] * (l1 - l0)[:, None]  # (m, n_samples)
    res = g(lam)
    if res is None:
        return nan, nan.copy(), nan.copy(), found
    gv = res[0]
    neg = gv < 0
    first = np.argmax(neg, axis=1)
    found = neg.any(axis=1) & (first > 0)
    rows = np.flatnonzero(found)
    lo = lam[rows, first[rows] - 1]
    hi = lam[rows, first[rows]]
    o, d = o[rows], d[rows]
    for _ in range(n_bisect):
        mid = 0.5 * (lo + hi)
        inside = g(mid)[0] < 0
        hi = np.where(inside, mid, hi)
        lo = np.where(inside, lo, mid)
    _, p = g(hi)
    theta = nan.copy()
    Y = nan.copy()
    lam_out = nan.copy()
    theta[rows] = np.arctan2(p[:, 0], p[:, 2])
    Y[rows] = p[:, 1]
    lam_out[rows] = hi
    return theta, Y, lam_out, found


def _intersect(scene: _Scene, o, d, theta, Y, lam, active):
    """Newton from the given start; marching fallback for rays Newton missed."""
    th, Yh, hit = _solve(scene, o, d, theta, Y, lam, active)
    retry = np.flatnonzero(active & ~hit)
    if retry.size:
        t2, Y2, l2, found = _march(scene, o[retry], d[retry])
        if found.any():
            idx = retry[found]
            th2, Yr2, h2 = _solve(
                scene,
                o[idx],
                d[idx],
                t2[found],
                Y2[found],
                l2[found],
                np.ones(idx.size, dtype=bool),
            )
            th[idx], Yh[idx], hit[idx] = th2, Yr2, h2
    return th, Yh, hit


def surface_hits(camera, surface, uv, deformation=None, t=0.0, *, cell=None, options=None):
    """Reference surface coordinates seen at pixels: ``(..., 2) -> (...,), (...,), (...,)``.

    Parameters
    ----------
    camera : PinholeCamera
    surface : Specimen or calibration sheet
        Anything with ``radius``, ``height`` and ``texture(theta, Y, footprint)``.
    uv : (..., 2) array_like
        Pixels.
    deformation : callable ``(xyz, t) -> xyz`` or None
    t : float
    cell : RefractiveCell, FlatWindow or None
        Medium between camera and surface (None: air).
    options : RenderOptions, optional

    Returns
    -------
    theta0, Y0 : numpy.ndarray
        (...,) reference coordinates (rad, mm) of the first surface point each pixel
        ray hits; NaN where it misses (or hits the back of the surface).
    hit : numpy.ndarray
        (...,) bool.
    """
    opts = options or RenderOptions()
    uv = np.asarray(uv, dtype=np.float64)
    shape = uv.shape[:-1]
    scene = _Scene(camera, surface, deformation, t, cell, opts)
    o, d, ok = scene.rays(uv.reshape(-1, 2))
    th, Y, lam, may = scene.start(np.nan_to_num(o), np.nan_to_num(d))
    th, Y, hit = _intersect(scene, o, d, th, Y, lam, ok & may)
    return th.reshape(shape), Y.reshape(shape), hit.reshape(shape)
