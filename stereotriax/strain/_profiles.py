"""After the elements: vertical displacement, regression axial strain, averages, profiles."""

from __future__ import annotations

import logging

import numpy as np
import xarray as xr

from stereotriax._validation import check_choice
from stereotriax.strain._kernels import _DOMAINS, _check_points, _positions, _reference_positions
from stereotriax.vocabulary import annotate

logger = logging.getLogger("stereotriax.strain")

# --------------------------------------------------------------------------------------
# regression axial strain, averages, profiles
# --------------------------------------------------------------------------------------


def vertical_displacement(points: xr.Dataset, *, reference=0, relative_to=None) -> xr.Dataset:
    """Vertical displacement of every target from the reference state.

    Parameters
    ----------
    points : xr.Dataset
        3D points over ``(time, face, target)``.
    reference : int or xr.Dataset
        Reference state (time index or points over (face, target)).
    relative_to : int, optional
        Target label whose displacement is subtracted on each face (a chosen reference
        target, as the paper's Fig. 16 profiles); NaN where that face lacks it.

    Returns
    -------
    xr.Dataset over ``(time, face, target)``
        ``dy`` (mm, up positive) with coordinate ``Y0(face, target)`` = reference
        height (mm).
    """
    points = _check_points(points)
    pos = _positions(points)
    ref = _reference_positions(points, reference)
    dy = pos[..., 1] - ref[None, :, :, 1]
    if relative_to is not None:
        where = np.flatnonzero(np.asarray(points["target"].values) == relative_to)
        if where.size != 1:
            raise ValueError(f"relative_to={relative_to!r} is not a target label of points")
        dy = dy - dy[:, :, where[0]][:, :, None]
    ds = xr.Dataset(
        {"dy": (("time", "face", "target"), dy)},
        coords={
            "time": points["time"],
            "face": points["face"],
            "target": points["target"],
            "row": points["row"],
            "col": points["col"],
            "Y0": (("face", "target"), ref[..., 1]),
        },
    )
    if relative_to is not None:
        ds["dy"].attrs["relative_to"] = int(relative_to)
    return annotate(ds)


def regression_axial_strain(
    points: xr.Dataset,
    *,
    reference=0,
    domain: str = "whole",
    height: tuple[float, float] | None = None,
    specimen_height: float | None = None,
    mid_height: float | None = None,
) -> xr.Dataset:
    """Axial strain by linear regression of vertical displacement on initial height.

    Parameters
    ----------
    points : xr.Dataset
        3D points over ``(time, face, target)``.
    reference : int or xr.Dataset
        Reference state (the stage start).
    domain : {"whole", "middle_third"}
        Targets used: all those between the specimen ends, or those whose reference
        height lies in the middle third between them (the paper's ``H/3``).
    height : (bottom, top), optional
        Specimen ends in mm (world ``y``), when known.
    specimen_height : float, optional
        The specimen's initial height ``H0`` (mm), used when ``height`` is not given:
        the ends are ``mid_height -/+ H0/2``.
    mid_height : float, optional
        World ``y`` (mm) of the specimen's mid-height, with ``specimen_height``;
        default the middle of the span the targets cover (a target grid printed
        symmetric about mid-height, as the paper's and :mod:`stereotriax.synthetic`'s).

    Without ``height`` or ``specimen_height`` the ends are the lowest and highest
    target: the middle third is then a third of the span the targets cover, not of
    the specimen (the paper's ``H/3`` is of the specimen).

    Returns
    -------
    xr.Dataset over ``(time, face)``
        ``eps_a`` (1, compression positive) = minus the slope of ``dy`` against
        ``Y0``; ``dy0`` (mm) the intercept at ``Y0 = 0``; ``n_targets``. Attribute
        ``height``: the (bottom, top) ends used.

    Notes
    -----
    The paper's small-strain method (section "Material, testing method and strain
    calculation"): regression to the ``dY - Y`` profile over ``H`` or ``H/3``. The
    slope is independent of the displacement reference target.
    """
    points = _check_points(points)
    check_choice("domain", domain, _DOMAINS)
    dyds = vertical_displacement(points, reference=reference)
    dy = dyds["dy"].values  # (T, F, N)
    y0 = dyds["Y0"].values  # (F, N)
    if height is not None:
        lo, hi = (float(h) for h in height)
        if not hi > lo:
            raise ValueError(f"height must be (bottom, top) with top > bottom; got {height}")
    elif not np.isfinite(y0).any():  # no target at all: every regression is NaN
        lo, hi = np.nan, np.nan
    elif specimen_height is not None:
        h0 = float(specimen_height)
        if not (np.isfinite(h0) and h0 > 0):
            raise ValueError(
                f"specimen_height must be a positive height H0 in mm; got {specimen_height!r}"
            )
        if mid_height is None:
            mid = 0.5 * (np.nanmin(y0) + np.nanmax(y0))
        else:
            mid = float(mid_height)
            if not np.isfinite(mid):
                raise ValueError(f"mid_height must be a finite y in mm; got {mid_height!r}")
        lo, hi = mid - 0.5 * h0, mid + 0.5 * h0
    else:
        lo, hi = np.nanmin(y0), np.nanmax(y0)
    inside = np.isfinite(y0) & (y0 >= lo) & (y0 <= hi)
    if domain == "middle_third":
        third = (hi - lo) / 3.0
        inside &= (y0 >= lo + third) & (y0 <= hi - third)
    w = (np.isfinite(dy) & inside[None]).astype(float)
    xz = np.where(w > 0, y0[None], 0.0)
    yz = np.where(w > 0, dy, 0.0)
    n = w.sum(-1)
    nsafe = np.where(n > 0, n, 1.0)
    mx = (w * xz).sum(-1) / nsafe
    my = (w * yz).sum(-1) / nsafe
    sxx = (w * (xz - mx[..., None]) ** 2).sum(-1)
    sxy = (w * (xz - mx[..., None]) * (yz - my[..., None])).sum(-1)
    ok = (n >= 2) & (sxx > 0)
    slope = np.where(ok, sxy / np.where(ok, sxx, 1.0), np.nan)
    icpt = np.where(ok, my - slope * mx, np.nan)
    ds = xr.Dataset(
        {
            "eps_a": (("time", "face"), -slope),
            "dy0": (("time", "face"), icpt),
            "n_targets": (("time", "face"), n.astype(np.int64)),
        },
        coords={"time": points["time"], "face": points["face"]},
        attrs={"domain": domain, "height": (float(lo), float(hi))},
    )
    ds = annotate(ds)
    ds["eps_a"].attrs["description"] = f"regression of dy on Y0 over the {domain} height"
    return ds


