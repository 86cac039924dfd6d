"""What a calibration's residuals say: the pattern that asks for a lens model.

A camera fitted without the distortion its lens has leaves residuals that are not
noise: projected minus measured, they point away from the principal point at the
frame's edges and toward it in between (barrel distortion against the focal length
that took what it could of it), the same at every dot of one image radius. Plotted
against the image radius, the radial component of the residuals lies on a curve;
on a good fit it scatters round zero at the level of the centroids' noise.

:func:`residual_pattern` measures that: the residuals' radial and tangential
components against the image radius, and the reprojection RMS that a fit with the
distortion model ``k1k2p1p2`` (OpenCV's four coefficients: radial and decentring)
would leave on the same dots, judged by an F-test. :func:`residual_figure` draws
both (the vectors over the image and the radial residual against the radius), the
figure of the calibration report (:func:`stereotriax.calibrate.write_calibration_report`);
the report's text and the refusal of a camera name it when the pattern is there.
See :doc:`/algorithms`, "Distortion in the loop".
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from stereotriax.camera import DISTORTION_MODELS, PinholeCamera
from stereotriax.errors import CalibrationError

__all__ = ["ResidualPattern", "residual_figure", "residual_pattern"]

#: The F statistic above which the residuals carry a distortion the model leaves out:
#: far in the tail (p < 1e-15 for 4 and several hundred degrees of freedom), so that a
#: good fit's noise never passes it.
F_THRESHOLD = 25.0
#: ... and the RMS the richer model leaves must be below this share of the present one.
RMS_SHARE = 0.8


@dataclass(frozen=True, kw_only=True, eq=False)
class ResidualPattern:
    """The residuals of one camera against the image radius.

    Attributes
    ----------
    radius : ndarray (n,)
        Image radius of each used dot from the principal point, pixel.
    radial, tangential : ndarray (n,)
        Components of its residual (projected minus measured), pixel: along the
        radius (outward positive) and across it (counter-clockwise in the image).
    corner_radius : float
        Image radius of the frame's farthest corner, pixel.
    model : str
        The distortion model fitted.
    richer : str or None
        The model tried on the same dots (None: the fit had the richest already).
    rms, rms_richer : float
        Reprojection RMS of the fit and of the richer model's fit, pixel.
    f_statistic : float
        ``((SS - SS') / dp) / (SS' / (2n - p'))``, the extra sum of squares the
        richer model's ``dp`` coefficients take.
    taken : ndarray (n, 2)
        What the richer model takes off each dot's residual, pixel.
    outward : ndarray (n, 2)
        Unit vector from the principal point to each dot.
    """

    radius: np.ndarray
    radial: np.ndarray
    tangential: np.ndarray
    corner_radius: float
    model: str
    richer: str | None
    rms: float
    rms_richer: float
    f_statistic: float
    taken: np.ndarray
    outward: np.ndarray

    @property
    def pattern(self) -> np.ndarray:
        """The radial component of :attr:`taken`, (n,) pixel (the figure's curve)."""
        return np.einsum("ij,ij->i", self.taken, self.outward)

    @property
    def fit_distortion(self) -> bool:
        """Whether the residuals ask for the richer model (F-test and RMS share)."""
        return bool(
            self.richer is not None
            and self.f_statistic > F_THRESHOLD
            and self.rms_richer < RMS_SHARE * self.rms
        )

    @property
    def edge_px(self) -> float:
        """Largest residual the richer model takes off a dot, pixel."""
        t = np.hypot(self.taken[:, 0], self.taken[:, 1])
        return float(t.max()) if t.size else 0.0

    def verdict(self, figure: str | None = None) -> str:
        """One sentence: what the residuals say and what to do."""
        see = f" (see {figure})" if figure else ""
        if self.fit_distortion:
            t = self.taken
            radial = float(np.sum(self.pattern**2)) >= 0.5 * float(np.sum(t**2))
            how = "grow with the image radius" if radial else "turn round the image centre"
            return (
                f"the residuals {how}{see}: a lens distortion the "
                f'model "{self.model}" leaves out (up to {self.edge_px:.2f} px); '
                f'distortion = "{self.richer}" leaves RMS {self.rms_richer:.3f} px '
                f"instead of {self.rms:.3f} px. Fit distortion "
                f'(distortion = "{self.richer}")'
            )
        if self.richer is None:
            return f'residuals as noise (distortion "{self.model}", RMS {self.rms:.3f} px)'
        return (
            f"residuals as noise{see}: no pattern against the image radius "
            f'(distortion = "{self.richer}" would leave RMS {self.rms_richer:.3f} px, '
            f"against {self.rms:.3f} px)"
        )

    def to_dict(self) -> dict:
        """JSON-ready facts for the calibration report."""
        return {
            "model": self.model,
            "richer_model": self.richer,
            "rms_px": self.rms,
            "rms_richer_px": self.rms_richer,
            "f_statistic": self.f_statistic,
            "fit_distortion": self.fit_distortion,
            "edge_px": self.edge_px,
        }


def _model_of(camera: PinholeCamera) -> str:
    """The smallest model holding the camera's non-zero coefficients."""
    if camera.dist is None:
        return "none"
    nz = {i for i, c in enumerate(np.ravel(camera.dist)) if c != 0}
    for name, free in DISTORTION_MODELS.items():
        if nz <= set(free):
            return name
    return "brown"


def _components(camera: PinholeCamera, uv, res):
    """Image radius, unit outward vector, radial and tangential residual of each dot."""
    d = uv - np.array([camera.cx, camera.cy])
    r = np.hypot(d[:, 0], d[:, 1])
    with np.errstate(invalid="ignore", divide="ignore"):
        e = np.nan_to_num(d / r[:, None])
    radial = np.einsum("ij,ij->i", res, e)
    tangential = res[:, 1] * e[:, 0] - res[:, 0] * e[:, 1]
    return r, e, radial, tangential


def residual_pattern(result, *, richer: str = "k1k2p1p2") -> ResidualPattern:
    """The residuals of a calibrated camera against the image radius, and what they ask for.

    Parameters
    ----------
    result : SheetCalibration
        One camera's calibration (:func:`stereotriax.calibrate.calibrate_camera_from_photos`).
    richer : str
        The distortion model tried on the same dots (their centroids as the fit
        corrected them), when the camera's own is poorer.

    Returns
    -------
    ResidualPattern

    Notes
    -----
    The richer model is refined from the fitted camera (:meth:`PinholeCamera.refine`,
    least squares, no robust loss) and compared by the extra sum of squares
    ``F = ((SS - SS') / dp) / (SS' / (2n - p'))``; the pattern asks for the model when
    ``F`` is above :data:`F_THRESHOLD` and the RMS falls below :data:`RMS_SHARE` of
    its value.
    """
    p = result.points
    used = p["used"].values.astype(bool)
    cam = result.camera
    uv = np.stack([p["u"].values, p["v"].values], axis=1)[used]
    xyz = np.stack([p[a].values for a in "xyz"], axis=1)[used]
    res = np.stack([p["du"].values, p["dv"].values], axis=1)[used]
    bias = res - (cam.project(xyz) - uv)  # the perspective offsets the fit used
    r, outward, radial, tangential = _components(cam, uv, res)
    w, h = p.attrs["width"], p.attrs["height"]
    corner = max(math.hypot(x - cam.cx, y - cam.cy) for x in (0, w - 1) for y in (0, h - 1))
    model = _model_of(cam)
    n = uv.shape[0]
    ss = float(np.sum(res**2))
    rms = math.sqrt(ss / max(n, 1))
    better = richer if set(DISTORTION_MODELS[richer]) - set(DISTORTION_MODELS[model]) else None
    rms2, F, taken = rms, 0.0, np.zeros((n, 2))
    if better is not None and result.report.parameter_names[0] != "rx":
        try:
            cam2, rep2 = cam.refine(uv - bias, xyz, distortion=better, loss="linear")
        except CalibrationError:
            better = None
        else:
            res2 = cam2.project(xyz) + bias - uv
            ss2 = float(np.sum(res2**2))
            rms2 = math.sqrt(ss2 / n)
            dp = len(DISTORTION_MODELS[better]) - len(DISTORTION_MODELS[model])
            dof = 2 * n - len(rep2.parameter_names)
            F = ((ss - ss2) / dp) / (ss2 / dof) if ss2 > 0 and dof > 0 else math.inf
            taken = res - res2
    else:
        better = None
    return ResidualPattern(
        radius=r, radial=radial, tangential=tangential, corner_radius=float(corner),
        model=model, richer=better, rms=rms, rms_richer=rms2, f_statistic=float(F),
        taken=taken, outward=outward,
    )  # fmt: skip


def residual_figure(result, pattern: ResidualPattern | None = None):
    """Residual vectors over the image, and the radial residual against the image radius.

    The figure of ``<camera>_residuals.png`` in the calibration report: on the left
    each dot's residual (projected minus measured, exaggerated, a key shown) over the
    image frame; on the right the residuals' radial component against the dot's image
    radius, with the curve a distortion model would take off them
    (:func:`residual_pattern`) and the verdict above. A fit that leaves a lens's
    distortion out shows the curve; a good fit shows noise about zero. A detached
    ``matplotlib.figure.Figure`` (no pyplot state, the user's backend left alone).
    """
    from matplotlib.figure import Figure

    pattern = residual_pattern(result) if pattern is None else pattern
    p = result.points
    W, H = p.attrs["width"], p.attrs["height"]
    fig = Figure(figsize=(10.0, 4.0 * min(2.0, H / W) + 1.6), layout="constrained")
    ax, ar = fig.subplots(1, 2, width_ratios=(1.0, 1.1))
    big = float(np.percentile(p["error"].values, 95)) or 1.0
    key = float(f"{big:.1g}")
    q = ax.quiver(
        p["u"].values, p["v"].values, p["du"].values, -p["dv"].values, p["error"].values,
        angles="xy", scale_units="xy", scale=key / (0.04 * W), cmap="viridis",
    )  # fmt: skip
    ax.quiverkey(q, 0.5, 1.03, key, f"residual {key:g} px", labelpos="E", coordinates="axes")
    ax.set_xlim(0, W)
    ax.set_ylim(H, 0)
    ax.set_aspect("equal")
    ax.set_xlabel("u (pixel)")
    ax.set_ylabel("v (pixel)")
    fig.colorbar(q, ax=ax, label="reprojection error (pixel)", shrink=0.8)
    _radial_panel(ar, pattern)
    state = "fit distortion" if pattern.fit_distortion else "noise"
    fig.suptitle(
        f"{result.name}: RMS {result.rms_px:.3f} px over {result.n_points} targets, "
        f'distortion "{pattern.model}": {state}',
        fontsize=10,
    )
    return fig


def _radial_panel(ax, pattern: ResidualPattern) -> None:
    """The radial residual against the image radius, binned means and the model's curve."""
    r, rad = pattern.radius, pattern.radial
    ax.axhline(0.0, color="0.6", lw=0.8)
    ax.scatter(r, rad, s=6, color="0.55", lw=0, label="each dot")
    if r.size >= 10:
        edges = np.linspace(0.0, r.max() * (1 + 1e-9), 9)
        idx = np.digitize(r, edges) - 1
        mids, means = [], []
        for k in range(edges.size - 1):
            sel = idx == k
            if sel.sum() >= 3:
                mids.append(r[sel].mean())
                means.append(rad[sel].mean())
        ax.plot(mids, means, "o-", color="C0", ms=4, label="mean by radius")
    if pattern.richer is not None and r.size >= 4:
        # the radial part of what the richer model takes off, smoothed over the angle
        # round the image (decentring depends on it) by odd powers of the radius
        s = r / pattern.corner_radius
        A = np.stack([np.ones_like(s), s, s**3, s**5], axis=1)
        coef = np.linalg.lstsq(A, pattern.pattern, rcond=None)[0]
        grid = np.linspace(0.0, r.max(), 100) / pattern.corner_radius
        curve = np.stack([np.ones_like(grid), grid, grid**3, grid**5], axis=1) @ coef
        ax.plot(
            grid * pattern.corner_radius, curve, color="C3", lw=1.2,
            label=f'what "{pattern.richer}" takes off',
        )  # fmt: skip
    ax.axvline(pattern.corner_radius, color="0.3", ls=":", lw=0.8)
    ax.set_xlim(0, pattern.corner_radius * 1.02)
    ax.set_xlabel("image radius from the principal point (pixel)")
    ax.set_ylabel("radial residual, outward (pixel)")
    ax.legend(loc="best", fontsize=8)
