"""Figures for papers: strain maps on the unrolled surface, profiles, stiffness curves.

matplotlib is imported only when a function here is called. Every function takes an
optional ``ax`` and returns it, so figures compose; strain is shown in per cent.
"""

from __future__ import annotations

import numpy as np
import xarray as xr

__all__ = [
    "degradation_curve",
    "displacement_profile",
    "figure_problems",
    "strain_map",
    "stress_strain",
]


class _Detached:
    """pyplot's ``subplots`` for figures that no pyplot backend sees.

    Library code that writes figures to files (the run report, the demo) draws on these:
    it never switches the user's backend (a notebook's inline figures stay on) and never
    adds figures to their pyplot state; a detached figure is freed with its last
    reference.
    """

    @staticmethod
    def subplots(nrows=1, ncols=1, *, figsize=None, layout=None, squeeze=True, **kwargs):
        from matplotlib.figure import Figure

        fig = Figure(figsize=figsize, layout=layout)
        return fig, fig.subplots(nrows, ncols, squeeze=squeeze, **kwargs)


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
    colorbar=True,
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
    colorbar : bool or sequence of Axes
        ``True``: a colour bar beside this map; ``False``: none; axes: one bar beside
        all of them, for maps that share a scale (draw them with the same ``vmin`` and
        ``vmax``, and give the axes with the last one).

    Returns
    -------
    matplotlib.axes.Axes

    Notes
    -----
    The map fills the union of the elements' quads (:doc:`/conventions`): its sides are
    the grid's, straight where the grid is, with holes where elements are missing
    (a filter-paper strip). Between the element centres the colour is interpolated
    linearly over the triangles of lattice neighbours; in the band of half an element
    between the outermost centres and the outline it is the value at the nearest point
    of those triangles' edge. The dots are the element centres.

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
    elif (
        vmin is None
        and vmax is None
        and ok.any()
        and np.ptp(value[ok]) <= 1e-9 * max(1, abs(mean))
    ):
        vmin, vmax = mean - 1e-4, mean + 1e-4  # a uniform map (a reference frame): pale
    cmap = cmap or ("RdBu_r" if centre is not None else "viridis")
    long_name = strains[variable].attrs.get("long_name", variable)
    if ok.sum() >= 3:
        levels = 20
        if vmin is not None and vmax is not None:
            levels = np.linspace(vmin, vmax, 21)
        style = {
            "levels": levels,
            "cmap": cmap,
            "vmin": vmin,
            "vmax": vmax,
            "extend": "both" if vmin is not None and vmax is not None else "neither",
        }
        layout = strains.attrs.get("layout", "square")
        sub = None if lattice is None else lattice[ok]
        art = _fill_outline(ax, horizontal[ok], y0[ok], value[ok], sub, layout, style)
        if art is None:  # no lattice labels, or labels that do not map to the places
            tri = _triangulation(horizontal[ok], y0[ok], sub)
            art = ax.tricontourf(tri, value[ok], **style)
        ax.plot(horizontal[ok], y0[ok], "k.", ms=1.5, alpha=0.4)
        if colorbar is not False:
            beside = ax if colorbar is True else colorbar
            bar = ax.figure.colorbar(art, ax=beside, label=f"{long_name} (%)")
            if vmin is not None and vmax is not None:
                ticks, labels = _scale_ticks(vmin, vmax)
                bar.set_ticks(ticks, labels=labels)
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
    """The variable's long name over the face, the stage and the time (two lines)."""
    parts = []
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
    return f"{long_name}\n" + ", ".join(parts)


def _elapsed(seconds: float) -> str:
    if abs(seconds) >= 7200:
        return f"t = {seconds / 3600:.3g} h"
    if abs(seconds) >= 120:
        return f"t = {seconds / 60:.3g} min"
    return f"t = {seconds:.3g} s"


