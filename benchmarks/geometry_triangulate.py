"""Two-camera triangulation throughput beside a plain NumPy pinhole projection.

Run: ``python benchmarks/geometry_triangulate.py [--points 100000] [--repeat 7]``

Prints points per second (best of ``--repeat``) for
  * a plain NumPy pinhole projection of the same points (the in-process baseline),
  * ``PinholeCamera.project`` (no distortion and with Brown-Conrady distortion),
  * ``triangulate`` with two cameras, linear (paper Eq. 4), without and with lens
    distortion (which adds the iterative undistortion of every pixel),
  * ``triangulate(..., refine=True)`` (Gauss-Newton on the reprojection error),
  * ``triangulate`` through a ``RefractiveCell`` (ray least squares, Eq. 6) when
    ``stereotriax.refraction`` is available,
and each figure's ratio to the baseline, plus the same rate in CPU time (robust to
other processes sharing the machine). The ops are timed round-robin, best of
``--repeat``. Bar (issue 2): linear triangulation at least 1e6 points/s (wall).
"""

from __future__ import annotations

import argparse
import os
import time

# single-threaded BLAS: the baseline's matmul must not leave spinning threads that
# inflate the CPU-time column (set before NumPy is imported)
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
os.environ.setdefault("OMP_NUM_THREADS", "1")

import numpy as np

from stereotriax.camera import PinholeCamera
from stereotriax.triangulate import triangulate


def best_times(ops: dict, repeat: int) -> dict:
    """Best wall and CPU time of each op, timed round-robin so that all see the same load."""
    for fn in ops.values():
        fn()  # warm up
    wall = dict.fromkeys(ops, np.inf)
    cpu = dict.fromkeys(ops, np.inf)
    for _ in range(repeat):
        for name, fn in ops.items():
            w0, c0 = time.perf_counter(), time.process_time()
            fn()
            wall[name] = min(wall[name], time.perf_counter() - w0)
            cpu[name] = min(cpu[name], time.process_time() - c0)
    return wall, cpu


def plain_pinhole(K: np.ndarray, R: np.ndarray, t: np.ndarray, X: np.ndarray) -> np.ndarray:
    """The baseline: x = K (R X + t), dehomogenised, in plain NumPy."""
    h = (X @ R.T + t) @ K.T
    return h[:, :2] / h[:, 2:3]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--points", type=int, default=100_000)
    ap.add_argument("--repeat", type=int, default=7)
    args = ap.parse_args()
    n = args.points
    rng = np.random.default_rng(0)
    angles = np.deg2rad([-22.5, 22.5])
    dist = np.array([-0.08, 0.02, 3e-4, -2e-4, 0.0])

    def pair(radius, with_dist):
        return [
            PinholeCamera.look_at(
                eye=(radius * np.sin(a), 0.0, radius * np.cos(a)),
                target=(0.0, 0.0, 0.0),
                f_px=3600.0,
                size=(3648, 4864),
                dist=dist if with_dist else None,
            )
            for a in angles
        ]

    cams = pair(250.0, False)
    cams_d = pair(250.0, True)
    th = rng.uniform(-0.6, 0.6, n)
    X = np.column_stack([37.5 * np.sin(th), rng.uniform(-70, 70, n), 37.5 * np.cos(th)])
    uv = np.stack([c.project(X) for c in cams])
    uv_d = np.stack([c.project(X) for c in cams_d])

    c0 = cams[0]
    nr = max(n // 10, 1)
    # name -> (callable, number of points it handles)
    ops = {
        "plain NumPy pinhole projection (baseline)": (
            lambda: plain_pinhole(c0.K, c0.R, c0.t, X),
            n,
        ),
        "PinholeCamera.project": (lambda: c0.project(X), n),
        "PinholeCamera.project, distortion": (lambda: cams_d[0].project(X), n),
        "PinholeCamera.rays, distortion": (lambda: cams_d[0].rays(uv_d[0]), n),
        "triangulate 2 views, linear": (lambda: triangulate(cams, uv), n),
        "triangulate 2 views, linear, distortion": (lambda: triangulate(cams_d, uv_d), n),
        "triangulate 2 views, refine=True": (
            lambda: triangulate(cams, uv[:, :nr], refine=True),
            nr,
        ),
    }
    try:
        from stereotriax.refraction import RefractiveCell
    except ImportError:
        RefractiveCell = None
    if RefractiveCell is not None:
        cell = RefractiveCell()
        cams_c = pair(360.0, False)
        uv_c = np.stack([cell.project(c, X[:nr])[0] for c in cams_c])
        ops["triangulate 2 views through the cell"] = (
            lambda: triangulate(cams_c, uv_c, cell),
            nr,
        )
        ops["triangulate through the cell, refine=True"] = (
            lambda: triangulate(cams_c, uv_c[:, : nr // 10], cell, refine=True),
            nr // 10,
        )
    wall, cpu = best_times({k: v[0] for k, v in ops.items()}, args.repeat)
    base = "plain NumPy pinhole projection (baseline)"
    rate = {k: ops[k][1] / wall[k] for k in ops}
    rate_cpu = {k: ops[k][1] / cpu[k] for k in ops}

    check = triangulate(cams, uv)
    err = np.max(np.abs(check.points - X))
    print(f"{n} points, best of {args.repeat}; max |X - X_true| = {err:.2e} mm (exact pixels)")
    print(f"{'operation':44s} {'points':>7s} {'points/s':>10s} {'x base':>7s} {'CPU pts/s':>10s}")
    for k in ops:
        print(
            f"{k:44s} {ops[k][1]:7d} {rate[k]:10.3e} {rate[k] / rate[base]:7.3f} "
            f"{rate_cpu[k]:10.3e}"
        )
    bar = rate["triangulate 2 views, linear"]
    print(
        f"bar: linear triangulation >= 1e6 points/s (wall): {bar:.3e} "
        f"({'PASS' if bar >= 1e6 else 'FAIL'})"
    )


if __name__ == "__main__":
    main()
