import matplotlib

matplotlib.use("Agg")

import matplotlib.pyplot as plt
import numpy as np
import pytest
import xarray as xr

from stereotriax import plot


def _strains():
    th, y = np.meshgrid(np.linspace(-0.6, 0.6, 8), np.linspace(10, 140, 12))
    eps = 1e-3 * np.sin(np.pi * y / 150)
    return xr.Dataset(
        {
            "eps_a": (
                ("time", "element"),
                np.stack([0 * eps.ravel(), eps.ravel()]),
                {"long_name": "axial strain", "units": "1"},
            )
        },
        coords={"Y0": ("element", y.ravel()), "theta0": ("element", th.ravel())},
    )


def test_strain_map_draws_a_filled_contour(tmp_path):
    ax = plot.strain_map(_strains(), radius=37.5)
    assert ax.get_xlabel() == "arc length from the face centre (mm)"
    assert ax.collections, "nothing was drawn"
    ax.figure.savefig(tmp_path / "map.png")
    assert (tmp_path / "map.png").stat().st_size > 1000
    plt.close("all")


def test_strain_map_unknown_variable():
    with pytest.raises(KeyError, match="eps_q"):
        plot.strain_map(_strains(), "eps_q")


def test_degradation_curve_drops_non_positive_strain():
    ax = plot.degradation_curve(
        [0.0, 1e-5, 1e-4], [np.nan, 100.0, 80.0], truth=([1e-5, 1e-4], [100, 80])
    )
    x, _ = ax.lines[0].get_data()
    assert list(x) == pytest.approx([1e-3, 1e-2])
    plt.close("all")


def test_strain_map_unrolls_across_the_pi_seam():
    ds = _strains()
    ds = ds.assign_coords(theta0=np.pi + ds.theta0)  # a face centred on theta = pi
    ds = ds.assign_coords(theta0=(ds.theta0 + np.pi) % (2 * np.pi) - np.pi)
    ax = plot.strain_map(ds)
    x, _ = ax.lines[0].get_data()
    assert np.ptp(x) < 70  # 1.2 rad wide, not split into two halves 360 degrees apart
    plt.close("all")


def test_strain_map_shares_levels_when_limits_are_given():
    ax = plot.strain_map(_strains(), vmin=0.0, vmax=0.2)
    levels = ax.collections[0].levels
    assert levels[0] == pytest.approx(0.0) and levels[-1] == pytest.approx(0.2)
    plt.close("all")


def _lattice_strains(n_rows=12, n_cols=8, col0=0, wrap=None, noise=0.0, rng=None):
    """Element strains on a regular (row, col) lattice; cols may wrap like global labels."""
    r, c = np.meshgrid(np.arange(n_rows), np.arange(n_cols), indexing="ij")
    th = np.pi + 0.1 * (c.ravel() - n_cols / 2)  # a front face, across the +/- pi seam
    th = (th + np.pi) % (2 * np.pi) - np.pi
    col = c.ravel() + col0
    if wrap is not None:
        col = col % wrap
    eps = 3e-3 + (noise * rng.standard_normal(r.size) if noise else np.zeros(r.size))
    return xr.Dataset(
        {
            "eps_a": (
                ("time", "face", "element"),
                np.stack([0 * eps, eps])[:, None, :],
                {"long_name": "axial strain", "units": "1"},
            )
        },
        coords={
            "time": [0.0, 5400.0],
            "face": ["front"],
            "Y0": (("face", "element"), 10.0 + 10.0 * r.ravel()[None]),
            "theta0": (("face", "element"), th[None]),
            "row": ("element", r.ravel()),
            "col": ("element", col),
        },
    )


def test_strain_map_title_names_face_and_time_and_arc_is_centred():
    ax = plot.strain_map(_lattice_strains(), face="front", radius=37.5)
    assert ax.get_title() == "axial strain\nfront face, t = 90 min"
    x, _ = ax.lines[0].get_data()
    assert abs(np.mean(x)) < 1e-9 * 37.5 + 0.2  # arc length measured from the face centre
    assert ax.get_xlabel() == "arc length from the face centre (mm)"
    ax2 = plot.strain_map(_lattice_strains(), face="front", title="custom")
    assert ax2.get_title() == "custom"
    plt.close("all")


def test_strain_map_centres_the_scale_on_the_mean_and_states_the_noise(rng):
    noise = 2e-4
    ds = _lattice_strains(noise=noise, rng=rng)
    ax = plot.strain_map(ds, face="front", centre="mean", noise=noise)
    levels = ax.collections[0].levels
    mean = 100 * float(ds["eps_a"].isel(time=-1).mean())
    assert (levels[0] + levels[-1]) / 2 == pytest.approx(mean, abs=1e-9)
    # the half-range is at least four noise sd: noise alone stays in the pale middle
    assert levels[-1] - mean >= 4 * 100 * noise - 1e-12
    texts = " ".join(t.get_text() for t in ax.texts)
    assert "noise +/-0.02 %" in texts and f"face mean {mean:.3g} %" in texts
    with pytest.raises(ValueError, match="centre must be"):
        plot.strain_map(ds, centre="median")
    plt.close("all")


def test_strain_map_fills_between_neighbours_only_even_across_a_label_wrap():
    for ds in (_lattice_strains(), _lattice_strains(col0=44, wrap=48)):
        th = ds["theta0"].values.ravel() % (2 * np.pi) - np.pi  # angle from the centre (pi)
        lattice = np.stack([ds["row"].values, ds["col"].values], axis=-1)
        tri = plot._triangulation(37.5 * th, ds["Y0"].values.ravel(), lattice)
        assert tri.mask is not None and not tri.mask.any()  # a full lattice: no notch
        assert len(tri.triangles) == 2 * 11 * 7  # two triangles per cell of 12 x 8 elements
    # a gap two columns wide (a filter-paper strip) stays empty: no kept triangle over it
    ds = _lattice_strains()
    cols = ds["col"].values
    keep = (cols != 3) & (cols != 4)
    th = ds["theta0"].values.ravel()[keep] % (2 * np.pi) - np.pi
    lattice = np.stack([ds["row"].values[keep], ds["col"].values[keep]], axis=-1)
    tri = plot._triangulation(37.5 * th, ds["Y0"].values.ravel()[keep], lattice)
    gap_x = 37.5 * 0.1 * (3.5 - 4)  # the strip's centre line
    assert (tri.get_trifinder()(np.full(5, gap_x), np.linspace(20, 110, 5)) == -1).all()
    # a staggered grid: every cell between neighbours is filled, its edge zigzags by half
    # a column at most (no notch a whole triangle deep)
    r, c = np.meshgrid(np.arange(10), np.arange(6), indexing="ij")
    x = 5.0 * (c + 0.5 * (r % 2))
    lattice = np.stack([r.ravel(), c.ravel()], axis=-1)
    tri = plot._triangulation(x.ravel(), 10.0 * r.ravel(), lattice)
    assert not tri.mask.any() and len(tri.triangles) == 2 * 9 * 5
    inside = tri.get_trifinder()(np.full(9, 2.6), 10.0 * np.arange(9) + 5.0)
    assert (inside >= 0).all()  # just inside the zigzag edge, between every pair of rows
