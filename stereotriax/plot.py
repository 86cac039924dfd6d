"""Figures for papers: strain maps on the unrolled surface, profiles, stiffness curves.

matplotlib is imported only when a function here is called. Every function takes an
optional ``ax`` and returns it, so figures compose; strain is shown in per cent.
"""

from __future__ import annotations

import numpy as np
import xarray as xr

__all__ = ["degradation_curve", "displacement_profile", "strain_map", "stress_strain"]


class _Detached:
    """pyplot's ``subplots`` and ``close`` for figures that no pyplot backend sees.

    Library code that writes figures to files (the run report, the demo) draws on these:
    it never switches the user's backend (a notebook's inline figures stay on) and never
    adds figures to their pyplot state.
    """

    @staticmethod
    def subplots(nrows=1, ncols=1, *, figsize=None, layout=None, squeeze=True, **kwargs):
        from matplotlib.figure import Figure

        fig = Figure(figsize=figsize, layout=layout)
        return fig, fig.subplots(nrows, ncols, squeeze=squeeze, **kwargs)

    @staticmethod
    def close(fig) -> None:  # a detached figure is freed with its last reference
        del fig


def _axes(ax):
    if ax is None:
        import matplotlib.pyplot as plt

        _, ax = plt.subplots(figsize=(6, 4.5), layout="constrained")
    return ax


