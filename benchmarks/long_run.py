"""Memory of a long run: peak memory against the number of frames.

A synthetic series of small photos (``--size`` px square, a 6 x 6 grid of dots with
its red reference row and green reference column on each of four faces of a
cylinder, two cameras per face: eight cameras) is written to JPEG files with EXIF
times, then measured by ``Test.measure`` with a checkpoint folder, twice: on the
first ``--short`` frames and on all ``--frames``. Each measurement runs in its own
child process, so each peak is its own. Printed per run: frames, peak resident
memory (RSS) and the peak of Python allocations (tracemalloc), the size of the
results themselves, and the ratios long/short. Memory that grew with the frames
beyond the results (a list of decoded frames) would show as a ratio near the ratio
of the frame counts; streaming keeps it near 1.

Run (the full benchmark, 2000 frames x 8 cameras; a few minutes on one core)::

    python benchmarks/long_run.py --frames 2000 --short 500

A quick look: ``python benchmarks/long_run.py --frames 200 --short 50``. With
``--folder DIR`` the photos are kept there and reused by the next run.

The last line compares the growth of the peaks per added frame with the growth of
the results per frame and with what a list of decoded frames would add: the peaks
grow with the results (and their transient copies while the faces are merged and
the strains computed), not with the frames.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

RADIUS = 35.0  # mm, specimen
PITCH = 4.0  # mm between dots
N_DOTS = 6
FACES = {"front": 0.0, "right": 90.0, "rear": 180.0, "left": 270.0}  # degrees


def rig(size: int):
    """Four faces, two cameras each, looking at the cylinder (no cell)."""
    from stereotriax.camera import PinholeCamera
    from stereotriax.rig import Face

    faces, cams = [], {}
    for name, deg in FACES.items():
        phi = np.radians(deg)
        out = np.array([np.sin(phi), 0.0, np.cos(phi)])
        side = np.array([np.cos(phi), 0.0, -np.sin(phi)])
        centre = RADIUS * out
        pair = {}
        for k, s in (("left", -1.0), ("right", 1.0)):
            eye = centre + 120.0 * out + s * 25.0 * side
            pair[f"{name}_{k}"] = PinholeCamera.look_at(
                eye=eye, target=centre, f_px=size * 4.2, size=(size, size)
            )
        cams.update(pair)
        faces.append(Face(name=name, cameras=pair))
    return faces, cams


def dots(face: str, eps: float):
    """Dot centres (mm) of a face under axial strain ``eps`` (compression positive)."""
    phi = np.radians(FACES[face])
    r, c = np.meshgrid(np.arange(N_DOTS) - 2, np.arange(N_DOTS) - 2, indexing="ij")
    theta = phi + c.ravel() * PITCH / RADIUS
    rad = RADIUS * (1 + 0.5 * eps)
    y = r.ravel() * PITCH * (1 - eps)
    xyz = np.stack([rad * np.sin(theta), y, rad * np.cos(theta)], axis=1)
    return xyz, r.ravel(), c.ravel()


def draw(camera, xyz, rows, cols, size: int, rng) -> np.ndarray:
    """Anti-aliased dots (0.6 mm radius, by a 4 x 4 supersampled coverage) in RGB."""
    uv = camera.project(xyz)
    img = np.full((size, size, 3), 150.0)
    colour = np.where(
        ((rows == 0) & (cols == 0))[:, None],
        [200, 40, 40],
        np.where(
            (rows == 0)[:, None],
            [200, 40, 40],
            np.where((cols == 0)[:, None], [40, 170, 40], [30, 30, 30]),
        ),
    )
    r_px = 0.6 * camera.fx / 120.0
    sub = (np.arange(4) + 0.5) / 4 - 0.5
    for (u, v), col in zip(uv, colour, strict=True):
        u0, u1 = int(np.floor(u - r_px - 1)), int(np.ceil(u + r_px + 1))
        v0, v1 = int(np.floor(v - r_px - 1)), int(np.ceil(v + r_px + 1))
        if u0 < 0 or v0 < 0 or u1 >= size or v1 >= size:
            continue
        uu = np.arange(u0, u1 + 1)[None, :, None, None] + sub[None, None, None, :]
        vv = np.arange(v0, v1 + 1)[:, None, None, None] + sub[None, None, :, None]
        cover = (((uu - u) ** 2 + (vv - v) ** 2) <= r_px**2).mean(axis=(2, 3))
        patch = img[v0 : v1 + 1, u0 : u1 + 1]
        patch[:] = patch * (1 - cover[..., None]) + cover[..., None] * col
    img += rng.normal(0.0, 1.5, img.shape)
    return np.clip(np.round(img), 0, 255).astype(np.uint8)


def write_series(folder: Path, n_frames: int, size: int, seed: int = 0) -> dict:
    """Write ``n_frames`` photos per camera; returns ``{camera: [paths]}``."""
    from stereotriax import io

    faces, cams = rig(size)
    rng = np.random.default_rng(seed)
    start = np.datetime64("2026-01-01T09:00:00", "ms")
    eps = np.linspace(0.0, 0.02, n_frames)
    paths = {c: [] for c in cams}
    for face in faces:
        for c, cam in face.cameras.items():
            (folder / c).mkdir(parents=True, exist_ok=True)
            for i in range(n_frames):
                xyz, rows, cols = dots(face.name, eps[i])
                img = draw(cam, xyz, rows, cols, size, rng)
                p = folder / c / f"{c}_{i:05d}.jpg"
                io.write_jpeg(p, img, time=start + np.timedelta64(10 * i, "s"), camera=c)
                paths[c].append(p)
    return paths


def measure(folder: Path, n_frames: int, size: int, chunk: int) -> dict:
    """Measure the first ``n_frames`` of every camera; memory figures of this process."""
    import resource
    import tracemalloc

    from stereotriax import io
    from stereotriax.rig import Test
    from stereotriax.targets import TargetGrid
    from stereotriax.tracking import HybridTracker

    faces, cams = rig(size)
    images = {c: io.ImageSeries(paths=io.list_images(folder / c)[:n_frames]) for c in cams}
    test = Test(faces, grid=TargetGrid(), tracker=HybridTracker(progress=False), chunk=chunk)
    tracemalloc.start()
    t0 = time.perf_counter()
    with tempfile.TemporaryDirectory() as ckpt:
        m = test.measure(images, times=10.0 * np.arange(n_frames), checkpoint=ckpt)
    seconds = time.perf_counter() - t0
    _, peak = tracemalloc.get_traced_memory()
    tracemalloc.stop()
    results = sum(ds.nbytes for ds in m.tracks.values()) + m.points.nbytes + m.strains.nbytes
    rss = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024  # Linux: KiB
    finite = float(np.isfinite(m.points["y"].values).mean())
    return {
        "frames": n_frames,
        "peak_rss_mb": rss / 2**20,
        "peak_traced_mb": peak / 2**20,
        "results_mb": results / 2**20,
        "seconds": seconds,
        "finite_points": finite,
    }


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--frames", type=int, default=2000)
    parser.add_argument("--short", type=int, default=500)
    parser.add_argument("--size", type=int, default=128, help="photo width = height, px")
    parser.add_argument("--chunk", type=int, default=50)
    parser.add_argument("--folder", default=None, help="keep the photos here")
    parser.add_argument("--child", nargs=2, metavar=("FOLDER", "N"), help=argparse.SUPPRESS)
    args = parser.parse_args(argv)
    if args.child:
        out = measure(Path(args.child[0]), int(args.child[1]), args.size, args.chunk)
        print(json.dumps(out))
        return 0
    with tempfile.TemporaryDirectory() as tmp:
        folder = Path(args.folder or tmp)
        t0 = time.perf_counter()
        have = len(list((folder / "front_left").glob("*.jpg"))) if folder.is_dir() else 0
        if have >= args.frames:
            print(f"using the {have} frames x 8 cameras in {folder}")
        else:
            write_series(folder, args.frames, args.size)
            print(
                f"wrote {args.frames} frames x 8 cameras of {args.size}x{args.size} px "
                f"in {time.perf_counter() - t0:.0f} s"
            )
        rows = []
        for n in (args.short, args.frames):
            cmd = [sys.executable, __file__, "--size", str(args.size), "--chunk",
                   str(args.chunk), "--child", str(folder), str(n)]  # fmt: skip
            done = subprocess.run(cmd, capture_output=True, text=True, check=True)
            rows.append(json.loads(done.stdout.strip().splitlines()[-1]))
    print(f"{'frames':>7} {'peak RSS MB':>12} {'peak traced MB':>15} {'results MB':>11} {'s':>6}")
    for r in rows:
        print(
            f"{r['frames']:>7} {r['peak_rss_mb']:>12.1f} {r['peak_traced_mb']:>15.1f} "
            f"{r['results_mb']:>11.1f} {r['seconds']:>6.0f}   (finite points "
            f"{100 * r['finite_points']:.0f} %)"
        )
    a, b = rows
    print(
        f"ratio {b['frames'] / a['frames']:.1f}x frames: peak RSS "
        f"{b['peak_rss_mb'] / a['peak_rss_mb']:.2f}x, traced "
        f"{b['peak_traced_mb'] / a['peak_traced_mb']:.2f}x, results "
        f"{b['results_mb'] / a['results_mb']:.2f}x"
    )
    # growth per added frame (all 8 cameras), against what a list of decoded frames
    # would add: a frame is size * size bytes per camera (uint8 greyscale)
    extra = b["frames"] - a["frames"]

    def per_frame(key):
        return (b[key] - a[key]) * 2**20 / extra / 1024

    decoded = 8 * args.size**2 / 1024
    print(
        f"growth per frame: peak traced {per_frame('peak_traced_mb'):.1f} KiB, peak RSS "
        f"{per_frame('peak_rss_mb'):.1f} KiB, results {per_frame('results_mb'):.1f} KiB; "
        f"decoded frames would add {decoded:.0f} KiB "
        f"(traced growth / results growth = "
        f"{per_frame('peak_traced_mb') / per_frame('results_mb'):.2f})"
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
