"""The report of a run: a folder of PNG figures drawn from a :class:`~stereotriax.rig.Measurement`.

:func:`write_report` draws what the measurement holds (figures whose data is absent are
skipped, with a log message):

* ``strain_map_<face>.png``: axial, radial and circumferential strain on the unrolled
  surface of each face, at chosen frames (:func:`stereotriax.plot.strain_map`);
* ``strain_uncertainty_<face>.png``: beside it, the random standard uncertainty of
  each element's strains at the last of those frames (a run with the uncertainty);
* ``axial_strain.png``: local axial strain (regression over ``H`` and over the middle
  third of ``H0``, face-averaged) and the external (ram) strain against time;
* ``q_strain.png``: deviator stress against the local and the external axial strain;
* ``stiffness.png``: secant Young's modulus against log axial strain, per frame and
  on the degradation curve's bins (error bars: their standard uncertainty, random and
  systematic in quadrature, when the run has it);
* ``precision.png``: the scatter of the stationary frames (1 sd per frame, mm);
* ``cell.txt``: the cell's pose each face looked through, as refined from the first
  frame, with its standard errors (:mod:`stereotriax.cellfit`), and the stereo guard's
  ratios.

matplotlib is imported only here, with the non-interactive Agg backend.
"""

from __future__ import annotations

import logging
import os
from collections.abc import Sequence
from pathlib import Path

import numpy as np

__all__ = ["cell_text", "default_frames", "report_figures", "write_report"]

log = logging.getLogger(__name__)


def default_frames(n: int, k: int = 3) -> tuple[int, ...]:
    """``k`` frames spread over a series of ``n`` (the last included), without repeats.

    Examples
    --------
    >>> default_frames(10)
    (3, 6, 9)
    >>> default_frames(1)
    (0,)
    """
    if n < 1:
        raise ValueError(f"n must be at least 1 frame; got {n}")
    picks = np.round(np.linspace(0, n - 1, k + 1)[1:]).astype(int) if n > 1 else [0]
    return tuple(dict.fromkeys(int(p) for p in picks))


def _time_axis(ds):
    t = ds["time"].values
    if np.issubdtype(t.dtype, np.datetime64):
        return (t - t[0]) / np.timedelta64(1, "s"), "time since the first photo (s)"
    return np.asarray(t, float), "time (s)"


def write_report(
    m,
    folder,
    *,
    frames: Sequence[int] | None = None,
    radius: float | None = None,
    dpi: int = 110,
) -> list[Path]:
    """Draw the report figures of a measurement into ``folder``.

    Parameters
    ----------
    m : stereotriax.rig.Measurement
        Results of :meth:`~stereotriax.rig.Test.measure`, ideally after
        :meth:`~stereotriax.rig.Measurement.analyse`.
    folder
        Output folder (created).
    frames
        Frame indices (negative counts from the end) of the strain maps; default three
        spread over the series (:func:`default_frames`).
    radius
        Specimen radius (mm): strain maps are drawn against arc length; default angle.
    dpi
        Resolution of the PNG files.

    Returns
    -------
    list of pathlib.Path
        The figures written, each atomically (drawn to a temporary file, then renamed
        over the old one): a reader, or ``stereotriax watch`` refreshing the report,
        never leaves half a PNG.
    """
    folder = Path(folder)
    figures = report_figures(m, frames=frames, radius=radius)
    folder.mkdir(parents=True, exist_ok=True)
    written = []
    for name, fig in figures.items():
        path = folder / f"{name}.png"
        tmp = path.with_name(f".{path.name}.{os.getpid()}.part")
        try:  # a reader never opens half a PNG
            fig.savefig(tmp, dpi=dpi, format="png")
            os.replace(tmp, path)
        finally:
            tmp.unlink(missing_ok=True)
        written.append(path)
    if getattr(m, "cell", None) is not None:
        (folder / "cell.txt").write_text(cell_text(m.cell))
        written.append(folder / "cell.txt")
    log.info("report: %d file(s) in %s", len(written), folder)
    return written


