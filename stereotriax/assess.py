"""Precision and accuracy of a measurement, in the form of the paper's Figs. 5-8, Tables 1-2.

*Precision* is the scatter of targets that do not move: a stationary dummy photographed
many times. The paper reports the standard deviation of each target's displacement
over 45 frames, absolute and relative to one reference target (which removes camera
drift common to all targets), raw and after an n-point moving average over time.

*Accuracy* compares measured displacements with displacements given by a micrometer
stage: for a move along each axis, the measured components in per cent of the given
magnitude, averaged over the targets in sight, with their standard deviation.

Both take the 3D-points Datasets that triangulation and the synthetic laboratory
produce: variables ``x``, ``y``, ``z`` (mm) over ``time`` and ``target`` (and ``face``).
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import xarray as xr

from stereotriax._validation import check_choice

__all__ = [
    "accuracy",
    "adjacent_average",
    "displacements",
    "move_displacements",
    "precision",
    "relative_to",
]

_AXES = ("x", "y", "z")


def _check_points(points: xr.Dataset, name: str = "points") -> None:
    if not isinstance(points, xr.Dataset):
        raise TypeError(f"{name} must be an xarray.Dataset with x, y, z; got {type(points)}")
    missing = [a for a in _AXES if a not in points]
    if missing:
        raise ValueError(f"{name} lacks variables {missing}; it needs x, y and z in mm")
    if "target" not in points.dims:
        raise ValueError(f"{name} needs a 'target' dimension; it has {tuple(points.dims)}")


def displacements(points: xr.Dataset, *, reference_time: int = 0) -> xr.Dataset:
    """Displacements ``dx, dy, dz`` (mm) of every target from one reference frame.

    Parameters
    ----------
    points
        Dataset with ``x``, ``y``, ``z`` over ``time`` and ``target``.
    reference_time
        Index along ``time`` of the reference frame.

    Returns
    -------
    xarray.Dataset
        ``dx``, ``dy``, ``dz`` (mm), same dims as ``points``.
    """
    _check_points(points)
    if "time" not in points.dims:
        raise ValueError("points needs a 'time' dimension to take displacements over")
    n = points.sizes["time"]
    if not -n <= reference_time < n:
        raise IndexError(f"reference_time {reference_time} is outside 0..{n - 1}")
    ref = points.isel(time=reference_time)
    out = xr.Dataset({f"d{a}": points[a] - ref[a] for a in _AXES})
    for a in _AXES:
        out[f"d{a}"].attrs = {"long_name": f"displacement along world {a.upper()}", "units": "mm"}
    return out


def _central_target(frame: xr.Dataset):
    """The target nearest the centroid of all targets (per face if there are faces)."""

    def pick(f: xr.Dataset):
        xyz = np.stack([f[a].values for a in _AXES], axis=-1)
        dist = np.linalg.norm(xyz - np.nanmean(xyz, axis=0), axis=-1)
        if np.all(np.isnan(dist)):
            raise ValueError("no target has finite coordinates in the first frame")
        return f["target"].values[int(np.nanargmin(dist))]

    if "face" in frame.dims:
        return {str(face): pick(frame.sel(face=face)) for face in frame["face"].values}
    return pick(frame)


def relative_to(disp: xr.Dataset, target) -> xr.Dataset:
    """Subtract the displacement of one reference ``target`` from every target.

    This removes what all targets share (camera warming, tripod creep), as the
    paper's Fig. 7(d-f) does. ``target`` is a label of the ``target`` coordinate,
    or, with a ``face`` dimension, a mapping ``{face: target}``.
    """
    labels = target.values() if isinstance(target, dict) else [target]
    for label in labels:
        if label not in disp["target"].values:
            raise KeyError(f"reference target {label!r} is not among the targets")
    if isinstance(target, dict):
        faces = list(target)
        # the reference's own coordinates (its row, col, Y0 on each face) are not the
        # targets': dropped before the faces are joined
        ref = xr.concat(
            [disp.sel(face=f, target=target[f]).reset_coords(drop=True) for f in faces], "face"
        )
        ref = ref.drop_vars("target", errors="ignore").assign_coords(face=faces)
        out = disp - ref
        target = ",".join(f"{f}:{t}" for f, t in target.items())
    else:
        out = disp - disp.sel(target=target).drop_vars("target", errors="ignore")
    for name in out.data_vars:
        out[name].attrs = {**disp[name].attrs, "relative_to_target": str(target)}
    return out


def adjacent_average(disp: xr.Dataset, *, size: int = 2, stride: int | None = None) -> xr.Dataset:
    """Average displacements over blocks of adjacent targets, as the paper's Fig. 7(f).

    The paper averages the relative ``dZ`` of four adjacent targets (a 2 x 2 block of
    the grid) and finds a smaller scatter than for a single target: a strain over a
    wider domain is resolved better than one target's displacement.

    Parameters
    ----------
    disp : xarray.Dataset
        Displacements over ``target`` (and any other dims, e.g. ``time``), from
        :func:`displacements` or :func:`relative_to`, with ``row`` and ``col``
        coordinates over ``target`` (the grid labels, :doc:`/conventions`).
    size : int, optional
        Block side in targets: ``size * size`` targets per block (2: the paper's four).
    stride : int, optional
        Step between blocks in rows and columns; default ``size`` (blocks do not share
        targets, so their scatters are independent). 1 gives every overlapping block.

    Returns
    -------
    xarray.Dataset
        Every data variable of ``disp`` (e.g. ``dx``, ``dy``, ``dz``, mm) averaged over
        each complete block, over the dims of ``disp`` with ``target`` replaced by
        ``block``; coordinates ``row`` and ``col`` (int, the block's lowest row and
        column label). A block takes the mean of all its targets: NaN if any of them
        is NaN. Blocks with a label missing from ``disp`` are left out.

    Raises
    ------
    ValueError
        ``disp`` has no ``target`` dimension or no ``row``/``col`` coordinates over it,
        ``size`` or ``stride`` is not a positive integer, or no complete block exists.

    Examples
    --------
    >>> import numpy as np, xarray as xr
    >>> rows, cols = np.divmod(np.arange(16), 4)
    >>> disp = xr.Dataset(
    ...     {"dz": ("target", np.arange(16.0))},
    ...     coords={"row": ("target", rows), "col": ("target", cols)},
    ... )
    >>> blocks = adjacent_average(disp)
    >>> blocks["dz"].values.tolist(), blocks["row"].values.tolist()
    ([2.5, 4.5, 10.5, 12.5], [0, 0, 2, 2])
    """
    if not isinstance(disp, xr.Dataset) or "target" not in disp.dims:
        raise ValueError("disp must be an xarray.Dataset with a 'target' dimension")
    for c in ("row", "col"):
        if c not in disp.coords or disp[c].dims != ("target",):
            raise ValueError(
                f"disp needs a {c!r} coordinate over 'target' (the grid labels); "
                "keep the row and col coordinates of the points when taking displacements"
            )
    stride = size if stride is None else stride
    for name, value in (("size", size), ("stride", stride)):
        if not isinstance(value, int | np.integer) or value < 1:
            raise ValueError(f"{name} must be a positive integer; got {value!r}")
    rows = disp["row"].values.astype(int)
    cols = disp["col"].values.astype(int)
    index = {(r, c): k for k, (r, c) in enumerate(zip(rows, cols, strict=True))}
    r0, c0 = rows.min(), cols.min()
    members, corners = [], []
    for r in range(r0, rows.max() - size + 2, stride):
        for c in range(c0, cols.max() - size + 2, stride):
            block = [index.get((r + i, c + j)) for i in range(size) for j in range(size)]
            if None not in block:
                members.append(block)
                corners.append((r, c))
    if not members:
        raise ValueError(
            f"no complete {size} x {size} block of adjacent targets among "
            f"{disp.sizes['target']} targets"
        )
    take = xr.DataArray(np.asarray(members), dims=("block", "member"))
    out = disp.drop_vars(["row", "col"]).isel(target=take).mean("member", skipna=False)
    corners = np.asarray(corners)
    out = out.assign_coords(row=("block", corners[:, 0]), col=("block", corners[:, 1]))
    for name in out.data_vars:
        out[name].attrs = {
            **disp[name].attrs,
            "cell_methods": f"target: mean over {size} x {size} adjacent targets",
        }
    out.attrs["block_size"] = int(size)
    return out


def _moving_average(disp: xr.Dataset, window: int) -> xr.Dataset:
    if window == 1:
        return disp
    return disp.rolling(time=window, center=True, min_periods=window).mean()


def precision(
    points: xr.Dataset,
    *,
    reference_target=None,
    windows: Sequence[int] = (1, 5),
    drift: str = "rigid",
    moving=None,
) -> xr.Dataset:
    """Scatter of stationary targets: standard deviation of displacement over time.

    Three references are reported. ``"absolute"``: displacements as measured (camera
    warming and tripod creep included). ``"relative"``: the paper's single reference,
    displacements minus those of one target (Fig. 7(d-f)). ``"drift"``: displacements
    minus the face's common motion estimated from many targets (their mean or best-fit
    rigid motion), which is not limited by the noise of any one target.

    Parameters
    ----------
    points
        A stationary series: ``x``, ``y``, ``z`` (mm) over ``time`` and ``target``
        (and optionally ``face``), with coordinates ``row``, ``col`` when they come
        from the pipeline.
    reference_target
        The single reference: a ``target`` label, a ``(row, col)`` grid label, or with
        a ``face`` dimension a mapping ``{face: target}``. Default: per face, a plain,
        well-seen dot: measured in every frame, off the reference row (``row == 0``)
        and the reference column (``col == 0``, whose coloured dots have about half
        the grey-level contrast), not ``moving``, nearest the centroid of the face's
        targets in the first frame.
    windows
        Moving-average lengths over time (1 = raw), as the paper's 5-point average.
    drift : {"rigid", "mean"}
        The drift reference: per face and frame, the best-fit rigid motion (rotation
        and translation, Kabsch) or the mean displacement of the reference set,
        evaluated at every target and subtracted.
    moving : array_like of bool or xarray.DataArray, optional
        Targets that move (e.g. a region pushed by a stage while the rest stands
        still), over ``target`` (or ``(face, target)``): left out of the drift
        reference set and never chosen as the single reference; their displacements
        are still reported against both references.

    Returns
    -------
    xarray.Dataset
        ``sd_x``, ``sd_y``, ``sd_z`` (mm) over ``(reference, window, [face,] target)``
        with ``reference`` in ``("absolute", "relative", "drift")``; ``mean_sd_x``
        etc. are their means over targets. Standard deviations use ``ddof=1``. The
        single reference target's own relative displacement is zero by construction:
        its ``"relative"`` scatter is NaN and it is left out of the means.
        Attributes: ``reference_target`` (the single reference, ``face:target`` per
        face), ``drift_reference`` (method and number of targets per face),
        ``better_reference`` (``"relative"`` or ``"drift"``: the one with the smaller
        raw mean scatter summed over x, y, z; quote that one, saying which),
        ``n_frames``.

    Notes
    -----
    The paper (Fig. 7) finds 0.002 mm in X and Y and 0.003 mm in Z for relative
    displacements over 45 frames, 0.001/0.002 mm with a 5-point moving average. A
    single reference adds its own noise to every target (the scatter of a difference
    of two equally noisy targets is ``sqrt(2)`` times each one's), so the drift
    reference, averaged over N targets, is about ``sqrt(2)`` times finer; it removes
    ``1/N`` of each target's own variance with it (negligible for the hundreds of a
    face; the rigid fit removes about ``2/N``). The reference set is the targets
    measured in every frame (not ``moving``), so it does not change over time. See
    the Precision section of the Algorithms page of the docs.
    """
    _check_points(points)
    check_choice("drift", drift, _DRIFTS)
    windows = [int(w) for w in windows]
    if any(w < 1 for w in windows) or not windows:
        raise ValueError(f"windows must be positive integers; got {windows}")
    n_time = points.sizes.get("time", 0)
    if n_time < max(windows) + 1:
        raise ValueError(
            f"precision needs more frames than the longest window ({max(windows)}); got {n_time}"
        )
    still = _still_mask(points, moving)
    disp = displacements(points)
    if reference_target is None:
        reference_target = _plain_target(points, still)
    elif isinstance(reference_target, tuple):
        reference_target = _target_of_label(points, reference_target)
    rel = relative_to(disp, reference_target)
    rel = _blank_reference(rel, reference_target)
    drifted, drift_note = _drift_removed(points, disp, still, drift)
    modes = {"absolute": disp, "relative": rel, "drift": drifted}
    blocks = []
    for name, d in modes.items():
        per_window = [
            _moving_average(d, w).std("time", ddof=1).expand_dims(window=[w]) for w in windows
        ]
        blocks.append(xr.concat(per_window, "window").expand_dims(reference=[name]))
    # the references keep different scalar coordinates: give back the points' own
    sd = xr.concat([b.reset_coords(drop=True) for b in blocks], "reference")
    out = xr.Dataset({f"sd_{a}": sd[f"d{a}"] for a in _AXES})
    labels = {
        c: points[c]
        for c in points.coords
        if c not in points.dims and points[c].dims and set(points[c].dims) <= {"face", "target"}
    }
    out = out.assign_coords(labels)
    for a in _AXES:
        out[f"sd_{a}"].attrs = {
            "long_name": f"standard deviation of displacement along {a}",
            "units": "mm",
        }
        out[f"mean_sd_{a}"] = out[f"sd_{a}"].mean("target")
        out[f"mean_sd_{a}"].attrs = {"long_name": f"mean over targets of sd_{a}", "units": "mm"}
    if isinstance(reference_target, dict):
        out.attrs["reference_target"] = ",".join(f"{f}:{t}" for f, t in reference_target.items())
    else:
        out.attrs["reference_target"] = str(reference_target)
    out.attrs["drift_reference"] = drift_note
    raw = out.sel(window=windows[0])
    total = {
        r: float(sum(raw[f"mean_sd_{a}"].sel(reference=r).mean() for a in _AXES))
        for r in ("relative", "drift")
    }
    out.attrs["better_reference"] = "drift" if total["drift"] <= total["relative"] else "relative"
    out.attrs["n_frames"] = int(n_time)
    return out


_DRIFTS = ("rigid", "mean")


def _still_mask(points: xr.Dataset, moving) -> xr.DataArray:
    """Boolean DataArray over ``(face,) target``: True where not ``moving``."""
    dims = tuple(d for d in ("face", "target") if d in points.dims)
    shape = tuple(points.sizes[d] for d in dims)
    coords = {d: points[d].values for d in dims if d in points.coords}
    if moving is None:
        m = np.zeros(shape, dtype=bool)
    elif isinstance(moving, xr.DataArray):
        if "target" not in moving.dims or set(moving.dims) - set(dims):
            raise ValueError(
                f"moving must be over 'target' (and optionally 'face'); got dims {moving.dims}"
            )
        m = moving.astype(bool).broadcast_like(points[_AXES[0]].isel(time=0, drop=True))
        m = m.transpose(*dims).values
    else:
        m = np.asarray(moving, dtype=bool)
        if m.shape == (points.sizes["target"],):
            m = np.broadcast_to(m, shape)
        if m.shape != shape:
            raise ValueError(
                f"moving must be a boolean array over target ({points.sizes['target']},) or "
                f"{dims} {shape}; got shape {m.shape}"
            )
    return xr.DataArray(~m, dims=dims, coords=coords)


def _plain_target(points: xr.Dataset, still: xr.DataArray):
    """Per face: a plain dot seen in every frame, nearest the centroid (see precision)."""

    def pick(f: xr.Dataset, ok: np.ndarray):
        xyz = np.stack([f[a].values for a in _AXES], axis=-1)  # (time, target, 3)
        seen = np.isfinite(xyz).all(axis=-1)
        first = xyz[0]
        if not seen[0].any():
            raise ValueError("no target has finite coordinates in the first frame")
        dist = np.linalg.norm(first - np.nanmean(first[seen[0]], axis=0), axis=-1)
        plain = seen.all(axis=0) & ok
        if "row" in f.coords and "col" in f.coords:
            plain &= (f["row"].values != 0) & (f["col"].values != 0)
        if not plain.any():  # nothing better: any target seen in the first frame
            plain = seen[0]
        return f["target"].values[int(np.argmin(np.where(plain, dist, np.inf)))]

    pts = points.transpose("time", ..., "target")
    if "face" in points.dims:
        return {
            str(face): pick(pts.sel(face=face), still.sel(face=face).values)
            for face in points["face"].values
        }
    return pick(pts, still.values)


def _target_of_label(points: xr.Dataset, label):
    """The ``target`` of a ``(row, col)`` grid label."""
    if not ("row" in points.coords and "col" in points.coords) or len(label) != 2:
        raise ValueError(
            f"reference_target {label!r}: a (row, col) label needs points with row and col "
            "coordinates; or give a target label"
        )
    hit = (points["row"].values == label[0]) & (points["col"].values == label[1])
    if not hit.any():
        raise KeyError(f"reference target {label!r} (row, col) is not among the targets")
    return points["target"].values[int(np.flatnonzero(hit)[0])]


def _blank_reference(rel: xr.Dataset, target) -> xr.Dataset:
    """NaN for the reference target's own relative displacement (zero by construction)."""
    if isinstance(target, dict):
        is_ref = xr.concat(
            [rel["target"] == target[f] for f in rel["face"].values.astype(str)], "face"
        ).assign_coords(face=rel["face"])
    else:
        is_ref = rel["target"] == target
    out = rel.where(~is_ref)
    for name in out.data_vars:
        out[name].attrs = rel[name].attrs
    return out


