"""The quad mesh, :class:`~stereotriax.strain.StrainMesh`, and the specimen axis fit."""

from __future__ import annotations

import logging
from dataclasses import dataclass

import numpy as np
import pandas as pd
import xarray as xr

from stereotriax._validation import check_choice
from stereotriax.strain._kernels import (
    _AXES,
    _AXIS_METHODS,
    _CHUNK,
    _LAYOUTS,
    _MEASURES,
    _SF,
    _axis_groups,
    _cell_axes,
    _check_points,
    _circle_centres,
    _distance_to_line,
    _fig11,
    _inverse_2x2,
    _kabsch,
    _positions,
    _reference_positions,
    _right_cauchy_green,
    _strain_tensor,
    _tangent_basis,
)
from stereotriax.vocabulary import annotate

logger = logging.getLogger("stereotriax.strain")

# --------------------------------------------------------------------------------------
# axis fit
# --------------------------------------------------------------------------------------


def fit_axis(points: xr.Dataset, *, method: str = "circle", reference=0) -> xr.Dataset:
    """Fit the specimen axis in every frame from all visible targets.

    Parameters
    ----------
    points : xr.Dataset
        3D points over ``(time, face, target)`` (the points contract).
    method : {"circle", "rigid"}
        ``"circle"``: a vertical axis, the common centre of concentric least-squares
        circles in X-Z (one radius per face and row), fitted per frame; exact for a
        translating, barrelling or bulging specimen seen on any arc.
        ``"rigid"``: the best-fit rigid motion (Kabsch) of all visible targets from the
        reference state, applied to the cell axis; follows a tilting specimen, but a
        partial view of a non-uniform deformation leaks into it.
    reference : int or xr.Dataset
        Reference state for ``"rigid"`` (time index or points over (face, target)).

    Returns
    -------
    xr.Dataset over ``time``
        ``axis_x``, ``axis_z`` (mm, where the axis crosses the height of the targets'
        reference centroid), ``axis_tilt`` (rad), ``axis_rms`` (mm, rms residual),
        ``n_targets``.

    Notes
    -----
    The paper (Case L) found nominal radial strain corrupted by a translating
    specimen; radii about this fitted axis remove that (:doc:`/algorithms`, Strains).
    """
    points = _check_points(points)
    check_choice("method", method, _AXIS_METHODS)
    pos = _positions(points)
    t_, f_, n_, _ = pos.shape
    if method == "circle":
        group, ng = _axis_groups(points)
        a, b, rms, n = _circle_centres(pos.reshape(t_, f_ * n_, 3), group, ng)
        tilt = np.where(np.isfinite(a), 0.0, np.nan)
    else:
        p0 = _reference_positions(points, reference).reshape(f_ * n_, 3)
        r, c, c0, rms, n = _kabsch(p0, pos.reshape(t_, f_ * n_, 3))
        # cell axis (x = z = 0) at the reference centroid height, moved rigidly
        base = np.zeros_like(c0)
        base[:, 1] = c0[:, 1]
        pt = np.einsum("tij,tj->ti", r, base - c0) + c
        d = r[..., :, 1]
        s = (c0[:, 1] - pt[:, 1]) / d[:, 1]
        pt = pt + s[:, None] * d
        a, b = pt[:, 0], pt[:, 2]
        tilt = np.arctan2(np.hypot(d[:, 0], d[:, 2]), np.abs(d[:, 1]))
    ds = xr.Dataset(
        {
            "axis_x": ("time", a),
            "axis_z": ("time", b),
            "axis_tilt": ("time", tilt),
            "axis_rms": ("time", rms),
            "n_targets": ("time", n.astype(np.int64)),
        },
        coords={"time": points["time"]},
        attrs={"method": method},
    )
    return annotate(ds)


# --------------------------------------------------------------------------------------
# the mesh
# --------------------------------------------------------------------------------------


