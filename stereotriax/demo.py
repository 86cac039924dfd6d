"""The built-in demonstration: a small synthetic triaxial test, measured end to end.

:func:`run_demo` renders the front face of a dotted specimen through the water-filled
cell with a stereo pair (reduced resolution), for three series: the specimen at rest
(to measure precision), one undrained small-strain cycle to 0.05 %, and monotonic
undrained loading. Each series is written as JPEG files with EXIF time, read back
through :class:`~stereotriax.io.ImageSeries`, detected, tracked, triangulated through
the cell and turned into strains; the image-based stiffness is compared with the law
the synthetic specimen obeys. Nothing here is typed in: every number the summary
prints is measured against the synthetic truth.
"""

from __future__ import annotations

import logging
import time as _time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import xarray as xr

from stereotriax import io, triaxial
from stereotriax.rig import Face, Measurement, Test
from stereotriax.targets import TargetGrid
from stereotriax.tracking import HybridTracker

__all__ = ["DemoSettings", "run_demo"]

log = logging.getLogger(__name__)


@dataclass(frozen=True, kw_only=True)
class DemoSettings:
    """Size of the demo. The default runs in about two minutes on two cores."""

    scale: float = 0.25
    n_stationary: int = 6
    cycle_interval: float = 120.0
    monotonic_max: float = 0.02
    monotonic_intervals: tuple = ((0.002, 120.0), (0.02, 900.0))
    seed: int = 2026

    @classmethod
    def quick(cls) -> DemoSettings:
        """A smaller demo for tests: fewer frames, same resolution."""
        return cls(
            n_stationary=4,
            cycle_interval=300.0,
            monotonic_max=0.01,
            monotonic_intervals=((0.002, 240.0), (0.01, 1800.0)),
        )


def _render(rig, specimen, stage_deformation, times, out: Path, rng, noise):
    from stereotriax.synthetic.render import render_series

    series = render_series(
        rig, specimen, stage_deformation, times, rng=rng, noise=noise, out_dir=out
    )
    return series


def _measure(test: Test, folder: Path, cams, *, stationary=None) -> Measurement:
    series = {c: io.ImageSeries.from_folder(folder / c, camera=c) for c in cams}
    times = series[cams[0]].times
    elapsed = (times - times[0]) / np.timedelta64(1, "s")
    m = test.measure({c: s.paths for c, s in series.items()}, times=elapsed, stationary=stationary)
    return m


def _image_axial_strain(m: Measurement, domain: str = "whole") -> np.ndarray:
    eps = m.axial["eps_a"].sel(domain=domain)
    if "face" in eps.dims:
        eps = eps.mean("face")
    return np.asarray(eps.values, dtype=float)


def run_demo(out_dir="stereotriax-demo", *, settings: DemoSettings | None = None) -> dict:
    """Render, measure and assess a small synthetic triaxial test.

    Parameters
    ----------
    out_dir
        Folder for the images, ``results.nc`` and the PNG figures.
    settings
        Size of the demo (:class:`DemoSettings`); default the full demo.

    Returns
    -------
    dict
        The summary: precision achieved (mm), stiffness errors against the truth
        (per cent), counts and timings.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from stereotriax import plot, synthetic
    from stereotriax.synthetic.noise import CameraNoise
    from stereotriax.synthetic.rig import paper_rig

    s = settings or DemoSettings()
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    clock = _time.perf_counter()
    rng = np.random.default_rng(s.seed)

    specimen = synthetic.Specimen()
    rig = paper_rig(scale=s.scale, faces=("front",))
    cams = list(rig.cameras)
    noise = CameraNoise()
    law = synthetic.ModifiedHyperbola.kasaoka()
    cycle = synthetic.small_strain_cycles(law, n_cycles=1, photo_interval=s.cycle_interval)
    mono = synthetic.monotonic_undrained(
        law, eps_max=s.monotonic_max, intervals=s.monotonic_intervals
    )

    face = Face(name="front", cameras={c: rig.cameras[c] for c in cams}, cell=rig.cell)
    grid = TargetGrid(layout=specimen.grid, row_colour="red", column_colour="green")
    test = Test([face], grid=grid, tracker=HybridTracker(progress=False), chunk=25)

    t_render = t_measure = 0.0
    results = {}
    for name, deformation, times in (
        ("stationary", None, np.arange(s.n_stationary) * 10.0),
        ("cycle", cycle.deformation, cycle.times),
        ("monotonic", mono.deformation, mono.times),
    ):
        folder = out / "images" / name
        t0 = _time.perf_counter()
        _render(rig, specimen, deformation, times, folder, rng, noise)
        t1 = _time.perf_counter()
        results[name] = _measure(
            test, folder, cams, stationary=slice(None) if name == "stationary" else None
        )
        t_measure += _time.perf_counter() - t1
        t_render += t1 - t0
        log.info("%s: %d frames rendered and measured", name, len(times))

    # precision of the stationary series: relative displacement, raw
    prec = results["stationary"].precision.sel(reference="relative", window=1)
    precision = {a: float(prec[f"mean_sd_{a}"].mean()) for a in "xyz"}

    # stiffness: q from the test log, strain from the images (regression over H)
    summary_stiffness = {}
    curves = []
    for name, stage in (("cycle", cycle), ("monotonic", mono)):
        m = results[name]
        eps_img = _image_axial_strain(m)
        log_at = triaxial.align(stage.log, m.points["time"].values)
        q = np.asarray(triaxial.global_strains(log_at, H0=stage.height, D0=2 * stage.radius)["q"])
        eps_true = np.asarray(stage.truth["eps_a"].values)
        big = eps_true > 1e-4  # above 0.01 %: resolution is not the question there
        if name == "cycle":
            big &= np.arange(eps_true.size) <= int(np.argmax(eps_true))
        err = 100.0 * (eps_true[big] / eps_img[big] - 1.0)  # E_img / E_true - 1
        summary_stiffness[name] = {
            "frames": int(eps_true.size),
            "max_strain_percent": float(100 * eps_true.max()),
            "median_abs_stiffness_error_percent": float(np.median(np.abs(err))),
            "max_abs_stiffness_error_percent": float(np.max(np.abs(err))),
            "strain_rmse": float(np.sqrt(np.mean((eps_img - eps_true) ** 2))),
        }
        curves.append(xr.Dataset({"eps_a": ("time", eps_img), "q": ("time", q)}))

    curve = triaxial.degradation_curve(curves, min_strain=1e-5)
    m = results["monotonic"]
    m.to_netcdf(out / "results.nc")

    fig, axes = plt.subplots(1, 2, figsize=(11, 4.5), layout="constrained")
    plot.strain_map(m.strains, "eps_a", ax=axes[0], radius=specimen.radius)
    e = np.logspace(-5, np.log10(s.monotonic_max), 60)
    plot.degradation_curve(
        curve["eps_a"].values,
        curve["E_sec"].values,
        ax=axes[1],
        label="images",
        truth=(e, law.secant(e)),
    )
    fig.savefig(out / "demo.png", dpi=110)
    plt.close(fig)

    return {
        "out_dir": str(out),
        "cameras": cams,
        "scale": s.scale,
        "targets_tracked": int(np.isfinite(m.points["x"].isel(time=0)).sum()),
        "precision_relative_mm": precision,
        "stiffness": summary_stiffness,
        "seconds": {
            "render": round(t_render, 1),
            "measure": round(t_measure, 1),
            "total": round(_time.perf_counter() - clock, 1),
        },
        "files": ["results.nc", "demo.png"],
    }
