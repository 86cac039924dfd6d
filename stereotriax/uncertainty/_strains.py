"""From the points to the strains: element strains, regression strains, face averages."""

from __future__ import annotations

import dataclasses

import numpy as np
import xarray as xr

from stereotriax.uncertainty._points import Propagation, point_random_covariance
from stereotriax.vocabulary import annotate, error_name

# --- random: points to strains ----------------------------------------------------------


def _colours(mesh, rows: np.ndarray, cols: np.ndarray, labels: np.ndarray) -> np.ndarray:
    """A colour per target such that no element has two nodes of one colour.

    Tries the periodic colourings ``(row mod a, col mod b)`` (four colours on a square
    grid); a greedy colouring otherwise (a one-off loop over the targets).
    """
    index = {int(t): i for i, t in enumerate(labels)}
    nodes = np.vectorize(index.__getitem__)(mesh.nodes) if mesh.nodes.size else mesh.nodes
    for a, b in ((2, 2), (4, 2), (2, 4), (4, 4), (3, 3), (6, 6)):
        colour = (np.mod(rows, a) * b + np.mod(cols, b)).astype(np.int64)
        c = np.sort(colour[nodes], axis=1)
        if nodes.size == 0 or (np.diff(c, axis=1) != 0).all():
            return colour
    colour = np.full(len(labels), -1, dtype=np.int64)
    member = [[] for _ in labels]
    for e, row in enumerate(nodes):
        for i in row:
            member[i].append(e)
    for i in range(len(labels)):  # pragma: no cover - grids the periodic colourings miss
        taken = {int(colour[j]) for e in member[i] for j in nodes[e]}
        colour[i] = min(set(range(len(taken) + 1)) - taken)
    return colour


#: The strain variables of :meth:`StrainMesh.strains` that get errors, in the order of
#: :meth:`StrainMesh.strain_arrays`.
STRAIN_VARIABLES = ("eps_a", "eps_theta", "eps_r", "eps_a_surface", "eps_theta_surface", "gamma")


def _node_positions(mesh, points) -> np.ndarray:
    index = {int(t): i for i, t in enumerate(np.asarray(points["target"].values))}
    return np.vectorize(index.__getitem__)(mesh.nodes)


def _positions(points: xr.Dataset) -> np.ndarray:
    return np.stack([points[v].transpose("time", "face", "target").values for v in "xyz"], -1)


def strain_jacobian(mesh, points: xr.Dataset, *, measure="nominal", step=1e-4) -> np.ndarray:
    """The derivative of each element's strains with respect to its nodes' positions.

    Parameters
    ----------
    mesh : StrainMesh
    points : xarray.Dataset
        3D points over ``(time, face, target)``.
    measure : str
        As :meth:`StrainMesh.strains`.
    step : float
        Finite-difference step, mm.

    Returns
    -------
    (6, T, F, E, 4, 3) ndarray
        ``d strain / d X_node`` (per mm) of the :data:`STRAIN_VARIABLES`, the reference
        positions (frame 0) held: frame 0 is the reference every later position is
        measured from, its random error is zero by construction.

    Notes
    -----
    Central differences of :meth:`StrainMesh.strain_arrays` (the numbers of
    :meth:`StrainMesh.strains` itself), one perturbation per colour class of targets
    (:func:`_colours`: no two nodes of an element share a colour, so one perturbed set
    gives every element its node's derivative) and axis: 24 evaluations on a square
    grid. Radii are taken about the cell axis (world ``y``): the fitted or rigid axes'
    own random errors, from hundreds of targets, are left out.
    """
    rows = np.asarray(points["row"].values)
    cols = np.asarray(points["col"].values)
    labels = np.asarray(points["target"].values)
    colour = _colours(mesh, rows, cols, labels)
    nodes = _node_positions(mesh, points)  # (E, 4) positions
    node_colour = colour[nodes]
    pos = _positions(points)
    ref = pos[0]
    t_, f_ = pos.shape[:2]
    out = np.zeros((6, t_, f_, mesh.n_elements, 4, 3))
    kw = {"measure": measure, "axis": "cell", "idx": nodes}
    for c in np.unique(colour):
        where = node_colour == c  # (E, 4): the node of colour c in each element
        for a in range(3):
            d = np.zeros_like(pos)
            d[:, :, colour == c, a] = step
            plus, _ = mesh.strain_arrays(points, pos + d, ref, **kw)
            minus, _ = mesh.strain_arrays(points, pos - d, ref, **kw)
            deriv = (plus - minus) / (2 * step)  # (6, T, F, E)
            out[..., a] += np.where(where, deriv[..., None], 0.0)
    return out


