"""Figures for papers: strain maps on the unrolled surface, profiles, stiffness curves.

matplotlib is imported only when a function here is called. Every function takes an
optional ``ax`` and returns it, so figures compose; strain is shown in per cent.
"""

from __future__ import annotations

import numpy as np
import xarray as xr

__all__ = ["degradation_curve", "displacement_profile", "strain_map", "stress_strain"]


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
    ax=None,
    radius: float | None = None,
    cmap: str = "viridis",
    vmin: float | None = None,
    vmax: float | None = None,
):
    """Map one strain component on the unrolled specimen surface (paper Figs. 12, 18).

    Parameters
    ----------
    strains
        Output of :meth:`stereotriax.strain.StrainMesh.strains`: ``variable`` over
        ``(time, [face,] element)`` with coordinates ``Y0`` and ``theta0``.
    variable
        ``"eps_a"``, ``"eps_r"``, ``"eps_theta"`` or any other element variable.
    time
        Position along ``time`` to show (default: the last frame).
    radius
        If given, the horizontal axis is the arc length ``radius * theta0`` in mm;
        otherwise the angle in degrees. Angles are unrolled about the mean direction
        of the elements shown, so a face never splits at the +/- pi seam.

    Returns
    -------
    matplotlib.axes.Axes
    """
    if variable not in strains:
        raise KeyError(f"{variable!r} is not in the strains Dataset: {list(strains.data_vars)}")
    ax = _axes(ax)
    frame = strains.isel(time=time) if "time" in strains[variable].dims else strains
    value = np.ravel(100.0 * frame[variable].values)
    y0 = np.ravel(np.broadcast_to(frame["Y0"].values, frame[variable].shape))
    th = np.ravel(np.broadcast_to(frame["theta0"].values, frame[variable].shape))
    ok = np.isfinite(value) & np.isfinite(y0) & np.isfinite(th)
    # unroll about the mean direction of the elements shown, so that a face centred
    # on theta = pi (the front) does not split at the +/- pi seam
    centre = np.angle(np.mean(np.exp(1j * th[ok]))) if ok.any() else 0.0
    th = (th - centre + np.pi) % (2 * np.pi) - np.pi + centre
    horizontal = radius * th if radius is not None else np.degrees(th)
    if ok.sum() >= 3:
        # shared limits give shared contour levels, so panels compare at a glance
        levels = 20
        if vmin is not None and vmax is not None:
            levels = np.linspace(vmin, vmax, 21)
        from matplotlib.tri import Triangulation

        tri = Triangulation(horizontal[ok], y0[ok])
        # drop the long, thin triangles Delaunay adds along the hull: they would paint
        # strain where there is no element
        xy = np.stack([tri.x, tri.y], axis=1)[tri.triangles]  # (n_tri, 3, 2)
        edges = np.linalg.norm(xy - np.roll(xy, 1, axis=1), axis=2).max(axis=1)
        tri.set_mask(edges > 2.5 * np.median(edges))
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
        ax.figure.colorbar(
            art, ax=ax, label=f"{strains[variable].attrs.get('long_name', variable)} (%)"
        )
    ax.set_xlabel("arc length (mm)" if radius is not None else "angle about the axis (deg)")
    ax.set_ylabel("initial height Y0 (mm)")
    ax.set_title(f"{variable} at time index {time}")
    return ax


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