def report_figures(m, *, frames: Sequence[int] | None = None, radius: float | None = None):
    """The figures of the run report, by name, without writing them.

    Parameters are those of :func:`write_report`.

    Returns
    -------
    dict of str to matplotlib.figure.Figure
        ``strain_map_<face>``, ``strain_uncertainty_<face>`` (a run with its
        uncertainty), ``axial_strain``, ``q_strain``, ``stiffness`` and
        ``precision``, those the measurement has the data for; detached figures (no
        pyplot state, the user's backend left alone).
    """
    from stereotriax.plot import _Detached

    plt = _Detached()
    n = m.points.sizes["time"]
    if frames is None:
        frames = default_frames(n)
    bad = [f for f in frames if not -n <= int(f) < n]
    if bad:
        raise ValueError(f"frames {bad} are outside the series of {n} frames")
    figures = dict(_strain_maps(m, frames, radius, plt))
    for draw in (_axial_strain, _q_strain, _stiffness, _precision):
        fig = draw(m, plt)
        if fig is not None:
            figures[draw.__name__.strip("_")] = fig
    return figures


def cell_text(cell) -> str:
    """The ``cell`` group of a measurement in words: per face, the pose found.

    Examples
    --------
    >>> import xarray as xr
    >>> text = cell_text(xr.Dataset({"cell_fit_status": ("face", [1])}, coords={"face": ["a"]}))
    >>> text.splitlines()
    ['face a: the cell as typed (not refined)']
    """
    units = {"offset_x": "mm", "offset_z": "mm", "tilt_x": "deg", "tilt_z": "deg"}
    lines = []
    for face in cell["face"].values:
        c = cell.sel(face=face)
        if int(c["cell_fit_status"]) != 0:
            lines.append(f"face {face}: the cell as typed (not refined)")
            continue
        lines.append(
            f"face {face}: the cell's axis refined from the first frame "
            f"({int(c['cell_fit_targets'])} targets, residual {float(c['cell_residual_px']):.3g} "
            f"px, {float(c['cell_residual_nominal_px']):.3g} px through the typed cell), at "
            f"y = {float(c['cell_reference_height']):.1f} mm:"
        )
        held = "  (held as typed: these views cannot tell it from the water's index)"
        for p, u in units.items():
            lines.append(
                f"  {p:9s} {float(c[f'cell_{p}']):+.4f} +/- {float(c[f'cell_{p}_stderr']):.4f} "
                f"{u}{held if int(c[f'cell_{p}_held']) else ''}"
            )
        lines.append(
            f"  positions: +/- {float(c['cell_position_stderr']):.3f} mm (1 sd) from the pose; "
            f"guard ratio {float(c['miss_ratio_nominal']):.2g} through the typed cell, "
            f"{float(c['miss_ratio']):.2g} through the refined one"
        )
    return "\n".join(lines) + "\n"


def _strain_maps(m, frames, radius, plt):
    """``(name, figure)`` of each face's strain maps, and their uncertainty beside them.

    A row per component on one colour scale (the 1st to 99th percentile of the frames
    shown) with one bar, so the frames compare at a glance.
    """
    from stereotriax import plot

    names = ("eps_a", "eps_r", "eps_theta")
    for face in m.strains["face"].values:
        one = m.strains.sel(face=face)
        fig, axes = plt.subplots(
            len(names),
            len(frames),
            figsize=(3.9 * len(frames) + 1.0, 3.6 * len(names)),
            layout="constrained",
            squeeze=False,
        )
        for i, var in enumerate(names):
            shown = 100 * one[var].isel(time=[int(t) for t in frames]).values
            lo = hi = None  # a uniform or empty row: each map chooses its scale
            if np.isfinite(shown).any() and np.nanpercentile(shown, 99) > np.nanpercentile(
                shown, 1
            ):
                lo, hi = np.nanpercentile(shown, [1, 99])
            for j, t in enumerate(frames):
                bar = True if lo is None else (axes[i, :] if j == len(frames) - 1 else False)
                ax = plot.strain_map(
                    one, var, time=int(t), ax=axes[i, j], radius=radius, vmin=lo, vmax=hi,
                    colorbar=bar,
                )  # fmt: skip
                ax.set_title(f"{face}: {var} at frame {int(t) % one.sizes['time']}")
        yield f"strain_map_{face}", fig
        if all(f"{v}_random_error" in one for v in names):  # the uncertainty beside it
            t = int(frames[-1])  # the last map's frame: one row, the figure's cost a third
            fig, axes = plt.subplots(
                1, len(names), figsize=(4.2 * len(names), 3.6), layout="constrained",
                squeeze=False,
            )  # fmt: skip
            for j, var in enumerate(names):
                err = f"{var}_random_error"  # the bar's label short: the title says the rest
                short = one.assign({err: one[err].assign_attrs(long_name=f"sd of {var}")})
                ax = plot.strain_map(short, err, time=t, ax=axes[0, j], radius=radius)
                ax.set_title(f"{face}: random sd of {var}, frame {t % one.sizes['time']}")
            yield f"strain_uncertainty_{face}", fig


