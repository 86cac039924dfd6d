"""Specimen geometry, grid labels, hiding bands and the membrane texture.

Ground truth is recomputed here from the geometry (atan2 of x, z; brute-force
distances on the unrolled membrane), never taken from the code under test.
"""

import math

import numpy as np
import pytest
from numpy.testing import assert_allclose, assert_array_equal

from stereotriax.synthetic import FACE_THETA, FACES, Specimen
from stereotriax.vocabulary import TARGET_KINDS


def _wrap(a):
    return (np.asarray(a) + np.pi) % (2 * np.pi) - np.pi


def _theta(ds):
    return np.arctan2(ds["x"].values, ds["z"].values)


# --- grid counts and spacing ----------------------------------------------------------


def test_square_grid_counts_and_spacing():
    sp = Specimen(grid="square", vertical_pitch=7.5, n_columns=48, margin=5.0)
    t = sp.targets()
    # rows: clear margin of 5 mm plus the dot radius at each end, 7.5 mm apart
    n_rows = math.floor((150 - 2 * 5 - 2.5) / 7.5) + 1
    assert n_rows == 19
    assert t.sizes["target"] == n_rows * 48
    heights = np.unique(t["y"].values)
    assert heights.size == n_rows
    assert_allclose(np.diff(heights), 7.5, rtol=0, atol=1e-12)
    assert_allclose(heights.mean(), 75.0, rtol=0, atol=1e-12)  # centred
    assert_allclose(np.hypot(t["x"], t["z"]), 37.5, rtol=0, atol=1e-12)
    # neighbouring dots of a row are 2 pi R / 48 apart in arc, 2 R sin(pi/48) in chord
    row = t.where(t["row"] == 0, drop=True).sortby("col")
    th = np.unwrap(_theta(row))
    assert_allclose(np.diff(th) * 37.5, 2 * np.pi * 37.5 / 48, rtol=0, atol=1e-12)
    xyz = np.stack([row["x"], row["y"], row["z"]], -1)
    chord = np.linalg.norm(np.diff(xyz, axis=0), axis=-1)
    assert_allclose(chord, 2 * 37.5 * np.sin(np.pi / 48), rtol=0, atol=1e-12)
    # square: every row has the same angles
    for r in (-3, 1, 5):
        other = t.where(t["row"] == r, drop=True).sortby("col")
        assert_allclose(_wrap(_theta(other) - _theta(row)), 0, rtol=0, atol=1e-12)


def test_staggered_grid_offsets_and_nearest_neighbours():
    sp = Specimen(grid="staggered", vertical_pitch=6.0, n_columns=40)
    t = sp.targets()
    assert t.sizes["target"] == sp.n_rows * 40
    dtheta = 2 * np.pi / 40
    ref = t.where(t["row"] == 0, drop=True).sortby("col")
    for r, shift in ((1, 0.5), (-1, 0.5), (2, 0.0), (-3, 0.5)):
        other = t.where(t["row"] == r, drop=True).sortby("col")
        assert_allclose(_wrap(_theta(other) - _theta(ref)), shift * dtheta, rtol=0, atol=1e-12)
    # the nearest neighbour of a dot in the next row is sqrt((s/2)^2 + p^2) away
    a = np.stack([ref["x"], ref["y"], ref["z"]], -1)
    nxt = t.where(t["row"] == 1, drop=True)
    b = np.stack([nxt["x"], nxt["y"], nxt["z"]], -1)
    d = np.linalg.norm(a[:, None] - b[None], axis=-1).min(axis=1)
    chord_half = 2 * sp.radius * np.sin(dtheta / 4)
    assert_allclose(d, np.hypot(chord_half, 6.0), rtol=0, atol=1e-12)


def test_from_pitch_rounds_to_a_closed_ring():
    sp = Specimen.from_pitch(circumferential_pitch=5.0)
    assert sp.n_columns == round(2 * np.pi * 37.5 / 5.0) == 47
    assert_allclose(sp.circumferential_pitch * sp.n_columns, 2 * np.pi * 37.5, rtol=1e-15)


# --- reference row, columns and labels --------------------------------------------------


@pytest.mark.parametrize("grid", ["square", "staggered"])
def test_reference_row_columns_and_origins(grid):
    sp = Specimen(grid=grid)
    t = sp.targets()
    kind = t["kind"].values
    origin = kind == TARGET_KINDS.origin
    assert origin.sum() == 4
    # one red ring: every target of row 0 is a row reference or an origin
    in_row = t["row"].values == 0
    assert_array_equal(in_row, (kind == TARGET_KINDS.row_reference) | origin)
    # origins sit at the face centres, on the reference row
    th = _theta(t)[origin]
    assert_allclose(
        np.sort(_wrap(th)), np.sort(_wrap(list(FACE_THETA.values()))), rtol=0, atol=1e-12
    )
    # green columns: 4 columns x n_rows
    assert ((kind == TARGET_KINDS.column_reference) | origin).sum() == 4 * sp.n_rows
    # colours
    assert_allclose(t["colour"].values[origin], [sp.column_colour] * 4, rtol=0, atol=1e-15)
    red = kind == TARGET_KINDS.row_reference
    assert_allclose(t["colour"].values[red], np.tile(sp.row_colour, (red.sum(), 1)), atol=0)
    # global col 0 is the Front reference column
    assert_allclose(_wrap(_theta(t)[(t["col"] == 0) & (t["row"] == 0)]), -np.pi, atol=1e-12)


