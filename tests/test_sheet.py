"""The printable calibration sheet: true scale in its files, and what the lab renders.

Ground truth: the stated pitch and diameter (measured back from the SVG and PDF files
as drawn), the rendered photographs of the synthetic laboratory (dot centroids found
by TargetGrid in the images against the CSV's coordinates projected by the true
camera), and the analytic wrapped-cylinder geometry.
"""

import math
import re
import xml.etree.ElementTree as ET
import zlib

import numpy as np
import pytest
from numpy.testing import assert_allclose
from scipy.spatial import cKDTree

from stereotriax.errors import ConfigurationError
from stereotriax.sheet import CalibrationSheet, read_sheet_csv

PT = 25.4 / 72.0  # mm per PDF point


def _nearest_spacing(xy):
    d, _ = cKDTree(xy).query(xy, k=2)
    return d[:, 1]


def _svg_circles(path):
    root = ET.parse(path).getroot()
    ns = {"s": "http://www.w3.org/2000/svg"}
    circles = root.findall(".//s:circle", ns)
    xy = np.array([(float(c.get("cx")), float(c.get("cy"))) for c in circles])
    r = np.array([float(c.get("r")) for c in circles])
    fill = [c.get("fill") for c in circles]
    return root, xy, r, fill


def _pdf_circles(path):
    """(centres (n, 2) mm, diameters (n, 2) mm, fill colours) of the circular paths."""
    data = path.read_bytes()
    box = re.search(rb"/MediaBox\s*\[\s*([\d.\s]+)\]", data).group(1).split()
    page = np.array([float(box[2]), float(box[3])]) * PT
    centres, diam, fills = [], [], []
    for m in re.finditer(rb"stream\r?\n(.*?)\r?\nendstream", data, re.S):
        try:
            text = zlib.decompress(m.group(1)).decode("latin1")
        except zlib.error:
            continue
        for block in text.split("Q q"):
            ops = block.split("\n")
            pts, ncurves, colour = [], 0, None
            for line in ops:
                tok = line.split()
                if not tok:
                    continue
                if tok[-1] == "rg" and len(tok) >= 4:
                    colour = tuple(float(v) for v in tok[-4:-1])
                elif "g" in tok and tok[-1] == "g":
                    colour = (float(tok[-2]),) * 3
                elif tok[-1] in ("m", "l", "c"):
                    pts.extend(zip(tok[:-1:2], tok[1:-1:2], strict=True))
                    ncurves += tok[-1] == "c"
            if ncurves == 8 and len(pts) == 25:  # a circle: moveto + 8 Bezier arcs
                p = np.array(pts, dtype=float) * PT
                lo, hi = p.min(axis=0), p.max(axis=0)
                centres.append(0.5 * (lo + hi))
                diam.append(hi - lo)
                fills.append(colour)
    return page, np.array(centres), np.array(diam), fills


@pytest.fixture(scope="module")
def sheet():
    return CalibrationSheet(
        outer_radius=133.0, pitch=8.0, dot_diameter=3.0, n_rows=9, n_columns=13, name="test"
    )


def test_svg_true_scale(sheet, tmp_path):
    root, xy, r, fill = _svg_circles(sheet.write_svg(tmp_path / "s.svg"))
    w, h = sheet.size_mm
    assert root.get("width") == f"{w:g}mm" and root.get("height") == f"{h:g}mm"
    assert root.get("viewBox") == f"0 0 {w:g} {h:g}"  # drawing unit = 1 mm
    assert len(xy) == 9 * 13
    assert_allclose(2 * r, 3.0, rtol=0, atol=1e-9)
    assert_allclose(_nearest_spacing(xy), 8.0, rtol=0, atol=1e-3)
    assert np.ptp(xy[:, 0]) == pytest.approx(12 * 8.0, abs=1e-3)
    assert np.ptp(xy[:, 1]) == pytest.approx(8 * 8.0, abs=1e-3)
    red = np.array([f == "#d91f1a" for f in fill])
    green = np.array([f == "#1abf33" for f in fill])
    assert red.sum() == 13 - 1 and green.sum() == 9  # the origin is green
    assert np.ptp(xy[red, 1]) < 1e-9 and np.ptp(xy[green, 0]) < 1e-9
    # the red row is the reference row (middle: 4 of 0..8 from the bottom; SVG y down)
    assert xy[red, 1][0] == pytest.approx(xy[:, 1].max() - 4 * 8.0, abs=1e-3)
    text = "".join(root.itertext())
    assert "test" in text and "mm" in text
    bar = root.find(".//{http://www.w3.org/2000/svg}g[@id='scale_bar']")
    widths = [float(e.get("width")) for e in bar if e.tag.endswith("rect")]
    assert max(widths) == pytest.approx(float(re.search(r"(\d+) mm", text).group(1)))


def test_pdf_true_scale(sheet, tmp_path):
    page, centres, diam, fills = _pdf_circles(sheet.write_pdf(tmp_path / "s.pdf"))
    assert_allclose(page, sheet.size_mm, rtol=0, atol=1e-6)
    assert len(centres) == 9 * 13
    assert_allclose(diam, 3.0, rtol=0, atol=1e-3)
    assert_allclose(_nearest_spacing(centres), 8.0, rtol=0, atol=1e-3)
    red = np.array([f is not None and f[0] > 0.8 and f[1] < 0.2 for f in fills])
    green = np.array([f is not None and f[1] > 0.7 and f[0] < 0.2 for f in fills])
    assert red.sum() == 12 and green.sum() == 9