def _drift_removed(points: xr.Dataset, disp: xr.Dataset, still: xr.DataArray, method: str):
    """Displacements minus the common (mean or rigid) motion of the still targets."""
    faces = list(points["face"].values) if "face" in points.dims else [None]
    pts = points.transpose("time", ..., "target")
    out = {f"d{a}": disp[f"d{a}"].transpose("time", ..., "target").copy() for a in _AXES}
    notes = []
    for face in faces:
        sel = {} if face is None else {"face": face}
        xyz = np.stack([pts[a].sel(sel).values for a in _AXES], axis=-1)  # (T, M, 3)
        ok = np.isfinite(xyz).all(axis=-1).all(axis=0) & still.sel(sel).values
        n_ref = int(ok.sum())
        p0, p = xyz[0], xyz
        used = method if n_ref >= 3 else "mean"
        if used == "mean":
            common = (
                np.nanmean(p[:, ok] - p0[ok], axis=1) if n_ref else np.full((len(p), 3), np.nan)
            )
            moved = np.broadcast_to(common[:, None, :], p.shape)
        else:
            r, c, c0 = _rigid_fit(p0[ok], p[:, ok])
            moved = np.einsum("tij,mj->tmi", r, p0) - np.einsum("tij,tj->ti", r, c0)[:, None]
            moved = moved + c[:, None, :] - p0[None]
        for i, a in enumerate(_AXES):
            da = disp[f"d{a}"]
            vals = da.transpose("time", ..., "target").sel(sel).values - moved[..., i]
            if face is None:
                out[f"d{a}"].values[...] = vals
            else:
                out[f"d{a}"].loc[{"face": face}] = vals
        notes.append(("" if face is None else f"{face}:") + f"{used} motion of {n_ref} targets")
    res = xr.Dataset(out)
    for a in _AXES:
        res[f"d{a}"].attrs = {
            "long_name": f"displacement along world {a.upper()} relative to the drift",
            "units": "mm",
        }
    return res, ",".join(notes)