@pytest.mark.parametrize("face", FACES)
def test_face_labels_count_from_the_face_origin_and_run_rightward(face):
    sp = Specimen(grid="square", n_columns=48)
    t = sp.targets()
    lab = sp.labels_for_face(face)
    theta_face = FACE_THETA[face]
    rel = _wrap(_theta(t) - theta_face)
    # independent: column offset from the face centre in column pitches
    assert_array_equal(lab["face_col"].values, np.round(rel / (2 * np.pi / 48)).astype(int))
    assert_array_equal(lab["face_row"].values, t["row"].values)
    o = np.flatnonzero((lab["face_col"].values == 0) & (lab["face_row"].values == 0))
    assert o.size == 1 and t["kind"].values[o[0]] == TARGET_KINDS.origin
    # visible: within +-50 degrees
    assert_array_equal(lab["visible"].values, np.abs(rel) <= np.radians(50))
    # face_col increases to the right of a camera looking at the face from outside,
    # with y up: camera at the face direction, forward = -radial, right = forward x up
    forward = -np.array([np.sin(theta_face), 0.0, np.cos(theta_face)])
    right = np.cross(forward, [0.0, 1.0, 0.0])
    pos = np.stack([t["x"], t["y"], t["z"]], -1)
    sel = lab["visible"].values & (t["row"].values == 0)
    proj = pos[sel] @ right
    order = np.argsort(lab["face_col"].values[sel])
    assert np.all(np.diff(proj[order]) > 0)


def test_front_face_right_is_minus_x():
    # the convention stated in the module docstring
    sp = Specimen()
    t = sp.targets()
    lab = sp.labels_for_face("front")
    k = np.flatnonzero((lab["face_col"].values == 2) & (t["row"].values == 0))[0]
    assert t["x"].values[k] < 0 and t["z"].values[k] < 0


# --- hiding bands ----------------------------------------------------------------------


def test_strips_hide_exactly_the_dots_they_touch():
    angles = (0.3, 1.1, -2.0)
    width = 0.1
    sp = Specimen(grid="staggered", strip_angles=angles, strip_width=width, n_columns=40)
    t = sp.targets()
    th = _theta(t)
    arc = np.min([np.abs(_wrap(th - a)) for a in angles], axis=0) * sp.radius
    expect = arc < 0.5 * width * sp.radius + 0.5 * sp.dot_diameter
    assert expect.sum() > 0
    assert_array_equal(t["hidden"].values, expect)
    # the labelling hides them from every face
    for f in FACES:
        assert not (sp.labels_for_face(f)["visible"].values & expect).any()
    # strips under the membrane hide nothing
    under = Specimen(
        grid="staggered",
        strip_angles=angles,
        strip_width=width,
        n_columns=40,
        strips_hide_dots=False,
    )
    assert not under.targets()["hidden"].values.any()


def test_drainage_tube_hides_its_band_within_its_span():
    sp = Specimen(tube_angle=0.7, tube_width=6.0, tube_span=(40.0, 150.0))
    t = sp.targets()
    arc = np.abs(_wrap(_theta(t) - 0.7)) * sp.radius
    y = t["y"].values
    r = 0.5 * sp.dot_diameter
    expect = (arc < 3.0 + r) & (y > 40.0 - r)
    assert expect.sum() > 0
    assert_array_equal(t["hidden"].values, expect)


def test_paper_specimen_has_eight_strips_and_a_tube():
    sp = Specimen.paper()
    assert len(sp.strip_angles) == 8 and sp.tube_angle is not None
    assert sp.grid == "staggered"
    for f in FACES:  # every face still sees its own origin
        lab = sp.labels_for_face(f)
        o = (lab["face_row"] == 0) & (lab["face_col"] == 0)
        assert bool(lab["visible"].values[o.values].all())


# --- texture -----------------------------------------------------------------------------


def _brute_nearest(sp, theta, Y):
    t = sp.targets()
    th = _theta(t)
    ds = sp.radius * _wrap(theta[:, None] - th[None])
    dy = Y[:, None] - t["y"].values[None]
    d = np.hypot(ds, dy)
    return d.min(axis=1), d.argmin(axis=1)


@pytest.mark.parametrize("grid", ["square", "staggered"])
def test_nearest_dot_matches_brute_force(grid, rng):
    sp = Specimen(grid=grid, vertical_pitch=4.0, n_columns=30)
    theta = rng.uniform(-np.pi, np.pi, 2000)
    Y = rng.uniform(-5, 155, 2000)
    d, k = sp.nearest_dot(theta, Y)
    d_ref, k_ref = _brute_nearest(sp, theta, Y)
    assert_allclose(d, d_ref, rtol=0, atol=1e-9)
    assert_array_equal(k, k_ref)


