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
        ref = xr.concat([disp.sel(face=f, target=target[f]) for f in faces], "face")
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
) -> xr.Dataset:
    """Scatter of stationary targets: standard deviation of displacement over time.

    Parameters
    ----------
    points
        A stationary series: ``x``, ``y``, ``z`` (mm) over ``time`` and ``target``
        (and optionally ``face``).
    reference_target
        Target label for relative displacements; default: the target nearest the
        centroid of all targets in the first frame.
    windows
        Moving-average lengths over time (1 = raw), as the paper's 5-point average.

    Returns
    -------
    xarray.Dataset
        ``sd_x``, ``sd_y``, ``sd_z`` (mm) over ``(reference, window, [face,] target)``
        with ``reference`` in ``("absolute", "relative")``; ``mean_sd_x`` etc. are their
        means over targets. Standard deviations use ``ddof=1``.

    Notes
    -----
    The paper (Fig. 7) finds 0.002 mm in X and Y and 0.003 mm in Z for relative
    displacements over 45 frames, 0.001/0.002 mm with a 5-point moving average.
    """
    _check_points(points)
    windows = [int(w) for w in windows]
    if any(w < 1 for w in windows) or not windows:
        raise ValueError(f"windows must be positive integers; got {windows}")
    n_time = points.sizes.get("time", 0)
    if n_time < max(windows) + 1:
        raise ValueError(
            f"precision needs more frames than the longest window ({max(windows)}); got {n_time}"
        )
    disp = displacements(points)
    if reference_target is None:
        reference_target = _central_target(points.isel(time=0))
    rel = relative_to(disp, reference_target)
    modes = {"absolute": disp, "relative": rel}
    blocks = []
    for name, d in modes.items():
        per_window = [
            _moving_average(d, w).std("time", ddof=1).expand_dims(window=[w]) for w in windows
        ]
        blocks.append(xr.concat(per_window, "window").expand_dims(reference=[name]))
    sd = xr.concat(blocks, "reference")
    out = xr.Dataset({f"sd_{a}": sd[f"d{a}"] for a in _AXES})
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
    out.attrs["n_frames"] = int(n_time)
    return out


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
