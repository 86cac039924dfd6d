"""Chessboard photos in air from the typical laboratory's distorting cameras.

The renderer is checked against OpenCV on the same camera: ``findChessboardCorners``
+ ``cornerSubPix`` (:func:`stereotriax.calibrate.find_pattern`) on the rendered image
against ``projectPoints`` of the board's corners (the camera exported by
:meth:`PinholeCamera.to_opencv`); and the intrinsics' route
(:func:`stereotriax.calibrate.calibrate_intrinsics_opencv` on nine noisy photos)
against the camera's truth. 1/8 scale (608 x 456 px).
"""

import dataclasses

import cv2
import numpy as np
import pytest

from stereotriax import calibrate
from stereotriax.synthetic import Laboratory
from stereotriax.synthetic.chessboard import (
    Chessboard,
    board_poses,
    render_board_photos,
    render_chessboard,
)
from stereotriax.synthetic.rig import paper_rig

BOARD = Chessboard()


@pytest.fixture(scope="module")
def camera():
    lab = Laboratory.typical()
    nominal = paper_rig(scale=0.125, faces=("front",)).cameras["front_left"]
    return lab, lab.camera("front_left", nominal)


@pytest.fixture(scope="module")
def poses(camera):
    return board_poses(camera[1], BOARD)


def test_poses_fill_the_frame(camera, poses):
    _, cam = camera
    w, h = cam.size
    corners = []
    for R, t in poses:
        seen = dataclasses.replace(cam, R=np.asarray(R), t=np.asarray(t))  # board's frame
        uv = seen.project(BOARD.outline)
        assert np.all(uv >= 0) and np.all(uv[:, 0] < w) and np.all(uv[:, 1] < h)
        corners.append(seen.project(BOARD.corners))
    uv = np.concatenate(corners)
    # the inner corners reach 0.64 of the half-diagonal (the board's border and the
    # squares round the inner corners take the rest)
    r = np.hypot(uv[:, 0] - cam.cx, uv[:, 1] - cam.cy)
    assert r.max() > 0.6 * np.hypot(w / 2, h / 2)
    tilts = [np.degrees(np.arccos(np.clip(R[2, 2], -1, 1))) for R, _ in poses]
    assert tilts[0] == 0 and min(tilts[1:]) > 25


def test_corners_match_opencv(camera, poses):
    """Noise-free photos: OpenCV's corners against projectPoints, per view RMS
    0.044-0.078 px for both cameras at 1/8 scale (the box filter of the edges and
    cornerSubPix's window); 0.12 px allowed."""
    _, cam = camera
    K, dist, _, _ = cam.to_opencv()
    for k in (0, 3, 5):
        R, t = poses[k]
        img = render_chessboard(cam, BOARD, R, t)
        assert img.shape == (cam.size[1], cam.size[0], 3) and img.dtype == np.float32
        u8 = np.clip(np.round(255 * img[..., 0]), 0, 255).astype(np.uint8)
        found = calibrate.find_pattern(u8, "chessboard", (BOARD.columns, BOARD.rows))
        pred = cv2.projectPoints(BOARD.corners, cv2.Rodrigues(np.asarray(R))[0], t, K, dist)
        e = found - pred[0].reshape(-1, 2)
        assert np.sqrt(np.mean(np.sum(e**2, axis=1))) < 0.12, k


def test_intrinsics_route(camera, poses, rng):
    """Nine photos with the laboratory's noise, JPEG and vignetting; OpenCV with
    fix_aspect_ratio and fix_k3. Over 3 seeds and both cameras: fx within 3.5e-4
    (relative), the principal point within 0.11 px, k1 within 3.2e-4, k2 2.0e-3 to
    3.9e-3 too large (k2 takes what k3 would), p1, p2 within 4e-5."""
    lab, cam = camera
    frames = render_board_photos(cam, BOARD, poses, rng=rng, laboratory=lab)
    assert len(frames) == 9 and frames[0].dtype == np.uint8
    ic = calibrate.calibrate_intrinsics_opencv(
        frames, BOARD.pattern, flags=("fix_aspect_ratio", "fix_k3")
    )
    fit = ic.camera
    assert abs(fit.fx / cam.fx - 1) < 1e-3
    assert abs(fit.cx - cam.cx) < 0.3 and abs(fit.cy - cam.cy) < 0.3
    d, d0 = np.ravel(fit.dist), np.ravel(cam.dist)
    assert abs(d[0] - d0[0]) < 1e-3 and abs(d[1] - d0[1]) < 6e-3
    assert np.all(np.abs(d[2:4] - d0[2:4]) < 1.5e-4)
    assert ic.rms < 0.06


def test_bad_boards():
    with pytest.raises(ValueError, match="one even and one odd"):
        Chessboard(columns=8, rows=10)
    with pytest.raises(ValueError, match="columns must be an integer >= 3"):
        Chessboard(columns=2)
    with pytest.raises(ValueError, match="square must be positive"):
        Chessboard(square=0.0)
    cam = paper_rig(scale=0.125, faces=("front",)).cameras["front_left"]
    with pytest.raises(ValueError, match=r"n must be 1\.\.9"):
        board_poses(cam, BOARD, n=10)
