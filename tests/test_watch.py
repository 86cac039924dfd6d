"""stereotriax watch: a running test measured frame set by frame set, as batch would.

The running test is the synthetic laboratory's (``synthetic.live.LiveTest``): a small
project (the front stereo pair at 1/4 scale through the cell, 2 photos at rest and 3
in undrained loading, with the test log) whose photos are written into the camera
folders as cameras would: each file in pieces (a JPEG without its end is found
meanwhile), the right camera a little after the left, the right camera missing one
photo, the log's rows appended before each frame set. The reference is
``stereotriax run`` over the same folder once the test is over: the watch's results
must be identical (values and flags), after a run without stops and after runs
stopped by Ctrl-C and killed at a random moment.

The calibration is the rig's true cameras: these tests compare two measurements of
the same photos (machinery), not either with the truth.
"""

import importlib
import json
import os
import re
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import xarray as xr

from stereotriax import io
from stereotriax.rig import Measurement

synthetic = pytest.importorskip("stereotriax.synthetic")
pytest.importorskip("zarr")

CAMERAS = ("front_left", "front_right")
GROUPS = ("points", "strains", "axial", "average", "global_strains", "stiffness", "precision")


@pytest.fixture(scope="module")
def source(tmp_path_factory):
    """A finished test (photos, log, test.toml, cameras.json) to be written live."""
    from stereotriax import demo
    from stereotriax.synthetic.noise import CameraNoise

    rigmod = importlib.import_module("stereotriax.synthetic.rig")
    root = tmp_path_factory.mktemp("watch") / "source"
    rig = rigmod.paper_rig(scale=0.25, faces=("front",))
    specimen = synthetic.Specimen()
    stage = synthetic.monotonic_undrained(
        synthetic.ModifiedHyperbola.kasaoka(), eps_max=0.002, intervals=((0.002, 600.0),),
        height=specimen.height, radius=specimen.radius,
    )  # fmt: skip
    times = np.concatenate([[0.0, 10.0], 20.0 + stage.times])  # 2 at rest, then loading
    demo.write_test(root, rig, specimen, stage, times, rng=np.random.default_rng(5),
                    noise=CameraNoise(), delay=20.0, n_stationary=2)  # fmt: skip
    facts = {c: {"rms_px": 0.1} for c in rig.cameras}
    io.save_cameras(root / "cameras.json", rig.cameras, calibration=facts)
    return root


def _project(source: Path, dest: Path, *, output="results.zarr", checkpoint=True) -> Path:
    """A project folder for the running test: test.toml and cameras.json, no photos yet."""
    dest.mkdir(parents=True, exist_ok=True)
    text = (source / "test.toml").read_text()
    ck = 'checkpoint = "ckpt"\n' if checkpoint else ""
    text = text.replace('path = "results.nc"', f'path = "{output}"\n{ck}report = false')
    text = text.replace("chunk = 25", "chunk = 2")  # chunks filled and started while watched
    # watch measures without the standard uncertainties: so does the batch run it is held to
    text = re.sub(r"^uncertainty = true.*$", "uncertainty = false", text, flags=re.M)
    if "uncertainty = false" not in text:
        text = text.replace("[test]\n", "[test]\nuncertainty = false\n", 1)
    (dest / "test.toml").write_text(text)
    shutil.copy(source / "cameras.json", dest / "cameras.json")
    return dest / "test.toml"


def _batch(folder: Path) -> Measurement:
    """``stereotriax run`` over a watched folder, into its own store (no checkpoint)."""
    from stereotriax.config import run_config

    cfg = folder / "batch.toml"
    text = (folder / "test.toml").read_text().replace('"results.zarr"', '"batch.zarr"')
    cfg.write_text(text.replace('checkpoint = "ckpt"\n', ""))
    return Measurement.open(run_config(cfg, progress=False))


def _assert_identical(m: Measurement, ref: Measurement, log: Path | None = None):
    """Same values, flags and attributes (``log``: the path ``ref``'s log is read from)."""
    for name in (*GROUPS, "degradation"):
        a, b = getattr(m, name), getattr(ref, name)
        assert (a is None) == (b is None), name
        if b is not None:
            if log is not None and "source" in b.attrs:  # the same log in another folder
                b = b.assign_attrs(source=str(log))
            xr.testing.assert_identical(a, b)
    assert sorted(m.tracks) == sorted(ref.tracks)
    for cam in ref.tracks:
        xr.testing.assert_identical(m.tracks[cam], ref.tracks[cam])


def _live(source: Path, folder: Path, **kw):
    from stereotriax.synthetic.live import LiveTest

    photos = {c: io.list_images(source / "photos" / c) for c in CAMERAS}
    options = {"interval": 0.8, "pieces": 3, "piece_delay": 0.12, "lag": 0.15,
               "skip": {"front_right": [2, 4]}, **kw}  # fmt: skip
    return LiveTest(photos=photos, folders={c: folder / "photos" / c for c in CAMERAS},
                    log=source / "log.csv", log_to=folder / "log.csv", **options)  # fmt: skip


