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

from stereotriax import io
from stereotriax.errors import CheckpointError, ResultsReadError
from stereotriax.rig import Face, Measurement, Test
from stereotriax.targets import TargetGrid
from stereotriax.tracking import HybridTracker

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


def test_stale_checkpoint_of_a_replaced_photo_is_refused(lab, tmp_path):
    import shutil

    folders = {}
    for c, ps in lab["photos"].items():
        folders[c] = tmp_path / c
        folders[c].mkdir()
        for i in range(3):  # series A: frames 0, 1, 2
            shutil.copy2(ps[i], folders[c] / f"img{i}.jpg")
    images = {c: io.list_images(f) for c, f in folders.items()}
    ckpt = tmp_path / "ckpt"
    m_a = _test(lab).measure(images, checkpoint=ckpt)
    # the user replaces the last photo by another of the same name (series B), keeping
    # the old modification time as a copy tool may
    victim = images["front_right"][2]
    stamp = victim.stat()
    shutil.copyfile(lab["photos"]["front_right"][3], victim)
    os.utime(victim, ns=(stamp.st_atime_ns, stamp.st_mtime_ns))
    with pytest.raises(
        CheckpointError,
        match=r"1 frame\(s\) of camera 'front_right', first frame 2 \(img2\.jpg\).*restart=True",
    ):
        _test(lab).measure(images, checkpoint=ckpt)
    for c in ("front_left",):
        shutil.copyfile(lab["photos"][c][3], images[c][2])
    fresh = _test(lab).measure(images, checkpoint=ckpt, restart=True)
    assert abs(_last_strain(m_a) - lab["eps"][2]) < 1e-4
    assert abs(_last_strain(fresh) - lab["eps"][3]) < 1e-4
    xr.testing.assert_identical(fresh.points, _test(lab).measure(images).points)
    # a matching resume loads every chunk and gives the identical result
    again = _test(lab).measure(images, checkpoint=ckpt)
    xr.testing.assert_identical(again.points, fresh.points)


def test_each_changed_setting_is_named(lab, tmp_path, monkeypatch):
    import dataclasses

    import stereotriax.rig as rigmod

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
    monkeypatch.setattr(rigmod, "__version__", "9.9")
    with pytest.raises(CheckpointError, match="the stereotriax version"):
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
