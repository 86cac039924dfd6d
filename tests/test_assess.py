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
    assert float(raw_rel.sd_x.sel(target=0)) == 0.0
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