@pytest.fixture(scope="module")
def watched(source, tmp_path_factory):
    """The live test watched to its end in this process: events, the folder, batch's result."""
    from stereotriax.watch import Watcher

    folder = tmp_path_factory.mktemp("watched")
    cfg = _project(source, folder)
    thread, stop, written = _live(source, folder).start()
    events = []
    try:  # the right camera misses frame set 2, and stops before the last (4): reported
        for event in Watcher(cfg, poll=0.1, idle=2.5, timeout=0.5, report_interval=None):
            events.append(event)
    finally:
        stop.set()
        thread.join()
    return {"events": events, "folder": folder, "written": written, "batch": _batch(folder)}


def test_a_watched_test_gives_the_batch_results(watched):
    from stereotriax.watch import FrameSet, Notice

    frames = [e for e in watched["events"] if isinstance(e, FrameSet)]
    assert [f.index for f in frames] == [0, 1, 2, 3, 4]  # every frame set, in order, once
    m = Measurement.open(watched["folder"] / "results.zarr")
    _assert_identical(m, watched["batch"])  # after the last photo: batch's values and flags
    # the right camera's skipped photos: gaps flagged missing, nothing else flagged (the
    # JPEGs found half-written were waited for, never taken as bad)
    status = {c: m.tracks[c]["frame_status"].values.tolist() for c in CAMERAS}
    assert status == {"front_left": [0] * 5, "front_right": [0, 0, 6, 0, 6]}
    assert frames[2].result.flags == frames[4].result.flags == {"front_right": "missing"}
    assert frames[2].photos["front_right"] is None
    # frame set 4 waited for the right camera: reported after the timeout, then measured
    # without it once the watch had been idle (as the batch run measures the folder)
    notices = [(e.kind, e.camera) for e in watched["events"] if isinstance(e, Notice)]
    assert notices.count(("gap", "front_right")) == 2
    assert notices.index(("stalled", "front_right")) < len(notices) - 1
    # each line: the frame set's local axial strain, q and E_sec as the results hold them
    avg = m.average["eps_a_regression"].sel(domain="whole").values
    q = m.global_strains["q"].values
    ok = m.points["status"].values == 0  # (time, face, target)
    for f in frames:
        r = f.result
        assert r.eps_a == pytest.approx(avg[r.index], nan_ok=True, rel=1e-12)
        # q from the log as it stood then: the live test logs each row before its photos,
        # but frame set 0 may be measured while the log holds one row (no q yet)
        if not (r.index == 0 and np.isnan(r.q)):
            assert r.q == pytest.approx(q[r.index], rel=1e-12)
        assert r.not_measured == int((ok[0] & ~ok[r.index]).sum())
        assert f.line.startswith(f"{r.index:6d}") and "eps_a" in f.line
    assert frames[2].result.not_measured == frames[2].result.measured0 == int(ok[0].sum())


def test_a_store_read_while_it_grows_is_its_last_commit(watched, tmp_path):
    """Appended but not committed: a reader sees the commit; a restart cuts back to it."""
    from stereotriax._zarr_store import ResultsStore

    store = tmp_path / "copy.zarr"
    shutil.copytree(watched["folder"] / "results.zarr", store)
    before = Measurement.open(store)
    st = ResultsStore(store)
    extra = before.points.isel(time=[-1]).assign_coords(time=[1e6])
    st.append("", extra)  # a frame set appended, the run killed before its commit
    again = Measurement.open(store)
    xr.testing.assert_identical(again.points, before.points)
    reopened = ResultsStore(store)
    assert reopened.state()["frames"] == 5
    reopened.truncate(5)
    reopened.commit(reopened.state())
    xr.testing.assert_identical(Measurement.open(store).points, before.points)


def test_the_store_is_what_xarray_writes(watched, tmp_path):
    """Every metadata file of the store equals Dataset.to_zarr's for the same Datasets."""
    from stereotriax._zarr_store import ResultsStore

    ref = watched["batch"]
    mine = ResultsStore(tmp_path / "mine.zarr")
    theirs = tmp_path / "xarray.zarr"
    for group, ds in ref._parts():
        ds = ds.copy()
        for v in ds.variables.values():
            v.encoding = {}
        chunks = {v: tuple(32 if d == "time" else max(ds.sizes[d], 1) for d in ds[v].dims)
                  for v in ds.variables}  # fmt: skip
        enc = {v: {"chunks": chunks[v], _no_compression(): None} for v in ds.variables}
        mode = "a" if group else "w"
        ds.to_zarr(theirs, group=group or None, mode=mode, consolidated=False, zarr_format=2,
                   encoding=enc)  # fmt: skip
        first = ds.isel(time=[0]) if "time" in ds.dims else ds
        mine.write_group(group, first)  # frame 0 written, the others appended one by one
        for i in range(1, ds.sizes.get("time", 1)):
            mine.append(group, ds.isel(time=[i]))
    mine.commit({"frames": ref.points.sizes["time"]})
    mine.flush()
    for path in theirs.rglob(".z*"):
        rel = path.relative_to(theirs)
        assert json.loads((mine.path / rel).read_text()) == json.loads(path.read_text()), rel
    import zarr

    zarr.consolidate_metadata(str(theirs))
    _assert_identical(Measurement.open(mine.path), Measurement.open(theirs))


