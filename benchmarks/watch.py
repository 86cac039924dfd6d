"""stereotriax watch: latency per frame set, and memory and cost over a long stream.

Two parts, on a test rendered by the synthetic laboratory (the front stereo pair
through the cell, 2 photos at rest then undrained loading, with its test log;
``stereotriax.demo.write_test``), calibrated with the rig's true cameras (this times
the machinery; it scores nothing):

1. **Latency** (``--part latency``, ``--scale`` 1/4 by default). The photos are
   written into the camera folders as a running test writes them
   (:class:`stereotriax.synthetic.live.LiveTest`: one frame set every ``--interval``
   s, each JPEG in 3 pieces 0.1 s apart, the right camera 0.2 s after the left, the
   log appended before the photos) while a :class:`stereotriax.watch.Watcher`
   (``--poll`` 0.5 s, as ``stereotriax watch``) follows them in this process. Printed
   per frame set and as a distribution: the latency from the moment the last camera's
   photo of the frame set was written whole to the moment its line was printed (its
   results committed to the store), and the measuring time alone (from its last
   photo found complete to its commit) as a ratio to the greyscale decode of the
   frame set's JPEGs, timed in this process after the run (median of 15). A photo is
   taken once its size is unchanged over a poll, so the latency holds one to two
   polls plus the measuring. After the last photo the store is checked identical to
   a batch ``stereotriax run`` of the same folder.
2. **A long stream** (``--part long``, ``--frames`` 2000 frame sets of 1/8-scale
   photos by default). The photos of the rendered test are linked into the camera
   folders back and forth through the loading (frame set ``i`` named
   ``<camera>_<i>.jpg``, its time from the index: ``[photo_times] source = "index"``,
   10 s apart, with a log row per frame set), all there at the start, and a Watcher
   measures the backlog as fast as it can. Printed every ``--every`` frame sets: the
   process's resident memory (``VmRSS``), with ``--heap`` the Python heap's blocks, the
   store's size on disk, and the median time per frame set over that window: flat
   memory and a flat time per frame set mean nothing grows with the series.

Run: ``python benchmarks/watch.py`` (both parts; about 3 min for the latency and
15-25 min for 2000 small frame sets on a shared 2-core machine), or ``--part latency``
/ ``--part long``; ``--scale 1`` for full-scale photos (17.7 MP; slow to render).
"""

from __future__ import annotations

import argparse
import contextlib
import os
import re
import shutil
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

CAMERAS = ("front_left", "front_right")


def _render(root: Path, scale: float, n_load: int) -> Path:
    """A finished test at ``scale``: photos, log.csv, test.toml and cameras.json.

    2 photos at rest, then the stage's start and ``n_load`` photos 10 min apart in
    undrained loading at the stage's 0.6 %/h (0.1 % per photo).
    """
    import importlib

    from stereotriax import demo, io, synthetic
    from stereotriax.synthetic.noise import CameraNoise

    rigmod = importlib.import_module("stereotriax.synthetic.rig")
    rig = rigmod.paper_rig(scale=scale, faces=("front",))
    specimen = synthetic.Specimen()
    eps_max = 0.001 * n_load
    stage = synthetic.monotonic_undrained(
        synthetic.ModifiedHyperbola.kasaoka(), eps_max=eps_max, intervals=((eps_max, 600.0),),
        height=specimen.height, radius=specimen.radius,
    )  # fmt: skip
    times = np.concatenate([[0.0, 10.0], 20.0 + stage.times])  # the stage from its start
    t0 = time.perf_counter()
    demo.write_test(root, rig, specimen, stage, times, rng=np.random.default_rng(5),
                    noise=CameraNoise(), delay=20.0, n_stationary=2)  # fmt: skip
    facts = {c: {"rms_px": 0.1} for c in rig.cameras}
    io.save_cameras(root / "cameras.json", rig.cameras, calibration=facts)
    print(
        f"rendered {len(times)} frame sets at scale {scale:g} in {time.perf_counter() - t0:.0f} s"
    )
    return root


def _project(source: Path, dest: Path, extra: str = "") -> Path:
    """The project of a running test: test.toml (results.zarr, a checkpoint), no photos."""
    dest.mkdir(parents=True, exist_ok=True)
    text = (source / "test.toml").read_text()
    text = text.replace(
        'path = "results.nc"', 'path = "results.zarr"\ncheckpoint = "ckpt"\nreport = false'
    )
    (dest / "test.toml").write_text(text + extra)
    shutil.copy(source / "cameras.json", dest / "cameras.json")
    return dest / "test.toml"


