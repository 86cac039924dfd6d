"""Fault injection for long runs: the process killed mid-run, the disk filling up.

Finished work must be kept, no partial file may be left where a result is expected,
and the run resumed from its checkpoint folder must give the identical result.

The series is tiny (4 frames, 2 cameras, chunks of 2 frames: two checkpoint chunks
per camera; 10 frames re-encoded from those 4 for the series with bad photos and the
run killed at a random frame) so that the whole file stays around a minute.

Also here: a checkpoint folder of another run (other photos, arrays or settings) is
refused, naming what changed, and ``restart`` measures afresh; bad photos in the
middle of a series are flagged per frame and camera and the rest is measured.
"""

import errno
import importlib
import os
import re
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import xarray as xr
from numpy.testing import assert_allclose

from stereotriax import io
from stereotriax.errors import CheckpointError, ResultsReadError, SeriesError
from stereotriax.rig import Face, Measurement, Test
from stereotriax.targets import TargetGrid
from stereotriax.tracking import HybridTracker
from stereotriax.vocabulary import STATUS

synthetic = pytest.importorskip("stereotriax.synthetic")

# The killed run: the CLI's main. When it starts writing the second checkpoint chunk
# (the first chunk is then finished, files and all) it drops a marker and pauses, so
# that the kill, sent as soon as the marker exists, always lands mid-run.
RUNNER = """
import contextlib, sys, time
from pathlib import Path
from stereotriax import io
marker = sys.argv[1]
if marker != "-":
    real = io.atomic_path
    @contextlib.contextmanager
    def pausing(path):
        if "chunk00001" in Path(path).name:
            Path(marker).write_text("paused")
            time.sleep(60)
        with real(path) as tmp:
            yield tmp
    io.atomic_path = pausing
from stereotriax.cli import main
sys.exit(main(sys.argv[2:]))
"""


@pytest.fixture(scope="module")
def lab(tmp_path_factory):
    """A rendered series (front stereo pair, 1/4 scale, 4 frames) and two configs."""
    render = importlib.import_module("stereotriax.synthetic.render")
    rigmod = importlib.import_module("stereotriax.synthetic.rig")
    root = tmp_path_factory.mktemp("faults")
    rig = rigmod.paper_rig(scale=0.25, faces=("front",))
    specimen = synthetic.Specimen()
    times = 60.0 * np.arange(4)
    eps = np.array([0.0, 0.0, 1e-3, 2e-3])
    d = synthetic.HomogeneousStrain(
        eps_a=synthetic.TimeSeries(times, eps), eps_r=synthetic.TimeSeries(times, -0.5 * eps)
    )
    render.render_series(
        rig, specimen, d, times, rng=np.random.default_rng(3), out_dir=root / "photos"
    )
    io.save_cameras(root / "cameras.json", rig.cameras)
    cams = "".join(
        f'[[faces.cameras]]\nname = "{c}"\nimages = "photos/{c}"\n\n' for c in rig.cameras
    )
    body = f"""
[grid]
layout = "{specimen.grid}"
row_colour = "red"
column_colour = "green"

[test]
chunk = 2
uncertainty = false  # as the Test objects of these tests measure

[[faces]]
name = "front"
calibration = "cameras.json"
cell = {{ outer_radius = {rig.cell.outer_radius}, inner_radius = {rig.cell.inner_radius} }}

{cams}"""
    plain = root / "plain.toml"
    plain.write_text('[output]\npath = "plain/results.nc"\n' + body)
    resumable = root / "resumable.toml"
    resumable.write_text('[output]\npath = "out/results.nc"\ncheckpoint = "ckpt"\n' + body)
    from stereotriax.config import run_config

    reference = Measurement.open(run_config(plain, progress=False))  # uninterrupted
    photos = {c: io.list_images(root / "photos" / c) for c in rig.cameras}
    return {
        "root": root, "resumable": resumable, "reference": reference, "rig": rig,
        "photos": photos, "eps": eps, "grid": specimen.grid,
    }  # fmt: skip


def _fresh(lab, name):
    """A resumable config writing to its own output and checkpoint folders."""
    cfg = lab["root"] / f"{name}.toml"
    text = lab["resumable"].read_text()
    text = text.replace('"out/results.nc"', f'"{name}/results.nc"')
    cfg.write_text(text.replace('checkpoint = "ckpt"', f'checkpoint = "{name}/ckpt"'))
    return cfg, lab["root"] / name / "results.nc", lab["root"] / name / "ckpt"


def _assert_same(result: Measurement, reference: Measurement):
    xr.testing.assert_identical(result.points, reference.points)
    xr.testing.assert_identical(result.strains, reference.strains)
    xr.testing.assert_identical(result.axial, reference.axial)


def _partials(folder: Path):
    return sorted(p.name for p in folder.rglob("*.part"))


