"""Fault injection for long runs: the process killed mid-run, the disk filling up.

Finished work must be kept, no partial file may be left where a result is expected,
and the run resumed from its checkpoint folder must give the identical result.

The series is tiny (4 frames, 2 cameras, chunks of 2 frames: two checkpoint chunks
per camera) so that the whole file stays well under a minute.
"""

import errno
import importlib
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import xarray as xr

from stereotriax import io
from stereotriax.errors import ImageReadError
from stereotriax.rig import Measurement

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
    return {"root": root, "resumable": resumable, "reference": reference}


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
    with pytest.raises(ImageReadError, match=rf"{chunk.name}.* corrupt .*delete it"):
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
