import numpy as np
import pytest
import xarray as xr
from numpy.testing import assert_allclose

from stereotriax import assess


def _stationary(rng, *, n_time=400, n_target=30, sigma=0.002, drift=0.01, faces=None):
    base = rng.uniform(-30, 30, size=(n_target, 3))
    t = np.arange(n_time)
    common = drift * (t / n_time)[:, None] * np.array([0.0, 1.0, 0.0])  # creep along y
    noise = rng.normal(0, sigma, size=(n_time, n_target, 3))
    xyz = base[None] + common[:, None, :] + noise
    ds = xr.Dataset(
        {a: (("time", "target"), xyz[..., i]) for i, a in enumerate("xyz")},
        coords={"time": t * 10.0, "target": np.arange(n_target)},
    )
    if faces:
        ds = xr.concat([ds] * len(faces), "face").assign_coords(face=list(faces))
    return ds


def test_relative_precision_removes_common_drift(rng):
    sigma, drift = 0.002, 0.01
    pts = _stationary(rng, sigma=sigma, drift=drift)
    prec = assess.precision(pts, reference_target=0, windows=(1, 5))
    raw_rel = prec.sel(reference="relative", window=1)
    others = raw_rel.sd_x.sel(target=slice(1, None))
    # difference of two independent noisy targets: sigma * sqrt(2)
    assert_allclose(others.mean(), sigma * np.sqrt(2), rtol=0.05)
    # the reference's own relative displacement is zero by construction: not a scatter
    assert np.isnan(float(raw_rel.sd_x.sel(target=0)))
    # absolute y includes the linear creep: sd of a ramp of height drift is drift/sqrt(12)
    expected_abs_y = np.hypot(sigma, drift / np.sqrt(12))
    assert_allclose(prec.sel(reference="absolute", window=1).mean_sd_y, expected_abs_y, rtol=0.05)
    # relative y is free of it
    assert_allclose(raw_rel.sd_y.sel(target=slice(1, None)).mean(), sigma * np.sqrt(2), rtol=0.05)
    # a 5-point moving average of white noise divides its sd by sqrt(5)
    smooth = prec.sel(reference="relative", window=5).sd_x.sel(target=slice(1, None)).mean()
    assert_allclose(smooth, sigma * np.sqrt(2) / np.sqrt(5), rtol=0.08)
    assert prec.sd_x.attrs["units"] == "mm"


def test_precision_per_face_picks_a_central_reference(rng):
    pts = _stationary(rng, n_time=50, faces=("front", "rear"))
    prec = assess.precision(pts)
    assert set(prec.dims) >= {"face", "target", "reference", "window"}
    assert "front:" in prec.attrs["reference_target"]
    assert list(prec.reference.values) == ["absolute", "relative", "drift"]
    # each face's reference is blank in that face only
    refs = dict(item.split(":") for item in prec.attrs["reference_target"].split(","))
    raw = prec.sel(reference="relative", window=1)
    for face, t in refs.items():
        assert np.isnan(float(raw.sd_x.sel(face=face, target=int(t))))
        assert int(raw.sd_x.sel(face=face).notnull().sum()) == pts.sizes["target"] - 1


def test_mean_leaves_the_reference_target_out(rng):
    """The reference's zero relative scatter biased the mean low by 1/N."""
    n = 10
    pts = _stationary(rng, n_time=200, n_target=n)
    prec = assess.precision(pts, reference_target=3, windows=(1,))
    rel = prec.sel(reference="relative", window=1)
    others = rel.sd_z.drop_sel(target=3)
    assert_allclose(float(rel.mean_sd_z), float(others.mean()), rtol=1e-12, atol=0)
    assert np.isfinite(others).all()


