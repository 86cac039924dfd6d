"""Checkpoint costs: hashing a photo, and extending a growing series, against JPEG decode.

Two parts, each timed against the decode of the photos concerned, interleaved in this
single-threaded process (``cv2.setNumThreads(1)``; CPU times, medians over repeats with
their spread, since the machine is shared):

1. **Hash per photo.** A 17.7 MP colour JPEG (4864 x 3648, the paper's camera; the
   dots and noise of ``benchmarks/tracking.py`` in three channels, quality 95): its
   greyscale decode as the tracker does it (``cv2.imdecode(..., IMREAD_GRAYSCALE)``),
   the colour decode, and the hashes of the standard library (and ``zlib``'s
   checksums) over the file's bytes. A checkpoint hashes every photo's content once
   per process (SHA-256, ``stereotriax._checkpoint``).
2. **A growing series** (``--frames``, the front stereo pair at 1/4 scale through the
   cell, rendered by ``stereotriax.synthetic``): measured on its first ``--start``
   frames with a checkpoint, then extended one frame set at a time with the call a
   watcher makes, ``Test.measure(images, times=times, checkpoint=ck)`` with one
   :class:`stereotriax.rig.Checkpoint` ``ck`` kept between calls, followed by
   ``Measurement.analyse`` and ``to_netcdf`` of the whole series. Printed per call:
   the time as a ratio to the greyscale decode of that frame set's JPEGs (both
   cameras), and its parts (header checks, checkpoint checks, first-frame detection,
   tracking, writing the chunk, triangulation and strains, analysis and the results
   file). The same extension with a plain path instead of ``ck`` (every earlier photo
   hashed again per call) is timed too. The extended result is checked identical to
   a batch run over all the frames.

Run: ``python benchmarks/checkpoint.py`` (about two minutes), or ``--part 1`` /
``--part 2``.
"""

from __future__ import annotations

import os

for _v in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS", "NUMBA_NUM_THREADS"):
    os.environ.setdefault(_v, "1")  # single-threaded: CPU time = the work of one core
# ruff: noqa: E402  (the thread limits must be set before numpy is imported)

import argparse
import contextlib
import hashlib
import shutil
import sys
import tempfile
import time
import zlib
from collections import defaultdict
from pathlib import Path

import cv2
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))


def _spread(values) -> str:
    v = np.asarray(values)
    return f"{np.median(v):7.4f} [{np.min(v):.4f}, {np.max(v):.4f}]"


def part_hash(repeat: int) -> None:
    import tracking as bench

    from stereotriax._checkpoint import _file_digest

    rng = np.random.default_rng(1)
    rr, cc = np.mgrid[0 : bench.ROWS, 0 : bench.COLS]
    pos = np.stack([rr.ravel() * bench.PITCH + 500, cc.ravel() * bench.PITCH + 700], 1)
    grey = bench.render(pos.astype(float), rng)
    colour = np.stack(
        [np.clip(grey + rng.normal(0, 2, grey.shape), 0, 255).astype(np.uint8) for _ in "rgb"],
        -1,
    )
    _, buf = cv2.imencode(".jpg", colour, [cv2.IMWRITE_JPEG_QUALITY, 95])
    data = buf.tobytes()
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "photo.jpg"
        path.write_bytes(data)
        jobs = {
            "decode (grey)": lambda: cv2.imdecode(buf, cv2.IMREAD_GRAYSCALE),
            "decode (colour)": lambda: cv2.imdecode(buf, cv2.IMREAD_COLOR),
            "file sha256 (the one used)": lambda: _file_digest(path),
            "sha256": lambda: hashlib.sha256(data).digest(),
            "sha1": lambda: hashlib.sha1(data).digest(),
            "blake2b": lambda: hashlib.blake2b(data).digest(),
            "md5": lambda: hashlib.md5(data).digest(),
            "zlib.crc32 (no hash)": lambda: zlib.crc32(data),
        }
        times = defaultdict(list)
        for _ in range(repeat):  # interleaved: each repeat times every job once
            for name, job in jobs.items():
                t0 = time.process_time()
                job()
                times[name].append(time.process_time() - t0)
    base = np.asarray(times["decode (grey)"])
    print(f"1. a 17.7 MP colour JPEG of {len(data) / 1e6:.2f} MB; {repeat} interleaved repeats")
    print(f"   {'':24s} {'ms (median)':>12s}   {'x grey decode: median [min, max]'}")
    for name, t in times.items():
        ratio = np.asarray(t) / base
        print(f"   {name:24s} {np.median(t) * 1e3:12.2f}   {_spread(ratio)}")


# --- part 2 ------------------------------------------------------------------------------


def render(folder: Path, n_frames: int):
    import importlib

    from stereotriax import synthetic

    render_mod = importlib.import_module("stereotriax.synthetic.render")
    rig_mod = importlib.import_module("stereotriax.synthetic.rig")

    rig = rig_mod.paper_rig(scale=0.25, faces=("front",))
    specimen = synthetic.Specimen()
    times = 60.0 * np.arange(n_frames)
    eps = np.linspace(0.0, 4e-3, n_frames)
    d = synthetic.HomogeneousStrain(
        eps_a=synthetic.TimeSeries(times, eps), eps_r=synthetic.TimeSeries(times, -0.5 * eps)
    )
    render_mod.render_series(rig, specimen, d, times, rng=np.random.default_rng(3), out_dir=folder)
    return rig, specimen, times