def _rigid_fit(p0: np.ndarray, p: np.ndarray):
    """Best rigid motion per frame ``p ~ R (p0 - c0) + c``: ``(M, 3), (T, M, 3)``.

    Returns ``R (T, 3, 3)``, ``c (T, 3)``, ``c0 (T, 3)`` (Kabsch, proper rotations).
    """
    c0 = p0.mean(axis=0)
    c = p.mean(axis=1)
    a = p0 - c0
    b = p - c[:, None, :]
    h = np.einsum("mi,tmj->tij", a, b)
    u, _, vt = np.linalg.svd(h)
    v = np.swapaxes(vt, -1, -2)
    d = np.sign(np.linalg.det(v @ np.swapaxes(u, -1, -2)))
    dm = np.zeros_like(h)
    dm[..., 0, 0] = 1.0
    dm[..., 1, 1] = 1.0
    dm[..., 2, 2] = d
    r = v @ dm @ np.swapaxes(u, -1, -2)
    return r, c, np.broadcast_to(c0, c.shape)


def move_displacements(points: xr.Dataset, moves: Sequence[tuple[int, int]]) -> xr.Dataset:
    """Displacement of every target over each move ``(start, end)`` (time indices).

    Returns ``dx``, ``dy``, ``dz`` (mm) over ``(move, [face,] target)``.
    """
    _check_points(points)
    moves = [(int(a), int(b)) for a, b in moves]
    if not moves:
        raise ValueError("moves is empty: give (start, end) time-index pairs")
    start = points.isel(time=[a for a, _ in moves]).drop_vars("time", errors="ignore")
    end = points.isel(time=[b for _, b in moves]).drop_vars("time", errors="ignore")
    out = xr.Dataset({f"d{a}": (end[a] - start[a]).rename(time="move") for a in _AXES})
    out = out.assign_coords(move=np.arange(len(moves)))
    for a in _AXES:
        out[f"d{a}"].attrs = {"long_name": f"displacement along world {a.upper()}", "units": "mm"}
    return out