def _no_compression() -> str:
    import zarr

    return "compressors" if int(zarr.__version__.split(".")[0]) >= 3 else "compressor"


RUNNER = [sys.executable, "-m", "stereotriax", "watch"]


def _lines_until(proc, n: int, deadline: float) -> list[str]:
    """Read the watch's output until ``n`` frame-set lines have come."""
    lines = []
    while sum(ln[:6].strip().isdigit() for ln in lines) < n:
        assert time.monotonic() < deadline, "".join(lines)
        line = proc.stdout.readline()
        assert line, "".join(lines)  # ended by itself
        lines.append(line)
    return lines


def test_stopped_and_killed_the_watch_goes_on_to_the_same_results(source, watched, tmp_path):
    from stereotriax.cli import main

    folder = tmp_path / "again"
    cfg = _project(source, folder, output="results.nc")  # the store: results.zarr beside
    for c in CAMERAS:  # the finished test's photos and log, all there
        shutil.copytree(watched["folder"] / "photos" / c, folder / "photos" / c)
    shutil.copy(watched["folder"] / "log.csv", folder / "log.csv")
    args = [*RUNNER, str(cfg), "--poll", "0.1"]
    # Ctrl-C once the first frame set is printed: the watch stops cleanly
    proc = subprocess.Popen(args, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    try:
        _lines_until(proc, 1, time.monotonic() + 120)
        proc.send_signal(signal.SIGINT)
        out = proc.communicate(timeout=60)[0]
    finally:
        proc.kill()
        proc.stdout.close()
    assert proc.returncode == 0 and "stopped:" in out, out
    kept = Measurement.open(folder / "results.zarr").points.sizes["time"]
    assert kept >= 1
    # killed at a random moment after its first new line (seed 2: 0.0-1.5 s later)
    delay = np.random.default_rng(2).uniform(0.0, 1.5)
    proc = subprocess.Popen(args, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    try:
        printed = _lines_until(proc, 1, time.monotonic() + 120)
        time.sleep(delay)
        os.kill(proc.pid, signal.SIGKILL)
        proc.wait(timeout=30)
    finally:
        proc.kill()
        proc.stdout.close()
    assert proc.returncode == -signal.SIGKILL, "".join(printed)
    survived = Measurement.open(folder / "results.zarr")  # the store reads as its commit
    assert survived.points.sizes["time"] >= kept
    # started again: it goes on and ends with batch's results
    assert main(["watch", str(cfg), "--poll", "0.1", "--idle", "1.0"]) == 0
    for path in ("results.zarr", "results.nc"):  # the netCDF file written at the end
        _assert_identical(Measurement.open(folder / path), watched["batch"], folder / "log.csv")


def test_a_group_that_gains_an_array_later_reads_back(tmp_path):
    """An analysis group that gains a variable after others were written (nu_sec once
    three frames are strained) keeps every array: zarr 3 reads each group's consolidated
    keys only where they are contiguous."""
    import zarr

    from stereotriax._zarr_store import ResultsStore

    st = ResultsStore(tmp_path / "s.zarr")
    one = xr.Dataset({"E": ("time", [1.0])}, coords={"time": [0.0]})
    st.write_group("", one)
    st.write_group("stiffness", one)
    st.write_group("strains", one)
    st.write_group("stiffness", one.assign(nu=2.0))
    st.commit({"frames": 1})
    root = zarr.open_consolidated(str(tmp_path / "s.zarr"), mode="r")
    assert sorted(root["stiffness"].array_keys()) == ["E", "nu", "time"]
    back = xr.open_zarr(tmp_path / "s.zarr", group="stiffness", consolidated=True)
    assert float(back["nu"]) == 2.0


@pytest.mark.parametrize(
    ("edit", "key"),
    [
        (("stationary = [0, 2]", 'stationary = [0, 2]\nsplit = "time"'), "split"),
        (('path = "log.csv"', 'path = "log.csv"\nexpand_cell = true'), "expand_cell"),
    ],
)
def test_what_watch_cannot_follow_is_refused_by_name(source, tmp_path, edit, key):
    from stereotriax.errors import ConfigurationError
    from stereotriax.watch import Watcher

    cfg = _project(source, tmp_path)
    cfg.write_text(cfg.read_text().replace(*edit))
    with pytest.raises(ConfigurationError, match=key):
        Watcher(cfg)
