"""assess.adjacent_average: the paper's Fig. 7(f), four adjacent targets averaged."""

import numpy as np
import pytest
import xarray as xr
from numpy.testing import assert_allclose

from stereotriax import assess


def _grid(n_rows, n_cols, values):
    rows, cols = np.divmod(np.arange(n_rows * n_cols), n_cols)
    return xr.Dataset(
        {k: (("time", "target"), v) for k, v in values.items()},
        coords={
            "time": np.arange(next(iter(values.values())).shape[0]),
            "target": 100 + np.arange(n_rows * n_cols),
            "row": ("target", rows - 3),
            "col": ("target", cols - 5),
        },
    )


def test_linear_field_block_mean_is_the_value_at_the_block_centre():
    rows, cols = np.divmod(np.arange(6 * 8), 8)
    field = 0.01 * (rows - 3) + 0.002 * (cols - 5)  # mm, linear in the labels
    disp = _grid(6, 8, {"dz": np.tile(field, (2, 1)), "dx": np.zeros((2, 48))})
    out = assess.adjacent_average(disp)
    assert out.sizes["block"] == 3 * 4  # disjoint 2 x 2 blocks of a 6 x 8 grid
    centre = 0.01 * (out["row"] + 0.5) + 0.002 * (out["col"] + 0.5)
    assert_allclose(out["dz"].isel(time=0), centre, rtol=0, atol=1e-15)
    assert out["row"].values.min() == -3 and out["col"].values.min() == -5
    assert out["dz"].attrs["cell_methods"].startswith("target: mean over 2 x 2")
    every = assess.adjacent_average(disp, stride=1)
    assert every.sizes["block"] == 5 * 7


def test_averaging_four_independent_targets_halves_the_scatter(rng):
    sigma, n_t = 0.002, 400
    noise = {a: rng.normal(0, sigma, (n_t, 20 * 20)) for a in ("dx", "dy", "dz")}
    disp = _grid(20, 20, noise)
    single = float(disp["dz"].std("time", ddof=1).mean())
    blocks = assess.adjacent_average(disp)
    averaged = float(blocks["dz"].std("time", ddof=1).mean())
    assert_allclose(single, sigma, rtol=0.02)
    assert_allclose(averaged / single, 0.5, rtol=0.03)  # 1/sqrt(4)
    # relative to one target outside the blocks its noise stays in every block:
    # var = sigma^2 / 4 + sigma^2 against 2 sigma^2 for one target
    rel = assess.relative_to(disp, 100).assign_coords(row=disp["row"], col=disp["col"])
    rel = rel.where(rel["target"] != 100)
    single_rel = float(rel["dz"].std("time", ddof=1).mean())
    avg_rel = float(assess.adjacent_average(rel)["dz"].std("time", ddof=1).mean())
    assert_allclose(avg_rel / single_rel, np.sqrt(1.25 / 2), rtol=0.04)


def test_blocks_with_a_missing_or_nan_target():
    values = np.ones((1, 16))
    values[0, 5] = np.nan  # (row 1, col 1) in a 4 x 4 grid
    disp = _grid(4, 4, {"dz": values}).isel(target=[k for k in range(16) if k != 15])
    out = assess.adjacent_average(disp)
    # blocks at rows 0/2, cols 0/2 (relative): the last one lost its corner target
    assert out.sizes["block"] == 3
    assert np.isnan(out["dz"].values[0, 0]) and np.all(out["dz"].values[0, 1:] == 1)


def test_bad_input_names_the_fix():
    disp = _grid(3, 3, {"dz": np.zeros((2, 9))})
    with pytest.raises(ValueError, match="'row' coordinate"):
        assess.adjacent_average(disp.drop_vars("row"))
    with pytest.raises(ValueError, match="size must be a positive integer"):
        assess.adjacent_average(disp, size=0)
    with pytest.raises(ValueError, match="no complete 4 x 4 block"):
        assess.adjacent_average(disp, size=4)