def _decode_time(paths, repeat: int = 15) -> float:
    """Median seconds to decode ``paths`` in greyscale (as the tracker reads them)."""
    import cv2

    data = [np.frombuffer(Path(p).read_bytes(), np.uint8) for p in paths]
    times = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        for d in data:
            cv2.imdecode(d, cv2.IMREAD_GRAYSCALE)
        times.append(time.perf_counter() - t0)
    return float(np.median(times))


def _dist(values, unit="s") -> str:
    v = np.asarray(values, float)
    q = np.percentile(v, [0, 50, 90, 100])
    return f"min {q[0]:.3f}  median {q[1]:.3f}  p90 {q[2]:.3f}  max {q[3]:.3f} {unit} (n={v.size})"


def part_latency(args) -> None:
    from stereotriax import io
    from stereotriax.config import run_config
    from stereotriax.rig import Measurement
    from stereotriax.synthetic.live import LiveTest
    from stereotriax.watch import FrameSet, Watcher

    kept = args.keep is not None
    folder = contextlib.nullcontext(tempfile.mkdtemp(dir=args.keep)) if kept else None
    with folder or tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        source = _render(tmp / "source", args.scale, args.frames)
        folder = tmp / "watched"
        cfg = _project(source, folder)
        photos = {c: io.list_images(source / "photos" / c) for c in CAMERAS}
        live = LiveTest(
            photos=photos, folders={c: folder / "photos" / c for c in CAMERAS},
            interval=args.interval, pieces=3, piece_delay=0.1, lag=0.2,
            log=source / "log.csv", log_to=folder / "log.csv",
        )  # fmt: skip
        thread, stop, written = live.start()
        lines = {}
        watcher = Watcher(cfg, poll=args.poll, idle=args.interval + 5.0, timeout=60,
                          report_interval=None)  # fmt: skip
        try:
            for event in watcher:
                if isinstance(event, FrameSet):
                    lines[event.index] = (time.time(), event)
                    print(event.line, flush=True)
        finally:
            stop.set()
            thread.join()
        latency, measure, ratio, index = [], [], [], []
        for w in written:
            i = w["index"]
            if i not in lines:
                continue
            t, ev = lines[i]
            dec = _decode_time([p for p in w["photos"].values() if p is not None])
            latency.append(t - w["written"])
            measure.append(ev.done - ev.arrived)
            ratio.append((ev.done - ev.arrived) / dec)
            index.append(i)
        print(f"\nload average over the last 5 min: {os.getloadavg()[1]:.1f} (2 cores here)")
        print(f"latency, last photo written whole -> line printed: {_dist(latency)}")
        print(f"measuring (last photo found complete -> committed): {_dist(measure)}")
        print(f"measuring / decode of the frame set's JPEGs: {_dist(ratio, 'x')}")
        whole = [p for p in written[0]["photos"].values() if p is not None]
        print(f"  (decode of one frame set, median: {_decode_time(whole):.4f} s)")
        later = [r for i, r in zip(index, ratio, strict=True) if i >= 2]
        if later:
            print(
                f"  after frame set 1 (frame 0 detects and refines the cell): {_dist(later, 'x')}"
            )
        batch = folder / "batch.toml"
        text = cfg.read_text().replace('"results.zarr"', '"batch.zarr"')
        batch.write_text(text.replace('checkpoint = "ckpt"\n', ""))
        ref = Measurement.open(run_config(batch, progress=False))
        m = Measurement.open(folder / "results.zarr")
        same = all(
            _identical(getattr(m, g), getattr(ref, g))
            for g in ("points", "strains", "axial", "average", "global_strains", "stiffness",
                      "precision", "degradation", "cell")
        ) and all(_identical(m.tracks[c], ref.tracks[c]) for c in ref.tracks)  # fmt: skip
        print(f"store identical to a batch run after the last photo: {same}")


def _identical(a, b) -> bool:
    import xarray as xr

    if a is None or b is None:
        return a is None and b is None
    try:
        xr.testing.assert_identical(a, b)
    except AssertionError:
        return False
    return True


def _rss_mb() -> float:
    text = Path("/proc/self/status").read_text()
    return float(re.search(r"VmRSS:\s+(\d+)", text).group(1)) / 1024


def _size_mb(folder: Path) -> float:
    return sum(p.stat().st_size for p in folder.rglob("*") if p.is_file()) / 2**20