def _errors(ds: xr.Dataset, name: str, random, systematic, dims) -> xr.Dataset:
    """``ds`` with ``<name>_random_error`` and ``<name>_systematic_error``.

    NaN where ``ds[name]`` is.
    """
    base = np.isfinite(ds[name].transpose(*dims).values)
    with np.errstate(invalid="ignore"):
        r = np.where(base, np.sqrt(random), np.nan)
        s = np.where(base, np.sqrt(systematic), np.nan)
    return ds.assign(
        {error_name(name, "random"): (dims, r), error_name(name, "systematic"): (dims, s)}
    )


def _moved(propagation: Propagation, pos: np.ndarray, g: int, sign: float):
    """Positions ``(T, F, N, 3)`` and reference ``(F, N, 3)`` moved along generator ``g``."""
    d = np.nan_to_num(propagation.points[g].astype(np.float64))
    moved = pos + sign * d
    return moved, moved[0]


def strains_uncertainty(
    strains, points, mesh, propagation: Propagation, *, axis="cell", cell_axis=None
):
    """The element strains' random and systematic errors, and what the averages need.

    Parameters
    ----------
    strains : xarray.Dataset
        :meth:`StrainMesh.strains` of ``points`` (reference frame 0).
    points : xarray.Dataset
        With the random errors of :func:`points_uncertainty`.
    mesh : StrainMesh
    propagation : Propagation
        Of :func:`points_uncertainty`.
    axis, cell_axis
        As given to :meth:`StrainMesh.strains` (the systematic part runs the same).

    Returns
    -------
    strains : xarray.Dataset
        With ``<v>_random_error`` and ``<v>_systematic_error`` (1) for every strain.
    propagation : Propagation
        With the loadings and target gradients of the face averages (``eps_lat`` too).

    Notes
    -----
    Random: ``var = sum_nodes J C J^T`` with ``J`` of :func:`strain_jacobian` and ``C``
    the nodes' 3x3 covariances. Systematic: the strains recomputed (with the run's
    axis) on the points moved along each generator, frame 0 too (central
    differences), their loadings' root sum of squares.
    """
    measure = strains.attrs.get("measure", "nominal")
    jac = strain_jacobian(mesh, points, measure=measure)
    idx = _node_positions(mesh, points)
    cov = point_random_covariance(points)[:, :, idx]  # (T, F, E, 4, 3, 3)
    dims = ("time", "face", "element")
    pos = _positions(points)
    kw = {"measure": measure, "axis": axis, "cell_axis": cell_axis, "idx": idx}
    gl = len(propagation.labels)
    loads = np.zeros((gl, 6, *strains["eps_a"].transpose(*dims).shape))
    for g in range(gl):
        plus, _ = mesh.strain_arrays(points, *_moved(propagation, pos, g, 1.0), **kw)
        minus, _ = mesh.strain_arrays(points, *_moved(propagation, pos, g, -1.0), **kw)
        loads[g] = 0.5 * (plus - minus)
    out = strains
    for k, v in enumerate(STRAIN_VARIABLES):
        if v not in strains:
            continue
        var = np.einsum("tfeka,tfekab,tfekb->tfe", jac[k], cov, jac[k])
        out = _errors(out, v, var, (loads[:, k] ** 2).sum(axis=0), dims)
    avg = _average_parts(strains, points, jac, loads, idx)
    return annotate(out), dataclasses.replace(propagation, average=avg)


def _average_parts(strains, points, jac, loads, idx) -> dict:
    """Per face-averaged strain (and ``eps_lat``): target gradients and loadings."""
    t_, f_, n_ = points.sizes["time"], points.sizes["face"], points.sizes["target"]
    out = {}
    for k, v in enumerate(STRAIN_VARIABLES):
        if v not in strains:
            continue
        val = strains[v].transpose("time", "face", "element").values
        ok = np.isfinite(val)
        cnt = ok.sum(axis=(1, 2))  # (T,)
        with np.errstate(invalid="ignore", divide="ignore"):
            wt = np.where(ok, 1.0 / cnt[:, None, None], 0.0)  # (T, F, E)
        grad = np.zeros((t_, f_, n_, 3))
        contrib = np.nan_to_num(jac[k]) * wt[..., None, None]  # (T, F, E, 4, 3)
        for node in range(4):
            np.add.at(grad, (slice(None), slice(None), idx[:, node]), contrib[:, :, :, node])
        load = (np.nan_to_num(loads[:, k]) * wt[None]).sum(axis=(2, 3))  # (G, T)
        out[v] = (grad, load)
    if "eps_r" in out and "eps_theta" in out:
        out["eps_lat"] = tuple(
            0.5 * (a + b) for a, b in zip(out["eps_r"], out["eps_theta"], strict=True)
        )
    return out