def _grid_points(rng, *, n_time=400, sigma=0.002, ref_sigma=0.004, drift=None):
    """A 9 x 9 grid of stationary targets, row 0 / col 0 the (noisier) reference dots."""
    rows, cols = np.meshgrid(np.arange(-4, 5), np.arange(-4, 5), indexing="ij")
    rows, cols = rows.ravel(), cols.ravel()
    theta = np.pi + 0.13 * cols
    base = np.stack([37.5 * np.sin(theta), 75 + 7.5 * rows, 37.5 * np.cos(theta)], axis=1)
    sd = np.where((rows == 0) | (cols == 0), ref_sigma, sigma)[None, :, None]
    xyz = base[None] + rng.normal(0, 1, size=(n_time, rows.size, 3)) * sd
    if drift is not None:
        xyz = drift(xyz, base)
    ds = xr.Dataset(
        {a: (("time", "target"), xyz[..., i]) for i, a in enumerate("xyz")},
        coords={
            "time": np.arange(n_time) * 10.0,
            "target": np.arange(rows.size),
            "row": ("target", rows),
            "col": ("target", cols),
        },
    )
    return ds, rows, cols


def test_default_single_reference_is_a_plain_dot(rng):
    pts, rows, cols = _grid_points(rng)
    prec = assess.precision(pts, windows=(1,))
    ref = int(prec.attrs["reference_target"])
    assert rows[ref] != 0 and cols[ref] != 0
    # the centre target sits on the reference intersection: the old default
    centre = int(np.flatnonzero((rows == 0) & (cols == 0))[0])
    old = assess.precision(pts, reference_target=centre, windows=(1,))
    plain = (rows != 0) & (cols != 0)
    new_rel = prec.sel(reference="relative", window=1).sd_x.values[plain]
    old_rel = old.sel(reference="relative", window=1).sd_x.values[plain]
    # sqrt(2) sigma against sqrt(sigma^2 + ref_sigma^2) = sqrt(5) sigma
    assert_allclose(np.nanmean(new_rel), 0.002 * np.sqrt(2), rtol=0.06)
    assert_allclose(np.nanmean(old_rel), 0.002 * np.sqrt(5), rtol=0.1)
    # a reference named by its grid label
    named = assess.precision(pts, reference_target=(0, 0), windows=(1,))
    assert named.attrs["reference_target"] == str(centre)
    with pytest.raises(KeyError, match="not among"):
        assess.precision(pts, reference_target=(40, 40), windows=(1,))


def _rigid_drift(xyz, base):
    """A creeping camera: slow rotation about the vertical and a translation."""
    t = np.linspace(0, 1, xyz.shape[0])
    ang = 5e-4 * t  # rad: up to 10 um across the face's 40 mm width
    c, s = np.cos(ang), np.sin(ang)
    x, z = xyz[..., 0], xyz[..., 2]
    rot = np.stack(
        [c[:, None] * x + s[:, None] * z, xyz[..., 1], -s[:, None] * x + c[:, None] * z]
    )
    return np.moveaxis(rot, 0, -1) + (0.03 * t)[:, None, None] * np.array([1.0, 1.0, -0.5])


def test_drift_reference_is_not_limited_by_one_target(rng):
    pts, rows, cols = _grid_points(rng, drift=_rigid_drift)
    prec = assess.precision(pts, windows=(1, 5))
    plain = (rows != 0) & (cols != 0)
    raw = prec.sel(window=1)
    for a in "xyz":
        drift = raw[f"sd_{a}"].sel(reference="drift").values[plain]
        rel = raw[f"sd_{a}"].sel(reference="relative").values[plain]
        absolute = raw[f"sd_{a}"].sel(reference="absolute").values[plain]
        assert_allclose(np.mean(drift), 0.002, rtol=0.06)  # each target's own noise
        assert np.nanmean(rel) > 1.3 * np.mean(drift)  # one target's noise (and rotation)
        assert np.mean(absolute) > 2 * np.mean(drift)  # the creep is in the absolute
    # along the axis of the rotation a single reference removes all the drift
    rel_y = raw["sd_y"].sel(reference="relative").values[plain]
    assert_allclose(np.nanmean(rel_y), 0.002 * np.sqrt(2), rtol=0.06)
    assert prec.attrs["better_reference"] == "drift"
    assert "rigid motion of 81 targets" in prec.attrs["drift_reference"]
    # a mean drift cannot follow the rotation: the targets off the axis of view keep it
    mean = assess.precision(pts, windows=(1,), drift="mean")
    assert float(mean.mean_sd_z.sel(reference="drift", window=1)) > 1.2 * float(
        raw.mean_sd_z.sel(reference="drift")
    )
    with pytest.raises(ValueError, match="drift"):
        assess.precision(pts, drift="affine")