def test_killed_run_resumes_to_the_identical_result(lab, tmp_path):
    cfg, out, ckpt = _fresh(lab, "killed")
    log = tmp_path / "killed.log"
    marker = tmp_path / "paused"
    with open(log, "wb") as fh:
        proc = subprocess.Popen(
            [sys.executable, "-c", RUNNER, str(marker), "run", str(cfg), "--quiet"],
            cwd=lab["root"], stdout=fh, stderr=subprocess.STDOUT,
        )  # fmt: skip
        try:
            deadline = time.monotonic() + 120.0
            while not marker.exists():
                assert proc.poll() is None, log.read_text()  # died by itself
                assert time.monotonic() < deadline, "no second chunk within 120 s"
                time.sleep(0.02)
            os.kill(proc.pid, signal.SIGKILL)
            proc.wait(timeout=30)
        finally:
            if proc.poll() is None:
                proc.kill()
                proc.wait()
    assert proc.returncode == -signal.SIGKILL
    done = sorted(p.name for p in ckpt.glob("*.chunk*.nc"))
    assert done == ["front_left.chunk00000.nc"] and not out.exists()  # killed mid-run
    kept = io.open_results(ckpt / done[0])  # the finished chunk is intact
    assert kept.sizes["time"] == 2
    stamp = (ckpt / done[0]).stat()
    # litter of a write killed half-way (a temporary file) must not disturb the resume
    (ckpt / ".front_left.chunk00001.nc.x1y2.part").write_bytes(b"\x89HDF\r\n")
    again = subprocess.run(
        [sys.executable, "-c", RUNNER, "-", "-v", "run", str(cfg), "--quiet"],
        cwd=lab["root"], capture_output=True, text=True, timeout=300,
    )  # fmt: skip
    assert again.returncode == 0, again.stderr
    # it resumed, not restarted: the finished chunk was read, not written again
    after = (ckpt / done[0]).stat()
    assert (after.st_ino, after.st_mtime_ns) == (stamp.st_ino, stamp.st_mtime_ns)
    assert "loaded from checkpoint" in again.stderr
    assert len(list(ckpt.glob("*.chunk*.nc"))) == 4
    _assert_same(Measurement.open(out), lab["reference"])


