"""Photos of a chessboard in air: the intrinsics' route of the synthetic laboratory.

A user who does not trust one sheet photo for the lens (or whose lens distorts more
than the sheet can show) calibrates the intrinsics from a chessboard first
(:func:`stereotriax.calibrate.calibrate_intrinsics_opencv`, ``[calibration.cameras.
intrinsics]``): the camera at its test zoom and focus photographs a flat printed
chessboard held at several tilts in front of it. This module renders those photos
through the actual camera of a :class:`~stereotriax.synthetic.laboratory.Laboratory`
(its lens distortion, vignetting, blur, noise and JPEG), so that the route can be
measured against the camera's truth.

The board's frame is OpenCV's (:func:`stereotriax.calibrate.pattern_points`):
inner corner ``(i, j)`` at ``(i * square, j * square, 0)`` mm, ``i`` along a row
(``columns`` of them), ``j`` down the columns; the squares beyond the inner corners
make ``(columns + 1) x (rows + 1)`` squares, framed by a white border. A pose
``(R, t)`` maps board coordinates to the camera frame, ``x_cam = R @ X + t``.

Rendering is by inverse mapping: each pixel's ray (distortion removed by the camera,
:meth:`~stereotriax.camera.PinholeCamera.rays`) meets the board's plane; the
chessboard's intensity there is box-filtered over the pixel's footprint on the board
(separable ramps on the squares' edges, the footprint from the mapping's Jacobian),
as :func:`~stereotriax.synthetic.render` box-filters the dots' edges.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from scipy.spatial.transform import Rotation

from ..camera import PinholeCamera

__all__ = ["Chessboard", "board_poses", "render_board_photos", "render_chessboard"]


@dataclass(frozen=True, kw_only=True)
class Chessboard:
    """A flat printed chessboard.

    Parameters
    ----------
    columns, rows : int
        Inner corners per row and per column (OpenCV's ``patternSize``); one even and
        one odd, so that the board has no half-turn symmetry and OpenCV numbers its
        corners the same way in every view.
    square : float
        Side of a square, mm.
    border : float
        White border round the squares, in squares (OpenCV needs one).
    black, white, surround : float
        Linear intensities (0-1) of the dark squares, the light squares and the
        border, and of what is seen beyond the board.
    """

    columns: int = 8
    rows: int = 11
    square: float = 20.0
    border: float = 1.0
    black: float = 0.08
    white: float = 0.85
    surround: float = 0.35

    def __post_init__(self):
        for name in ("columns", "rows"):
            v = getattr(self, name)
            if not (isinstance(v, (int, np.integer)) and v >= 3):
                raise ValueError(f"{name} must be an integer >= 3 (inner corners); got {v!r}")
        if (self.columns + self.rows) % 2 == 0:
            raise ValueError(
                f"columns ({self.columns}) and rows ({self.rows}) must be one even and one "
                "odd: a board with a half-turn symmetry is numbered either way round"
            )
        if not (math.isfinite(self.square) and self.square > 0):
            raise ValueError(f"square must be positive mm; got {self.square!r}")
        if not (math.isfinite(self.border) and self.border >= 0.5):
            raise ValueError(f"border must be >= 0.5 squares; got {self.border!r}")
        for name in ("black", "white", "surround"):
            v = getattr(self, name)
            if not 0 <= v <= 1:
                raise ValueError(f"{name} must be in [0, 1]; got {v!r}")
        if not self.white - self.black >= 0.2:
            raise ValueError(f"white ({self.white}) must exceed black ({self.black}) by 0.2")

    @property
    def pattern(self) -> tuple[str, tuple[int, int], float]:
        """``("chessboard", (columns, rows), square)``, as the calibration takes it."""
        return ("chessboard", (int(self.columns), int(self.rows)), float(self.square))

    @property
    def corners(self) -> np.ndarray:
        """Inner corners in OpenCV's order (row by row), ``(columns * rows, 3)`` mm."""
        j, i = np.mgrid[0 : self.rows, 0 : self.columns]
        s = self.square
        return np.stack([i.ravel() * s, j.ravel() * s, np.zeros(i.size)], axis=1)

    @property
    def outline(self) -> np.ndarray:
        """The board's four outer corners (border included), ``(4, 3)`` mm."""
        s, b = self.square, self.border
        x0, x1 = -s * (1 + b), s * (self.columns + b)
        y0, y1 = -s * (1 + b), s * (self.rows + b)
        return np.array([[x0, y0, 0.0], [x1, y0, 0.0], [x1, y1, 0.0], [x0, y1, 0.0]])

    def intensity(self, x, y, fx, fy) -> np.ndarray:
        """Box-filtered intensity at board points ``(x, y)`` with footprints ``(fx, fy)``.

        All arrays of one shape, mm. The squares' edges are box-filtered over the
        footprint along each board axis (the product of the two filtered square waves
        is the filtered chessboard), as are the edges of the squares' field and of the
        board.
        """
        s = self.square
        fx = np.maximum(fx, 1e-9)
        fy = np.maximum(fy, 1e-9)
        wave = _wave(x / s, fx / s) * _wave(y / s, fy / s)
        checker = 0.5 * (self.white + self.black) - 0.5 * (self.white - self.black) * wave
        field = _box(x, -s, s * self.columns, fx) * _box(y, -s, s * self.rows, fy)
        board = self.white + field * (checker - self.white)
        o = self.outline
        inside = _box(x, o[0, 0], o[1, 0], fx) * _box(y, o[0, 1], o[2, 1], fy)
        return self.surround + inside * (board - self.surround)


def _wave(xi, fp):
    """Box-filtered square wave: +1 on ``[2k, 2k + 1)``, -1 on ``[2k - 1, 2k)`` (in squares)."""
    sign = np.where(np.floor(xi) % 2 == 0, 1.0, -1.0)
    d = np.abs(xi - np.round(xi))
    return sign * np.clip(2.0 * d / fp, 0.0, 1.0)


def _box(x, lo, hi, fp):
    """Box-filtered indicator of ``lo <= x <= hi``."""
    a = np.clip(0.5 + (x - lo) / fp, 0.0, 1.0)
    b = np.clip(0.5 + (hi - x) / fp, 0.0, 1.0)
    return a * b


def _board_camera(camera: PinholeCamera, R, t) -> PinholeCamera:
    """``camera``'s intrinsics and lens with the board's frame as its world."""
    return dataclasses.replace(camera, R=np.asarray(R, float), t=np.asarray(t, float))


def _board_xy(cam: PinholeCamera, uv: np.ndarray) -> np.ndarray:
    """Board ``(x, y)`` where pixels' rays meet the plane ``z = 0``, ``(..., 2)``; NaN off it."""
    o, d = cam.rays(uv)
    with np.errstate(divide="ignore", invalid="ignore"):
        s = -o[..., 2] / d[..., 2]
    xy = o[..., :2] + s[..., None] * d[..., :2]
    return np.where((s > 0)[..., None], xy, np.nan)


def render_chessboard(
    camera: PinholeCamera, board: Chessboard, R, t, *, rows_per_block: int = 256
) -> np.ndarray:
    """The noise-free photo of ``board`` at pose ``(R, t)``, ``(h, w, 3)`` float32 in [0, 1].

    Parameters
    ----------
    camera : PinholeCamera
        The (actual) camera: its intrinsics, lens distortion and ``size``; its pose is
        not used (the board's pose is relative to the camera).
    board : Chessboard
    R, t : array_like, (3, 3) and (3,)
        Board to camera: ``x_cam = R @ X_board + t`` (mm).
    rows_per_block : int
        Image rows mapped at a time (bounds the memory).

    Returns
    -------
    numpy.ndarray
        Linear intensities, grey in all three channels.
    """
    if camera.size is None:
        raise ValueError("camera.size is None; render_chessboard needs the image size")
    w, h = camera.size
    cam = _board_camera(camera, R, t)
    u = np.arange(w, dtype=np.float64)
    out = np.empty((h, w), dtype=np.float32)
    step = max(1, int(rows_per_block))
    for v0 in range(0, h, step):
        v1 = min(h, v0 + step)
        v = np.arange(v0 - 1, v1 + 1, dtype=np.float64)  # one row each side: the Jacobian
        U = np.concatenate([[-1.0], u, [float(w)]])
        uv = np.stack(np.meshgrid(U, v), axis=-1)
        xy = _board_xy(cam, uv)
        dxu = 0.5 * (xy[1:-1, 2:] - xy[1:-1, :-2])
        dxv = 0.5 * (xy[2:, 1:-1] - xy[:-2, 1:-1])
        fx = np.abs(dxu[..., 0]) + np.abs(dxv[..., 0])
        fy = np.abs(dxu[..., 1]) + np.abs(dxv[..., 1])
        c = xy[1:-1, 1:-1]
        val = board.intensity(c[..., 0], c[..., 1], fx, fy)
        val = np.where(np.isfinite(val), val, board.surround)
        out[v0:v1] = val
    return np.repeat(out[:, :, None], 3, axis=2)


def _rotation(tilt_x: float, tilt_y: float, roll: float) -> np.ndarray:
    """Board to camera rotation: facing the camera, then turned (degrees)."""
    # facing the camera: the board's normal (z) along the optical axis, its x to the
    # image's right and its y down the image, as a board held upright in front of it
    turn = Rotation.from_euler("xyz", [tilt_x, tilt_y, roll], degrees=True)
    return turn.as_matrix()


#: The default views: (tilt about the image's horizontal, about its vertical, roll,
#: where the board's centre sits as fractions of the image from its centre).
DEFAULT_VIEWS: tuple[tuple[float, float, float, tuple[float, float]], ...] = (
    (0.0, 0.0, 0.0, (0.0, 0.0)),
    (1.0, 0.0, 4.0, (0.0, -0.1)),
    (-1.0, 0.0, -4.0, (0.0, 0.1)),
    (0.0, 1.0, 4.0, (-0.1, 0.0)),
    (0.0, -1.0, -4.0, (0.1, 0.0)),
    (0.7, 0.7, 8.0, (-0.08, -0.08)),
    (-0.7, -0.7, -8.0, (0.08, 0.08)),
    (0.7, -0.7, 0.0, (0.08, -0.08)),
    (-0.7, 0.7, 0.0, (-0.08, 0.08)),
)


def board_poses(
    camera: PinholeCamera,
    board: Chessboard,
    *,
    n: int = 9,
    tilt: float = 30.0,
    fill: float = 0.96,
) -> list[tuple[np.ndarray, np.ndarray]]:
    """Poses of a hand-held board filling the frame at several tilts, as a user takes them.

    The board faces the camera, turned by ``tilt`` degrees about the image's
    horizontal, vertical and diagonal axes in turn (:data:`DEFAULT_VIEWS`: one frontal
    view, then tilted ones shifted toward the side the tilt brings closer), and is
    brought as close as it can come with the whole board (its border included) inside
    ``fill`` of the frame: close views fill the frame's corners, where distortion is
    largest.

    Parameters
    ----------
    camera : PinholeCamera
        The camera (intrinsics, lens and size).
    board : Chessboard
    n : int
        Views, the first ``n`` of :data:`DEFAULT_VIEWS` (1-9).
    tilt : float
        Degrees (OpenCV's method needs the board at different tilts; 20-45).
    fill : float
        Fraction of the image (about its centre) the board must stay inside.

    Returns
    -------
    list of (R (3, 3), t (3,))
        Board to camera.
    """
    if not 1 <= int(n) <= len(DEFAULT_VIEWS):
        raise ValueError(f"n must be 1..{len(DEFAULT_VIEWS)} views; got {n!r}")
    if not 0 < tilt < 70:
        raise ValueError(f"tilt must be in (0, 70) degrees; got {tilt!r}")
    if not 0.5 < fill <= 1:
        raise ValueError(f"fill must be in (0.5, 1]; got {fill!r}")
    if camera.size is None:
        raise ValueError("camera.size is None; board_poses needs the image size")
    w, h = camera.size
    centre_board = 0.5 * (board.outline[0] + board.outline[2])
    lo = np.array([0.5 * (1 - fill) * w, 0.5 * (1 - fill) * h])
    hi = np.array([w - 1 - lo[0], h - 1 - lo[1]])
    frontal = PinholeCamera(
        fx=camera.fx, fy=camera.fy, cx=camera.cx, cy=camera.cy, skew=camera.skew,
        R=np.eye(3), t=np.zeros(3), dist=camera.dist, size=camera.size,
    )  # fmt: skip
    out = []
    for tx, ty, roll, (fu, fv) in DEFAULT_VIEWS[: int(n)]:
        R = _rotation(tx * tilt, ty * tilt, roll)
        # the board's centre on the ray through the chosen image point
        _, d = frontal.rays(np.array([camera.cx + fu * w, camera.cy + fv * h]))

        def inside(dist, R=R, d=d):
            t = dist * d - R @ centre_board
            uv = frontal.project(board.outline @ R.T + t)
            return bool(np.all(np.isfinite(uv)) and np.all(uv >= lo) and np.all(uv <= hi))

        near, far = 1.0, 1.0
        while not inside(far):
            far *= 1.5
            if far > 1e6:
                raise ValueError("the board cannot be placed inside the frame")
        for _ in range(50):  # the nearest distance with the board inside the frame
            mid = 0.5 * (near + far)
            near, far = (near, mid) if inside(mid) else (mid, far)
        out.append((R, far * d - R @ centre_board))
    return out


def render_board_photos(
    camera: PinholeCamera,
    board: Chessboard,
    poses: Sequence,
    *,
    rng: np.random.Generator,
    noise=None,
    laboratory=None,
    out_dir=None,
    name: str = "camera",
    time=None,
) -> list:
    """Photograph ``board`` at each pose with one camera: frames, or JPEG files written.

    Parameters
    ----------
    camera : PinholeCamera
        The actual camera (with its lens distortion: e.g.
        :meth:`Laboratory.camera <stereotriax.synthetic.laboratory.Laboratory.camera>`).
    board : Chessboard
    poses : sequence of (R, t)
        Board to camera (:func:`board_poses`).
    rng : numpy.random.Generator
        The noise's random stream.
    noise : CameraNoise, optional
        Camera noise (default the laboratory's, else none).
    laboratory : Laboratory, optional
        Its vignetting darkens the corners (a calibration photo: no lighting drift).
    out_dir : path, optional
        Write ``<out_dir>/<name>_board_NN.jpg`` (with the JPEG quality of ``noise``)
        instead of returning the frames.
    name : str
        The camera's name, in the file names.
    time : numpy.datetime64, optional
        EXIF time of the photos (default an hour before the test's start).

    Returns
    -------
    list
        ``(h, w, 3)`` uint8 frames, or the paths written.
    """
    from pathlib import Path

    from ..io import write_jpeg
    from .render import DEFAULT_START, _to_uint8_frame

    if noise is None and laboratory is not None:
        noise = laboratory.camera_noise
    q = int(noise.jpeg_quality) if noise is not None and noise.jpeg_quality else 95
    stamp = DEFAULT_START - np.timedelta64(2, "h") if time is None else time
    out = []
    for k, (R, t) in enumerate(poses):
        clean = render_chessboard(camera, board, R, t)
        if laboratory is not None:
            clean = laboratory.light(clean, camera, 0.0, test=False)
        frame = _to_uint8_frame(clean, noise, rng, 0.0, jpeg_in_memory=out_dir is None)
        if out_dir is None:
            out.append(frame)
            continue
        path = Path(out_dir) / f"{name}_board_{k:02d}.jpg"
        path.parent.mkdir(parents=True, exist_ok=True)
        out.append(write_jpeg(path, frame, quality=q, time=stamp + np.timedelta64(10 * k, "s")))
    return out