def _unwrap_columns(col: np.ndarray, x: np.ndarray) -> np.ndarray:
    """Column labels made consecutive across a wrap (e.g. ... 46, 47, 0, 1 ...).

    Global column labels count round the perimeter and restart inside a face. Ordered
    by position ``x``, a step between present labels against the sense of the others is
    a wrap: it counts as many columns as its distance in ``x`` spans at the pitch of
    the other steps (a column missing at the wrap stays missing). Labels that never
    wrap are returned as they are.
    """
    labels, which = np.unique(col, return_inverse=True)
    if labels.size < 2:
        return col
    mean_x = np.bincount(which, weights=x) / np.bincount(which)
    order = np.argsort(mean_x)
    steps = np.diff(labels[order]).astype(float)
    gaps = np.diff(mean_x[order])
    sense = 1.0 if np.median(steps) >= 0 else -1.0  # labels may run against x
    wraps = sense * steps <= 0
    if not wraps.any():
        return col
    pitch = np.median(gaps[~wraps] / np.abs(steps[~wraps])) if (~wraps).any() else 1.0
    steps[wraps] = sense * np.maximum(1, np.round(gaps[wraps] / pitch))
    unwrapped = np.empty(labels.size, dtype=np.int64)
    unwrapped[order] = labels[order[0]] + np.concatenate([[0], np.cumsum(steps)]).astype(np.int64)
    return unwrapped[which]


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


def _scale_ticks(vmin: float, vmax: float) -> tuple[np.ndarray, list[str]]:
    """Round ticks between ``vmin`` and ``vmax`` and their labels, exact and distinct.

    The labels carry as many decimals as the ticks need, no offset: a scale from
    14.97 to 15.03 % reads 14.98, 15.00, 15.02, not 15, 15, 15.

    >>> _scale_ticks(14.97, 15.03)[1]
    ['14.98', '15.00', '15.02']
    >>> _scale_ticks(-0.23, 0.23)[1]
    ['-0.2', '-0.1', '0.0', '0.1', '0.2']
    """
    from matplotlib.ticker import MaxNLocator

    ticks = MaxNLocator(nbins=5, steps=[1, 2, 2.5, 5, 10]).tick_values(vmin, vmax)
    span = vmax - vmin
    ticks = ticks[(ticks >= vmin - 1e-9 * span) & (ticks <= vmax + 1e-9 * span)]
    step = float(np.min(np.diff(ticks))) if ticks.size > 1 else max(abs(vmax), 1.0)
    decimals = 0
    while decimals < 12 and np.any(np.abs(np.round(ticks, decimals) - ticks) > 1e-6 * step):
        decimals += 1
    labels = [f"{t:.{decimals}f}" for t in ticks]
    return ticks, [t[1:] if t.startswith("-") and float(t) == 0 else t for t in labels]


def _lattice_places(lattice: np.ndarray, x: np.ndarray, layout: str):
    """Where each element's quad lies on the grid's lattice, in lattice units.

    ``lattice`` (n, 2) holds the elements' ``(row, col)`` (of node 1, the lower-left
    corner; columns unwrapped here), ``x`` (n,) their horizontal places (to order
    wrapped columns). Returns ``(u0, v0, du, dv)``: the quads' lower-left corners
    ``(u0, v0)`` (n,) and their size ``du`` x ``dv`` (the ``StrainMesh`` quad: one
    row and column step, two rows in a staggered grid, whose odd rows sit half a
    column to the right when each row numbers its own columns).
    """
    row = lattice[:, 0].astype(np.int64)
    col = _unwrap_columns(lattice[:, 1].astype(np.int64), x)
    order = np.lexsort((col, row))
    same = np.diff(row[order]) == 0
    steps = np.diff(col[order])[same]
    du = int(steps[steps > 0].min()) if (steps > 0).any() else 1
    staggered = layout == "staggered"
    shift = 0.5 if staggered and du == 1 else 0.0
    return col + shift * (row % 2), row.astype(float), du, 2 if staggered else 1