def _inside(y0: np.ndarray, height, domain: str) -> np.ndarray:
    """The targets of a regression domain (:func:`~stereotriax.strain.regression_axial_strain`)."""
    lo, hi = height
    with np.errstate(invalid="ignore"):
        inside = np.isfinite(y0) & (y0 >= lo) & (y0 <= hi)
        if domain == "middle_third":
            third = (hi - lo) / 3.0
            inside &= (y0 >= lo + third) & (y0 <= hi - third)
    return inside


def _regression(y, y0, inside):
    """``eps_a = -slope`` of ``dy = y - y0`` on ``y0`` over ``inside`` targets (last axis).

    ``y (..., T, F, N)``, ``y0 (..., F, N)``, ``inside (F, N)`` -> ``(eps_a (..., T, F),
    d eps_a / d y (..., T, F, N))``: the least squares of
    :func:`~stereotriax.strain.regression_axial_strain` on arrays.
    """
    y0 = y0[..., None, :, :]
    dy = y - y0
    w = (np.isfinite(dy) & inside).astype(float)
    n = w.sum(-1, keepdims=True)
    with np.errstate(invalid="ignore", divide="ignore"):
        mx = (w * np.where(w > 0, y0, 0.0)).sum(-1, keepdims=True) / n
        dev = np.where(w > 0, y0 - mx, 0.0)
        sxx = (dev**2).sum(-1, keepdims=True)
        good = (n >= 2) & (sxx > 0)
        grad = np.where(good, -dev / sxx, 0.0)
        eps = np.where(good[..., 0], (grad * np.where(w > 0, dy, 0.0)).sum(-1), np.nan)
    return eps, grad


def regression_uncertainty(axial: xr.Dataset, points: xr.Dataset, propagation=None):
    """The regression axial strains' random and systematic errors, by domain and face.

    Parameters
    ----------
    axial : xarray.Dataset
        Over ``(domain, time, face)`` (``rig.regression_strains``), its ``height``
        attribute the specimen's ends used.
    points : xarray.Dataset
        With the random errors of :func:`points_uncertainty`.
    propagation : Propagation, optional
        None: no systematic part (NaN).

    Returns
    -------
    axial : xarray.Dataset
        With ``eps_a_random_error`` and ``eps_a_systematic_error`` (1).
    parts : dict
        Per domain, the face-averaged regression's random target gradients
        ``(T, F, N)`` (along ``y``) and systematic loadings ``(G, T)``.

    Notes
    -----
    ``eps_a = -slope`` of ``dy`` on ``Y0`` is linear in the targets' ``y``:
    ``d eps_a / d y_i = -(Y0_i - mean Y0) / S_xx`` over the targets in the domain.
    Systematic: the regression recomputed on the points moved along each generator
    (``Y0`` too), over the same domain (the ends held), all generators at once.
    """
    height = tuple(float(h) for h in axial.attrs.get("height", (np.nan, np.nan)))
    var_y = np.nan_to_num(point_random_covariance(points)[..., 1, 1])  # (T, F, N)
    y = points["y"].transpose("time", "face", "target").values
    dims = ("time", "face")
    gl = 0 if propagation is None else len(propagation.labels)
    rand, syst, parts = [], [], {}
    for dom in (str(d) for d in axial["domain"].values):
        inside = _inside(y[0], height, dom)
        _, grad = _regression(y, y[0], inside)
        rand.append((grad**2 * var_y).sum(-1))
        if gl:
            dy = np.nan_to_num(propagation.points[..., 1].astype(np.float64))  # (G, T, F, N)
            plus, _ = _regression(y + dy, (y + dy)[:, 0], inside)
            minus, _ = _regression(y - dy, (y - dy)[:, 0], inside)
            load = 0.5 * (plus - minus)  # (G, T, F)
        else:
            load = np.zeros((0, *rand[-1].shape))
        syst.append((load**2).sum(0) if gl else np.full(rand[-1].shape, np.nan))
        val = axial["eps_a"].sel(domain=dom).transpose(*dims).values
        nf = np.isfinite(val).sum(axis=1)  # faces averaged per frame
        with np.errstate(invalid="ignore", divide="ignore"):
            wf = np.where(np.isfinite(val), 1.0 / nf[:, None], 0.0)  # (T, F)
        parts[dom] = (grad * wf[..., None], (np.nan_to_num(load) * wf[None]).sum(axis=2))
    base = np.isfinite(axial["eps_a"].transpose("domain", *dims).values)
    with np.errstate(invalid="ignore"):
        r = np.where(base, np.sqrt(np.stack(rand)), np.nan)
        s = np.where(base, np.sqrt(np.stack(syst)), np.nan)
    out = axial.assign(
        {error_name("eps_a", "random"): (("domain", *dims), r),
         error_name("eps_a", "systematic"): (("domain", *dims), s)}
    )  # fmt: skip
    return annotate(out), parts
