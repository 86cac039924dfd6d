"""``stereotriax calibrate CONFIG.toml``: from sheet photos to the cameras file and report.

Ground truth: the synthetic laboratory's cameras (which photographed the rendered
sheet) score the calibrated camera centres; the refusals are provoked by real faults
(a mirrored numbering, a flat set of coordinates, a photo cropped to a few dots).
"""

import json

import numpy as np
import pytest

from stereotriax import io
from stereotriax.cli import main
from stereotriax.config import calibrate_config, load_calibration_config
from stereotriax.errors import CalibrationError, ConfigurationError
from stereotriax.sheet import CalibrationSheet

SHEET = CalibrationSheet()


@pytest.fixture(scope="module")
def lab(tmp_path_factory):
    """Sheet files and one noisy JPEG photo of the sheet per front camera (scale 1/4)."""
    from stereotriax.synthetic.noise import CameraNoise
    from stereotriax.synthetic.render import render_calibration
    from stereotriax.synthetic.rig import calibration_sheet, paper_rig

    root = tmp_path_factory.mktemp("calib")
    SHEET.write(root / "sheet")
    rig = paper_rig(scale=0.25, faces=("front",))
    render_calibration(
        rig,
        calibration_sheet(sheet=SHEET),
        rng=np.random.default_rng(7),
        noise=CameraNoise(),
        out_dir=root / "sheet-photos",
    )
    return root, rig


def _toml(root, name="calibrate.toml", *, extra="", sheet='csv = "sheet/sheet.csv"', cams=None):
    cams = cams or ("front_left", "front_right")
    text = f"""
[calibration]
output = "cameras.json"
report = "report"
cell_outer_radius = 133.0
rms_threshold = 0.3
{extra}

[calibration.sheet]
{sheet}
"""
    for c in cams:
        text += f'\n[[calibration.cameras]]\nname = "{c}"\nphotos = ["sheet-photos/{c}"]\n'
    path = root / name
    path.write_text(text)
    return path


def test_calibrate_recovers_camera_centres(lab):
    root, rig = lab
    out = calibrate_config(_toml(root))
    cams = io.load_cameras(out["cameras"])
    info = io.load_calibration_info(out["cameras"])
    for name, true in rig.cameras.items():
        # distance between the calibrated and the true camera centre, mm (world frame);
        # measured 0.0014 and 0.0053 mm (the bar: 0.2 mm)
        err = float(np.linalg.norm(cams[name].center - true.center))
        assert err < 0.02, (name, err)
        assert 0 < info[name]["rms_px"] < 0.3 and info[name]["n_points"] >= 200
        assert info[name]["distance_from_axis_mm"] == pytest.approx(262.5, abs=0.5)
    rep = root / "report"
    for f in ("summary.json", "cameras.csv", "residuals.csv", "worst_residuals.csv"):
        assert (rep / f).is_file(), f
    for name in rig.cameras:
        assert (rep / f"{name}_residuals.png").stat().st_size > 10_000
    summary = json.loads((rep / "summary.json").read_text())
    assert summary["problems"] == []
    assert len((rep / "worst_residuals.csv").read_text().splitlines()) == 1 + 2 * 10


def test_calibrate_from_sheet_parameters_and_cli(lab, capsys):
    root, rig = lab
    params = "outer_radius = 133.0\npitch = 10.0\ndot_diameter = 4.0\nn_rows = 15\nn_columns = 27"
    path = _toml(root, "params.toml", sheet=params, cams=("front_left",))
    glob = '"sheet-photos/front_left/*.jpg"'  # photos by a glob pattern
    path.write_text(path.read_text().replace('"sheet-photos/front_left"', glob))
    assert main(["calibrate", str(path)]) == 0
    text = capsys.readouterr().out
    assert "front_left: RMS" in text and "from the cell axis" in text
    cam = io.load_cameras(root / "cameras.json")["front_left"]
    assert np.linalg.norm(cam.center - rig.cameras["front_left"].center) < 0.2


def test_perspective_correction_is_what_brings_the_centres_in(lab):
    """Without it, each dot's centroid is off the image of its centre by ~0.1 px."""
    root, rig = lab
    path = _toml(root, "nocorr.toml", extra="perspective_correction = false")
    path.write_text(path.read_text().replace('output = "cameras.json"', 'output = "nc.json"'))
    out = calibrate_config(path)
    for name, true in rig.cameras.items():
        err = float(np.linalg.norm(out["results"][name].centre - true.center))
        assert 0.05 < err < 0.2, (name, err)  # measured 0.11 mm


