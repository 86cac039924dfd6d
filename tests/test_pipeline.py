"""The pipeline end to end on rendered synthetic images: rig, io, config, CLI, demo."""

import numpy as np
import pytest
import xarray as xr
from numpy.testing import assert_allclose

from stereotriax import io
from stereotriax.errors import ConfigurationError
from stereotriax.rig import Face, Measurement, Test, match_views
from stereotriax.targets import TargetGrid
from stereotriax.tracking import HybridTracker

synthetic = pytest.importorskip("stereotriax.synthetic")
render = pytest.importorskip("stereotriax.synthetic.render")
rigmod = pytest.importorskip("stereotriax.synthetic.rig")

SCALE = 0.25


@pytest.fixture(scope="module")
def lab(tmp_path_factory):
    """A short rendered series: front face through the cell, homogeneous compression.

    A machinery test: measured with the rig's true cameras and cell, on photos without
    sensor noise, so every number below is deterministic (no seed to vary): what the
    chain from photos to points adds to a perfect calibration. tests/test_runflow.py and
    tests/test_demo.py measure noisy photos with cameras calibrated from sheet photos.
    """
    out = tmp_path_factory.mktemp("lab")
    specimen = synthetic.Specimen()
    rig = rigmod.paper_rig(scale=SCALE, faces=("front",))
    eps = np.array([0.0, 0.0, 0.0, 2e-3, 4e-3, 6e-3, 8e-3])
    times = 60.0 * np.arange(eps.size)
    ea = synthetic.TimeSeries(times, eps)
    er = synthetic.TimeSeries(times, -0.5 * eps)
    deformation = synthetic.HomogeneousStrain(eps_a=ea, eps_r=er)
    series = render.render_series(
        rig, specimen, deformation, times, rng=np.random.default_rng(1), out_dir=out
    )
    cams = list(rig.cameras)
    face = Face(name="front", cameras={c: rig.cameras[c] for c in cams}, cell=rig.cell)
    grid = TargetGrid(layout=specimen.grid, row_colour="red", column_colour="green")
    images = {c: series.paths[c] for c in cams}
    return {
        "rig": rig,
        "face": face,
        "grid": grid,
        "images": images,
        "times": times,
        "eps": eps,
        "truth": series.truth,
        "out": out,
        "specimen": specimen,
    }


def _test(lab, chunk=3, split="cameras"):
    tracker = HybridTracker(progress=False)
    return Test([lab["face"]], grid=lab["grid"], tracker=tracker, chunk=chunk, split=split)


@pytest.fixture(scope="module")
def serial(lab):
    return _test(lab).measure(lab["images"], times=lab["times"], stationary=slice(0, 3))


def test_measure_recovers_strain(lab, serial):
    pts = serial.points
    assert pts.sizes["face"] == 1 and pts.sizes["target"] > 150
    assert pts["x"].attrs["units"] == "mm"
    eps = serial.axial["eps_a"].sel(domain="whole").isel(face=0).values
    assert_allclose(eps, lab["eps"], rtol=0, atol=2e-5)  # 0.002 % strain (6.8e-6 measured)
    # the element strains agree with the homogeneous field (0.16 % measured)
    e_a = serial.strains["eps_a"].isel(time=-1).median().item()
    assert_allclose(e_a, lab["eps"][-1], rtol=0.005)
    assert serial.precision is not None
    rel = serial.precision.sel(reference="relative", window=1)
    # noise-free photos at rest are one photo: the points do not move (0 measured)
    assert float(rel["mean_sd_z"].max()) < 1e-6  # mm


def test_points_match_ground_truth_labels(lab, serial):
    truth = lab["truth"]
    vis = truth["visible"].sel(face="front").values
    key = {
        (r, c): i
        for i, (r, c) in enumerate(
            zip(
                truth["face_row"].sel(face="front").values,
                truth["face_col"].sel(face="front").values,
                strict=True,
            )
        )
        if vis[i]
    }
    pts = serial.points.isel(face=0, time=0)
    idx = [key[(r, c)] for r, c in zip(pts.row.values, pts.col.values, strict=True)]
    for a in "xyz":
        err = pts[a].values - truth[a].isel(time=0, face=0).values[idx]
        assert np.nanmax(np.abs(err)) < 0.1, a  # mm: every label is the right target