class Phases:
    """CPU time spent in named functions (wrapped for the duration of the benchmark)."""

    def __init__(self):
        self.t = defaultdict(float)
        self._depth = 0

    def wrap(self, owner, attr, name):
        real = getattr(owner, attr)

        def timed(*args, **kwargs):
            if self._depth:  # nested in a timed phase: counted there
                return real(*args, **kwargs)
            self._depth += 1
            t0 = time.process_time()
            try:
                return real(*args, **kwargs)
            finally:
                self.t[name] += time.process_time() - t0
                self._depth -= 1

        setattr(owner, attr, timed)
        return real


def part_growing(n_frames: int, start: int, repeat: int) -> None:
    import xarray as xr

    from stereotriax import _checkpoint, io, rig, strain, tracking
    from stereotriax.rig import Checkpoint, Face, Test
    from stereotriax.targets import TargetGrid
    from stereotriax.tracking import HybridTracker

    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        t0 = time.time()
        lab, specimen, times = render(tmp / "photos", n_frames)
        print(f"\n2. a growing series: {n_frames} frames rendered in {time.time() - t0:.0f} s")
        face = Face(name="front", cameras=dict(lab.cameras), cell=lab.cell)
        grid = TargetGrid(layout=specimen.grid, row_colour="red", column_colour="green")
        test = Test([face], grid=grid, tracker=HybridTracker(progress=False))  # chunk 50
        paths = {c: io.list_images(tmp / "photos" / c) for c in lab.cameras}
        blobs = {
            c: [np.frombuffer(p.read_bytes(), np.uint8) for p in ps] for c, ps in paths.items()
        }
        batch = test.measure(paths, times=times)

        def images(n):
            return {c: ps[:n] for c, ps in paths.items()}

        seed = tmp / "seed"
        test.measure(images(start), times=times[:start], checkpoint=seed)

        phases = Phases()
        for owner, attr, name in [
            (io, "check_series", "headers"),
            (_checkpoint.Checkpoint, "open", "checkpoint checks"),
            (Test, "_detect_first", "first-frame detection"),
            (tracking.TrackingSession, "advance", "tracking (its decodes included)"),
            (_checkpoint.CameraChunks, "load_tracks", "loading chunks"),
            (_checkpoint.CameraChunks, "load_session", "loading chunks"),
            (_checkpoint.CameraChunks, "prints", "hashing new photos"),
            (_checkpoint.CameraChunks, "save", "writing the chunk"),
            (Test, "_points", "triangulation, strains"),
            (strain.StrainMesh, "strains", "triangulation, strains"),
            (rig, "regression_strains", "triangulation, strains"),
        ]:
            phases.wrap(owner, attr, name)

        ratios = defaultdict(list)
        parts = defaultdict(list)
        decodes = []
        for mode in ("Checkpoint", "path"):
            for rep in range(repeat):
                folder = tmp / f"{mode}{rep}"
                shutil.copytree(seed, folder)
                ck = Checkpoint(folder)
                if mode == "Checkpoint":  # a watcher's object: it has seen the first frames
                    test.measure(images(start), times=times[:start], checkpoint=ck)
                for n in range(start + 1, n_frames + 1):
                    new = [blobs[c][n - 1] for c in paths]
                    t0 = time.process_time()
                    for b in new:
                        cv2.imdecode(b, cv2.IMREAD_GRAYSCALE)
                    decode = time.process_time() - t0
                    decodes.append(decode)
                    phases.t.clear()
                    t0 = time.process_time()
                    m = test.measure(
                        images(n),
                        times=times[:n],
                        checkpoint=ck if mode == "Checkpoint" else folder,
                    )
                    t1 = time.process_time()
                    m = m.analyse()
                    m.to_netcdf(folder / "results.nc")
                    t2 = time.process_time()
                    ratios[mode, "measure"].append((t1 - t0) / decode)
                    ratios[mode, "measure + analyse + write"].append((t2 - t0) / decode)
                    if mode == "Checkpoint":
                        for name, t in phases.t.items():
                            parts[name].append(t / decode)
                        parts["analysis, results file"].append((t2 - t1) / decode)
                for cam in paths:
                    xr.testing.assert_identical(m.tracks[cam], batch.tracks[cam])
                xr.testing.assert_identical(m.points, batch.points)
        n_calls = repeat * (n_frames - start)
        print(
            f"   extended one frame set (2 photos) at a time from {start} to {n_frames} "
            f"frames, {repeat} times: {n_calls} calls; chunk {test.chunk}"
        )
        print("   results identical to the batch run over all frames: yes")
        print(f"   decode of a frame set's 2 JPEGs: {np.median(decodes) * 1e3:.2f} ms (median)")
        print(f"   {'per call, x the decode of its 2 JPEGs':44s} median [min, max]")
        for (mode, what), r in ratios.items():
            print(f"   {mode + ': ' + what:44s} {_spread(r)}")
        print("   parts of a call with a Checkpoint object:")
        for name, r in sorted(parts.items(), key=lambda kv: -np.median(kv[1])):
            print(f"     {name:42s} {_spread(r)}")


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--part", type=int, choices=(1, 2))
    ap.add_argument("--repeat", type=int, default=15, help="repeats of part 1")
    ap.add_argument("--frames", type=int, default=10)
    ap.add_argument("--start", type=int, default=5)
    ap.add_argument("--grow-repeat", type=int, default=2, help="repeats of part 2")
    args = ap.parse_args(argv)
    cv2.setNumThreads(1)
    if args.part in (None, 1):
        part_hash(args.repeat)
    if args.part in (None, 2):
        with contextlib.suppress(KeyboardInterrupt):
            part_growing(args.frames, args.start, args.grow_repeat)


if __name__ == "__main__":
    main()