@dataclass(frozen=True, kw_only=True)
class StrainMesh:
    """Quad elements of four neighbouring grid targets (paper Fig. 11).

    Parameters
    ----------
    nodes : (n_element, 4) int array
        Target labels (values of the ``target`` coordinate) of nodes 1-4 of each
        element; 1-2 and 3-4 are vertical pairs, 1-3 and 2-4 horizontal pairs.
    row, col : (n_element,) int arrays
        Grid labels of node 1 (the element's lower-row, first-column corner).
    layout : {"square", "staggered"}

    Examples
    --------
    >>> import numpy as np, xarray as xr
    >>> rc = np.array([(r, c) for r in range(3) for c in range(4)])
    >>> grid = xr.Dataset(coords={"target": np.arange(12), "row": ("target", rc[:, 0]),
    ...                           "col": ("target", rc[:, 1])})
    >>> StrainMesh.from_grid(grid).n_elements
    6
    """

    nodes: np.ndarray
    row: np.ndarray
    col: np.ndarray
    layout: str = "square"

    def __post_init__(self):
        check_choice("layout", self.layout, _LAYOUTS)
        nodes = np.asarray(self.nodes)
        if nodes.ndim != 2 or nodes.shape[1] != 4:
            raise ValueError(f"nodes must have shape (n_element, 4); got {nodes.shape}")
        if not np.issubdtype(nodes.dtype, np.integer):
            raise TypeError("nodes must hold integer target labels")
        row = np.asarray(self.row)
        col = np.asarray(self.col)
        if row.shape != (nodes.shape[0],) or col.shape != (nodes.shape[0],):
            raise ValueError("row and col must have shape (n_element,) matching nodes")
        for name, v in (("nodes", nodes), ("row", row), ("col", col)):
            v = v.copy()
            v.setflags(write=False)
            object.__setattr__(self, name, v)

    @property
    def n_elements(self) -> int:
        """Number of elements."""
        return int(self.nodes.shape[0])

    @classmethod
    def from_grid(
        cls, points, *, layout: str = "square", n_columns: int | None = None
    ) -> StrainMesh:
        """Build the quads from the ``row``/``col`` coordinates over ``target``.

        Parameters
        ----------
        points : xr.Dataset or xr.DataArray
            Anything with integer coordinates ``row(target)``, ``col(target)`` and a
            ``target`` coordinate (3D points, detections, ``Specimen.targets()``).
        layout : {"square", "staggered"}
            See the module docstring for the staggered quad.
        n_columns : int, optional
            Number of column labels round the whole perimeter when ``col`` is a global
            label that wraps (``0 .. n_columns - 1``, as ``Specimen.targets()``): the
            quads between the last and the first column are then built too. Default:
            no wrap.

        Returns
        -------
        StrainMesh
            Elements ordered by (row, col) of node 1.
        """
        check_choice("layout", layout, _LAYOUTS)
        for c in ("row", "col"):
            if c not in points.coords or points[c].dims != ("target",):
                raise ValueError(f"points needs the integer coordinate {c!r} over 'target'")
        labels = np.asarray(points["target"].values)
        rows = np.asarray(points["row"].values)
        cols = np.asarray(points["col"].values)
        if not (np.issubdtype(rows.dtype, np.integer) and np.issubdtype(cols.dtype, np.integer)):
            raise TypeError("row and col must be integer grid labels")
        key = pd.MultiIndex.from_arrays([rows, cols])
        if key.has_duplicates:
            raise ValueError("two targets share one (row, col) label; labels must be unique")
        if layout == "square":
            dr, dc = 1, 1
        else:
            dr = 2
            order = np.lexsort((cols, rows))
            same_row = np.diff(rows[order]) == 0
            steps = np.diff(cols[order])[same_row]
            dc = int(steps.min()) if steps.size else 1
        if n_columns is not None:
            if isinstance(n_columns, bool) or not isinstance(n_columns, (int, np.integer)):
                raise TypeError(f"n_columns must be an integer or None; got {n_columns!r}")
            if n_columns < 2 or cols.min() < 0 or cols.max() >= n_columns:
                raise ValueError(
                    f"n_columns={n_columns} needs column labels in 0..n_columns-1; got "
                    f"{cols.min()}..{cols.max()}"
                )
        r, c = rows, cols
        cn = c + dc if n_columns is None else (c + dc) % n_columns
        cand = [(r, c), (r + dr, c), (r, cn), (r + dr, cn)]
        idx = np.stack(
            [key.get_indexer(pd.MultiIndex.from_arrays([rr, cc])) for rr, cc in cand], axis=1
        )
        keep = (idx >= 0).all(axis=1)
        if not keep.any():
            other = "staggered" if layout == "square" else "square"
            raise ValueError(
                f"no quad of four neighbouring targets found with layout={layout!r}; "
                f"check the row/col labels or try layout={other!r}"
            )
        idx = idx[keep]
        order = np.lexsort((c[keep], r[keep]))
        idx = idx[order]
        return cls(
            nodes=labels[idx].astype(np.int64),
            row=r[keep][order].astype(np.int64),
            col=c[keep][order].astype(np.int64),
            layout=layout,
        )

    # ---------------------------------------------------------------------------------

    def _node_index(self, points: xr.Dataset) -> np.ndarray:
        index = pd.Index(np.asarray(points["target"].values))
        pos = index.get_indexer(self.nodes.ravel())
        if (pos < 0).any():
            missing = np.unique(self.nodes.ravel()[pos < 0])[:10]
            raise ValueError(
                f"points lacks the mesh's target labels {missing.tolist()}; build the mesh "
                "from the same grid with StrainMesh.from_grid(points)"
            )
        return pos.reshape(self.nodes.shape)

    def strains(
        self,
        points: xr.Dataset,
        *,
        reference=0,
        measure: str = "nominal",
        axis: str = "cell",
        cell_axis=None,
    ) -> xr.Dataset:
        """Strains of every element, face and time.

        Parameters
        ----------
        points : xr.Dataset
            3D points over ``(time, face, target)``: ``x``, ``y``, ``z`` (mm), NaN
            where a face does not see a target; coordinates ``row``, ``col`` and, if
            present, ``Y0(face, target)``.
        reference : int or xr.Dataset
            Reference state: a time index (default the first frame: the stage start)
            or a Dataset of points over ``(face, target)``.
        measure : {"nominal", "log", "green"}
            Strain measure of the deformation-gradient strains
            (``eps_a_surface``, ``eps_theta_surface``, ``gamma``). The Fig. 11 strains
            are nominal by definition; convert with :func:`to_log_strain`.
        axis : {"cell", "fitted", "rigid"}
            Frame of the Fig. 11 strains. ``"cell"``: world frame, radii about the cell
            axis (``cell_axis``; default x = z = 0). ``"fitted"``: radii about the
            vertical axis fitted per frame (:func:`fit_axis` ``method="circle"``), so
            a translating specimen shows no radial strain. ``"rigid"``: all Fig. 11
            strains in the specimen frame that follows the best-fit rigid motion from
            the reference (translation and rotation about any axis removed).
        cell_axis : optional
            The cell axis for ``axis="cell"`` and ``"rigid"``: a
            :class:`~stereotriax.refraction.RefractiveCell` (its ``axis_point`` and
            ``axis_direction``), a pair ``(point, direction)`` of 3-vectors in mm, or a
            mapping of face name to either. Default: the world ``y`` axis through
            x = z = 0. Radii are distances from this line.

        Returns
        -------
        xr.Dataset over ``(time, face, element)``
            ``eps_a``, ``eps_theta``, ``eps_r``: Fig. 11 nominal strains (1);
            ``eps_a_surface``, ``eps_theta_surface``, ``gamma``: deformation-gradient
            strains (1) in ``measure``; ``status`` (int8, ``STATUS["strain"]``).
            Coordinates ``Y0(face, element)`` (mm), ``theta0(face, element)`` (rad),
            ``row(element)``, ``col(element)``, ``face``, ``time``.

        Notes
        -----
        Fig. 11 (paper), compression positive, nodes as in the module docstring::

            eps_a     = -1/2 sum_{(1,2),(3,4)} (dY - dY0) / dY0
            eps_theta = -1/2 sum_{(1,3),(2,4)} (c - c0) / c0,  c = chord in X-Z
            eps_r     = -1/4 sum_i (r_i - r0_i) / r0_i

        The deformation gradient is that of the bilinear quad at its centre,
        ``F = J A^-1`` with ``J`` the current centre Jacobian and ``A`` the reference
        one in the (axial, circumferential) tangent basis of the reference quad; from
        ``C = F^T F``: nominal = Biot ``U - I``, log = ``ln U``, green = ``(C - I)/2``,
        all negated (compression positive). ``gamma`` is twice the off-diagonal
        component of that negated tensor. These are invariant to any rigid motion.
        ``eps_theta`` is invariant to horizontal translation and rotation about a
        vertical axis; ``eps_r`` about the cell axis is not invariant to translation
        (use ``axis="fitted"``).
        """
        points = _check_points(points)
        check_choice("measure", measure, _MEASURES)
        check_choice("axis", axis, _AXES)
        pos = _positions(points)  # (T, F, N, 3)
        ref = _reference_positions(points, reference)  # (F, N, 3)
        idx = self._node_index(points)  # (E, 4)
        out, degenerate = self.strain_arrays(
            points, pos, ref, measure=measure, axis=axis, cell_axis=cell_axis, idx=idx
        )
        eps_a, eps_t, eps_r, eps_as, eps_ts, gam = out

        seen = np.isfinite(pos).all(-1)[:, :, idx].all(-1)  # (T, F, E)
        seen0 = np.isfinite(ref).all(-1)[:, idx].all(-1)  # (F, E)
        missing = ~(seen & seen0[None])
        degenerate = np.broadcast_to(degenerate[None], missing.shape) & ~missing
        # a failed axis fit or a collapsed node pair also leaves non-finite values
        nonfinite = ~np.isfinite(out).all(axis=0) & ~missing
        degenerate = degenerate | nonfinite
        bad = missing | degenerate
        status = np.full(missing.shape, _SF.ok, dtype=np.int8)
        status[missing] = _SF.missing_node
        status[degenerate] = _SF.degenerate

        def clean(v):
            return np.where(bad, np.nan, v)

        y0, th0 = _element_places(points, ref, idx, seen0)

        dims = ("time", "face", "element")
        ds = xr.Dataset(
            {
                "eps_a": (dims, clean(eps_a)),
                "eps_theta": (dims, clean(eps_t)),
                "eps_r": (dims, clean(eps_r)),
                "eps_a_surface": (dims, clean(eps_as)),
                "eps_theta_surface": (dims, clean(eps_ts)),
                "gamma": (dims, clean(gam)),
                "status": (dims, status),
            },
            coords={
                "time": points["time"],
                "face": points["face"],
                "element": np.arange(self.n_elements),
                "row": ("element", self.row),
                "col": ("element", self.col),
                "Y0": (("face", "element"), y0),
                "theta0": (("face", "element"), th0),
            },
            attrs={"measure": measure, "axis": axis, "layout": self.layout},
        )
        ds = annotate(ds, status=_SF)
        for v in ("eps_a", "eps_theta", "eps_r"):
            ds[v].attrs["description"] = "paper Fig. 11, nominal, compression positive"
        for v in ("eps_a_surface", "eps_theta_surface", "gamma"):
            ds[v].attrs["measure"] = measure
        return ds

    def strain_arrays(
        self, points, pos, ref, *, measure="nominal", axis="cell", cell_axis=None, idx=None
    ):
        """The numbers of :meth:`strains`, on position arrays: ``(6, T, F, E)`` and a mask.

        ``points`` gives the labels (``target``, ``row``, ``face``); ``pos (T, F, N, 3)``
        and ``ref (F, N, 3)`` the current and reference positions (mm), in the order of
        ``points``' targets. Returns the six strains in the order ``eps_a``,
        ``eps_theta``, ``eps_r``, ``eps_a_surface``, ``eps_theta_surface``, ``gamma``
        (not yet masked) and the ``(F, E)`` mask of degenerate reference quads: for
        callers that evaluate the strains many times over (finite differences,
        :mod:`stereotriax.uncertainty`) without building Datasets.
        """
        idx = self._node_index(points) if idx is None else idx
        t_, f_ = pos.shape[:2]
        frame, rad, rad0 = _frame_and_radii(points, pos, ref, axis, cell_axis)
        p0 = ref[:, idx, :]  # (F, E, 4, 3)
        r0 = rad0[:, idx]  # (F, E, 4)
        with np.errstate(invalid="ignore", divide="ignore"):
            a_ref, degenerate = _tangent_basis(p0)
            a_inv = _inverse_2x2(a_ref)
            out = np.empty((6, t_, f_, self.n_elements))
            # chunks over time keep the (time, face, element, node, 3) gathers small
            step = max(1, _CHUNK // max(1, f_ * self.n_elements))
            for t0 in range(0, t_, step):
                sl = slice(t0, min(t_, t0 + step))
                p = frame[sl][:, :, idx, :]
                out[0:3, sl] = _fig11(p, p0[None], rad[sl][:, :, idx], r0[None])
                if axis == "rigid":
                    p = pos[sl][:, :, idx, :]
                e_aa, e_at, e_tt = _strain_tensor(*_right_cauchy_green(p, a_inv[None]), measure)
                out[3, sl], out[4, sl], out[5, sl] = -e_aa, -e_tt, -2.0 * e_at
        return out, degenerate


def _frame_and_radii(points, pos, ref, axis, cell_axis):
    """Positions in the strain frame and node radii, now and in the reference.

    ``pos`` (T, F, N, 3) and ``ref`` (F, N, 3) in mm. Returns ``frame`` (T, F, N, 3),
    the positions with the rigid motion removed for ``axis="rigid"`` (else ``pos``),
    ``rad`` (T, F, N) and ``rad0`` (F, N), the radii about the fitted circle centres
    (``axis="fitted"``) or the cell axis.
    """
    t_, f_, n_, _ = pos.shape
    if axis == "rigid":
        r, c, c0, _, _ = _kabsch(ref.reshape(f_ * n_, 3), pos.reshape(t_, f_ * n_, 3))
        # p' = R^T (p - c) + c0 ~ p0 (row vectors: (p - c) @ R)
        frame = np.einsum("tfnj,tji->tfni", pos - c[:, None, None, :], r)
        frame = frame + c0[:, None, None, :]
    else:
        frame = pos
    if axis == "fitted":
        group, ng = _axis_groups(points)
        a, b, _, _ = _circle_centres(pos.reshape(t_, f_ * n_, 3), group, ng)
        a0, b0, _, _ = _circle_centres(ref.reshape(1, f_ * n_, 3), group, ng)
        rad = np.hypot(pos[..., 0] - a[:, None, None], pos[..., 2] - b[:, None, None])
        rad0 = np.hypot(ref[..., 0] - a0[0], ref[..., 2] - b0[0])
    else:
        a_pt, a_dir = _cell_axes(cell_axis, points["face"].values)
        rad = _distance_to_line(frame, a_pt, a_dir)
        rad0 = _distance_to_line(ref, a_pt, a_dir)
    return frame, rad, rad0


def _element_places(points, ref, idx, seen0):
    """Reference height ``Y0`` (mm) and azimuth ``theta0`` (rad) of each element, (F, E).

    The means over the element's nodes ``idx`` (E, 4) of the points' ``Y0`` and
    ``theta0`` coordinates where they have them, else of the reference positions
    ``ref`` (F, N, 3); NaN where the reference misses a node (``seen0`` (F, E) False).
    """
    if "Y0" in points.coords and set(points["Y0"].dims) == {"face", "target"}:
        y0n = points["Y0"].transpose("face", "target").values[:, idx]
    else:
        y0n = ref[..., 1][:, idx]
    if "theta0" in points.coords and set(points["theta0"].dims) == {"face", "target"}:
        th0n = points["theta0"].transpose("face", "target").values[:, idx]
    else:
        th0n = np.arctan2(ref[..., 0], ref[..., 2])[:, idx]
    with np.errstate(invalid="ignore"):
        y0 = np.where(seen0, y0n.mean(-1), np.nan)
        th0 = np.where(seen0, np.arctan2(np.sin(th0n).mean(-1), np.cos(th0n).mean(-1)), np.nan)
    return y0, th0