def _nanmean(v: np.ndarray, axis) -> np.ndarray:
    ok = np.isfinite(v)
    n = ok.sum(axis=axis)
    s = np.where(ok, v, 0.0).sum(axis=axis)
    return np.where(n > 0, s / np.where(n > 0, n, 1), np.nan)


def face_average(ds: xr.Dataset, *, faces=None) -> xr.Dataset:
    """Average every float variable with a ``face`` dim over faces (and elements).

    Parameters
    ----------
    ds : xr.Dataset
        A strain Dataset over ``(time, face, element)`` or a regression Dataset over
        ``(time, face)``.
    faces : sequence of str, optional
        Faces to include (e.g. ``["front", "rear"]``); default all.

    Returns
    -------
    xr.Dataset over ``time``
        NaN-skipping means of the float variables, same names and attrs.
    """
    if "face" not in ds.dims:
        raise ValueError("ds has no 'face' dim to average over")
    if faces is not None:
        ds = ds.sel(face=list(faces))
    out = {}
    for name, var in ds.data_vars.items():
        if "face" not in var.dims or not np.issubdtype(var.dtype, np.floating):
            continue
        red = [d for d in var.dims if d in ("face", "element")]
        keep = [d for d in var.dims if d not in red]
        arr = var.transpose(*keep, *red).values
        arr = arr.reshape(*arr.shape[: len(keep)], -1)
        out[name] = (keep, _nanmean(arr, -1), var.attrs)
    coords = {d: ds[d] for d in ("time",) if d in ds.coords}
    return xr.Dataset(out, coords=coords, attrs=dict(ds.attrs))


def row_profile(strains: xr.Dataset) -> xr.Dataset:
    """Row-wise averages of element strains against initial height (Figs. 13, 19).

    Parameters
    ----------
    strains : xr.Dataset
        Output of :meth:`StrainMesh.strains` over ``(time, face, element)``.

    Returns
    -------
    xr.Dataset over ``(time, face, row)``
        Means of the float strain variables over the elements of each row, with
        coordinate ``Y0(face, row)`` (mean element height, mm).
    """
    for d in ("time", "face", "element"):
        if d not in strains.dims:
            raise ValueError(f"strains must have dims (time, face, element); lacks {d!r}")
    rows = np.asarray(strains["row"].values)
    urow, inv = np.unique(rows, return_inverse=True)
    g = np.zeros((rows.size, urow.size))
    g[np.arange(rows.size), inv] = 1.0

    def grouped(v):
        ok = np.isfinite(v)
        n = ok.astype(float) @ g
        s = np.where(ok, v, 0.0) @ g
        return np.where(n > 0, s / np.where(n > 0, n, 1.0), np.nan)

    out = {}
    for name, var in strains.data_vars.items():
        if var.dims != ("time", "face", "element") or not np.issubdtype(var.dtype, np.floating):
            continue
        out[name] = (("time", "face", "row"), grouped(var.values), var.attrs)
    y0 = grouped(strains["Y0"].transpose("face", "element").values)
    ds = xr.Dataset(
        out,
        coords={
            "time": strains["time"],
            "face": strains["face"],
            "row": urow,
            "Y0": (("face", "row"), y0),
        },
        attrs=dict(strains.attrs),
    )
    return annotate(ds)


def moving_average(obj, *, n: int = 5, dim: str = "time"):
    """Centred ``n``-point moving average over ``dim`` (NaN where the window is short).

    Parameters
    ----------
    obj : xr.Dataset or xr.DataArray
    n : int
        Window length (the paper uses 5 points).
    dim : str

    Returns
    -------
    Same type, attrs kept. Non-float variables of a Dataset (``status``, counts) are
    dropped: a window mean of flags means nothing.
    """
    if isinstance(n, bool) or not isinstance(n, (int, np.integer)) or n < 1:
        raise ValueError(f"n must be a positive integer; got {n!r}")
    if dim not in obj.dims:
        raise ValueError(f"obj has no dim {dim!r}; dims are {tuple(obj.dims)}")
    if isinstance(obj, xr.Dataset):
        drop = [k for k, v in obj.data_vars.items() if not np.issubdtype(v.dtype, np.floating)]
        obj = obj.drop_vars(drop)
    return obj.rolling({dim: int(n)}, center=True, min_periods=int(n)).mean(keep_attrs=True)
