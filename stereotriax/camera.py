"""The pinhole camera: DLT calibration, RQ split, projection, back-projected rays.

Conventions (see :mod:`stereotriax.vocabulary`): world frame in mm, ``y`` up;
camera frame ``x_cam = R @ X_world + t`` with ``z`` along the optical axis, ``x``
to the right of the image and ``y`` down it; pixels ``u`` right, ``v`` down,
pixel centres at integers (OpenCV's convention). Lens distortion is Brown-Conrady
in OpenCV's order ``(k1, k2, p1, p2[, k3])`` and direction (it maps undistorted
normalised coordinates to distorted ones), so calibrations exchange with OpenCV.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass
from typing import Any

import numpy as np
from scipy.spatial.transform import Rotation

from stereotriax._camera_kernels import (
    _as_rotation,
    _dist5,
    _hartley_2d,
    _hartley_3d,
    _pixels_to_normalised,
    _project_kernel,
    _ray_directions,
    _readonly,
    _rq_split,
)
from stereotriax._validation import as_points, check_choice
from stereotriax.errors import CalibrationError, GeometryError

__all__ = ["CalibrationReport", "PinholeCamera"]

logger = logging.getLogger(__name__)

#: Distortion models accepted by :meth:`PinholeCamera.refine` and the free
#: coefficients (indices into OpenCV's ``(k1, k2, p1, p2, k3)``) of each.
DISTORTION_MODELS: dict[str, tuple[int, ...]] = {
    "none": (),
    "k1": (0,),
    "k1k2": (0, 1),
    "k1k2p1p2": (0, 1, 2, 3),
    "brown": (0, 1, 2, 3, 4),
}
_DIST_NAMES = ("k1", "k2", "p1", "p2", "k3")

# --- the report of a refinement -----------------------------------------------------


@dataclass(frozen=True, kw_only=True, eq=False)
class CalibrationReport:
    """What :meth:`PinholeCamera.refine` found, and how well.

    Attributes
    ----------
    rms : float
        Root mean square reprojection error, ``sqrt(mean(|e_i|^2))`` over points (pixel).
    residuals : ndarray, shape (n, 2)
        Projected minus measured pixel coordinates at the solution.
    errors : ndarray, shape (n,)
        Per-point reprojection distance (pixel).
    parameter_names : tuple of str
        Names of the fitted parameters, in order (``fx``, ``fy``, ``cx``, ``cy``,
        distortion coefficients, ``rx``, ``ry``, ``rz`` (rotation vector), ``tx``,
        ``ty``, ``tz``).
    values : ndarray, shape (p,)
        Fitted values of those parameters.
    standard_errors : ndarray, shape (p,)
        One-sigma standard errors from the Jacobian at the solution, scaled by the
        residual variance ``sum(r^2) / (2n - p)``. NaN if the problem is singular.
    n_points : int
        Number of correspondences used.
    converged : bool
        Whether the optimiser reported success.
    message : str
        The optimiser's message.
    """

    rms: float
    residuals: np.ndarray
    errors: np.ndarray
    parameter_names: tuple[str, ...]
    values: np.ndarray
    standard_errors: np.ndarray
    n_points: int
    converged: bool
    message: str

    def parameters(self) -> dict[str, tuple[float, float]]:
        """Return ``{name: (value, standard_error)}``."""
        return {
            n: (float(v), float(s))
            for n, v, s in zip(
                self.parameter_names, self.values, self.standard_errors, strict=True
            )
        }

    def __repr__(self) -> str:
        return (
            f"CalibrationReport(rms={self.rms:.4g} px, n_points={self.n_points}, "
            f"converged={self.converged}, parameters={len(self.parameter_names)})"
        )


# --- the camera ---------------------------------------------------------------------


@dataclass(frozen=True, kw_only=True, eq=False)
class PinholeCamera:
    """A calibrated pinhole camera with optional Brown-Conrady distortion.

    Parameters
    ----------
    fx, fy : float
        Focal lengths in pixels (``f / delta_u``, ``f / delta_v`` in the paper's Eq. 1).
    cx, cy : float
        Principal point (pixel), ``u0, v0`` in Eq. 1.
    skew : float, optional
        ``K[0, 1]``; zero for square pixel grids.
    R : array_like, shape (3, 3)
        World-to-camera rotation (Eq. 2): ``x_cam = R @ X_world + t``.
    t : array_like, shape (3,)
        World-to-camera translation (mm).
    dist : array_like, shape (4,) or (5,), optional
        OpenCV distortion ``(k1, k2, p1, p2[, k3])`` (undistorted -> distorted);
        None means no distortion.
    size : (int, int), optional
        Image ``(width, height)`` in pixels.

    Notes
    -----
    ``u = fx x'' + skew y'' + cx``, ``v = fy y'' + cy`` where ``(x'', y'')`` are the
    distorted normalised coordinates of ``(X/Z, Y/Z)`` -- the paper's Eqs. 1-3
    plus OpenCV's distortion. The paper's Eq. 5 needs ``R^T`` on the direction:
    the back-projected ray is ``C + eta R^T K^-1 [u v 1]^T``.

    Change a field with :func:`dataclasses.replace`; arrays are stored as read-only
    copies. Cameras compare equal when every field is identical.

    Examples
    --------
    >>> cam = PinholeCamera.look_at(eye=(0, 0, 250), target=(0, 0, 0), f_px=3600,
    ...                             size=(3648, 4864))
    >>> cam.project([[0.0, 0.0, 0.0], [0.0, 10.0, 0.0]]).round(3).tolist()
    [[1823.5, 2431.5], [1823.5, 2287.5]]
    >>> origin, direction = cam.rays([1823.5, 2287.5])
    >>> (origin + 250.0 * direction / -direction[2]).round(9).tolist()
    [0.0, 10.0, 0.0]
    """

    fx: float
    fy: float
    cx: float
    cy: float
    skew: float = 0.0
    R: np.ndarray
    t: np.ndarray
    dist: np.ndarray | None = None
    size: tuple[int, int] | None = None

    def __post_init__(self) -> None:
        for name in ("fx", "fy", "cx", "cy", "skew"):
            value = getattr(self, name)
            try:
                value = float(value)
            except (TypeError, ValueError) as exc:
                raise TypeError(f"{name} must be a real number; got {value!r}") from exc
            if not np.isfinite(value):
                raise ValueError(f"{name} must be finite; got {value}")
            object.__setattr__(self, name, value)
        for name in ("fx", "fy"):
            if getattr(self, name) <= 0:
                raise ValueError(
                    f"{name} must be a positive focal length in pixels; got "
                    f"{getattr(self, name)} (image v runs down: flip the camera's y axis "
                    "in R rather than negating fy)"
                )
        object.__setattr__(self, "R", _readonly(_as_rotation("R", self.R)))
        t = np.array(self.t, dtype=float)
        if t.shape != (3,):
            raise ValueError(f"t must have shape (3,); got {t.shape}")
        if not np.all(np.isfinite(t)):
            raise ValueError("t contains NaN or inf")
        object.__setattr__(self, "t", _readonly(t))
        if self.dist is not None:
            d = np.array(self.dist, dtype=float).ravel()
            if d.size not in (4, 5):
                raise ValueError(
                    "dist must be OpenCV's (k1, k2, p1, p2) or (k1, k2, p1, p2, k3); "
                    f"got {d.size} coefficients (rational and thin-prism models are not "
                    "supported)"
                )
            if not np.all(np.isfinite(d)):
                raise ValueError("dist contains NaN or inf")
            object.__setattr__(self, "dist", _readonly(d))
        if self.size is not None:
            try:
                w, h = (int(s) for s in self.size)
            except (TypeError, ValueError) as exc:
                raise TypeError(f"size must be (width, height); got {self.size!r}") from exc
            if w <= 0 or h <= 0 or (w, h) != tuple(self.size):
                raise ValueError(
                    f"size must be positive integers (width, height); got {self.size}"
                )
            object.__setattr__(self, "size", (w, h))

    # --- equality (arrays compare element-wise) --------------------------------------

    def __eq__(self, other: object) -> bool:
        if not isinstance(other, PinholeCamera):
            return NotImplemented
        same_dist = (self.dist is None and other.dist is None) or (
            self.dist is not None
            and other.dist is not None
            and np.array_equal(self.dist, other.dist)
        )
        return (
            (self.fx, self.fy, self.cx, self.cy, self.skew, self.size)
            == (other.fx, other.fy, other.cx, other.cy, other.skew, other.size)
            and np.array_equal(self.R, other.R)
            and np.array_equal(self.t, other.t)
            and same_dist
        )

    def __hash__(self) -> int:
        # consistent with __eq__ (+ 0.0 maps -0.0 to 0.0; NaN is rejected on construction)
        return hash(
            (
                self.fx + 0.0, self.fy + 0.0, self.cx + 0.0, self.cy + 0.0, self.skew + 0.0,
                (self.R + 0.0).tobytes(), (self.t + 0.0).tobytes(),
                None if self.dist is None else (self.dist + 0.0).tobytes(), self.size,
            )
        )  # fmt: skip

    def __repr__(self) -> str:
        c = self.center
        return (
            f"PinholeCamera(fx={self.fx:.6g}, fy={self.fy:.6g}, cx={self.cx:.6g}, "
            f"cy={self.cy:.6g}, skew={self.skew:.3g}, center=({c[0]:.4g}, {c[1]:.4g}, "
            f"{c[2]:.4g}) mm, dist={None if self.dist is None else self.dist.tolist()}, "
            f"size={self.size})"
        )

    # --- derived quantities ----------------------------------------------------------

    @property
    def K(self) -> np.ndarray:
        """Intrinsic matrix ``[[fx, skew, cx], [0, fy, cy], [0, 0, 1]]``, shape (3, 3)."""
        return np.array([[self.fx, self.skew, self.cx], [0.0, self.fy, self.cy], [0.0, 0.0, 1.0]])

    @property
    def P(self) -> np.ndarray:
        """Projection matrix ``K [R | t]`` normalised to ``P[2, 3] == 1`` (paper Eq. 3).

        Raises
        ------
        GeometryError
            If the world origin lies in the camera's principal plane (``t_z == 0``),
            where the paper's normalisation is undefined.
        """
        P = self.K @ np.column_stack([self.R, self.t])
        if abs(P[2, 3]) <= 1e-12 * np.linalg.norm(P[2, :3]):
            raise GeometryError(
                "the world origin lies in the camera's principal plane (t_z = 0), so P "
                "cannot be normalised to p34 = 1; use K, R and t, or move the world origin"
            )
        return P / P[2, 3]

    @property
    def center(self) -> np.ndarray:
        """Camera centre (focal point) in world coordinates ``-R^T t``, shape (3,) mm."""
        return -self.R.T @ self.t

    @property
    def optical_axis(self) -> np.ndarray:
        """Unit viewing direction (camera ``z`` axis) in world coordinates, shape (3,)."""
        return self.R[2].copy()

    # --- geometry --------------------------------------------------------------------

    def to_camera(self, xyz) -> np.ndarray:
        """World points to the camera frame, ``(..., 3) -> (..., 3)`` (Eq. 2)."""
        xyz = as_points("xyz", xyz, 3, allow_nan=True)
        return xyz @ self.R.T + self.t

    def project(self, xyz) -> np.ndarray:
        """Pixel coordinates of world points, ``(..., 3) -> (..., 2)``.

        Distortion is applied when ``dist`` is set. Points on or behind the camera's
        principal plane (``z_cam <= 0``) and NaN inputs give NaN.

        Notes
        -----
        Paper Eqs. 1-3 with OpenCV's Brown-Conrady distortion between the
        normalisation and ``K``.
        """
        return _project_kernel(
            self.to_camera(xyz), self.fx, self.fy, self.cx, self.cy, self.skew, _dist5(self.dist)
        )

    def rays(self, uv) -> tuple[np.ndarray, np.ndarray]:
        """Back-project pixels to world rays, ``(..., 2) -> (..., 3), (..., 3)``.

        Returns
        -------
        origins : ndarray, shape (..., 3)
            The camera centre, broadcast (mm).
        directions : ndarray, shape (..., 3)
            Unit directions in world coordinates, distortion removed by Newton's method
            (converged to 1e-15 in normalised coordinates); NaN where ``uv`` is NaN or
            the undistortion does not converge.

        Notes
        -----
        The paper's Eq. 5 with the ``R^T`` fix: ``C + eta R^T [x', y', 1]^T`` where
        ``(x', y')`` are the undistorted normalised coordinates of ``(u, v)``.
        """
        uv = as_points("uv", uv, 2, allow_nan=True)
        d = self._directions(*self._normalised(uv))
        origins = np.empty_like(d)
        origins[...] = self.center
        return origins, d

    def _normalised(self, uv: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Undistorted normalised coordinates of pixels, ``(..., 2) -> 2 x (...,)``."""
        return _pixels_to_normalised(
            uv, self.fx, self.fy, self.cx, self.cy, self.skew, _dist5(self.dist)
        )

    def _directions(self, x: np.ndarray, y: np.ndarray) -> np.ndarray:
        """Unit world directions ``R^T [x, y, 1] / |.|``, ``2 x (...,) -> (..., 3)``."""
        d = np.empty((*x.shape, 3))
        _ray_directions(self.R, x, y, np.moveaxis(d, -1, 0))
        return d

    def undistort_pixels(self, uv) -> np.ndarray:
        """Ideal (distortion-free) pixels of measured pixels, ``(..., 2) -> (..., 2)``.

        The identity when ``dist`` is None; NaN where undistortion fails.
        """
        uv = as_points("uv", uv, 2, allow_nan=True)
        if self.dist is None:
            return uv.copy()
        x, y = _pixels_to_normalised(
            uv, self.fx, self.fy, self.cx, self.cy, self.skew, _dist5(self.dist)
        )
        return np.stack([self.fx * x + self.skew * y + self.cx, self.fy * y + self.cy], axis=-1)

    def reprojection_error(self, uv, xyz) -> np.ndarray:
        """Pixel distance of measured to projected points, ``(..., 2), (..., 3) -> (...,)``."""
        uv = as_points("uv", uv, 2, allow_nan=True)
        return np.linalg.norm(self.project(xyz) - uv, axis=-1)

    # --- construction ----------------------------------------------------------------

    @classmethod
    def look_at(
        cls,
        *,
        eye,
        target,
        up=(0.0, 1.0, 0.0),
        f_px: float,
        size: tuple[int, int],
        cx: float | None = None,
        cy: float | None = None,
        dist=None,
    ) -> PinholeCamera:
        """A camera at ``eye`` looking at ``target``, image ``v`` running against ``up``.

        Parameters
        ----------
        eye, target : array_like, shape (3,)
            Camera centre and a point on its optical axis (mm).
        up : array_like, shape (3,)
            World direction that appears upward in the image (default world ``y``).
        f_px : float
            Focal length in pixels (``fx = fy``).
        size : (int, int)
            Image ``(width, height)``.
        cx, cy : float, optional
            Principal point; default the image centre ``((width-1)/2, (height-1)/2)``
            (pixel centres at integers).
        dist : array_like, optional
            OpenCV distortion coefficients.
        """
        eye = np.asarray(eye, dtype=float)
        target = np.asarray(target, dtype=float)
        up = np.asarray(up, dtype=float)
        for name, a in (("eye", eye), ("target", target), ("up", up)):
            if a.shape != (3,) or not np.all(np.isfinite(a)):
                raise ValueError(f"{name} must be a finite 3-vector; got {a!r}")
        z = target - eye
        if np.linalg.norm(z) == 0:
            raise ValueError("eye and target coincide; the viewing direction is undefined")
        z /= np.linalg.norm(z)
        x = np.cross(z, up)  # image right = forward x up
        if np.linalg.norm(x) < 1e-9 * np.linalg.norm(up):
            raise ValueError(
                "up is parallel to the viewing direction (target - eye); pass another `up`"
            )
        x /= np.linalg.norm(x)
        y = np.cross(z, x)  # image down
        R = np.stack([x, y, z])
        w, h = size
        return cls(
            fx=f_px,
            fy=f_px,
            cx=(w - 1) / 2.0 if cx is None else cx,
            cy=(h - 1) / 2.0 if cy is None else cy,
            R=R,
            t=-R @ eye,
            dist=dist,
            size=size,
        )

    @classmethod
    def from_P(cls, P, *, dist=None, size=None) -> PinholeCamera:
        """Camera from a 3x4 projection matrix (any scale or sign), by the RQ split.

        Notes
        -----
        Paper Eq. 3; :doc:`/algorithms`, "Calibration", decomposition order and sign fixes.
        """
        P = np.asarray(P, dtype=float)
        if P.shape != (3, 4) or not np.all(np.isfinite(P)):
            raise ValueError(f"P must be a finite (3, 4) matrix; got shape {P.shape}")
        if abs(np.linalg.det(P[:, :3])) < 1e-300:
            raise GeometryError("P[:, :3] is singular: not a finite projective camera")
        K, R, t = _rq_split(P)
        return cls(
            fx=K[0, 0], fy=K[1, 1], cx=K[0, 2], cy=K[1, 2], skew=K[0, 1], R=R, t=t,
            dist=dist, size=size,
        )  # fmt: skip

    @classmethod
    def from_dlt(cls, uv, xyz, *, size=None) -> PinholeCamera:
        """Calibrate by the linear DLT from ``n >= 6`` non-coplanar correspondences.

        Parameters
        ----------
        uv : array_like, shape (n, 2)
            Measured pixels of the calibration targets.
        xyz : array_like, shape (n, 3)
            Their known world coordinates (mm).
        size : (int, int), optional
            Image ``(width, height)`` to store on the camera.

        Returns
        -------
        PinholeCamera
            Without distortion; ``skew`` as estimated (refine with :meth:`refine`).

        Raises
        ------
        CalibrationError
            Fewer than 6 points, NaN/inf, mismatched shapes, coplanar or collinear
            targets, or a DLT whose null space is not one-dimensional.

        Notes
        -----
        Paper Eq. 3 solved as in :doc:`/algorithms`: homogeneous SVD on Hartley-normalised
        coordinates (2D mean distance sqrt(2), 3D sqrt(3)), then denormalised and
        scaled to ``p34 = 1``; RQ split with the sign fixes (:meth:`from_P`).
        """
        uv, xyz = _check_correspondences(uv, xyz)
        n = len(uv)
        T2 = _hartley_2d(uv)
        T3 = _hartley_3d(xyz)
        un = uv @ T2[:2, :2].T + T2[:2, 2]
        Xn = np.column_stack([xyz @ T3[:3, :3].T + T3[:3, 3], np.ones(n)])
        A = np.zeros((2 * n, 12))
        A[0::2, 0:4] = Xn
        A[0::2, 8:12] = -un[:, :1] * Xn
        A[1::2, 4:8] = Xn
        A[1::2, 8:12] = -un[:, 1:] * Xn
        _, s, Vt = np.linalg.svd(A)
        if s[-2] < 1e-10 * s[0]:
            raise CalibrationError(
                "the DLT system has a null space of dimension > 1 (singular values "
                f"{s[-2]:.3g}, {s[-1]:.3g} vs largest {s[0]:.3g}): the targets and the camera "
                "centre are in a critical configuration. Add targets spread in all three "
                "directions, away from any single plane or curve"
            )
        Pn = Vt[-1].reshape(3, 4)
        P = np.linalg.solve(T2, Pn @ T3)
        if abs(P[2, 3]) > 1e-12 * np.abs(P).max():
            P = P / P[2, 3]  # the paper's normalisation p34 = 1 (sign fixed by the split)
        K, R, t = _rq_split(P)
        if not (K[0, 0] > 0 and K[1, 1] > 0 and np.all(np.isfinite(K))):
            raise CalibrationError(f"the DLT gave an invalid intrinsic matrix {K.tolist()}")
        cam = cls(
            fx=K[0, 0], fy=K[1, 1], cx=K[0, 2], cy=K[1, 2], skew=K[0, 1], R=R, t=t,
            size=size,
        )  # fmt: skip
        depth = cam.to_camera(xyz)[:, 2]
        if np.any(depth <= 0):
            logger.warning(
                "from_dlt: %d of %d calibration targets lie behind the fitted camera; "
                "check the correspondences",
                int(np.sum(depth <= 0)),
                n,
            )
        return cam

    @classmethod
    def from_opencv(cls, K, dist, rvec, tvec, *, size=None) -> PinholeCamera:
        """Camera from OpenCV's ``K``, ``dist``, ``rvec``, ``tvec`` (``cv2.calibrateCamera``).

        ``dist`` may be None or empty for no distortion.
        """
        K = np.asarray(K, dtype=float)
        if K.shape != (3, 3):
            raise ValueError(f"K must be (3, 3); got {K.shape}")
        if K[2, 2] != 1.0 or K[1, 0] != 0 or K[2, 0] != 0 or K[2, 1] != 0:
            if K[2, 2] <= 0 or np.any(K[[1, 2, 2], [0, 0, 1]] != 0):
                raise ValueError(f"K must be upper triangular with K[2, 2] > 0; got {K.tolist()}")
            K = K / K[2, 2]
        rvec = np.asarray(rvec, dtype=float).ravel()
        tvec = np.asarray(tvec, dtype=float).ravel()
        if rvec.shape != (3,) or tvec.shape != (3,):
            raise ValueError(f"rvec and tvec must have 3 elements; got {rvec.shape}, {tvec.shape}")
        if dist is not None:
            dist = np.asarray(dist, dtype=float).ravel()
            if dist.size == 0:
                dist = None
        return cls(
            fx=K[0, 0], fy=K[1, 1], cx=K[0, 2], cy=K[1, 2], skew=K[0, 1],
            R=Rotation.from_rotvec(rvec).as_matrix(), t=tvec, dist=dist, size=size,
        )  # fmt: skip

    def to_opencv(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Return OpenCV's ``(K, dist, rvec, tvec)``; ``dist`` is zeros(5) if None.

        ``rvec`` and ``tvec`` have shape (3, 1) as OpenCV returns them. Note that
        ``cv2.projectPoints`` ignores ``K[0, 1]`` (skew).
        """
        dist = np.zeros(5) if self.dist is None else np.array(self.dist)
        rvec = Rotation.from_matrix(self.R).as_rotvec().reshape(3, 1)
        return self.K, dist, rvec, self.t.reshape(3, 1).copy()

    def to_dict(self) -> dict[str, Any]:
        """JSON-safe dictionary (plain floats and lists); :meth:`from_dict` inverts it exactly."""
        return {
            "model": "pinhole",
            "fx": self.fx,
            "fy": self.fy,
            "cx": self.cx,
            "cy": self.cy,
            "skew": self.skew,
            "R": self.R.tolist(),
            "t": self.t.tolist(),
            "dist": None if self.dist is None else self.dist.tolist(),
            "size": None if self.size is None else list(self.size),
        }

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> PinholeCamera:
        """Camera from :meth:`to_dict`'s output (e.g. read back from JSON)."""
        d = dict(d)
        model = d.pop("model", "pinhole")
        if model != "pinhole":
            raise ValueError(f"from_dict expects model 'pinhole'; got {model!r}")
        known = {"fx", "fy", "cx", "cy", "skew", "R", "t", "dist", "size"}
        unknown = set(d) - known
        if unknown:
            raise ValueError(f"unknown camera keys {sorted(unknown)}; expected {sorted(known)}")
        missing = {"fx", "fy", "cx", "cy", "R", "t"} - set(d)
        if missing:
            raise ValueError(f"camera dictionary lacks {sorted(missing)}")
        if d.get("size") is not None:
            d["size"] = tuple(d["size"])
        return cls(**d)

    # --- nonlinear refinement --------------------------------------------------------

    def refine(
        self,
        uv,
        xyz,
        *,
        distortion: str = "none",
        loss: str = "soft_l1",
        f_scale: float = 1.0,
        fix_aspect: bool = False,
        fit_skew: bool = False,
        max_nfev: int | None = None,
    ) -> tuple[PinholeCamera, CalibrationReport]:
        """Refine all parameters by nonlinear least squares on reprojection error.

        Parameters
        ----------
        uv : array_like, shape (n, 2)
            Measured pixels.
        xyz : array_like, shape (n, 3)
            Known world coordinates (mm).
        distortion : {"none", "k1", "k1k2", "k1k2p1p2", "brown"}
            Distortion coefficients to fit (``"k1k2p1p2"``: OpenCV's four, radial and
            decentring; ``"brown"``: k1, k2, p1, p2, k3). Others are held at zero.
            With ``"none"`` the result has ``dist=None``. A lens's decentring (p1, p2
            of 1e-4) left out of the model moves the camera's centre by 0.05 mm
            (:doc:`/algorithms`, "Distortion in the loop").
        loss : {"linear", "soft_l1", "huber", "cauchy", "arctan"}
            Robust loss of :func:`scipy.optimize.least_squares`.
        f_scale : float
            Inlier scale of the robust loss (pixel): residuals well above it are
            down-weighted.
        fix_aspect : bool
            Fit one focal length (``fx == fy``, parameter ``f``).
        fit_skew : bool
            Fit ``skew``; otherwise it is held at zero (square pixel grid: the DLT's
            small skew is noise).
        max_nfev : int, optional
            Function evaluation limit of the optimiser.

        Returns
        -------
        camera : PinholeCamera
        report : CalibrationReport

        Raises
        ------
        CalibrationError
            Too few points for the parameters, or an optimisation that diverges.

        Notes
        -----
        :doc:`/algorithms`, "Calibration": ``least_squares(method="trf")`` over
        (fx, fy, cx, cy[, dist], rotation vector, t). Standard errors come from the
        unweighted Jacobian at the solution (central differences), scaled by the
        residual variance. ``fx`` correlates with ``t_z`` and ``k1`` with ``k2``: the
        targets need depth extent and should fill the image.
        """
        from scipy.optimize import least_squares

        check_choice("distortion", distortion, DISTORTION_MODELS)
        check_choice("loss", loss, ("linear", "soft_l1", "huber", "cauchy", "arctan"))
        if not f_scale > 0:
            raise ValueError(f"f_scale must be positive (pixel); got {f_scale}")
        uv, xyz = _check_correspondences(uv, xyz, check_geometry=False)
        sv = np.linalg.svd(xyz - xyz.mean(axis=0), compute_uv=False)
        if sv[0] == 0 or sv[2] < 1e-9 * sv[0]:
            raise CalibrationError(
                "refine fits the intrinsics, which coplanar (or collinear) targets seen in "
                "one view do not determine (the focal length trades off against the "
                "distance): add targets off the plane, or calibrate the intrinsics from "
                "several planar views (calibrate.calibrate_planar_views) and the pose with "
                "calibrate.calibrate_from_targets(intrinsics=...)"
            )
        n = len(uv)
        free_dist = DISTORTION_MODELS[distortion]
        layout = (fix_aspect, fit_skew, free_dist)
        names, x0 = _refine_start(self, *layout)
        p = len(names)
        if 2 * n <= p:
            raise CalibrationError(
                f"refine with distortion={distortion!r} fits {p} parameters from {n} points "
                f"({2 * n} residuals): add targets (at least {p // 2 + 1}) or fit fewer "
                "parameters"
            )

        def residuals(x):
            fx, fy, cx, cy, skew, dist, rv, tv = _refine_unpack(x, *layout)
            xc = xyz @ Rotation.from_rotvec(rv).as_matrix().T + tv
            pred = _project_kernel(xc, fx, fy, cx, cy, skew, dist, behind_nan=False)
            r = (pred - uv).ravel()
            return np.where(np.isfinite(r), r, 1e6)

        r0 = residuals(x0)
        rms0 = float(np.sqrt(np.sum(r0**2) / n))
        try:
            sol = least_squares(
                residuals, x0, method="trf", loss=loss, f_scale=f_scale, x_scale="jac",
                max_nfev=max_nfev,
            )  # fmt: skip
        except (ValueError, np.linalg.LinAlgError) as exc:
            raise CalibrationError(f"refine failed in the optimiser: {exc}") from exc
        x = sol.x
        r = residuals(x)
        rms = float(np.sqrt(np.sum(r**2) / n))
        fx, fy, cx, cy, skew, dist, rv, tv = _refine_unpack(x, *layout)
        behind = 0
        if np.all(np.isfinite(x)):
            behind = int(np.sum(xyz @ Rotation.from_rotvec(rv).as_matrix()[2] + tv[2] <= 0))
        if (
            not (np.all(np.isfinite(x)) and fx > 0 and fy > 0)
            or rms > 2.0 * rms0 + 1.0
            or behind > 0
        ):
            why = f"{behind} of {n} targets end behind the camera, " if behind else ""
            raise CalibrationError(
                f"refine diverged ({why}RMS {rms0:.3g} px -> {rms:.3g} px; optimiser: "
                f"{sol.message}). Start from a better camera (from_dlt on these points), "
                "fit fewer distortion terms, check the correspondences for outliers, or "
                "use targets with more depth extent"
            )
        try:
            cam = PinholeCamera(
                fx=fx, fy=fy, cx=cx, cy=cy, skew=skew, R=Rotation.from_rotvec(rv).as_matrix(),
                t=tv, dist=dist, size=self.size,
            )  # fmt: skip
        except ValueError as exc:
            raise CalibrationError(f"refine produced an invalid camera: {exc}") from exc
        se = _standard_errors(residuals, x, r)
        res2 = r.reshape(n, 2)
        report = CalibrationReport(
            rms=rms,
            residuals=res2,
            errors=np.linalg.norm(res2, axis=1),
            parameter_names=tuple(names),
            values=x.copy(),
            standard_errors=se,
            n_points=n,
            converged=bool(sol.success),
            message=str(sol.message),
        )
        if not sol.success:
            logger.warning("refine did not converge: %s", sol.message)
        return cam, report


def _refine_start(cam, fix_aspect, fit_skew, free_dist):
    """Names and start values (1D array) of the parameters :meth:`PinholeCamera.refine` fits."""
    names: list[str] = ["f"] if fix_aspect else ["fx", "fy"]
    names += ["cx", "cy"] + (["skew"] if fit_skew else [])
    names += [_DIST_NAMES[i] for i in free_dist]
    names += ["rx", "ry", "rz", "tx", "ty", "tz"]
    d0 = np.zeros(5) if cam.dist is None else _dist5(cam.dist)
    x0 = []
    x0 += [0.5 * (cam.fx + cam.fy)] if fix_aspect else [cam.fx, cam.fy]
    x0 += [cam.cx, cam.cy] + ([cam.skew] if fit_skew else [])
    x0 += [d0[i] for i in free_dist]
    x0 += list(Rotation.from_matrix(cam.R).as_rotvec()) + list(cam.t)
    return names, np.asarray(x0, dtype=float)


def _refine_unpack(x, fix_aspect, fit_skew, free_dist):
    """``fx, fy, cx, cy, skew, dist (5,) or None, rotvec (3,), t (3,)`` from ``x``."""
    i = 0
    if fix_aspect:
        fx = fy = x[0]
        i = 1
    else:
        fx, fy = x[0], x[1]
        i = 2
    cx, cy = x[i], x[i + 1]
    i += 2
    skew = 0.0
    if fit_skew:
        skew = x[i]
        i += 1
    dist = None
    if free_dist:
        dist = np.zeros(5)
        dist[list(free_dist)] = x[i : i + len(free_dist)]
        i += len(free_dist)
    return fx, fy, cx, cy, skew, dist, x[i : i + 3], x[i + 3 : i + 6]


def _standard_errors(residuals, x, r):
    """Standard errors of ``x`` (p,) from the unweighted Jacobian (central differences).

    ``residuals(x) -> (m,)``, ``r`` the residuals at ``x``; NaN when ``J^T J`` is singular.
    """
    p = x.size
    J = np.empty((r.size, p))
    for j in range(p):
        h = 1e-6 * max(abs(x[j]), 1e-2)
        xp = x.copy()
        xm = x.copy()
        xp[j] += h
        xm[j] -= h
        J[:, j] = (residuals(xp) - residuals(xm)) / (2 * h)
    s2 = float(np.sum(r**2) / (r.size - p))
    try:
        cov = np.linalg.inv(J.T @ J) * s2
        return np.sqrt(np.clip(np.diag(cov), 0, None))
    except np.linalg.LinAlgError:
        return np.full(p, np.nan)


def _check_correspondences(uv, xyz, *, check_geometry: bool = True):
    """Validate calibration correspondences; raise CalibrationError saying what to fix."""
    try:
        uv = np.asarray(uv, dtype=float)
        xyz = np.asarray(xyz, dtype=float)
    except (TypeError, ValueError) as exc:
        raise CalibrationError(
            "uv and xyz must be numeric arrays of shape (n, 2), (n, 3)"
        ) from exc
    if uv.ndim != 2 or uv.shape[1] != 2:
        raise CalibrationError(f"uv must have shape (n, 2); got {uv.shape}")
    if xyz.ndim != 2 or xyz.shape[1] != 3:
        raise CalibrationError(f"xyz must have shape (n, 3); got {xyz.shape}")
    if len(uv) != len(xyz):
        raise CalibrationError(
            f"uv has {len(uv)} points but xyz has {len(xyz)}: pass one pixel per target"
        )
    bad = ~(np.all(np.isfinite(uv), axis=1) & np.all(np.isfinite(xyz), axis=1))
    if bad.any():
        raise CalibrationError(
            f"{int(bad.sum())} correspondences contain NaN or inf (indices "
            f"{np.flatnonzero(bad)[:10].tolist()}): drop the targets that were not detected"
        )
    n = len(uv)
    if n < 6:
        raise CalibrationError(
            f"calibration needs at least 6 targets (11 unknowns in P); got {n}: add targets"
        )
    if check_geometry:
        centred = xyz - xyz.mean(axis=0)
        s = np.linalg.svd(centred, compute_uv=False)
        if s[0] == 0 or s[1] < 1e-9 * s[0]:
            raise CalibrationError(
                "the calibration targets are collinear (or coincide): spread them over "
                "an object with width, height and depth"
            )
        if s[2] < 1e-9 * s[0]:
            raise CalibrationError(
                "the calibration targets are coplanar, which leaves the DLT a "
                "4-dimensional null space: add targets off the plane: the calibration "
                "object needs depth (e.g. a second plane or a sheet wrapped on the cell)"
            )
    return uv, xyz