def test_perspective_correction_needs_the_dot_diameter(lab):
    root, _ = lab
    _write_csv(root / "nodot.csv", SHEET.known_xyz())
    text = (root / "nodot.csv").read_text().replace("dot_diameter_mm=4", "")
    (root / "nodot.csv").write_text(text)
    path = _toml(root, "nodot.toml", sheet='csv = "nodot.csv"', cams=("front_left",))
    with pytest.raises(ConfigurationError, match="dot_diameter_mm"):
        load_calibration_config(path)


def _write_csv(path, known):
    lines = ["# a sheet written by hand dot_diameter_mm=4", "row,col,x_mm,y_mm,z_mm"]
    lines += [f"{r},{c},{x},{y},{z}" for (r, c), (x, y, z) in known.items()]
    path.write_text("\n".join(lines) + "\n")


def test_mirrored_numbering_is_refused(lab, capsys):
    root, _ = lab
    mirrored = {(r, -c): p for (r, c), p in SHEET.known_xyz().items()}
    _write_csv(root / "mirrored.csv", mirrored)
    path = _toml(root, "mirror.toml", sheet='csv = "mirrored.csv"', cams=("front_left",))
    with pytest.raises(CalibrationError, match=r"behind the fitted camera.*mirrored"):
        calibrate_config(path)
    assert main(["calibrate", str(path)]) == 2  # the command says so and fails
    assert "behind the fitted camera" in capsys.readouterr().err


def test_coplanar_coordinates_are_refused(lab):
    root, _ = lab
    flat = {(r, c): (-10.0 * c, y, -133.0) for (r, c), (x, y, z) in SHEET.known_xyz().items()}
    _write_csv(root / "flat.csv", flat)
    path = _toml(root, "flat.toml", sheet='csv = "flat.csv"', cams=("front_left",))
    with pytest.raises(CalibrationError, match=r"coplanar.*Wrap the sheet"):
        calibrate_config(path)


def test_camera_inside_the_cell_is_refused(lab):
    root, _ = lab
    # the cameras stand 262.5 mm from the axis: a cell of 300 mm outer radius encloses them
    path = _toml(root, "inside.toml", cams=("front_left",))
    text = path.read_text().replace("cell_outer_radius = 133.0", "cell_outer_radius = 300.0")
    path.write_text(text.replace('output = "cameras.json"', 'output = "inside.json"'))
    with pytest.raises(CalibrationError, match="inside the cell"):
        calibrate_config(path)
    assert not (root / "inside.json").exists()  # refused: no cameras file
    summary = json.loads((root / "report" / "summary.json").read_text())
    assert any("inside the cell" in p for p in summary["problems"])


def test_rms_above_threshold_is_refused(lab):
    root, _ = lab
    path = _toml(root, "strict.toml", cams=("front_right",))
    path.write_text(path.read_text().replace("rms_threshold = 0.3", "rms_threshold = 0.001"))
    with pytest.raises(CalibrationError, match=r"RMS .* above the threshold 0.001 px"):
        calibrate_config(path)


def test_too_few_targets_is_refused(lab):
    root, rig = lab
    cam = rig.cameras["front_left"]
    img = io.read_image(root / "sheet-photos/front_left/front_left_calibration.jpg", grey=False)
    # crop the photo to a few pitches round the reference intersection
    u, v = cam.project(SHEET.xyz(0, 0)[None])[0]
    half = 150
    crop = img[int(v) - half : int(v) + half, int(u) - half : int(u) + half]
    (root / "crop").mkdir(exist_ok=True)
    io.write_jpeg(root / "crop" / "crop.jpg", crop, quality=95)
    path = _toml(root, "few.toml", cams=("front_left",))
    path.write_text(path.read_text().replace("sheet-photos/front_left", "crop"))
    with pytest.raises(CalibrationError, match=r"only \d+ detected targets.*need 30"):
        calibrate_config(path)


BAD_KEYS = {
    "top": ("[calibration]", "[calibraton]\n[calibration]"),
    "calibration": ("rms_threshold = 0.3", "rms_treshold = 0.3"),
    "sheet_csv": ('csv = "sheet/sheet.csv"', 'csv = "sheet/sheet.csv"\npich = 10.0'),
    "sheet_params": ('csv = "sheet/sheet.csv"', "outer_radius = 133.0\npich = 10.0"),
    "grid": ("[calibration.sheet]", "[calibration.grid]\nrow_color = 'red'\n[calibration.sheet]"),
    "camera": ('name = "front_left"', 'name = "front_left"\nphoto = "x"'),
    "intrinsics": (
        'photos = ["sheet-photos/front_left"]',
        'photos = ["sheet-photos/front_left"]\n[calibration.cameras.intrinsics]\n'
        'images = "sheet-photos/front_left"\ncolumns = 9\nrows = 6\nspaceing = 25.0',
    ),
}