def _fill_disk_on(monkeypatch, call: int):
    """Make the ``call``-th ``Dataset.to_netcdf`` write half a file, then fail ENOSPC."""
    real = xr.Dataset.to_netcdf
    calls = {"n": 0}

    def to_netcdf(self, path=None, *args, **kwargs):
        calls["n"] += 1
        out = real(self, path, *args, **kwargs)
        if calls["n"] == call:
            size = Path(path).stat().st_size
            with open(path, "r+b") as fh:
                fh.truncate(size // 2)  # the disk filled up part-way
            raise OSError(errno.ENOSPC, "No space left on device", str(path))
        return out

    monkeypatch.setattr(xr.Dataset, "to_netcdf", to_netcdf)
    return calls


def test_disk_full_while_writing_the_results_keeps_the_old_file(lab, tmp_path, monkeypatch):
    ref = lab["reference"]
    path = ref.to_netcdf(tmp_path / "results.nc")
    before = path.read_bytes()
    calls = _fill_disk_on(monkeypatch, call=2)  # points written, then a group fails
    with pytest.raises(OSError) as info:
        ref.to_netcdf(path)
    assert info.value.errno == errno.ENOSPC and calls["n"] == 2
    monkeypatch.undo()
    assert path.read_bytes() == before  # the previous result is intact
    assert sorted(p.name for p in tmp_path.iterdir()) == ["results.nc"]  # no partial file
    _assert_same(Measurement.open(path), ref)


def test_disk_full_during_a_checkpoint_write_then_resume(lab, monkeypatch):
    from stereotriax.config import run_config

    cfg, out, ckpt = _fresh(lab, "diskfull")
    _fill_disk_on(monkeypatch, call=2)  # the second chunk of the first camera
    with pytest.raises(OSError, match="No space left on device"):
        run_config(cfg, progress=False)
    monkeypatch.undo()
    done = sorted(p.name for p in ckpt.glob("*.chunk*.nc"))
    assert len(done) == 1 and io.open_results(ckpt / done[0]).sizes["time"] == 2
    assert _partials(lab["root"] / "diskfull") == [] and not out.exists()
    _assert_same(Measurement.open(run_config(cfg, progress=False)), lab["reference"])

    # the disk fills again, while the final result is rewritten: the old one survives
    before = out.read_bytes()
    _fill_disk_on(monkeypatch, call=1)  # every chunk is loaded: the first write is final
    with pytest.raises(OSError, match="No space left on device"):
        run_config(cfg, progress=False)
    monkeypatch.undo()
    assert out.read_bytes() == before
    assert _partials(lab["root"] / "diskfull") == []


def test_corrupt_checkpoint_chunk_is_named(lab):
    from stereotriax.config import run_config

    cfg, _, ckpt = _fresh(lab, "corrupt")
    run_config(cfg, progress=False)
    chunk = sorted(ckpt.glob("*.chunk*.nc"))[0]
    chunk.write_bytes(chunk.read_bytes()[:100])  # damaged on disk after the run
    with pytest.raises(ResultsReadError, match=rf"{chunk.name}.* corrupt .*delete it"):
        run_config(cfg, progress=False)


def test_disk_full_while_writing_zarr(tmp_path, monkeypatch):
    ds = xr.Dataset({"x": ("time", np.arange(5.0))}, coords={"time": np.arange(5.0)})
    path = io.write_results(ds, tmp_path / "r.zarr")
    real = xr.Dataset.to_zarr

    def to_zarr(self, store=None, *args, **kwargs):
        real(self, store, *args, **kwargs)
        (Path(store) / "x" / "0").unlink()  # a chunk never made it
        raise OSError(errno.ENOSPC, "No space left on device", str(store))

    monkeypatch.setattr(xr.Dataset, "to_zarr", to_zarr)
    with pytest.raises(OSError, match="No space left"):
        io.write_results(ds * 2, path)
    monkeypatch.undo()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["r.zarr"]
    xr.testing.assert_identical(io.open_results(path), ds)


# --- checkpoint identity --------------------------------------------------------------


def _test(lab, **changes):
    rig = lab["rig"]
    opts = {
        "grid": TargetGrid(layout=lab["grid"], row_colour="red", column_colour="green"),
        "tracker": HybridTracker(progress=False),
        "chunk": 2,
    }
    opts.update({k: v for k, v in changes.items() if k in ("grid", "tracker", "chunk", "split")})
    cameras = changes.get("cameras", dict(rig.cameras))
    face = Face(name="front", cameras=cameras, cell=changes.get("cell", rig.cell))
    return Test([face], **opts)


def _last_strain(m: Measurement) -> float:
    return float(m.axial["eps_a"].sel(domain="whole").isel(face=0, time=-1))


def test_stale_checkpoint_of_other_arrays_is_refused(lab, tmp_path):
    """The issue's scenario: series B shares A's first frames; the folder is A's."""
    photos = lab["photos"]
    grey = {c: [io.read_image(p) for p in ps] for c, ps in photos.items()}
    first = {c: io.read_image(ps[0], grey=False) for c, ps in photos.items()}
    a = {c: np.stack([g[0], g[1], g[2]]) for c, g in grey.items()}  # ends at 0.1 %
    b = {c: np.stack([g[0], g[1], g[3]]) for c, g in grey.items()}  # ends at 0.2 %
    ckpt = tmp_path / "ckpt"
    m_a = _test(lab).measure(a, first=first, checkpoint=ckpt)
    assert abs(_last_strain(m_a) - lab["eps"][2]) < 1e-4
    with pytest.raises(CheckpointError, match=r"frame\(s\) of camera 'front_left', first frame 2"):
        _test(lab).measure(b, first=first, checkpoint=ckpt)
    fresh = _test(lab).measure(b, first=first, checkpoint=ckpt, restart=True)
    assert abs(_last_strain(fresh) - lab["eps"][3]) < 1e-4  # B's strain, not A's
    xr.testing.assert_identical(fresh.points, _test(lab).measure(b, first=first).points)


def _padded(data: bytes, size: int) -> bytes:
    """A JPEG padded with NULs after its end marker (a valid photo) to ``size`` bytes."""
    assert len(data) <= size
    return data + b"\0" * (size - len(data))


def test_stale_checkpoint_of_a_replaced_photo_mid_chunk_is_refused(lab, tmp_path):
    folders, size, other = {}, {}, {}
    for c, ps in lab["photos"].items():
        folders[c] = tmp_path / c
        folders[c].mkdir()
        # series B's middle photo: frame 3's pixels with frame 1's EXIF time
        colour = io.read_image(ps[3], grey=False)
        other[c] = io.write_jpeg(tmp_path / f"{c}.jpg", colour, time=io.exif_time(ps[1]))
        # every photo padded to one size, so that the replacement has the same size
        size[c] = max(p.stat().st_size for p in [*ps[:3], other[c]])
        for i in range(3):  # series A: frames 0, 1, 2, one chunk of three
            (folders[c] / f"img{i}.jpg").write_bytes(_padded(ps[i].read_bytes(), size[c]))
    images = {c: io.list_images(f) for c, f in folders.items()}
    ckpt = tmp_path / "ckpt"
    m_a = _test(lab, chunk=3).measure(images, checkpoint=ckpt)
    # the user replaces the middle photo of the chunk by another (series B) of the same
    # name and size, keeping the old modification time as `cp -p` or `rsync -a` do
    victim = images["front_right"][1]
    stamp = victim.stat()
    victim.write_bytes(_padded(other["front_right"].read_bytes(), size["front_right"]))
    os.utime(victim, ns=(stamp.st_atime_ns, stamp.st_mtime_ns))
    assert (victim.stat().st_size, victim.stat().st_mtime_ns) == (stamp.st_size, stamp.st_mtime_ns)
    with pytest.raises(
        CheckpointError,
        match=r"1 frame\(s\) of camera 'front_right', first frame 1 \(img1\.jpg\).*restart=True",
    ):
        _test(lab, chunk=3).measure(images, checkpoint=ckpt)
    images["front_left"][1].write_bytes(
        _padded(other["front_left"].read_bytes(), size["front_left"])
    )
    fresh = _test(lab, chunk=3).measure(images, checkpoint=ckpt, restart=True)

    def strain(m, i):
        return float(m.axial["eps_a"].sel(domain="whole").isel(face=0, time=i))

    assert abs(strain(m_a, 1) - lab["eps"][1]) < 1e-4
    assert abs(strain(fresh, 1) - lab["eps"][3]) < 1e-4  # B's strain, not A's
    xr.testing.assert_identical(fresh.points, _test(lab, chunk=3).measure(images).points)
    # a matching resume loads every chunk and gives the identical result
    again = _test(lab, chunk=3).measure(images, checkpoint=ckpt)
    xr.testing.assert_identical(again.points, fresh.points)


def test_each_changed_setting_is_named(lab, tmp_path, monkeypatch):
    import dataclasses

    import stereotriax._checkpoint as ckmod

    photos = {c: ps[:2] for c, ps in lab["photos"].items()}
    ckpt = tmp_path / "ckpt"
    _test(lab).measure(photos, checkpoint=ckpt)
    rig = lab["rig"]
    cams = dict(rig.cameras)
    cams["front_left"] = dataclasses.replace(cams["front_left"], fx=cams["front_left"].fx + 1)
    changes = {
        "the chunk setting": ({"chunk": 3}, {}),
        "the split setting": ({"split": "time"}, {}),
        "the tracker settings": ({"tracker": HybridTracker(progress=False, search=5)}, {}),
        "the grid settings": (
            {"grid": TargetGrid(layout=lab["grid"], row_colour="red", column_colour="blue")},
            {},
        ),
        "the frame times": ({}, {"times": [0.0, 5.0]}),
        "`first` of camera 'front_left'": (
            {},
            {"first": {"front_left": io.read_image(photos["front_left"][0], grey=False)}},
        ),
        "the calibration of camera 'front_left'": ({"cameras": cams}, {}),
        "the cell of face 'front'": (
            {"cell": dataclasses.replace(rig.cell, n_water=1.34)},
            {},
        ),
        "the number of frames": ({}, {"images": {c: ps[:1] for c, ps in photos.items()}}),
    }
    for name, (test_opts, call) in changes.items():
        images = call.pop("images", photos)
        with pytest.raises(CheckpointError, match=re.escape(name)):
            _test(lab, **test_opts).measure(images, checkpoint=ckpt, **call)
    real = ckmod.code_versions()
    assert set(real) >= {"stereotriax", "opencv", "numpy", "scipy", "numba", "llvmlite"}
    for lib in ("stereotriax", "opencv", "numba", "kernels"):
        monkeypatch.setattr(ckmod, "code_versions", lambda lib=lib: {**real, lib: "9.9"})
        with pytest.raises(CheckpointError, match=rf"the {lib} version \(.+ -> '9\.9'\)"):
            _test(lab).measure(photos, checkpoint=ckpt)
    monkeypatch.undo()
    _test(lab).measure(photos, checkpoint=ckpt)  # nothing changed: resumes


def test_cli_restart_clears_a_stale_checkpoint(lab, capsys):
    from stereotriax.cli import main

    cfg, out, ckpt = _fresh(lab, "restart")
    assert main(["run", str(cfg), "--quiet"]) == 0
    cfg.write_text(cfg.read_text().replace("chunk = 2", "chunk = 3"))
    capsys.readouterr()
    assert main(["run", str(cfg), "--quiet"]) == 2
    err = capsys.readouterr().err
    assert "the chunk setting (2 -> 3)" in err and "--restart" in err
    assert main(["run", str(cfg), "--quiet", "--restart"]) == 0
    assert sorted(p.name for p in ckpt.glob("front_left.chunk*.nc")) == [
        "front_left.chunk00000.nc",
        "front_left.chunk00001.nc",
    ]  # chunks of 3 frames now
    _assert_same(Measurement.open(out), lab["reference"])


# --- checkpoints are data; a growing series ------------------------------------------


class _WritesAFile:
    """What a forged checkpoint could hold: unpickling this writes a file."""

    def __init__(self, path):
        self.path = Path(path)

    def __reduce__(self):
        return (Path.write_text, (self.path, "code from a checkpoint ran"))


def _times(lab):
    """The frame times of the reference run (seconds from the first photo's EXIF)."""
    return lab["reference"].tracks["front_left"]["time"].values


@pytest.fixture(scope="module")
def two(lab, tmp_path_factory):
    """The first two photos of each camera and their checkpoint (one chunk, [0, 2))."""
    import shutil

    root = tmp_path_factory.mktemp("two")
    for c, ps in lab["photos"].items():
        (root / c).mkdir()
        for i in range(2):
            shutil.copy2(ps[i], root / c / f"img{i}.jpg")
    images = {c: io.list_images(root / c) for c in lab["photos"]}
    _test(lab).measure(images, times=_times(lab)[:2], checkpoint=root / "ckpt")
    return root


def _copy_two(lab, two, dest: Path, upto: int = 4):
    """A copy of ``two`` (photos and checkpoint), each camera's photos appended to ``upto``."""
    import shutil

    shutil.copytree(two, dest)
    for c, ps in lab["photos"].items():
        for i in range(2, upto):
            shutil.copy2(ps[i], dest / c / f"img{i}.jpg")
    return {c: io.list_images(dest / c) for c in lab["photos"]}, dest / "ckpt"


def _count_steps(monkeypatch):
    import stereotriax.tracking as tracking

    real, calls = tracking._Run.step, []

    def step(self, img, t):
        calls.append(t)
        return real(self, img, t)

    monkeypatch.setattr(tracking._Run, "step", step)
    return calls


def test_a_grown_series_tracks_only_the_new_frames(lab, two, tmp_path, monkeypatch):
    import stereotriax._checkpoint as ckmod
    import stereotriax._session_state as statemod
    from stereotriax.rig import Checkpoint

    images, ckpt = _copy_two(lab, two, tmp_path / "grown")
    kept = {p.name: (p.stat().st_ino, p.stat().st_mtime_ns) for p in ckpt.glob("*chunk00000*")}
    steps = _count_steps(monkeypatch)
    real_digest, hashed = ckmod._file_digest, []
    monkeypatch.setattr(
        ckmod, "_file_digest", lambda p: hashed.append(Path(p).name) or real_digest(p)
    )  # fmt: skip
    real_read, read = statemod.read_session, []
    monkeypatch.setattr(
        statemod, "read_session", lambda *a, **k: read.append(1) or real_read(*a, **k)
    )  # fmt: skip
    # the calls a watcher makes as photos arrive, its Checkpoint kept between them
    ck = Checkpoint(ckpt)
    for n in (3, 4):
        m = _test(lab).measure(
            {c: ps[:n] for c, ps in images.items()}, times=_times(lab)[:n], checkpoint=ck
        )
    # frame 2, then frame 3, of each camera: nothing else was tracked
    assert sorted(steps) == [2, 2, 3, 3]
    # every photo's content hashed once; the saved sessions read from disk only once
    assert sorted(n for n in hashed if n.endswith(".jpg")) == [
        f"img{i}.jpg" for i in range(4) for _ in range(2)
    ]
    assert len(read) == 2  # chunk 0's state for [2, 3); [3, 4) went on in memory
    after = {p.name: (p.stat().st_ino, p.stat().st_mtime_ns) for p in ckpt.glob("*chunk00000*")}
    assert after == kept  # the full chunk was read, not written again
    for cam, tr in lab["reference"].tracks.items():  # as if the series had been whole
        xr.testing.assert_identical(m.tracks[cam], tr)
    xr.testing.assert_equal(m.points, lab["reference"].points)
    # a plain path: every photo checked again, the same result
    steps.clear()
    again = _test(lab).measure(images, times=_times(lab), checkpoint=ckpt)
    assert steps == []
    xr.testing.assert_identical(again.points, m.points)
    # an earlier photo changed (the Checkpoint object sees it: the file changed) is refused
    ps = lab["photos"]["front_left"]
    io.write_jpeg(images["front_left"][1], io.read_image(ps[3], grey=False),
                  time=io.exif_time(ps[1]))  # fmt: skip
    with pytest.raises(
        CheckpointError, match=r"1 frame\(s\) of camera 'front_left', first frame 1 \(img1\.jpg\)"
    ):
        _test(lab).measure(images, times=_times(lab), checkpoint=ck)
    # fewer frames than measured: refused too
    with pytest.raises(CheckpointError, match="the number of frames"):
        _test(lab).measure(
            {c: ps[:3] for c, ps in images.items()}, times=_times(lab)[:3], checkpoint=ckpt
        )


def test_run_again_after_photos_arrived_extends_the_results(lab, tmp_path, monkeypatch):
    import shutil

    from stereotriax.cli import main

    for c, ps in lab["photos"].items():
        (tmp_path / "photos" / c).mkdir(parents=True)
        for i in range(3):  # the test is still running: three photos so far
            shutil.copy2(ps[i], tmp_path / "photos" / c / f"img{i}.jpg")
    cfg = tmp_path / "run.toml"
    text = lab["resumable"].read_text().replace('"cameras.json"', f'"{lab["root"]}/cameras.json"')
    cfg.write_text(text.replace('checkpoint = "ckpt"\n', 'checkpoint = "ckpt"\nreport = false\n'))
    assert main(["run", str(cfg), "--quiet"]) == 0
    results = tmp_path / "out" / "results.nc"
    assert Measurement.open(results).points.sizes["time"] == 3
    for c, ps in lab["photos"].items():  # the next photo of each camera arrives
        shutil.copy2(ps[3], tmp_path / "photos" / c / "img3.jpg")
    steps = _count_steps(monkeypatch)
    assert main(["run", str(cfg), "--quiet"]) == 0
    assert sorted(steps) == [3, 3]  # only the new photos were tracked
    _assert_same(Measurement.open(results), lab["reference"])  # as if run once at the end


def test_a_frame_that_became_readable_is_tracked_again(lab, two, tmp_path, monkeypatch, caplog):
    images, ckpt = _copy_two(lab, two, tmp_path / "readable")
    victim = images["front_left"][3]
    whole = victim.read_bytes()
    victim.write_bytes(whole[: len(whole) // 2])  # still being copied: a truncated JPEG
    m = _test(lab).measure(images, times=_times(lab), checkpoint=ckpt)
    assert _flags(m, "front_left")[3] == "unreadable" and _flags(m, "front_right")[3] == "ok"
    victim.write_bytes(whole)  # the copy finished
    steps = _count_steps(monkeypatch)
    with caplog.at_level("WARNING", logger="stereotriax.rig"):
        m = _test(lab).measure(images, times=_times(lab), checkpoint=ckpt)
    assert "frame 3 (img3.jpg) was unreadable and has changed since" in caplog.text
    assert sorted(steps) == [2, 3]  # chunk [2, 4) of that camera tracked again, nothing else
    for cam, tr in lab["reference"].tracks.items():  # equal to a fresh run
        xr.testing.assert_identical(m.tracks[cam], tr)


def test_a_malicious_checkpoint_is_refused_without_running_it(lab, two, tmp_path):
    import hashlib
    import json
    import pickle

    marker = tmp_path / "pwned"
    payload = pickle.dumps(_WritesAFile(marker))
    pickle.loads(payload)  # the payload is live: unpickling it writes the file
    assert marker.exists()
    marker.unlink()

    def case(name):
        images, ckpt = _copy_two(lab, two, tmp_path / name)
        return images, ckpt

    def refused(images, ckpt, match, error=CheckpointError):
        with pytest.raises(error, match=match):
            _test(lab).measure(images, times=_times(lab), checkpoint=ckpt)
        assert not marker.exists()  # nothing from the folder ran

    # the pickle where the old code read it, with a checkpoint.json of the old layout
    images, ckpt = case("old")
    (ckpt / "front_left.chunk00000.session.pkl").write_bytes(payload)
    (ckpt / "front_left.chunk00000.state.npz").unlink()
    key = {"version": "0.1.0", "n_frames": 4}
    digest = hashlib.sha256(json.dumps(key, sort_keys=True).encode()).hexdigest()
    (ckpt / "checkpoint.json").write_text(json.dumps({"digest": digest, "key": key}))
    refused(images, ckpt, r"pickled tracking sessions \(front_left\.chunk00000\.session\.pkl")
    (ckpt / "front_left.chunk00000.session.pkl").unlink()
    refused(images, ckpt, "made by an older stereotriax")

    # the pickle inside the tracking state the run goes on from, its manifest forged
    images, ckpt = case("npz")
    state = ckpt / "front_left.chunk00000.state.npz"
    with np.load(state, allow_pickle=False) as npz:
        arrays = dict(npz)
    arrays["pos"] = np.array([_WritesAFile(marker)] * len(arrays["pos"]), dtype=object)
    with open(state, "wb") as fh:
        np.savez(fh, **arrays)  # an object array: pickled
    manifest = ckpt / "front_left.chunk00000.json"
    doc = json.loads(manifest.read_text())
    doc["files"]["state"] = hashlib.sha256(state.read_bytes()).hexdigest()
    manifest.write_text(json.dumps(doc))
    refused(images, ckpt, r"array 'pos' holds Python objects \(a pickle\)")

    # a forged checkpoint.json: the key edited, the digest not
    images, ckpt = case("json")
    doc = json.loads((ckpt / "checkpoint.json").read_text())
    doc["key"]["chunk"] = 3
    (ckpt / "checkpoint.json").write_text(json.dumps(doc))
    refused(images, ckpt, "digest does not match its key")
    # ... and with the digest recomputed: the changed setting is named
    doc["digest"] = hashlib.sha256(json.dumps(doc["key"], sort_keys=True).encode()).hexdigest()
    (ckpt / "checkpoint.json").write_text(json.dumps(doc))
    refused(images, ckpt, r"the chunk setting \(3 -> 2\)")

    # forged manifests: frames that do not fit, a value of the wrong type, a file changed
    images, ckpt = case("manifest")
    manifest = ckpt / "front_right.chunk00000.json"
    good = json.loads(manifest.read_text())
    for change, match in [
        ({"frames": [0, 99]}, r"frames \[0, 99\] do not fit the chunk"),
        ({"chunk": "0"}, "'chunk' has the wrong type"),
        ({"extra": 1}, "damaged or not written by stereotriax"),
    ]:
        manifest.write_text(json.dumps({**good, **change}))
        refused(images, ckpt, match)
    manifest.write_text(json.dumps(good))
    (ckpt / "front_right.chunk00000.state.npz").write_bytes(b"PK\x03\x04 not the state")
    refused(images, ckpt, r"chunk00000\.state\.npz.* corrupt .*delete it", ResultsReadError)


def test_the_version_comes_from_the_metadata_or_the_source(monkeypatch):
    from importlib import metadata

    import stereotriax._checkpoint as ckmod
    from stereotriax._version import __version__

    here = ckmod.package_version()
    assert here.startswith(__version__) and "(source " in here  # tests run from the source tree
    ckmod.package_version.cache_clear()  # once per process: computed again below

    def missing(name):
        raise metadata.PackageNotFoundError(name)

    monkeypatch.setattr(metadata, "version", missing)  # a checkout that is not installed
    assert ckmod.package_version().startswith(f"{__version__}+source (source ")
    ckmod.package_version.cache_clear()
    monkeypatch.setattr(metadata, "version", lambda name: "0.0.1")  # installed, then moved on
    assert ckmod.package_version().startswith(f"{__version__}+source")
    ckmod.package_version.cache_clear()
    monkeypatch.undo()
    assert ckmod.package_version() == here


# --- bad photos in the middle of a series -----------------------------------------------

STATES = [0, 1, 1, 2, 2, 2, 3, 3, 3, 3]  # which rendered frame each of the 10 frames shows
START = np.datetime64("2026-03-01T10:00:00", "ms")


def _write_series(lab, folder: Path) -> dict:
    """Ten frames per camera from the four rendered ones, with EXIF time and camera."""
    out = {}
    for c, ps in lab["photos"].items():
        (folder / c).mkdir(parents=True)
        colour = [io.read_image(p, grey=False) for p in ps]
        out[c] = [
            io.write_jpeg(folder / c / f"{c}_{i:03d}.jpg", colour[k], time=_t(i), camera=c)
            for i, k in enumerate(STATES)
        ]
    return out


def _t(i):
    return START + np.timedelta64(10 * i, "s")


@pytest.fixture(scope="module")
def long_series(lab, tmp_path_factory):
    """The clean ten-frame series and its uninterrupted measurement."""
    folder = tmp_path_factory.mktemp("long")
    paths = _write_series(lab, folder / "clean")
    clean = _test(lab, chunk=3).measure(paths, times=10.0 * np.arange(len(STATES)))
    return {"folder": folder, "paths": paths, "clean": clean}


def _flags(m: Measurement, cam: str) -> list[str]:
    return [STATUS["frame"].meanings[f] for f in m.tracks[cam]["frame_status"].values]


def test_bad_photos_mid_series_are_flagged_and_the_rest_measured(lab, long_series, tmp_path):
    left, right = "front_left", "front_right"
    paths = _write_series(lab, tmp_path / "bad")
    grey = io.read_image(paths[left][0], grey=False)
    data = paths[left][3].read_bytes()
    paths[left][3].write_bytes(data[: len(data) // 2])  # truncated JPEG
    small = io.read_image(paths[right][4], grey=False)[:-8]
    io.write_jpeg(paths[right][4], small, time=_t(4), camera=right)  # another size
    io.write_jpeg(paths[left][5], io.read_image(paths[right][5], grey=False), time=_t(5),
                  camera=right)  # fmt: skip  # a photo from the other camera
    paths[right][6].write_text("not a photo")  # an unreadable file
    io.write_jpeg(paths[left][7], np.full_like(grey, 255), time=_t(7), camera=left)  # flash
    io.write_jpeg(paths[right][7], (io.read_image(paths[right][7], grey=False) * 0.05)
                  .astype(np.uint8), time=_t(7), camera=right)  # fmt: skip  # dark
    paths[right][8].unlink()  # missing from this camera only
    series = {c: io.ImageSeries.from_folder(tmp_path / "bad" / c, camera=c) for c in paths}
    with pytest.raises(ValueError, match="different numbers of frames"):
        _test(lab, chunk=3).measure(series)  # unaligned, frame 9 would meet frame 8
    aligned, times = io.align_series(series)
    assert aligned[right].paths[8] is None and len(aligned[right]) == len(STATES)
    seconds = (times - times[0]) / np.timedelta64(1, "s")
    assert_allclose(seconds, 10.0 * np.arange(len(STATES)), rtol=0, atol=1e-6)
    ckpt = tmp_path / "ckpt"
    m = _test(lab, chunk=3).measure(aligned, times=seconds, checkpoint=ckpt)
    ok = "ok"
    assert _flags(m, left) == [ok, ok, ok, "unreadable", ok, "wrong_camera", ok, "flash", ok, ok]
    assert _flags(m, right) == [ok, ok, ok, ok, "wrong_size", ok, "unreadable", "dark",
                                "missing", ok]  # fmt: skip
    for cam in (left, right):
        tr = m.tracks[cam]
        flagged = tr["frame_status"].values != 0
        assert np.isnan(tr["u"].values[flagged]).all()
        assert (tr["status"].values[flagged] == STATUS["tracking"].lost).all()
    # the rest of the series is measured, as in the clean run
    clean = long_series["clean"].points
    both = [0, 1, 2, 9]
    for a in "xyz":
        assert_allclose(m.points[a].values[both], clean[a].values[both], rtol=0, atol=5e-3)
    assert np.isnan(m.points["x"].values[3:9]).all()  # one view left: no 3D point
    assert (m.points["status"].values[3:9] == STATUS["triangulation"].too_few_views).all()
    eps = m.axial["eps_a"].sel(domain="whole").isel(face=0).values
    assert abs(eps[-1] - lab["eps"][3]) < 1e-4
    assert len(list(ckpt.glob("*.chunk*.nc"))) == 2 * 4  # every chunk was finished
    # split by time: the same flags, a chunk starting on a bad photo seeds from the next
    by_time = _test(lab, chunk=3, split="time").measure(aligned, times=seconds)
    for cam in (left, right):
        assert _flags(by_time, cam) == _flags(m, cam)
    assert_allclose(by_time.points["y"].values[both], clean["y"].values[both], rtol=0, atol=5e-3)


def test_duplicated_or_out_of_order_exif_times_stop_before_tracking(lab, long_series, tmp_path):
    import shutil

    for case in ("duplicated", "out of order"):
        folder = tmp_path / case.replace(" ", "_")
        shutil.copytree(long_series["folder"] / "clean", folder)
        victim = folder / "front_left" / "front_left_004.jpg"
        if case == "duplicated":
            shutil.copyfile(folder / "front_left" / "front_left_003.jpg", victim)
        else:
            img = io.read_image(victim, grey=False)
            io.write_jpeg(victim, img, time=_t(1) + np.timedelta64(500, "ms"), camera="x")
        images = {c: io.list_images(folder / c) for c in lab["photos"]}
        ckpt = folder / "ckpt"
        what = rf"camera 'front_left' are not increasing \({case}\)"
        order = r"front_left_003\.jpg .* then front_left_004\.jpg"
        with pytest.raises(SeriesError, match=rf"{what}.*{order}"):
            _test(lab, chunk=3).measure(images, checkpoint=ckpt)
        assert not list(ckpt.glob("*.chunk*"))  # refused before any tracking


def test_a_bad_first_photo_stops_before_tracking(lab, long_series, tmp_path):
    paths = _write_series(lab, tmp_path / "s")
    paths["front_right"][0].write_bytes(b"")
    with pytest.raises(SeriesError, match=r"camera 'front_right': frame 0, the reference"):
        _test(lab, chunk=3).measure(paths)


RANDOM_KILL = """
import sys, time
from pathlib import Path
import stereotriax.tracking as tracking
marker, at = sys.argv[1], int(sys.argv[2])
if at >= 0:
    real = tracking._Run.step
    count = {"n": 0}
    def step(self, img, t):
        count["n"] += 1
        if count["n"] == at:
            Path(marker).write_text(str(t))
            time.sleep(60)
        return real(self, img, t)
    tracking._Run.step = step
from stereotriax.cli import main
sys.exit(main(sys.argv[3:]))
"""


def test_killed_at_a_random_frame_resumes_to_the_identical_result(lab, long_series, tmp_path):
    from stereotriax.config import run_config

    folder = long_series["folder"] / "clean"
    text = lab["resumable"].read_text().replace('"photos/', f'"{folder}/')
    text = text.replace("chunk = 2", "chunk = 3").replace('"ckpt"', f'"{tmp_path / "ckpt"}"')
    text = text.replace('"out/results.nc"', f'"{tmp_path / "out.nc"}"')
    text = text.replace('"cameras.json"', f'"{lab["root"] / "cameras.json"}"')
    cfg = tmp_path / "run.toml"
    cfg.write_text(text)
    plain = tmp_path / "plain.toml"
    plain.write_text(text.replace(f'checkpoint = "{tmp_path / "ckpt"}"\n', "").replace(
        "out.nc", "plain.nc"))  # fmt: skip
    reference = Measurement.open(run_config(plain, progress=False))
    n_steps = 2 * (len(STATES) - 1)  # frames tracked after frame 0, both cameras
    at = int(np.random.default_rng().integers(2, n_steps))  # any frame but the first
    marker = tmp_path / "paused"
    with open(tmp_path / "log", "wb") as fh:
        proc = subprocess.Popen(
            [sys.executable, "-c", RANDOM_KILL, str(marker), str(at), "run", str(cfg), "--quiet"],
            cwd=tmp_path, stdout=fh, stderr=subprocess.STDOUT,
        )  # fmt: skip
        try:
            deadline = time.monotonic() + 120.0
            while not marker.exists():
                assert proc.poll() is None, (tmp_path / "log").read_text()
                assert time.monotonic() < deadline, "the run never reached the frame"
                time.sleep(0.02)
            os.kill(proc.pid, signal.SIGKILL)
            proc.wait(timeout=30)
        finally:
            if proc.poll() is None:
                proc.kill()
                proc.wait()
    assert proc.returncode == -signal.SIGKILL, at
    assert not (tmp_path / "out.nc").exists()
    again = subprocess.run(
        [sys.executable, "-c", RANDOM_KILL, "-", "-1", "run", str(cfg), "--quiet"],
        cwd=tmp_path, capture_output=True, text=True, timeout=300,
    )  # fmt: skip
    assert again.returncode == 0, again.stderr
    result = Measurement.open(tmp_path / "out.nc")
    _assert_same(result, reference)
    for cam, tr in reference.tracks.items():
        xr.testing.assert_identical(result.tracks[cam], tr)