def test_texture_colours_at_dot_centres_and_between():
    sp = Specimen(grid="square", contrast=0.5, strip_angles=(0.0,), strip_width=0.05)
    t = sp.targets()
    th = _theta(t)
    rgb = sp.texture(th, t["y"].values)
    base = np.array(sp.membrane_colour)
    hidden = t["hidden"].values
    assert hidden.sum() == sp.n_rows
    assert_allclose(rgb[~hidden], t["colour"].values[~hidden], rtol=0, atol=1e-15)
    assert_allclose(rgb[hidden], np.tile(sp.strip_colour, (hidden.sum(), 1)), atol=1e-15)
    # contrast 0.5: plain dots halfway between membrane and the dot colour
    plain = (t["kind"].values == TARGET_KINDS.plain) & ~hidden
    assert_allclose(
        rgb[plain],
        np.broadcast_to(0.5 * (base + np.array(sp.dot_colour)), rgb[plain].shape),
        rtol=0,
        atol=1e-15,
    )
    # midway between two columns of one row (away from strips): membrane
    mid = th + 0.5 * 2 * np.pi / sp.n_columns
    away = np.abs(_wrap(mid)) > 0.2
    assert_allclose(
        sp.texture(mid[away], t["y"].values[away]),
        base[None].repeat(away.sum(), 0),
        rtol=0,
        atol=1e-15,
    )


def test_antialiased_coverage_integrates_to_the_dot_area():
    sp = Specimen(dot_diameter=2.5)
    t = sp.targets()
    k = 100
    th0, y0 = float(t["theta0"][k]), float(t["Y0"][k])
    h = 0.25  # pixel footprint, mm: 10 pixels across the dot
    s = np.arange(-2.0, 2.0, h) + h / 2 + 0.0371  # off-centre sampling grid
    S, Yg = np.meshgrid(s, s)
    cov, _ = sp.dot_coverage(th0 + S / sp.radius, y0 + Yg, h)
    area = cov.sum() * h * h
    # box-filtered coverage of a disc: area error second order in h / diameter
    assert_allclose(area, np.pi * 1.25**2, rtol=5e-3)
    hard, _ = sp.dot_coverage(th0 + S / sp.radius, y0 + Yg, 0.0)
    assert set(np.unique(hard)) <= {0.0, 1.0}
    assert ((cov > 0) & (cov < 1)).any()  # the anti-aliased edge is soft


# --- validation ------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"grid": "hexagonal"}, "grid must be one of"),
        ({"dot_diameter": 8.0}, "dot_diameter"),
        ({"membrane_colour": (255, 0, 0)}, "divide 8-bit"),
        ({"radius": -1.0}, "radius"),
        ({"reference_row": 99}, "reference_row"),
        ({"contrast": 0.0}, "contrast"),
    ],
)
def test_invalid_specimens_are_refused(kwargs, match):
    with pytest.raises(ValueError, match=match):
        Specimen(**kwargs)


def test_face_without_reference_column_is_an_error():
    sp = Specimen(reference_columns=(np.pi,))
    sp.labels_for_face("front")
    with pytest.raises(ValueError, match="no reference column"):
        sp.labels_for_face("rear")


def test_coverage_matches_supersampled_pixel_fraction():
    sp = Specimen(dot_diameter=2.5)
    t = sp.targets()
    k = 300
    th0, y0 = float(t["theta0"][k]), float(t["Y0"][k])
    fp = 0.1  # pixel side on the membrane, mm
    # pixel centres on the horizontal line through the dot centre, across its edge
    s_c = 1.25 + np.linspace(-0.06, 0.06, 13)
    cov, _ = sp.dot_coverage(th0 + s_c / sp.radius, y0, fp)
    # independent: fraction of 400 x 400 sub-samples of the square pixel inside the disc
    sub = (np.arange(400) + 0.5) / 400 * fp - fp / 2
    SS, YY = np.meshgrid(sub, sub)
    frac = [np.mean(np.hypot(c + SS, YY) < 1.25) for c in s_c]
    # the outline's curvature over a 0.1 mm pixel moves the fraction by < 0.2 %
    assert_allclose(cov, frac, rtol=0, atol=4e-3)


def test_specimen_is_a_value_object():
    import dataclasses

    a = Specimen()
    a.targets()  # fills the private cache
    b = Specimen()
    assert a == b and hash(a) == hash(b)
    c = dataclasses.replace(a, grid="staggered")
    assert c.grid == "staggered" and c != a
    # the replaced specimen has its own cache: row -9 is odd, so shifted half a pitch
    shift = _wrap(c.targets()["theta0"].values[1] - a.targets()["theta0"].values[1])
    assert_allclose(shift, np.pi / 48, rtol=0, atol=1e-12)
    # targets() hands out copies: editing one does not change the specimen
    t = a.targets()
    t["x"].values[:] = 0
    assert np.abs(a.targets()["x"].values).max() > 30
    p = a.surface_point(np.array([0.0, np.pi / 2]), 10.0)
    assert_allclose(p, [[0, 10, 37.5], [37.5, 10, 0]], rtol=0, atol=1e-12)