def strain_map(
    strains: xr.Dataset,
    variable: str = "eps_a",
    *,
    time=-1,
    face: str | None = None,
    ax=None,
    radius: float | None = None,
    cmap: str | None = None,
    vmin: float | None = None,
    vmax: float | None = None,
    centre=None,
    noise: float | None = None,
    title: str | None = None,
):
    """Map one strain component on the unrolled specimen surface (paper Figs. 12, 18).

    Parameters
    ----------
    strains
        Output of :meth:`stereotriax.strain.StrainMesh.strains`: ``variable`` over
        ``(time, [face,] element)`` with coordinates ``Y0`` and ``theta0`` (and
        ``row``, ``col`` of the elements, used to fill only between neighbours).
    variable
        ``"eps_a"``, ``"eps_r"``, ``"eps_theta"`` or any other element variable.
    time
        Position along ``time`` to show (default: the last frame).
    face
        The face to show, when ``strains`` has a ``face`` dimension (default: all of
        them, which suits one face).
    radius
        If given, the horizontal axis is the arc length ``radius * (theta0 - centre)``
        in mm, measured from the centre of the face shown; otherwise the angle from
        that centre in degrees. The centre is the mean direction of the elements, so a
        face never splits at the +/- pi seam.
    cmap
        Colour map; default ``"RdBu_r"`` (diverging) with ``centre``, else
        ``"viridis"``.
    vmin, vmax
        Colour limits in per cent (shared limits give shared contour levels, so panels
        compare at a glance). They override ``centre``.
    centre : None, "mean" or float
        Centre the colour scale: on the mean of the map (``"mean"``) or on a value (a
        fraction, as the strains). The half-range is the larger of four times
        ``noise`` and the 98th percentile of the deviations from the centre, so a map
        whose variations are within the noise shows pale colours, not stripes.
    noise
        The measured noise of one element's ``variable`` (standard deviation, a
        fraction, e.g. from stationary frames or from the strain precision of a test);
        stated in the figure and marked on the colour bar as +/- one standard
        deviation about the centre.
    title
        Axes title. Default: the variable's long name, the face, the stage (``stage``
        attribute, if any) and the time (``elapsed`` seconds or the ``time`` value).

    Returns
    -------
    matplotlib.axes.Axes

    Examples
    --------
    The call for a stage's last frame, with the noise measured on a stationary series::

        plot.strain_map(m.strains, "eps_a", face="front", radius=37.5, centre="mean",
                        noise=float(sd), title="axial strain, front face, shearing, 12 h")
    """
    if variable not in strains:
        raise KeyError(f"{variable!r} is not in the strains Dataset: {list(strains.data_vars)}")
    if isinstance(centre, str) and centre != "mean":
        raise ValueError(f"centre must be None, 'mean' or a number; got {centre!r}")
    if noise is not None and not (np.isfinite(noise) and noise >= 0):
        raise ValueError(f"noise must be a non-negative strain (a fraction); got {noise!r}")
    ax = _axes(ax)
    frame = strains.isel(time=time) if "time" in strains[variable].dims else strains
    if face is not None:
        if "face" not in frame.dims:
            raise ValueError(f"face={face!r} given but the strains have no 'face' dimension")
        frame = frame.sel(face=[face])
    da = frame[variable]
    value = np.ravel(100.0 * da.values)
    y0 = np.ravel(np.broadcast_to(frame["Y0"].values, da.shape))
    th = np.ravel(np.broadcast_to(frame["theta0"].values, da.shape))
    lattice = None
    if "row" in frame.coords and "col" in frame.coords:
        lattice = np.stack(
            [
                np.ravel(np.broadcast_to(frame["row"].values, da.shape)),
                np.ravel(np.broadcast_to(frame["col"].values, da.shape)),
            ],
            axis=-1,
        )
    ok = np.isfinite(value) & np.isfinite(y0) & np.isfinite(th)
    # unroll about the mean direction of the elements shown, so that a face centred
    # on theta = pi (the front) does not split at the +/- pi seam, and measure from it
    mid = np.angle(np.mean(np.exp(1j * th[ok]))) if ok.any() else 0.0
    th = (th - mid + np.pi) % (2 * np.pi) - np.pi
    horizontal = radius * th if radius is not None else np.degrees(th)
    mean = float(np.mean(value[ok])) if ok.any() else np.nan
    if centre is not None and vmin is None and vmax is None and ok.any():
        c = mean if centre == "mean" else 100.0 * float(centre)
        half = float(np.percentile(np.abs(value[ok] - c), 98))
        if noise is not None:
            half = max(half, 4 * 100.0 * noise)
        half = half if half > 0 else 1e-6
        vmin, vmax = c - half, c + half
    cmap = cmap or ("RdBu_r" if centre is not None else "viridis")
    long_name = strains[variable].attrs.get("long_name", variable)
    if ok.sum() >= 3:
        levels = 20
        if vmin is not None and vmax is not None:
            levels = np.linspace(vmin, vmax, 21)
        tri = _triangulation(horizontal[ok], y0[ok], None if lattice is None else lattice[ok])
        art = ax.tricontourf(
            tri,
            value[ok],
            levels=levels,
            cmap=cmap,
            vmin=vmin,
            vmax=vmax,
            extend="both" if vmin is not None and vmax is not None else "neither",
        )
        ax.plot(horizontal[ok], y0[ok], "k.", ms=1.5, alpha=0.4)
        bar = ax.figure.colorbar(art, ax=ax, label=f"{long_name} (%)")
        if vmin is not None and vmax is not None:
            bar.set_ticks(np.linspace(vmin, vmax, 5), labels=[
                f"{t:.3g}" for t in np.linspace(vmin, vmax, 5)
            ])  # fmt: skip
        if noise is not None:
            c = mean if centre in (None, "mean") else 100.0 * float(centre)
            for level in (c - 100.0 * noise, c + 100.0 * noise):
                bar.ax.axhline(level, color="k", lw=1.0, ls="--")
        note = f"face mean {mean:.3g} %"
        if noise is not None:
            note += f", noise +/-{100.0 * noise:.2g} % (1 sd, dashed on the scale)"
        ax.text(
            0.01, 0.01, note, transform=ax.transAxes, fontsize=8, va="bottom",
            bbox={"facecolor": "white", "alpha": 0.8, "lw": 0},
        )  # fmt: skip
    ax.set_xlabel(
        "arc length from the face centre (mm)"
        if radius is not None
        else "angle from the face centre (deg)"
    )
    ax.set_ylabel("initial height Y0 (mm)")
    ax.set_title(title if title is not None else _default_title(frame, long_name, face, time))
    return ax


def _default_title(frame: xr.Dataset, long_name: str, face, time) -> str:
    parts = [long_name]
    faces = [face] if face is not None else list(np.atleast_1d(frame.coords.get("face", [])))
    if len(faces) == 1:
        parts.append(f"{faces[0]} face")
    if frame.attrs.get("stage"):
        parts.append(str(frame.attrs["stage"]))
    if "elapsed" in frame.coords and frame["elapsed"].size == 1:
        parts.append(_elapsed(float(frame["elapsed"])))
    elif "time" in frame.coords and frame["time"].size == 1:
        t = frame["time"].values
        if np.issubdtype(t.dtype, np.datetime64):
            parts.append(str(np.datetime_as_string(t, unit="m")).replace("T", " "))
        else:
            parts.append(_elapsed(float(t)))
    else:
        parts.append(f"frame {time}")
    return ", ".join(parts)


def _elapsed(seconds: float) -> str:
    if abs(seconds) >= 7200:
        return f"t = {seconds / 3600:.3g} h"
    if abs(seconds) >= 120:
        return f"t = {seconds / 60:.3g} min"
    return f"t = {seconds:.3g} s"