def _axial_strain(m, plt):
    if m.average is None:
        log.info("report: no axial-strain figure (run Measurement.analyse first)")
        return None
    t, label = _time_axis(m.average)
    fig, ax = plt.subplots(figsize=(6.5, 4.5), layout="constrained")
    reg = m.average["eps_a_regression"]
    for dom, text in (("whole", "local, regression over H"), ("middle_third", "local, H0/3")):
        ax.plot(t, 100 * reg.sel(domain=dom).values, ".-", ms=3, label=text)
    if m.global_strains is not None and "H0" in m.global_strains.attrs:
        ax.plot(t, 100 * m.global_strains["eps_a"].values, "k--", label="external (ram)")
    ax.set_xlabel(label)
    ax.set_ylabel("axial strain (%)")
    ax.legend()
    return fig


def _moduli_figure(m, plt, figure: str, draw):
    """A figure of ``m.stiffness`` drawn by ``draw(ax, stiffness)``, or None without moduli."""
    st = m.stiffness
    if st is None or "E_sec" not in st:
        log.info("report: no %s figure (no deviator stress: give a [log])", figure)
        return None
    fig, ax = plt.subplots(figsize=(6.5, 4.5), layout="constrained")
    draw(ax, st)
    return fig


def _q_strain(m, plt):
    from stereotriax import plot

    def draw(ax, st):
        for src in st["source"].values:
            plot.stress_strain(st["eps_a"].sel(source=src), st["q"], ax=ax, label=str(src))
        ax.set_ylabel("deviator stress increment q - q0 (kPa)")
        ax.legend()

    return _moduli_figure(m, plt, "q-strain", draw)


def _stiffness(m, plt):
    def draw(ax, st):
        for k, src in enumerate(st["source"].values):
            e = st["eps_a"].sel(source=src).values
            E = st["E_sec"].sel(source=src).values
            ok = np.isfinite(e) & np.isfinite(E) & (e > 0)
            colour = f"C{k}"
            ax.semilogx(100 * e[ok], E[ok], ".", ms=3, color=colour, alpha=0.5)
            if m.degradation is not None and src in m.degradation["source"].values:
                d = m.degradation.sel(source=src)
                ax.semilogx(100 * d["eps_a"], d["E_sec"], "o-", ms=4, color=colour, label=str(src))
                if "E_sec_random_error" in d:  # the bins' standard uncertainty, both parts
                    err = np.hypot(d["E_sec_random_error"], d["E_sec_systematic_error"])
                    ax.errorbar(100 * d["eps_a"], d["E_sec"], yerr=err, fmt="none",
                                ecolor=colour, capsize=2)  # fmt: skip
        ax.set_xlabel("axial strain (%)")
        ax.set_ylabel("secant Young's modulus E_sec (MPa)")
        ax.legend(title="bins (lines) and frames (dots)")

    return _moduli_figure(m, plt, "stiffness", draw)


def _precision(m, plt):
    if m.precision is None:
        log.info("report: no precision figure (no stationary frames named)")
        return None
    p = m.precision
    fig, ax = plt.subplots(figsize=(6.5, 4.5), layout="constrained")
    refs = list(p["reference"].values)
    wins = list(p["window"].values)
    width = 0.8 / (len(refs) * len(wins))
    k = 0
    for ref in refs:
        for w in wins:
            sd = [float(p[f"mean_sd_{a}"].sel(reference=ref, window=w).mean()) for a in "xyz"]
            ax.bar(np.arange(3) + k * width, np.array(sd) * 1e3, width, label=f"{ref}, {w}-frame")
            k += 1
    ax.set_xticks(np.arange(3) + 0.4 - width / 2, ["x", "y", "z"])
    ax.set_ylabel("1 sd of displacement (um)")
    ax.set_title(f"precision over {p.attrs.get('n_frames', '?')} stationary frames")
    ax.legend()
    return fig