def test_drift_reference_leaves_out_a_moving_region(rng):
    def push(xyz, base):  # the top rows move 0.1 mm along x, the rest stand still
        ramp = np.linspace(0, 0.1, xyz.shape[0])[:, None]
        out = xyz.copy()
        out[..., 0] += np.where(base[:, 1] > 95, 1.0, 0.0)[None, :] * ramp
        return out

    pts, rows, _ = _grid_points(rng, drift=push, ref_sigma=0.002)
    moving = rows >= 3
    free = assess.precision(pts, windows=(1,))
    masked = assess.precision(pts, windows=(1,), moving=moving)
    still = ~moving
    sd_free = free.sd_x.sel(reference="drift", window=1).values[still]
    sd_masked = masked.sd_x.sel(reference="drift", window=1).values[still]
    assert_allclose(np.mean(sd_masked), 0.002, rtol=0.06)
    assert np.mean(sd_free) > 1.3 * np.mean(sd_masked)  # the push leaks into the drift
    assert "of 63 targets" in masked.attrs["drift_reference"]
    assert not moving[int(masked.attrs["reference_target"])]
    with pytest.raises(ValueError, match="moving"):
        assess.precision(pts, moving=moving[:5])


def test_precision_rejects_short_series(rng):
    pts = _stationary(rng, n_time=4)
    with pytest.raises(ValueError, match="more frames"):
        assess.precision(pts, windows=(1, 5))
    with pytest.raises(ValueError, match="lacks variables"):
        assess.precision(pts.drop_vars("z"))
    with pytest.raises(KeyError, match="not among"):
        assess.precision(pts, reference_target=999, windows=(1,))


def test_accuracy_table_recovers_gain_and_cross_talk(rng):
    n_target = 150
    given = np.diag([5.0, 5.0, 5.0])
    gain = np.array([1.008, 1.001, 0.989])  # measured/given along each axis
    cross = np.array([[0, -0.003, 0.002], [-0.001, 0, -0.003], [0.0, 0.001, 0]])  # [meas, given]
    start = rng.uniform(-30, 30, size=(n_target, 3))
    frames = [start]
    for m in range(3):
        true = np.diag(gain)[:, m] * 5.0 + cross[:, m] * 5.0
        frames.append(start + true + rng.normal(0, 0.002, size=(n_target, 3)))
    xyz = np.stack(frames)
    pts = xr.Dataset(
        {a: (("time", "target"), xyz[..., i]) for i, a in enumerate("xyz")},
        coords={"target": np.arange(n_target)},
    )
    measured = assess.move_displacements(pts, [(0, 1), (0, 2), (0, 3)])
    table = assess.accuracy(measured, given)
    expected = 100 * (np.diag(gain) + cross)
    assert_allclose(table.mean_percent.transpose("measured_axis", "move"), expected, atol=0.01)
    assert_allclose(table.sd_percent, 100 * 0.002 / 5.0, rtol=0.25)
    assert int(table.n_targets[0]) == n_target


def test_accuracy_checks_shapes():
    ds = xr.Dataset({f"d{a}": (("move", "target"), np.zeros((2, 3))) for a in "xyz"})
    with pytest.raises(ValueError, match=r"\(n_move, 3\)"):
        assess.accuracy(ds, np.zeros(3))
    with pytest.raises(ValueError, match="length 3"):
        assess.accuracy(ds, np.eye(3))
    with pytest.raises(ValueError, match="non-zero"):
        assess.accuracy(ds, np.zeros((2, 3)))