def _fill_outline(ax, x, y, value, lattice, layout: str, style: dict):
    """Fill the map over the union of the elements' quads: the grid's true outline.

    The element centres ``(x, y)`` (n,) carry ``value`` (n,); their ``lattice``
    labels place each element's quad (:func:`_lattice_places`). An affine map from
    the lattice to ``(x, y)``, fitted to the centres, draws the quads' union: straight
    sides where the grid is straight (the hull of the centres of a staggered grid is a
    saw tooth), holes where elements are missing. Inside the neighbour triangles of
    the centres the value is interpolated linearly (as ``tricontourf``); in the band of
    half an element between the outermost centres and the outline it is the value at
    the nearest point of the triangles' edge (or of a lone element). Returns the
    ``ContourSet``, or None when there are no labels or they do not map to the places
    (then the caller falls back to the triangles alone).
    """
    if lattice is None or len(x) < 3:
        return None
    u0, v0, du, dv = _lattice_places(lattice, x, layout)
    uc, vc = u0 + du / 2, v0 + dv / 2
    design = np.stack([uc, vc, np.ones_like(uc)], axis=1)
    coef, _, rank, _ = np.linalg.lstsq(design, np.stack([x, y], axis=1), rcond=None)
    pitch = min(np.hypot(*coef[0]), np.hypot(*coef[1]))
    misfit = np.sqrt(np.mean(np.sum((design @ coef - np.stack([x, y], 1)) ** 2, axis=1)))
    if rank < 3 or not misfit < 0.25 * pitch:
        return None
    k = 8  # samples per lattice unit (even: quad edges fall on samples)
    us = np.arange(round((np.max(u0 + du) - u0.min()) * k) + 1) / k + u0.min()
    vs = np.arange(round((np.max(v0 + dv) - v0.min()) * k) + 1) / k + v0.min()
    U, V = np.meshgrid(us, vs)
    inside = _in_quads(U, V, u0, v0, du, dv)
    Z = np.full(U.shape, np.nan)
    Z[inside] = _extend(uc, vc, value, lattice, du, U[inside], V[inside])
    X = coef[0, 0] * U + coef[1, 0] * V + coef[2, 0]
    Y = coef[0, 1] * U + coef[1, 1] * V + coef[2, 1]
    return ax.contourf(X, Y, np.ma.masked_invalid(Z), corner_mask=False, **style)


def _in_quads(U, V, u0, v0, du, dv) -> np.ndarray:
    """Which lattice points ``(U, V)`` lie in or on a quad ``[u0, u0 + du] x [v0, v0 + dv]``.

    The quads' corners lie on a lattice of half units.
    """
    lo_u, lo_v = u0.min(), v0.min()
    shape = (round(2 * (np.max(u0) - lo_u)) + 2 * du, round(2 * (np.max(v0) - lo_v)) + 2 * dv)
    occ = np.zeros(shape, dtype=bool)
    i0 = np.round(2 * (u0 - lo_u)).astype(int)
    j0 = np.round(2 * (v0 - lo_v)).astype(int)
    di, dj = np.meshgrid(np.arange(2 * du), np.arange(2 * dv), indexing="ij")
    occ[i0[:, None] + di.ravel(), j0[:, None] + dj.ravel()] = True
    cu, cv = 2 * (U - lo_u), 2 * (V - lo_v)
    hit = np.zeros(U.shape, dtype=bool)
    for ei in (-1e-6, 1e-6):  # a point on a cell's edge belongs to the cells on both sides
        for ej in (-1e-6, 1e-6):
            i, j = np.floor(cu + ei).astype(int), np.floor(cv + ej).astype(int)
            valid = (i >= 0) & (i < occ.shape[0]) & (j >= 0) & (j < occ.shape[1])
            hit[valid] |= occ[i[valid], j[valid]]
    return hit


def _extend(uc, vc, value, lattice, du, u, v) -> np.ndarray:
    """``value`` at the element centres ``(uc, vc)``, interpolated at points ``(u, v)``.

    Linear inside the triangles between lattice neighbours (labels one row and one
    column step apart at most). Beyond them, from the nearest outer edge: the plane of
    its triangle carried on (a gradient along the outline stays a gradient, no saw
    tooth in colour), within the range of the values; from a segment between
    neighbours that no triangle holds (a lone column) or a lone element, the value at
    its nearest point.
    """
    from matplotlib.tri import LinearTriInterpolator, Triangulation

    out = np.full(u.shape, np.nan)
    segments, owner = np.zeros((0, 2), dtype=int), np.zeros(0, dtype=int)
    planes = np.zeros((0, 3))
    try:
        tri = Triangulation(uc, vc)
    except (ValueError, RuntimeError):  # collinear centres: one row or one column
        tri = None
    if tri is not None:
        spread = np.ptp(lattice[tri.triangles], axis=1)  # (n_tri, 2): rows, columns
        keep = (spread[:, 0] <= 1) & (spread[:, 1] <= du)
        if keep.any():
            tri.set_mask(~keep)
            out = np.ma.filled(LinearTriInterpolator(tri, value)(u, v), np.nan)
        every = np.sort(tri.triangles[:, [0, 1, 1, 2, 2, 0]].reshape(-1, 2), axis=1)
        edges, which = np.unique(every, axis=0, return_inverse=True)
        which = np.ravel(which)
        kept = np.repeat(keep, 3)
        held = np.bincount(which[kept], minlength=len(edges))
        by = np.full(len(edges), -1)
        by[which[kept]] = np.flatnonzero(kept) // 3  # the kept triangle an edge is on
        step = np.abs(lattice[edges[:, 0]] - lattice[edges[:, 1]])
        outer = ((step[:, 0] <= 1) & (step[:, 1] <= du)) & (held < 2)
        segments, owner = edges[outer], by[outer]  # outer edges, and lone neighbours
        # the plane value = a u + b v + c of every triangle (masked ones: never used)
        corners = np.stack(
            [uc[tri.triangles], vc[tri.triangles], np.ones(tri.triangles.shape)], -1
        )
        corners[~keep] = np.eye(3)
        planes = np.linalg.solve(corners, value[tri.triangles][..., None])[..., 0]
    away = ~np.isfinite(out)
    if away.any():
        out[away] = _beyond(uc, vc, value, segments, owner, planes, tri, u[away], v[away])
    return out