def _unwrap_columns(col: np.ndarray, x: np.ndarray) -> np.ndarray:
    """Column labels made consecutive across a wrap (e.g. ... 46, 47, 0, 1 ...).

    Global column labels count round the perimeter and restart inside a face; ordered
    by position, each step between present labels is taken modulo the label range.
    """
    labels = np.unique(col)
    if labels.size < 2:
        return col
    order = labels[np.argsort([np.mean(x[col == c]) for c in labels])]
    n = int(labels.max() - labels.min() + 1)
    steps = np.diff(order) % n
    unwrapped = dict(zip(order, np.concatenate([[0], np.cumsum(steps)]), strict=True))
    return np.array([unwrapped[c] for c in col])


def _triangulation(x: np.ndarray, y: np.ndarray, lattice):
    """Triangles between neighbouring elements, for ``tricontourf``.

    With the elements' ``(row, col)`` labels the triangles are those of the label
    lattice (a Delaunay triangulation of ``(col, row)``, columns unwrapped), drawn at the
    elements' positions ``(x, y)``: the filled area is the union of the cells between
    neighbouring element centres, its edges follow the outermost elements (a staggered
    grid's edge zigzags by half a column, no more), and a triangle whose labels span
    more than one row or column (a missing element, a filter-paper strip) is masked, so
    a gap stays a clean hole. Without labels, the Delaunay triangles of ``(x, y)`` with
    an edge longer than 2.5 times the median longest edge are masked.
    """
    from matplotlib.tri import Triangulation

    if lattice is not None:
        lattice = np.array(lattice, dtype=np.int64)
        lattice[:, 1] = _unwrap_columns(lattice[:, 1], x)
        try:
            labels = Triangulation(lattice[:, 1].astype(float), lattice[:, 0].astype(float))
        except (ValueError, RuntimeError):  # collinear labels (one row or one column)
            labels = None
        if labels is not None:
            lab = lattice[labels.triangles]  # (n_tri, 3, 2)
            spread = lab.max(axis=1) - lab.min(axis=1)
            tri = Triangulation(x, y, triangles=labels.triangles)
            tri.set_mask((spread > 1).any(axis=1))
            return tri
    tri = Triangulation(x, y)
    xy = np.stack([tri.x, tri.y], axis=1)[tri.triangles]  # (n_tri, 3, 2)
    edges = np.linalg.norm(xy - np.roll(xy, 1, axis=1), axis=2).max(axis=1)
    tri.set_mask(edges > 2.5 * np.median(edges))
    return tri


def displacement_profile(disp: xr.DataArray, *, times=None, ax=None, label: str = "dy"):
    """Plot a displacement profile against initial height (paper Fig. 16).

    ``disp`` is a displacement (mm) over ``(time, target)`` or ``(time, face, target)``
    with a ``Y0`` coordinate; one line per requested time index.
    """
    ax = _axes(ax)
    times = range(disp.sizes["time"]) if times is None else times
    for t in times:
        frame = disp.isel(time=t)
        y0 = np.ravel(np.broadcast_to(frame["Y0"].values, frame.shape))
        d = np.ravel(frame.values)
        order = np.argsort(y0)
        ax.plot(d[order] * 1e3, y0[order], ".", ms=3, label=f"t[{t}]")
    ax.set_xlabel(f"{label} (um)")
    ax.set_ylabel("initial height Y0 (mm)")
    return ax


def stress_strain(eps_a, q, *, ax=None, label: str | None = None, **kwargs):
    """Deviator stress ``q`` (kPa) against axial strain in per cent."""
    ax = _axes(ax)
    ax.plot(100.0 * np.asarray(eps_a), np.asarray(q), label=label, **kwargs)
    ax.set_xlabel("axial strain (%)")
    ax.set_ylabel("deviator stress q (kPa)")
    return ax


def degradation_curve(eps, E, *, ax=None, label: str | None = None, truth=None, **kwargs):
    """Secant stiffness (MPa) against axial strain (%) on a log axis (paper Fig. 21).

    ``truth`` is an optional ``(eps, E)`` pair drawn as a line for comparison.
    """
    ax = _axes(ax)
    eps = np.asarray(eps, dtype=float)
    E = np.asarray(E, dtype=float)
    ok = np.isfinite(eps) & np.isfinite(E) & (eps > 0)
    ax.semilogx(100.0 * eps[ok], E[ok], "o", ms=3, label=label, **kwargs)
    if truth is not None:
        te, tE = (np.asarray(a, dtype=float) for a in truth)
        ax.semilogx(100.0 * te, tE, "k-", lw=1, label="truth")
    ax.set_xlabel("axial strain (%)")
    ax.set_ylabel("secant Young's modulus (MPa)")
    if label is not None or truth is not None:
        ax.legend()
    return ax