def accuracy(measured: xr.Dataset, given) -> xr.Dataset:
    """Measured against given displacement in per cent: the paper's Tables 1-2.

    Parameters
    ----------
    measured
        ``dx``, ``dy``, ``dz`` (mm) over ``move`` and ``target`` (and ``face``), e.g.
        from :func:`move_displacements`.
    given
        ``(n_move, 3)`` given displacement vectors (mm) of the stage, one per move.

    Returns
    -------
    xarray.Dataset
        ``mean_percent`` and ``sd_percent`` over ``(measured_axis, move)``: the
        measured component along each axis as a percentage of the given magnitude,
        mean and standard deviation over targets in sight; ``n_targets`` per move.
        A perfect measurement gives 100 % on the given axis and 0 % elsewhere.
    """
    given = np.asarray(given, dtype=float)
    if given.ndim != 2 or given.shape[1] != 3:
        raise ValueError(f"given must have shape (n_move, 3); got {given.shape}")
    if "move" not in measured.dims or measured.sizes["move"] != given.shape[0]:
        raise ValueError(
            f"measured needs a 'move' dimension of length {given.shape[0]} (one per given move)"
        )
    magnitude = np.linalg.norm(given, axis=1)
    if np.any(magnitude == 0) or not np.all(np.isfinite(magnitude)):
        raise ValueError("every given move needs a finite, non-zero displacement")
    mag = xr.DataArray(magnitude, dims="move")
    pct = xr.concat(
        [100.0 * measured[f"d{a}"] / mag for a in _AXES], dim="measured_axis"
    ).assign_coords(measured_axis=list(_AXES))
    others = [d for d in pct.dims if d not in ("measured_axis", "move")]
    stacked = pct.stack(sample=others) if others else pct.expand_dims(sample=[0])
    out = xr.Dataset(
        {
            "mean_percent": stacked.mean("sample"),
            "sd_percent": stacked.std("sample", ddof=1),
            "n_targets": stacked.isel(measured_axis=0).notnull().sum("sample"),
        }
    )
    out["mean_percent"].attrs = {"long_name": "measured / given displacement", "units": "%"}
    out["sd_percent"].attrs = {
        "long_name": "scatter over targets of measured / given",
        "units": "%",
    }
    out["n_targets"].attrs = {"long_name": "targets in sight", "units": "1"}
    out = out.assign_coords(
        given_x=("move", given[:, 0]), given_y=("move", given[:, 1]), given_z=("move", given[:, 2])
    )
    return out
