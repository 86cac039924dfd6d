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
    assert ax.get_xlabel() == "arc length (mm)"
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
