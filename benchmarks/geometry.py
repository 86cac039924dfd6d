"""Throughput of the geometry core through the triaxial cell.

Prints, for the paper's set-up (camera ~225 mm from a 37.5 mm specimen, 45 degree
pair, 4864 x 3648 images, f = 8500 px, the default RefractiveCell):

* rays traced through the cell per second (``RefractiveCell.trace``),
* forward projections per second (``RefractiveCell.project``, Newton, 1e-6 px),
* two-camera triangulations per second with the cell (``stereotriax.triangulate``),
  if that module is importable,

beside a plain NumPy pinhole projection of the same points, timed in the same
process (absolute figures and ratios). Bars: tracing >= 1e6 rays/s, forward
projection >= 2e5 points/s.

Run: ``python benchmarks/geometry.py [--n N]``.
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from stereotriax.camera import PinholeCamera
from stereotriax.refraction import RefractiveCell


def best_time(fn, repeat: int = 3) -> tuple[float, float]:
    """Best wall-clock and best CPU (process) time of ``fn()`` over ``repeat`` runs."""
    wall = cpu = np.inf
    for _ in range(repeat):
        t0, c0 = time.perf_counter(), time.process_time()
        fn()
        wall = min(wall, time.perf_counter() - t0)
        cpu = min(cpu, time.process_time() - c0)
    return wall, cpu


def plain_pinhole(K, R, t, X):
    xc = X @ R.T + t
    uv = xc[:, :2] / xc[:, 2:3]
    return uv @ K[:2, :2].T + K[:2, 2]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--n", type=int, default=1_000_000, help="rays / points")
    parser.add_argument("--repeat", type=int, default=3)
    args = parser.parse_args()
    n = args.n
    rng = np.random.default_rng(0)

    cell = RefractiveCell()
    size = (4864, 3648)
    cams = [
        PinholeCamera.look_at(
            eye=(262.5 * np.sin(a), 0.0, 262.5 * np.cos(a)),
            target=(0.0, 0.0, 0.0),
            f_px=8500.0,
            size=size,
        )
        for a in np.deg2rad([-22.5, 22.5])
    ]
    cam = cams[1]
    th = np.deg2rad(22.5) + rng.uniform(-0.6, 0.6, n)
    X = np.column_stack([37.5 * np.sin(th), rng.uniform(-60, 60, n), 37.5 * np.cos(th)])
    uv = rng.uniform([0, 0], size, size=(n, 2))
    origins, dirs = cam.rays(uv)

    t_pin = best_time(lambda: plain_pinhole(cam.K, cam.R, cam.t, X), args.repeat)
    rate_pin = n / t_pin[0]
    print(f"points / rays: {n:,}; best of {args.repeat}; rates by wall clock (CPU time)")
    print(
        f"{'plain NumPy pinhole projection':45s} {rate_pin:10.3e} /s "
        f"({n / t_pin[1]:9.3e})   baseline"
    )

    def report(name, count, times, bar=None):
        rate = count / times[0]
        extra = "" if bar is None else f"   bar {bar:.0e}: {'PASS' if rate >= bar else 'MISS'}"
        print(
            f"{name:45s} {rate:10.3e} /s ({count / times[1]:9.3e})"
            f"   {rate / rate_pin:7.4f} x pinhole{extra}"
        )

    t_trace = best_time(lambda: cell.trace(origins, dirs), args.repeat)
    report("RefractiveCell.trace (rays)", n, t_trace, 1e6)
    t_tpx = best_time(lambda: cell.trace_pixels(cam, uv), args.repeat)
    report("RefractiveCell.trace_pixels (rays)", n, t_tpx)

    n_proj = min(n, 200_000)
    Xp = X[:n_proj]
    t_proj = best_time(lambda: cell.project(cam, Xp), args.repeat)
    _, status = cell.project(cam, Xp)
    report(f"RefractiveCell.project ({n_proj:,} points)", n_proj, t_proj, 2e5)
    print(f"{'':45s} converged: {np.mean(status == 0):.4%}")

    try:
        from stereotriax.triangulate import triangulate
    except ImportError:
        print("stereotriax.triangulate is not available: triangulation skipped")
        return
    n_tri = min(n, 200_000)
    Xt = X[:n_tri].copy()
    Xt[:, 0] = 37.5 * np.sin(rng.uniform(-0.5, 0.5, n_tri))  # seen by both cameras
    Xt[:, 2] = np.sqrt(37.5**2 - Xt[:, 0] ** 2)
    uv2 = np.stack([cell.project(c, Xt)[0] for c in cams])
    t_tri = best_time(lambda: triangulate(cams, uv2, cell), args.repeat)
    out = triangulate(cams, uv2, cell)
    err = np.nanmax(np.linalg.norm(out.points - Xt, axis=-1))
    report(f"triangulate, 2 cameras + cell ({n_tri:,})", n_tri, t_tri, 1e6)
    print(f"{'':45s} max error vs truth: {err:.2e} mm")


if __name__ == "__main__":
    main()
