"""Speed-up of tracking cameras in parallel against the serial run, same process.

Renders a short series of two faces (four cameras) at reduced resolution, then runs
``Test.measure`` serially, on a ProcessPoolExecutor and on a dask.distributed
LocalCluster of two workers, checks that all three give identical points, and prints
the wall times and the speed-ups.

    python benchmarks/scale.py [--frames 12] [--scale 0.25] [--split cameras|time]
"""

import argparse
import tempfile
import time
from concurrent.futures import ProcessPoolExecutor

import numpy as np
import xarray as xr

from stereotriax import synthetic
from stereotriax.rig import Face, Test
from stereotriax.synthetic.render import render_series
from stereotriax.synthetic.rig import paper_rig
from stereotriax.targets import TargetGrid
from stereotriax.tracking import HybridTracker


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--frames", type=int, default=12)
    ap.add_argument("--scale", type=float, default=0.25)
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--chunk", type=int, default=10)
    ap.add_argument("--split", choices=("cameras", "time"), default="cameras")
    args = ap.parse_args()

    specimen = synthetic.Specimen()
    rig = paper_rig(scale=args.scale, faces=("front", "rear"))
    times = 60.0 * np.arange(args.frames)
    eps = synthetic.TimeSeries(times, np.linspace(0, 5e-3, args.frames))
    deformation = synthetic.HomogeneousStrain(eps_a=eps)
    with tempfile.TemporaryDirectory() as tmp:
        series = render_series(
            rig, specimen, deformation, times, rng=np.random.default_rng(0), out_dir=tmp
        )
        faces = [
            Face(name=f.name, cameras={c: rig.cameras[c] for c in f.camera_names}, cell=rig.cell)
            for f in rig.faces
        ]
        grid = TargetGrid(layout=specimen.grid, row_colour="red", column_colour="green")
        test = Test(
            faces,
            grid=grid,
            tracker=HybridTracker(progress=False),
            chunk=args.chunk,
            split=args.split,
        )
        images = {c: series.paths[c] for c in rig.cameras}
        # warm up (numba compilation, file cache) so that the serial run is not charged
        test.measure({c: p[:3] for c, p in images.items()}, times=times[:3])

        t0 = time.perf_counter()
        serial = test.measure(images, times=times)
        t_serial = time.perf_counter() - t0

        with ProcessPoolExecutor(max_workers=args.workers) as pool:
            t0 = time.perf_counter()
            pooled = test.measure(images, times=times, executor=pool)
            t_pool = time.perf_counter() - t0

        t_dask = float("nan")
        try:
            from distributed import Client, LocalCluster
        except ImportError:
            dasked = None
        else:
            with (
                LocalCluster(
                    n_workers=args.workers, threads_per_worker=1, dashboard_address=None
                ) as cluster,
                Client(cluster) as client,
            ):
                t0 = time.perf_counter()
                dasked = client and test.measure(images, times=times, executor=client)
                t_dask = time.perf_counter() - t0

    xr.testing.assert_identical(serial.points, pooled.points)
    if dasked is not None:
        xr.testing.assert_identical(serial.points, dasked.points)
    n_cam = len(images)
    print(
        f"{n_cam} cameras x {args.frames} frames at scale {args.scale}, split by "
        f"{args.split}, chunks of {args.chunk}, {args.workers} workers "
        "(results identical to serial)"
    )
    print(f"  serial               {t_serial:7.1f} s   1.00x")
    print(f"  ProcessPoolExecutor  {t_pool:7.1f} s   {t_serial / t_pool:.2f}x")
    print(f"  dask LocalCluster    {t_dask:7.1f} s   {t_serial / t_dask:.2f}x")


if __name__ == "__main__":
    main()