@pytest.mark.parametrize("table", sorted(BAD_KEYS))
def test_every_table_rejects_a_misspelt_key(lab, table):
    root, _ = lab
    path = _toml(root, f"bad_{table}.toml", cams=("front_left",))
    old, new = BAD_KEYS[table]
    text = path.read_text()
    assert old in text
    path.write_text(text.replace(old, new, 1))
    misspelt = {"top": "calibraton", "grid": "row_color"}.get(table)
    with pytest.raises(ConfigurationError, match=misspelt or "unknown"):
        load_calibration_config(path)


def test_missing_keys_and_files_are_named(lab):
    root, _ = lab
    path = _toml(root, "nofile.toml", cams=("front_left",))
    path.write_text(path.read_text().replace("sheet-photos/front_left", "nowhere"))
    with pytest.raises(ConfigurationError, match=r"nowhere.*does not exist"):
        load_calibration_config(path)
    path.write_text(path.read_text().replace("cell_outer_radius = 133.0", ""))
    with pytest.raises(ConfigurationError, match="cell_outer_radius"):
        load_calibration_config(path)


def test_sheet_command_writes_the_files(tmp_path, capsys):
    assert main(["sheet", "--out", str(tmp_path), "--pitch", "8", "--dot-diameter", "3"]) == 0
    assert "405 dots" in capsys.readouterr().out
    for ext in ("pdf", "svg", "csv"):
        assert (tmp_path / f"sheet.{ext}").stat().st_size > 1000
    assert main(["sheet", "--out", str(tmp_path), "--pitch", "3", "--dot-diameter", "4"]) == 2


def _chessboard_views(cam, rng, n=8, squares=(10, 7), size=10.0):
    """Photos of a planar chessboard (9 x 6 inner corners) at tilted poses, drawn by ``cam``.

    The board is drawn by projecting its squares with the camera's own intrinsics at
    poses 110-150 mm in front of it, tilted 15-35 degrees.
    """
    import cv2
    from scipy.spatial.transform import Rotation

    from stereotriax.camera import PinholeCamera

    w, h = cam.size
    nx, ny = squares
    out = []
    for k in range(n):
        ang = np.radians(rng.uniform(15, 35)) * np.array([np.cos(k), np.sin(k), 0.0])
        R = Rotation.from_rotvec(ang).as_matrix()
        centre = np.array([rng.uniform(-10, 10), rng.uniform(-10, 10), rng.uniform(110, 150)])
        t = centre - R @ np.array([nx * size / 2, ny * size / 2, 0.0])
        view = PinholeCamera(fx=cam.fx, fy=cam.fy, cx=cam.cx, cy=cam.cy, R=R, t=t, size=cam.size)
        img = np.full((h, w), 230, np.uint8)
        for i in range(nx):
            for j in range(ny):
                if (i + j) % 2:
                    continue
                sq = np.array([[i, j], [i + 1, j], [i + 1, j + 1], [i, j + 1]], float) * size
                uv = view.project(np.column_stack([sq, np.zeros(4)]))
                cv2.fillPoly(img, [np.round(uv * 16).astype(np.int32)], 25, cv2.LINE_AA, 4)
        img = np.clip(img + rng.normal(0, 1.5, img.shape), 0, 255).astype(np.uint8)
        out.append(img)
    return out


def test_calibrate_with_opencv_intrinsics_from_chessboard_views(lab):
    root, rig = lab
    name = "front_left"
    cam = rig.cameras[name]
    folder = root / "chessboard" / name
    folder.mkdir(parents=True, exist_ok=True)
    for k, img in enumerate(_chessboard_views(cam, np.random.default_rng(3), n=12)):
        io.write_jpeg(folder / f"board_{k:02d}.jpg", img, quality=95)
    path = _toml(root, "intr.toml", cams=(name,))
    text = path.read_text().replace('output = "cameras.json"', 'output = "intr.json"')
    text += (
        f'[calibration.cameras.intrinsics]\nimages = "chessboard/{name}"\n'
        'columns = 9\nrows = 6\nspacing = 10.0\nflags = ["fix_aspect_ratio", "zero_tangent_dist", '
        '"fix_k3"]\n'
    )
    path.write_text(text)
    out = calibrate_config(path)
    got = io.load_cameras(out["cameras"])[name]
    assert "solvePnP" in out["results"][name].report.message  # only the pose was fitted
    assert got.fx == pytest.approx(cam.fx, rel=0.01)
    assert np.linalg.norm(got.center - cam.center) < 0.5  # mm (measured 0.17)