def test_wrapped_geometry_and_csv(sheet, tmp_path):
    t = sheet.dots()
    R = 133.0 + sheet.thickness
    assert_allclose(np.hypot(t.x, t.z), R, rtol=0, atol=1e-9)
    # neighbours along a row are one pitch apart along the arc, along a column in y
    th = np.arctan2(t.x.values, t.z.values)
    row0 = (t.row == 0).values
    arc = np.diff(np.unwrap(th[row0])) * R
    assert_allclose(arc, 8.0, rtol=0, atol=1e-9)
    col0 = (t.col == 0).values
    assert_allclose(np.diff(t.y.values[col0]), 8.0, rtol=0, atol=1e-9)
    # the origin faces the front cameras at (0, 75, -R); col grows to the viewer's right
    o = t.where((t.row == 0) & (t.col == 0), drop=True)
    assert_allclose([float(o.x[0]), float(o.y[0]), float(o.z[0])], [0, 75, -R], atol=1e-9)
    right = t.where((t.row == 0) & (t.col == 1), drop=True)
    assert float(right.x[0]) < 0  # the front viewer's right is world -x
    n = sheet.normals(t.row.values, t.col.values)
    assert_allclose(n, np.stack([t.x, 0 * t.y, t.z], axis=-1) / R, atol=1e-12)
    known = read_sheet_csv(sheet.write_csv(tmp_path / "s.csv"))
    assert len(known) == 9 * 13
    for (r, c), p in known.items():
        assert_allclose(p, sheet.xyz(r, c), rtol=0, atol=1e-6)


def test_sheet_arguments_checked(tmp_path):
    with pytest.raises(ValueError, match="dot_diameter"):
        CalibrationSheet(pitch=5.0, dot_diameter=5.0)
    with pytest.raises(ValueError, match="n_rows"):
        CalibrationSheet(n_rows=2)
    with pytest.raises(ValueError, match="reference_column"):
        CalibrationSheet(n_columns=5, reference_column=5)
    with pytest.raises(ValueError, match="half the circumference"):
        CalibrationSheet(outer_radius=50.0, n_columns=40)
    with pytest.raises(ValueError, match="row_colour must be one of"):
        CalibrationSheet(row_colour="purple")
    with pytest.raises(ValueError, match="must differ"):
        CalibrationSheet(row_colour="green")
    blue = CalibrationSheet(row_colour="blue", n_rows=5, n_columns=7)
    _, _, _, fill = _svg_circles(blue.write_svg(tmp_path / "blue.svg"))
    assert fill.count("#1a33d9") == 7 - 1  # NAMED_COLOURS["blue"], the origin is green
    bad = tmp_path / "bad.csv"
    bad.write_text("row,col,x\n0,0,1\n")
    with pytest.raises(ConfigurationError, match="x_mm"):
        read_sheet_csv(bad)
    with pytest.raises(ConfigurationError, match="does not exist"):
        read_sheet_csv(tmp_path / "none.csv")


def test_synthetic_lab_renders_the_csv(tmp_path, rng):
    """Dots found in the lab's photos of the sheet sit where the CSV says (true camera)."""
    from stereotriax.synthetic.render import render_calibration
    from stereotriax.synthetic.rig import calibration_sheet, paper_rig
    from stereotriax.targets import TargetGrid

    sheet = CalibrationSheet()
    known = read_sheet_csv(sheet.write_csv(tmp_path / "sheet.csv"))
    rig = paper_rig(scale=0.25, faces=("front",))
    shots = render_calibration(rig, calibration_sheet(sheet=sheet), rng=rng)
    for name, cam in rig.cameras.items():
        ds = TargetGrid().detect(shots.frames[name][0])
        keys = list(zip(ds.row.values.tolist(), ds.col.values.tolist(), strict=True))
        assert len(keys) >= 200 and all(k in known for k in keys), name
        xyz = np.array([known[k] for k in keys])
        uv = np.stack([ds.u.values, ds.v.values], axis=1)
        err = np.linalg.norm(cam.project(xyz) - uv, axis=1)
        # 29 px dots seen obliquely from 130 mm: the centroid of a projected disc is
        # off its projected centre by ~0.1 px (perspective bias, f r^2 / Z^2 order)
        assert np.median(err) < 0.15 and err.max() < 0.25, (name, np.median(err), err.max())
    # the lab's own calibration truth of this sheet is the CSV, projected
    from stereotriax.synthetic.render import calibration_truth

    ct = calibration_truth(rig, calibration_sheet(sheet=sheet))
    xyz = np.stack([ct.x.values, ct.y.values, ct.z.values], axis=1)
    for r, c, p in zip(ct.row.values, ct.col.values, xyz, strict=True):
        assert_allclose(known[(int(r), int(c))], p, rtol=0, atol=1e-6)
    # and the texture: dot colour at the CSV points, paper half a pitch away
    surf = calibration_sheet(sheet=sheet)
    th = np.array([math.atan2(p[0], p[2]) for p in known.values()])
    y = np.array([p[1] for p in known.values()])
    on = surf.texture(th, y)
    off = surf.texture(th + 0.5 * sheet.pitch / sheet.radius, y + 0.5 * sheet.pitch)
    assert np.all(on.max(axis=1) > 0.7) and np.allclose(off, 0.10)


def test_writing_the_pdf_leaves_the_users_matplotlib_alone(tmp_path):
    import matplotlib

    before = matplotlib.get_backend()
    matplotlib.use("svg")
    try:
        CalibrationSheet().write_pdf(tmp_path / "sheet.pdf")
        assert matplotlib.get_backend() == "svg"
    finally:
        matplotlib.use(before)
    assert (tmp_path / "sheet.pdf").read_bytes().startswith(b"%PDF")