def _beyond(uc, vc, value, segments, owner, planes, tri, u, v) -> np.ndarray:
    """The values at points ``(u, v)`` outside the triangles (see :func:`_extend`)."""
    alone = np.setdiff1d(np.arange(uc.size), segments.ravel())
    if tri is not None and tri.mask is not None:
        alone = np.setdiff1d(alone, tri.triangles[~tri.mask].ravel())
    segments = np.concatenate([segments, np.stack([alone, alone], axis=1)])  # a point
    owner = np.concatenate([owner, np.full(alone.size, -1)])
    p = np.stack([u, v], axis=1)[:, None, :]  # (m, 1, 2)
    a = np.stack([uc[segments[:, 0]], vc[segments[:, 0]]], axis=1)[None]  # (1, s, 2)
    ab = np.stack([uc[segments[:, 1]], vc[segments[:, 1]]], axis=1)[None] - a
    length2 = np.sum(ab**2, axis=-1)
    t = np.clip(np.sum((p - a) * ab, axis=-1) / np.where(length2 > 0, length2, 1.0), 0, 1)
    best = np.argmin(np.sum((a + t[..., None] * ab - p) ** 2, axis=-1), axis=1)  # (m,)
    tb = t[np.arange(best.size), best]
    out = (1 - tb) * value[segments[best, 0]] + tb * value[segments[best, 1]]
    on = owner[best] >= 0
    if on.any():
        c = planes[owner[best][on]]
        carried = c[:, 0] * u[on] + c[:, 1] * v[on] + c[:, 2]
        out[on] = np.clip(carried, value.min(), value.max())
    return out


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


# --------------------------------------------------------------------------------------
# legibility check
# --------------------------------------------------------------------------------------


def figure_problems(fig, *, outside: bool = True, tolerance: float = 0.5) -> list[str]:
    """What keeps a drawn figure from standing in a paper, as sentences (empty: none).

    The figure is drawn (without rendering pixels), then the boxes of its text are
    compared: suptitle and figure texts, every visible axes' titles, axis labels, offset
    texts (``1e-5``), tick labels (colour bars' included: they are axes), texts and
    legends. Reported are

    * two boxes that overlap by more than ``tolerance`` points both ways (titles running
      into each other, a tick label under an axis label);
    * one axis whose drawn tick labels repeat a text (ticks that round to one label:
      too few digits and no offset);
    * with ``outside``, a box that leaves the figure (cut off in a saved file; a
      notebook's inline display crops to the drawn content, so pass ``False`` there).

    Parameters
    ----------
    fig : matplotlib.figure.Figure
        Any figure, pyplot's or detached.
    outside
        Also report text that leaves the figure's area.
    tolerance
        Overlap (and excursion) tolerated, in points.

    Returns
    -------
    list of str
        One sentence per problem, naming the texts and their axes.

    Examples
    --------
    >>> from matplotlib.figure import Figure
    >>> fig = Figure(figsize=(3, 2), layout="constrained")
    >>> ax = fig.subplots()
    >>> _ = ax.plot([0.0, 1.0], [15.001, 15.004])
    >>> _ = ax.set_yticks([15.001, 15.002, 15.003], labels=["15", "15", "15"])
    >>> figure_problems(fig)
    ["repeated tick labels on the y axis of axes 0: '15' x 3"]
    """
    fig.draw_without_rendering()
    renderer = fig._get_renderer()
    items = _text_items(fig)
    problems = []
    for where, axis in _tick_axes(fig):
        texts = [t.get_text().strip() for t in _drawn_tick_labels(axis)]
        texts = [t for t in texts if t]
        counts = {t: texts.count(t) for t in dict.fromkeys(texts)}
        twice = [f"{t!r} x {n}" for t, n in counts.items() if n > 1]
        if twice:
            problems.append(f"repeated tick labels on the {where}: " + ", ".join(twice))
    if not items:
        return problems
    names = [name for name, _ in items]
    box = np.array([list(np.ravel(a.get_window_extent(renderer).get_points())) for _, a in items])
    tol = tolerance * fig.dpi / 72.0
    wide = np.minimum(box[:, None, 2], box[None, :, 2]) - np.maximum(
        box[:, None, 0], box[None, :, 0]
    )
    high = np.minimum(box[:, None, 3], box[None, :, 3]) - np.maximum(
        box[:, None, 1], box[None, :, 1]
    )
    hit = np.triu((wide > tol) & (high > tol), k=1)
    for i, j in zip(*np.nonzero(hit), strict=True):
        problems.append(f"overlapping text: {names[i]} and {names[j]}")
    if outside:
        w, h = fig.bbox.width, fig.bbox.height
        out = (
            (box[:, 0] < -tol) | (box[:, 1] < -tol) | (box[:, 2] > w + tol) | (box[:, 3] > h + tol)
        )
        problems += [f"text outside the figure: {names[i]}" for i in np.flatnonzero(out)]
    return problems