def _tracks(rows, cols, rng, n_time=3, status=None):
    """A hand-made tracking result over (time, target) with labels (row, col)."""
    n = len(rows)
    st = np.zeros((n_time, n), np.int8) if status is None else np.asarray(status, np.int8)
    return xr.Dataset(
        {
            "u": (("time", "target"), rng.uniform(0, 100, (n_time, n))),
            "v": (("time", "target"), rng.uniform(0, 100, (n_time, n))),
            "status": (("time", "target"), st),
        },
        coords={"time": np.arange(n_time), "row": ("target", rows), "col": ("target", cols)},
    )


def test_match_views_requires_two_cameras(rng):
    from stereotriax.vocabulary import STATUS

    a = _tracks(np.array([0, 0, 1, 2, 5]), np.array([0, 1, 0, 2, 5]), rng)
    b = _tracks(np.array([2, 9, 0, 1]), np.array([2, 9, 1, 0]), rng)  # other order
    labels, uv = match_views([a, b])
    # the labels seen by both, worked out by hand: (0, 1), (1, 0), (2, 2)
    assert list(labels) == [(0, 1), (1, 0), (2, 2)]
    assert uv.shape == (2, 3, 3, 2)
    assert_allclose(uv[0, :, :, 0], a["u"].values[:, [1, 2, 3]], rtol=0, atol=0)
    assert_allclose(uv[1, :, :, 1], b["v"].values[:, [2, 3, 0]], rtol=0, atol=0)
    # targets seen by one camera only are no match; a lost track is NaN, not a number
    labels, _ = match_views([a, _tracks(np.array([7, 8]), np.array([7, 8]), rng)])
    assert len(labels) == 0
    lost = np.zeros((3, 4), np.int8)
    lost[1, 0] = STATUS["tracking"].lost
    labels, uv = match_views([a, _tracks(b.row.values, b.col.values, rng, status=lost)])
    assert np.isnan(uv[1, 1, labels.get_loc((2, 2))]).all()
    assert np.isfinite(uv[1, [0, 2], labels.get_loc((2, 2))]).all()


def test_results_file_round_trip(serial, tmp_path):
    path = serial.to_netcdf(tmp_path / "results.nc")
    back = Measurement.open(path)
    xr.testing.assert_identical(back.points, serial.points)
    xr.testing.assert_identical(back.strains, serial.strains)
    assert set(back.tracks) == set(serial.tracks)


def test_resumed_run_equals_uninterrupted(lab, serial, tmp_path):
    import shutil

    from stereotriax.errors import ImageReadError

    # a copy of one camera's images with frame 5 missing: the run dies there
    cam = list(lab["images"])[1]
    copy = tmp_path / cam
    copy.mkdir()
    paths = [shutil.copy(p, copy / p.name) for p in lab["images"][cam]]
    images = {**lab["images"], cam: [type(lab["images"][cam][0])(p) for p in paths]}
    hidden = images[cam][5].rename(tmp_path / "frame5.jpg")
    ckpt = tmp_path / "ckpt"
    test = _test(lab)
    with pytest.raises(ImageReadError):
        test.measure(images, times=lab["times"], stationary=slice(0, 3), checkpoint=ckpt)
    done = sorted(p.name for p in ckpt.glob("*.nc"))
    assert any(cam in n for n in done)  # finished chunks were kept
    hidden.rename(images[cam][5])
    resumed = test.measure(images, times=lab["times"], stationary=slice(0, 3), checkpoint=ckpt)
    xr.testing.assert_identical(resumed.points, serial.points)
    xr.testing.assert_identical(resumed.strains, serial.strains)


def test_checkpoint_of_another_run_is_refused(lab, tmp_path):
    ckpt = tmp_path / "ckpt"
    _test(lab, chunk=3).measure(lab["images"], times=lab["times"], checkpoint=ckpt)
    with pytest.raises(ValueError, match="another run"):
        _test(lab, chunk=4).measure(lab["images"], times=lab["times"], checkpoint=ckpt)


@pytest.fixture(scope="module")
def split_serial(lab):
    return _test(lab, split="time").measure(lab["images"], times=lab["times"])


def test_time_split_agrees_with_continuous_tracking(serial, split_serial):
    # chunks start from a coarse pass but correlate against the same frame-0 templates
    for a in "xyz":
        assert_allclose(split_serial.points[a], serial.points[a], rtol=0, atol=2e-3)  # mm


