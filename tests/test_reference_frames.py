"""The stage start as the mean of several photos at rest (``reference_frames``).

The points are the synthetic truth of a uniform axial compression with measurement
error added (:func:`stereotriax.synthetic.experiments.measured_points`); the truth
scores the strain increments of the stiffness.
"""

import itertools

import numpy as np
import pytest
import xarray as xr
from numpy.testing import assert_allclose

from stereotriax import synthetic, triaxial
from stereotriax._analysis import regression_strains
from stereotriax.rig import Measurement
from stereotriax.strain import StrainMesh
from stereotriax.synthetic.experiments import measured_points

N_REST = 8
LEVELS = np.geomspace(1e-5, 3e-4, 16)
EPS = np.concatenate([np.zeros(N_REST), LEVELS])
TIMES = np.arange(EPS.size, dtype=float)
E_MPA = 100.0


@pytest.fixture(scope="module")
def truth():
    specimen = synthetic.Specimen()
    deformation = synthetic.HomogeneousStrain(eps_a=synthetic.TimeSeries(TIMES, EPS))
    return specimen, synthetic.ground_truth(specimen, deformation, TIMES, ["front"])


def _measurement(specimen, points):
    mesh = StrainMesh.from_grid(points, layout=specimen.grid)
    strains = mesh.strains(points, axis="cell")
    return Measurement(points=points, strains=strains, axial=regression_strains(points))


LOG = xr.Dataset({"deviator_stress": ("time", 1000.0 * E_MPA * EPS)}, coords={"time": TIMES})


def test_mean_of_rest_frames_shrinks_the_reference_error(truth):
    # every increment carries its own frame's error and the reference's: sigma^2 (1 + 1/N)
    # against 2 sigma^2 from one photo, a ratio of sqrt((1 + 1/8) / 2) = 0.75 for N = 8
    specimen, gt = truth
    err = {1: [], N_REST: []}
    for seed in range(12):
        pts = measured_points(
            gt, rng=np.random.default_rng(seed), sigma=(0.002, 0.002, 0.004), drift=0.0
        )
        m = _measurement(specimen, pts)
        for n in err:
            st = m.analyse(test_log=LOG, height=150.0, reference_frames=n).stiffness
            e = st["eps_a"].sel(source="local_whole").values
            err[n].append(e[N_REST:] - LEVELS)
            if n == N_REST:  # the zero is the mean of the rest frames: they average to 0
                assert_allclose(e[:N_REST].mean(), 0.0, rtol=0, atol=1e-12)
                assert_allclose(st["q"].values[:N_REST], 0.0, rtol=0, atol=1e-12)
                assert st.attrs.get("H0") == 150.0
    rms = {n: float(np.sqrt(np.mean(np.square(v)))) for n, v in err.items()}
    ratio = rms[N_REST] / rms[1]
    assert 0.62 < ratio < 0.86, (ratio, rms)
    # no bias from it: the mean error stays within the noise of the mean
    for v in err.values():
        assert abs(np.mean(v)) < 3 * np.std(v) / np.sqrt(np.size(v))
    # and E_sec at 3e-4 agrees with the truth within the strain noise (over the seeds
    # 0-11: 0.4-2.2 %, benchmarks/tolerances.py reference_frames; this is seed 11's)
    sec = m.analyse(test_log=LOG, height=150.0, reference_frames=N_REST).stiffness
    assert_allclose(sec["E_sec"].sel(source="local_whole").values[-1], E_MPA, rtol=0.05)


def test_secant_modulus_start_frames_is_the_mean_over_the_window():
    q = np.array([1.0, 3.0, 2.0, 12.0, 22.0])
    e = np.array([1e-5, -1e-5, 3e-5, 1e-4, 2e-4])
    sec = triaxial.secant_modulus(q, e, start=0, start_frames=3)
    assert_allclose(sec["q"].values, q - 2.0, rtol=0, atol=1e-12)
    assert_allclose(sec["eps_a"].values, e - 1e-5, rtol=0, atol=1e-18)
    assert_allclose(sec["E_sec"].values[3:], [10.0 / 9e-5 / 1000, 20.0 / 1.9e-4 / 1000])
    assert sec.attrs["start_frames"] == 3
    one = triaxial.secant_modulus(q, e, start=1)
    assert_allclose(one["q"].values, q - 3.0, rtol=0, atol=1e-12)


@pytest.mark.parametrize("bad", [0, -2, 2.5, True, "4"])
def test_bad_reference_frames_name_the_argument(truth, bad):
    specimen, gt = truth
    m = _measurement(specimen, gt)
    with pytest.raises(ValueError, match="reference_frames must be an integer >= 1"):
        m.analyse(height=150.0, reference_frames=bad)
    with pytest.raises(ValueError, match="start_frames must be an integer >= 1"):
        triaxial.secant_modulus(np.zeros(3), np.zeros(3), start_frames=bad)


def test_reference_frames_past_the_series_say_how_many_fit(truth):
    specimen, gt = truth
    m = _measurement(specimen, gt)
    n = TIMES.size
    with pytest.raises(ValueError, match=rf"run past the last of the {n} frames; give at most 2"):
        m.analyse(height=150.0, reference=n - 2, reference_frames=3)


def _project(tmp_path, test_table: str):
    """A minimal run configuration (cameras file, two tiny photos per camera)."""
    from stereotriax import io
    from stereotriax.synthetic.rig import paper_rig

    rig = paper_rig(scale=0.1, faces=("front",))
    io.save_cameras(tmp_path / "cameras.json", rig.cameras)
    start = np.datetime64("2026-03-01T10:00:00")
    for cam, k in itertools.product(rig.cameras, range(2)):
        path = tmp_path / "photos" / cam / f"{k}.jpg"
        path.parent.mkdir(parents=True, exist_ok=True)
        io.write_jpeg(path, np.full((8, 8), 90 + k, np.uint8), time=start + np.timedelta64(k, "m"))
    cams = "".join(
        f'\n[[faces.cameras]]\nname = "{c}"\nimages = "photos/{c}"\n' for c in rig.cameras
    )
    cfg = tmp_path / "run.toml"
    cfg.write_text(
        f'[output]\npath = "results.nc"\n\n[test]\n{test_table}\n\n[[faces]]\nname = "front"\n'
        f'calibration = "cameras.json"\n{cams}'
    )
    return cfg


def test_configuration_reads_reference_frames(tmp_path):
    from stereotriax.config import load_config
    from stereotriax.errors import ConfigurationError

    assert load_config(_project(tmp_path / "a", "reference_frames = 4")).reference_frames == 4
    assert load_config(_project(tmp_path / "b", "chunk = 4")).reference_frames == 1
    with pytest.raises(
        ConfigurationError, match=r"\[test\]\.reference_frames = 0 .*an integer >= 1"
    ):
        load_config(_project(tmp_path / "c", "reference_frames = 0"))