def _axes_name(fig, ax) -> str:
    k = fig.axes.index(ax)
    bar = getattr(ax, "_colorbar", None)
    if bar is not None and getattr(bar, "ax", None) is ax:
        return f"the colour bar axes {k}"
    return f"axes {k}"


def _tick_axes(fig):
    """``(description, axis)`` of every visible axis of ``fig`` that draws tick labels."""
    for ax in fig.axes:
        if not (ax.get_visible() and ax.axison):
            continue
        for letter in ("x", "y", "z"):
            axis = getattr(ax, f"{letter}axis", None)
            if axis is not None and axis.get_visible():
                yield f"{letter} axis of {_axes_name(fig, ax)}", axis


def _drawn_tick_labels(axis):
    """The tick labels ``axis`` draws (in its view interval, visible, non-empty)."""
    labels = []
    for tick in axis._update_ticks():
        for label in (tick.label1, tick.label2):
            if label.get_visible() and label.get_text().strip():
                labels.append(label)
    return labels


def _text_items(fig) -> list:
    """``(name, artist)`` of every visible text box of ``fig`` that can collide."""
    from matplotlib.text import Text

    def visible(t):
        return t is not None and t.get_visible() and t.get_text().strip()

    def short(t):
        s = t.get_text().strip().replace("\n", " ")
        return repr(s if len(s) <= 40 else s[:37] + "...")

    items = []
    for name in ("_suptitle", "_supxlabel", "_supylabel"):
        t = getattr(fig, name, None)
        if visible(t):
            items.append((f"the figure's {name.strip('_')} {short(t)}", t))
    named = {id(t) for _, t in items}
    items += [
        (f"figure text {short(t)}", t) for t in fig.texts if visible(t) and id(t) not in named
    ]
    items += [("a figure legend", g) for g in fig.legends if g.get_visible()]
    for ax in fig.axes:
        if not ax.get_visible():
            continue
        where = _axes_name(fig, ax)
        for t in (ax.title, getattr(ax, "_left_title", None), getattr(ax, "_right_title", None)):
            if visible(t):
                items.append((f"the title {short(t)} of {where}", t))
        items += [(f"text {short(t)} in {where}", t) for t in ax.texts if visible(t)]
        keys = [a.text for a in ax.artists if isinstance(getattr(a, "text", None), Text)]
        items += [(f"the key {short(t)} of {where}", t) for t in keys if visible(t)]
        legend = ax.get_legend()
        if legend is not None and legend.get_visible():
            items.append((f"the legend of {where}", legend))
    for where, axis in _tick_axes(fig):
        for t, kind in ((axis.label, "label"), (axis.get_offset_text(), "offset text")):
            if visible(t):
                items.append((f"the {kind} {short(t)} of the {where}", t))
        items += [(f"tick label {short(t)} of the {where}", t) for t in _drawn_tick_labels(axis)]
    return items