def test_distributed_equals_serial(lab, serial, split_serial):
    distributed = pytest.importorskip("distributed")
    with (
        distributed.LocalCluster(
            n_workers=2, threads_per_worker=1, processes=True, dashboard_address=None
        ) as cluster,
        distributed.Client(cluster) as client,
    ):
        by_camera = _test(lab).measure(
            lab["images"], times=lab["times"], stationary=slice(0, 3), executor=client
        )
        by_time = _test(lab, split="time").measure(
            lab["images"], times=lab["times"], executor=client
        )
    xr.testing.assert_identical(by_camera.points, serial.points)
    xr.testing.assert_identical(by_time.points, split_serial.points)


def test_time_split_resumes_from_its_chunks(lab, split_serial, tmp_path):
    import pickle
    from concurrent.futures import ThreadPoolExecutor

    from stereotriax.rig import Checkpoint

    ckpt = tmp_path / "ckpt"
    # the first five photos, then all seven: the partial chunk [3, 5) goes on from its
    # saved session to [3, 6), and [6, 7) is new, as if the series had been whole
    five = {c: ps[:5] for c, ps in lab["images"].items()}
    _test(lab, split="time").measure(five, times=lab["times"][:5], checkpoint=ckpt)
    # ... extended by jobs on an executor, as a process pool or a dask cluster runs them
    for chunks in (
        Checkpoint(ckpt).open(_test(lab, split="time"), five, lab["times"][:5], None).values()
    ):
        job = chunks.detached()
        assert pickle.loads(pickle.dumps(job)).manifests == chunks.manifests  # travels
    with ThreadPoolExecutor(max_workers=2) as pool:
        first = _test(lab, split="time").measure(
            lab["images"], times=lab["times"], checkpoint=ckpt, executor=pool
        )
    assert len(list(ckpt.glob("*.chunk*.nc"))) == 2 * 3  # two cameras, three chunks
    victim = sorted(ckpt.glob("*.chunk00001.nc"))[0]
    victim.unlink()  # as if the run had died before this chunk was written
    again = _test(lab, split="time").measure(lab["images"], times=lab["times"], checkpoint=ckpt)
    xr.testing.assert_identical(again.points, first.points)
    xr.testing.assert_identical(first.points, split_serial.points)


def _write_config(lab, tmp_path, **changes):
    io.save_cameras(tmp_path / "cameras.json", lab["face"].cameras)
    cams = "\n".join(
        f'[[faces.cameras]]\nname = "{c}"\nimages = "{lab["out"] / c}"\n'
        for c in lab["face"].cameras
    )
    r_out, r_in = lab["rig"].cell.outer_radius, lab["rig"].cell.inner_radius
    text = f"""
[output]
path = "out/results.nc"

[grid]
layout = "{lab["specimen"].grid}"
row_colour = "red"
column_colour = "green"

[tracker]
method = "icgn"

[test]
stationary = [0, 3]
chunk = {changes.get("chunk", 3)}

[[faces]]
name = "front"
calibration = "cameras.json"
cell = {{ outer_radius = {r_out}, inner_radius = {r_in} }}

{cams}
"""
    cfg = tmp_path / "run.toml"
    cfg.write_text(text)
    return cfg


def test_cli_run_config(lab, serial, tmp_path):
    from stereotriax.cli import main

    cfg = _write_config(lab, tmp_path)
    assert main(["run", str(cfg), "--quiet"]) == 0
    m = Measurement.open(tmp_path / "out" / "results.nc")
    assert_allclose(m.points["y"].values, serial.points["y"].values, atol=1e-9)


def test_config_errors_name_the_key(lab, tmp_path):
    from stereotriax.config import load_config

    cfg = _write_config(lab, tmp_path)
    cfg.write_text(cfg.read_text().replace('method = "icgn"', 'method = "magic"'))
    with pytest.raises(ConfigurationError, match=r"\[tracker\].*method"):
        load_config(cfg)
    cfg.write_text("[output]\npath='x.nc'\n[[faces]]\nname='front'\n")
    with pytest.raises(ConfigurationError, match=r"faces\[0\] needs 'calibration'"):
        load_config(cfg)
    cfg.write_text("[outptu]\n")
    with pytest.raises(ConfigurationError, match="unknown section"):
        load_config(cfg)


def test_face_needs_two_cameras(lab):
    cams = dict(list(lab["face"].cameras.items())[:1])
    with pytest.raises(ValueError, match="at least two"):
        Face(name="front", cameras=cams)