def part_long(args) -> None:
    import pandas as pd

    from stereotriax import io
    from stereotriax.watch import FrameSet, Watcher

    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        n_load = 4
        source = _render(tmp / "source", args.long_scale, n_load)
        folder = tmp / "stream"
        start = np.datetime64("2026-01-05T09:00:00")
        extra = (
            '\n[photo_times]\nsource = "index"\ninterval = 10.0\n'
            f"start = {start}\n" + "pattern = '_(?P<index>\\d+)\\.jpg$'\n"
        )
        cfg = _project(source, folder, extra)
        photos = {c: io.list_images(source / "photos" / c) for c in CAMERAS}
        n_src = len(photos[CAMERAS[0]])
        # two photos at rest, then back and forth through the loading
        cycle = list(range(2, n_src)) + list(range(n_src - 2, 2, -1))
        schedule = [0, 1] + [cycle[i % len(cycle)] for i in range(args.frames - 2)]
        for c in CAMERAS:
            (folder / "photos" / c).mkdir(parents=True)
            for i, s in enumerate(schedule):
                os.link(photos[c][s], folder / "photos" / c / f"{c}_{i:05d}.jpg")
        log = pd.read_csv(source / "log.csv")
        rows = log.iloc[schedule].reset_index(drop=True)
        stamps = start + (10 * np.arange(len(schedule))).astype("timedelta64[s]")
        rows["datetime"] = pd.to_datetime(stamps).strftime("%Y-%m-%d %H:%M:%S.000")
        rows.to_csv(folder / "log.csv", index=False)
        print(f"{args.frames} frame sets of {n_src} photos per camera (1/{1 / args.long_scale:g} "
              "scale), back and forth; all there at the start")  # fmt: skip
        import tracemalloc

        if args.heap:
            tracemalloc.start(1)
        watcher = Watcher(cfg, poll=0.2, idle=2.0, timeout=600, report_interval=None)
        print(f"{'frames':>7s} {'RSS MB':>8s} {'heap MB':>8s} {'store MB':>9s} "
              f"{'s/frame set (median, window)':>30s}")  # fmt: skip
        last, window, table = None, [], []
        for event in watcher:
            if not isinstance(event, FrameSet):
                continue
            now = time.perf_counter()
            if last is not None:
                window.append(now - last)
            last = now
            n = event.index + 1
            if n % args.every == 0 or n == args.frames:
                heap = tracemalloc.get_traced_memory()[0] / 2**20 if args.heap else np.nan
                row = (n, _rss_mb(), heap, _size_mb(folder / "results.zarr"),
                       float(np.median(window)) if window else float("nan"))  # fmt: skip
                table.append(row)
                print(f"{row[0]:7d} {row[1]:8.1f} {row[2]:8.1f} {row[3]:9.1f} {row[4]:30.4f}",
                      flush=True)  # fmt: skip
                window = []
        if args.heap:
            tracemalloc.stop()
        if len(table) >= 3:
            a, b = table[1], table[-1]  # after the first window (imports, caches warmed)
            heap = f", heap {b[2] - a[2]:+.1f} MB" if args.heap else ""
            print(f"\nfrom {a[0]} to {b[0]} frame sets: RSS {b[1] - a[1]:+.1f} MB{heap}, "
                  f"time per frame set x{b[4] / a[4]:.2f}")  # fmt: skip


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--part", choices=("latency", "long", "both"), default="both")
    p.add_argument("--scale", type=float, default=0.25, help="latency part's photo scale")
    p.add_argument("--frames", type=int, default=None,
                   help="latency: photos in loading (12); long: frame sets (2000)")  # fmt: skip
    p.add_argument("--interval", type=float, default=3.0, help="s between frame sets (latency)")
    p.add_argument("--poll", type=float, default=0.5, help="s between polls (latency)")
    p.add_argument("--long-scale", type=float, default=0.125, help="long part's photo scale")
    p.add_argument("--every", type=int, default=200, help="long: frame sets per printed row")
    p.add_argument("--keep", default=None, help="latency: keep the test's folder in this folder")
    p.add_argument("--heap", action="store_true",
                   help="long: trace the Python heap (tracemalloc; 2-3x slower)")  # fmt: skip
    args = p.parse_args(argv)
    frames = args.frames
    if args.part in ("latency", "both"):
        args.frames = 12 if frames is None else frames
        part_latency(args)
    if args.part in ("long", "both"):
        args.frames = 2000 if frames is None else frames
        part_long(args)
    return 0


if __name__ == "__main__":
    sys.exit(main())
