"""The synthetic specimen: a membrane-covered clay cylinder with dot targets.

Geometry
--------
The specimen is a right circular cylinder of ``radius`` and ``height`` (paper: 37.5 mm
and 150 mm) standing on the bottom platen at ``y = 0`` with its axis on the world
``y`` axis through the origin. Surface points are addressed by the angle
``theta = atan2(x, z)`` and the height ``Y``; the *unrolled* membrane has coordinates
``(s, Y)`` with ``s = radius * theta`` (arc length, mm).

Faces
-----
Four camera pairs look at the specimen from outside the cell. The Front pair looks
along ``+z`` from ``z < 0``, so the Front face is centred on ``theta = pi``
(the point ``(0, 0, -radius)``). With ``y`` up, the Front viewer's right is world
``-x``, so going round: Front ``pi``, Right ``-pi/2``, Rear ``0``, Left ``+pi/2``
(:data:`FACE_THETA`). For any face seen from outside, increasing ``theta`` runs to
the right in the image (``u`` increasing).

Grid and labels
---------------
Dots sit on rows of constant height (``vertical_pitch`` apart, centred on the
height) and on ``n_columns`` columns evenly spaced round the perimeter. A
``"staggered"`` grid shifts every row whose index differs in parity from the
reference row by half a column pitch (so the reference row is unshifted). One row
(the *reference row*, red in the paper) and one column per face (the *reference
columns*, green in the paper) have other colours; their intersection is the
``origin`` target.

Labels: ``row`` counts rows from the reference row, positive upward (increasing
``Y``). ``col`` (global) counts columns from the Front reference column in the
direction of increasing ``theta``, in ``0 .. n_columns - 1``. Because a global
column index must wrap somewhere, each face also numbers targets from its *own*
reference intersection: :meth:`Specimen.labels_for_face` gives ``face_col`` in
``-n_columns/2 .. n_columns/2 - 1`` counted from that face's reference column
(positive to the right in that face's images), continuous over the face. In a
staggered grid ``col`` is the integer column index within the row; odd rows
(relative to the reference row) are half a pitch further on (larger ``theta``).

Dots are circles of ``dot_diameter`` on the unrolled membrane.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
import xarray as xr

from .. import vocabulary
from .._validation import check_choice

__all__ = ["FACES", "FACE_THETA", "GRIDS", "Specimen"]

#: The four faces in the paper's order of naming.
FACES: tuple[str, ...] = ("front", "right", "rear", "left")

#: Angle ``theta = atan2(x, z)`` (rad) of the centre of each face.
FACE_THETA: dict[str, float] = {
    "front": math.pi,
    "right": -math.pi / 2,
    "rear": 0.0,
    "left": math.pi / 2,
}

#: Grid layouts.
GRIDS: tuple[str, ...] = ("square", "staggered")

_TWO_PI = 2.0 * math.pi


def _wrap(angle):
    """Wrap angles (rad) into ``[-pi, pi)``."""
    return (np.asarray(angle, dtype=np.float64) + math.pi) % _TWO_PI - math.pi


def _rgb(name: str, value) -> tuple[float, float, float]:
    arr = np.asarray(value, dtype=np.float64)
    if arr.shape != (3,) or not np.all(np.isfinite(arr)) or arr.min() < 0 or arr.max() > 1:
        raise ValueError(
            f"{name} must be an RGB triple of floats in [0, 1]; got {value!r} "
            "(divide 8-bit values by 255)"
        )
    return (float(arr[0]), float(arr[1]), float(arr[2]))


def _ramp(signed_distance, footprint):
    """Box-filter coverage of a straight edge: ``clip(0.5 + d / footprint, 0, 1)``.

    ``signed_distance`` is positive inside the shape (mm); ``footprint`` is the
    pixel width on the surface (mm). A zero footprint gives a hard 0/1 edge.
    """
    d = np.asarray(signed_distance, dtype=np.float64)
    fp = np.asarray(footprint, dtype=np.float64)
    if fp.ndim == 0 and fp <= 0:
        return (d > 0).astype(np.float64)
    with np.errstate(divide="ignore", invalid="ignore"):
        out = d / fp
    out += 0.5
    np.clip(out, 0.0, 1.0, out=out)
    if fp.ndim and fp.min(initial=np.inf) <= 0:
        out = np.where(fp > 0, out, d > 0)
    return out


@dataclass(frozen=True, kw_only=True)
class Specimen:
    """A cylindrical specimen with a dotted membrane.

    Parameters
    ----------
    radius, height : float
        Specimen size, mm (paper: 37.5 and 150).
    grid : {"square", "staggered"}
        Dot layout; see the module docstring.
    vertical_pitch : float
        Distance between rows, mm.
    n_columns : int
        Number of columns round the perimeter (circumferential pitch
        ``2 pi radius / n_columns``; see :meth:`from_pitch` to give it in mm).
    margin : float
        Minimum clear distance from a platen to the edge of the nearest dot, mm. The
        rows are centred on the height.
    dot_diameter : float
        Diameter of a dot on the unrolled membrane, mm.
    theta_offset : float
        Angle of column 0 of the (unshifted) rows, rad.
    reference_row : int or None
        Index (from the bottom, 0-based) of the reference (red) row; None: middle row.
    reference_columns : tuple of float
        Angles (rad) near which a reference (green) column is placed, each snapped to
        the nearest grid column. Default: one at the centre of each face.
    membrane_colour, dot_colour, row_colour, column_colour : RGB in [0, 1]
        Membrane background, plain dots, the reference row, the reference columns.
    origin_colour : RGB in [0, 1] or None
        Colour of the reference intersections; None: ``column_colour``.
    contrast : float
        Scales every dot's colour difference from the membrane (1 = as given).
    strip_angles : tuple of float
        Centre angles (rad) of filter-paper strips (vertical bands over the full
        height). The paper has eight; see :meth:`paper`.
    strip_width : float
        Angular width of each strip, rad.
    strip_colour : RGB in [0, 1]
    strips_hide_dots : bool
        Whether strips hide the dots they touch (True: painted over; False: the strips
        are under the membrane and only drawn, dots stay visible).
    tube_angle : float or None
        Centre angle (rad) of the drainage tube band; None: no tube.
    tube_width : float
        Width of the tube band, mm (arc length on the membrane).
    tube_span : tuple of float
        ``(Y_low, Y_high)`` extent of the tube band, mm.
    tube_colour : RGB in [0, 1]
    """

    radius: float = 37.5
    height: float = 150.0
    grid: str = "square"
    vertical_pitch: float = 7.5
    n_columns: int = 48
    margin: float = 5.0
    dot_diameter: float = 2.5
    theta_offset: float = 0.0
    reference_row: int | None = None
    reference_columns: tuple[float, ...] = tuple(FACE_THETA[f] for f in FACES)
    membrane_colour: tuple[float, float, float] = (0.12, 0.12, 0.12)
    dot_colour: tuple[float, float, float] = (0.92, 0.92, 0.92)
    row_colour: tuple[float, float, float] = (0.85, 0.12, 0.10)
    column_colour: tuple[float, float, float] = (0.10, 0.75, 0.20)
    origin_colour: tuple[float, float, float] | None = None
    contrast: float = 1.0
    strip_angles: tuple[float, ...] = ()
    strip_width: float = 0.16
    strip_colour: tuple[float, float, float] = (0.80, 0.78, 0.72)
    strips_hide_dots: bool = True
    tube_angle: float | None = None
    tube_width: float = 6.0
    tube_span: tuple[float, float] | None = None
    tube_colour: tuple[float, float, float] = (0.70, 0.75, 0.80)
    _cache: dict = field(default_factory=dict, init=False, repr=False, compare=False)

    def __post_init__(self):
        for name in ("radius", "height", "vertical_pitch", "dot_diameter"):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v > 0):
                raise ValueError(f"{name} must be a positive finite number (mm); got {v!r}")
        check_choice("grid", self.grid, GRIDS)
        if not isinstance(self.n_columns, (int, np.integer)) or self.n_columns < 4:
            raise ValueError(f"n_columns must be an integer >= 4; got {self.n_columns!r}")
        if not (0 <= self.margin < self.height / 2):
            raise ValueError(f"margin must be in [0, height/2); got {self.margin!r}")
        if self.dot_diameter >= min(self.vertical_pitch, self.circumferential_pitch):
            raise ValueError(
                f"dot_diameter {self.dot_diameter} mm must be smaller than both pitches "
                f"(vertical {self.vertical_pitch}, circumferential "
                f"{self.circumferential_pitch:.3f} mm); reduce it or increase the pitch"
            )
        n_rows = self.n_rows
        if n_rows < 1:
            raise ValueError(
                "no row of dots fits: increase height or reduce margin/vertical_pitch"
            )
        if self.reference_row is not None and not (0 <= self.reference_row < n_rows):
            raise ValueError(f"reference_row must be in [0, {n_rows}); got {self.reference_row}")
        if not (0 < self.contrast <= 1):
            raise ValueError(f"contrast must be in (0, 1]; got {self.contrast!r}")
        for name in (
            "membrane_colour",
            "dot_colour",
            "row_colour",
            "column_colour",
            "strip_colour",
            "tube_colour",
        ):
            object.__setattr__(self, name, _rgb(name, getattr(self, name)))
        if self.origin_colour is not None:
            object.__setattr__(self, "origin_colour", _rgb("origin_colour", self.origin_colour))
        object.__setattr__(
            self, "reference_columns", tuple(float(a) for a in self.reference_columns)
        )
        object.__setattr__(self, "strip_angles", tuple(float(a) for a in self.strip_angles))
        if not (0 < self.strip_width < math.pi):
            raise ValueError(
                f"strip_width must be an angle in (0, pi) rad; got {self.strip_width}"
            )
        if self.tube_width <= 0:
            raise ValueError(f"tube_width must be positive (mm); got {self.tube_width}")
        if self.tube_span is not None:
            lo, hi = (float(v) for v in self.tube_span)
            if not lo < hi:
                raise ValueError(
                    f"tube_span must be (Y_low, Y_high) with low < high; got {self.tube_span}"
                )
            object.__setattr__(self, "tube_span", (lo, hi))

    # --- alternative constructors -------------------------------------------------

    @classmethod
    def from_pitch(cls, *, circumferential_pitch: float, **kwargs) -> Specimen:
        """Build with the circumferential pitch as arc length (mm).

        The number of columns is ``round(2 pi radius / circumferential_pitch)`` so that
        the grid closes round the perimeter; the actual pitch is
        :attr:`circumferential_pitch`.
        """
        radius = kwargs.get("radius", 37.5)
        if circumferential_pitch <= 0:
            raise ValueError(
                f"circumferential_pitch must be positive; got {circumferential_pitch}"
            )
        n = max(4, round(_TWO_PI * radius / circumferential_pitch))
        return cls(n_columns=int(n), **kwargs)

    @classmethod
    def paper(cls, **kwargs) -> Specimen:
        """Build the paper's specimen: 75 x 150 mm, staggered grid, strips and a tube.

        Strips are placed midway between neighbouring face centres and the
        reference columns (``theta = pi/8 + k pi/4``); the drainage tube, which the
        paper says left part of the surface unobserved, runs between the Rear and
        Left faces. Any field can be overridden by keyword.
        """
        defaults = {
            "grid": "staggered",
            "strip_angles": tuple(math.pi / 8 + k * math.pi / 4 for k in range(8)),
            "strip_width": 0.12,
            "tube_angle": math.pi / 4,
        }
        defaults.update(kwargs)
        return cls(**defaults)

    # --- derived geometry ---------------------------------------------------------

    @property
    def circumferential_pitch(self) -> float:
        """Arc length between neighbouring columns, mm."""
        return _TWO_PI * self.radius / self.n_columns

    @property
    def column_angle(self) -> float:
        """Angle between neighbouring columns, rad."""
        return _TWO_PI / self.n_columns

    @property
    def n_rows(self) -> int:
        """Number of rows of dots."""
        usable = self.height - 2 * self.margin - self.dot_diameter
        return math.floor(usable / self.vertical_pitch + 1e-9) + 1 if usable >= 0 else 0

    @property
    def row_heights(self) -> np.ndarray:
        """Heights ``Y`` of the rows, mm, (n_rows,), centred on the height."""
        n = self.n_rows
        first = 0.5 * (self.height - (n - 1) * self.vertical_pitch)
        return first + self.vertical_pitch * np.arange(n)

    @property
    def reference_row_index(self) -> int:
        """Index from the bottom of the reference row."""
        return self.n_rows // 2 if self.reference_row is None else int(self.reference_row)

    @property
    def volume(self) -> float:
        """Reference volume ``pi R^2 H``, mm3."""
        return math.pi * self.radius**2 * self.height

    @property
    def area(self) -> float:
        """Reference cross-section ``pi R^2``, mm2."""
        return math.pi * self.radius**2

    def _row_shift(self, row_index):
        """Column shift (in column pitches) of rows: 0 or 0.5 (staggered)."""
        row_index = np.asarray(row_index)
        if self.grid == "square":
            return np.zeros(row_index.shape)
        return 0.5 * ((row_index - self.reference_row_index) % 2)

    @property
    def reference_column_indices(self) -> np.ndarray:
        """Grid column index ``j`` of each reference column, (n_ref,)."""
        a = (np.asarray(self.reference_columns) - self.theta_offset) / self.column_angle
        return np.round(a).astype(np.int64) % self.n_columns

    def face_reference_column(self, face: str) -> int:
        """Grid column index ``j`` of the reference column belonging to ``face``.

        It is the reference column nearest the face centre; it must lie within
        45 degrees of it.
        """
        check_choice("face", face, FACE_THETA)
        idx = self.reference_column_indices
        if idx.size == 0:
            raise ValueError("the specimen has no reference_columns; add one per face")
        angles = self.theta_offset + idx * self.column_angle
        gap = np.abs(_wrap(angles - FACE_THETA[face]))
        k = int(np.argmin(gap))
        if gap[k] > math.pi / 4 + 1e-9:
            raise ValueError(
                f"no reference column within 45 degrees of the {face} face "
                f"(theta = {FACE_THETA[face]:.3f} rad); add one to reference_columns"
            )
        return int(idx[k])

    def surface_point(self, theta, Y) -> np.ndarray:
        """Reference membrane point of angle ``theta`` (rad) and height ``Y`` (mm).

        ``(...,), (...,) -> (..., 3)``: ``(R sin theta, Y, R cos theta)``.
        """
        theta, Y = np.broadcast_arrays(
            np.asarray(theta, dtype=np.float64), np.asarray(Y, dtype=np.float64)
        )
        return np.stack(
            [self.radius * np.sin(theta), Y.copy(), self.radius * np.cos(theta)], axis=-1
        )

    # --- targets ------------------------------------------------------------------

    def _grid(self):
        """Row index i, column index j, theta, Y of every grid position (flat)."""
        if "grid" not in self._cache:
            i, j = np.meshgrid(np.arange(self.n_rows), np.arange(self.n_columns), indexing="ij")
            i = i.ravel()
            j = j.ravel()
            theta = _wrap(self.theta_offset + (j + self._row_shift(i)) * self.column_angle)
            Y = self.row_heights[i]
            self._cache["grid"] = (i, j, theta, Y)
        return self._cache["grid"]

    def _kinds(self, i, j):
        ref_row = i == self.reference_row_index
        ref_col = np.isin(j, self.reference_column_indices)
        kinds = vocabulary.TARGET_KINDS
        kind = np.full(i.shape, kinds.plain, dtype=np.int8)
        kind[ref_row] = kinds.row_reference
        kind[ref_col] = kinds.column_reference
        kind[ref_row & ref_col] = kinds.origin
        return kind

    def _kind_colours(self) -> np.ndarray:
        """Displayed colour of each target kind (after contrast), (4, 3)."""
        base = np.array(self.membrane_colour)
        raw = np.array(
            [
                self.dot_colour,
                self.row_colour,
                self.column_colour,
                self.origin_colour or self.column_colour,
            ]
        )
        return base + self.contrast * (raw - base)

    def _strip_distance(self, theta):
        """Signed distance (mm, positive inside) to the nearest strip, (...,)."""
        theta = np.asarray(theta, dtype=np.float64)
        if not self.strip_angles:
            return np.full(theta.shape, -np.inf)
        centres = np.sort(_wrap(np.asarray(self.strip_angles)))
        ext = np.concatenate([centres[-1:] - _TWO_PI, centres, centres[:1] + _TWO_PI])
        th = _wrap(theta)
        k = np.searchsorted(ext, th)  # ext[k-1] <= th < ext[k], 1 <= k <= n + 1
        gap = np.minimum(th - ext[k - 1], ext[k] - th)
        gap *= -self.radius
        gap += 0.5 * self.strip_width * self.radius
        return gap

    def _tube_distance(self, theta, Y):
        """Signed distance (mm, positive inside) to the drainage tube band, (...,)."""
        theta = np.asarray(theta, dtype=np.float64)
        Y = np.asarray(Y, dtype=np.float64)
        shape = np.broadcast_shapes(theta.shape, Y.shape)
        if self.tube_angle is None:
            return np.full(shape, -np.inf)
        tube = 0.5 * self.tube_width - np.abs(_wrap(theta - self.tube_angle)) * self.radius
        if self.tube_span is not None:
            lo, hi = self.tube_span
            tube = np.minimum(tube, np.minimum(Y - lo, hi - Y))
        return np.broadcast_to(tube, shape)

    def _band_distance(self, theta, Y):
        """Signed distances (mm, positive inside) to the strips and to the tube.

        Returns ``(strip_distance, tube_distance)``, each (...,), -inf where absent.
        """
        theta, Y = np.broadcast_arrays(
            np.asarray(theta, dtype=np.float64), np.asarray(Y, dtype=np.float64)
        )
        return self._strip_distance(theta), self._tube_distance(theta, Y)

    def _hidden(self, theta, Y):
        """Whether a dot centred at (theta, Y) touches a hiding band."""
        strip, tube = self._band_distance(theta, Y)
        r = 0.5 * self.dot_diameter
        hidden = tube > -r
        if self.strips_hide_dots:
            hidden |= strip > -r
        return hidden

    def targets(self) -> xr.Dataset:
        """All dot targets in the reference configuration.

        Returns
        -------
        xarray.Dataset
            Over dim ``target`` (``n_rows * n_columns``, including hidden dots so that
            target indices never change), ordered row by row from the bottom and by
            increasing global ``col``. Variables: ``x``, ``y``, ``z`` (mm, on the
            cylinder of ``radius``), ``kind`` (int8, :data:`vocabulary.TARGET_KINDS`),
            ``colour`` (target, rgb; displayed RGB in [0, 1] after ``contrast``),
            ``hidden`` (bool: covered by the drainage tube or, with
            ``strips_hide_dots``, a strip). Coordinates: ``target`` (int), ``row``,
            ``col`` (global labels; see the module docstring), ``theta0`` (rad),
            ``Y0`` (mm), ``grid_j`` (column index within the row, 0 at
            ``theta_offset``).

        Examples
        --------
        >>> t = Specimen().targets()
        >>> t.sizes["target"], int(t["hidden"].sum())
        (912, 0)
        >>> float(t["Y0"].min()), float(t["Y0"].max())
        (7.5, 142.5)
        """
        if "targets" in self._cache:
            return self._cache["targets"].copy(deep=True)
        i, j, theta, Y = self._grid()
        col = (j - self.face_reference_column("front")) % self.n_columns
        order = np.lexsort((col, i))
        i, j, theta, Y, col = i[order], j[order], theta[order], Y[order], col[order]
        kind = self._kinds(i, j)
        colours = self._kind_colours()[kind]
        ds = xr.Dataset(
            {
                "x": ("target", self.radius * np.sin(theta)),
                "y": ("target", Y.copy()),
                "z": ("target", self.radius * np.cos(theta)),
                "kind": ("target", kind),
                "colour": (("target", "rgb"), colours),
                "hidden": ("target", self._hidden(theta, Y)),
            },
            coords={
                "target": np.arange(i.size),
                "row": ("target", (i - self.reference_row_index).astype(np.int64)),
                "col": ("target", col.astype(np.int64)),
                "theta0": ("target", theta),
                "Y0": ("target", Y.copy()),
                "rgb": ["r", "g", "b"],
                "grid_j": ("target", j.astype(np.int64)),
            },
            attrs={
                "grid": self.grid,
                "radius": self.radius,
                "height": self.height,
                "vertical_pitch": self.vertical_pitch,
                "circumferential_pitch": self.circumferential_pitch,
                "dot_diameter": self.dot_diameter,
            },
        )
        ds["kind"].attrs.update(vocabulary.TARGET_KINDS.attrs())
        ds = vocabulary.annotate(ds)
        self._cache["targets"] = ds
        return ds.copy(deep=True)

    def labels_for_face(self, face: str, *, half_angle: float = math.radians(50)) -> xr.Dataset:
        """Per-face labels, counted from the face's own reference intersection.

        Parameters
        ----------
        face : {"front", "right", "rear", "left"}
        half_angle : float
            A face sees the targets whose ``theta0`` is within this angle (rad) of its
            centre (:data:`FACE_THETA`) and that are not hidden.

        Returns
        -------
        xarray.Dataset
            Over ``target`` (same order as :meth:`targets`): ``face_row`` (= ``row``),
            ``face_col`` (int, columns from the face's reference column, wrapped into
            ``[-n_columns/2, n_columns/2)``, increasing to the right in the face's
            images), ``visible`` (bool).
        """
        check_choice("face", face, FACE_THETA)
        t = self.targets()
        ref = self.face_reference_column(face)
        n = self.n_columns
        face_col = (t["grid_j"].values - ref + n // 2) % n - n // 2
        visible = (np.abs(_wrap(t["theta0"].values - FACE_THETA[face])) <= half_angle) & ~t[
            "hidden"
        ].values
        return xr.Dataset(
            {
                "face_row": ("target", t["row"].values.copy()),
                "face_col": ("target", face_col.astype(np.int64)),
                "visible": ("target", visible),
            },
            coords={"target": t["target"].values},
            attrs={"face": face},
        )

    # --- texture ------------------------------------------------------------------

    def _nearest(self, theta, Y):
        """Kernel: squared unrolled distance (mm2) and flat grid index ``i n_cols + j``."""
        heights = self.row_heights
        n_rows = heights.size
        inv_da = 1.0 / self.column_angle
        lo = np.floor((Y - heights[0]) * (1.0 / self.vertical_pitch))
        np.clip(lo, 0, n_rows - 1, out=lo)
        lo = lo.astype(np.int64)
        a0 = (theta - self.theta_offset) * inv_da
        best = None
        for i in (lo, np.minimum(lo + 1, n_rows - 1)):
            a = a0 - self._row_shift(i) if self.grid == "staggered" else a0
            j = np.rint(a)
            frac = a - j  # in [-0.5, 0.5]: no angle wrapping needed
            frac *= self.radius * self.column_angle
            dy = Y - heights[i]
            d2 = frac * frac + dy * dy
            flat = i * self.n_columns + j.astype(np.int64) % self.n_columns
            if best is None:
                best, best_flat = d2, flat
            else:
                better = d2 < best
                best = np.where(better, d2, best)
                best_flat = np.where(better, flat, best_flat)
        return best, best_flat

    def _luts(self):
        """Per grid position (flat ``i n_cols + j``): target index, colour, visibility."""
        if "luts" not in self._cache:
            t = self.targets()
            flat = (t["row"].values + self.reference_row_index) * self.n_columns + t[
                "grid_j"
            ].values
            n = self.n_rows * self.n_columns
            index = np.empty(n, dtype=np.int64)
            index[flat] = t["target"].values
            colour = np.empty((n, 3))
            colour[flat] = t["colour"].values
            shown = np.empty(n)
            shown[flat] = ~t["hidden"].values
            self._cache["luts"] = (index, colour, shown)
        return self._cache["luts"]

    def nearest_dot(self, theta, Y):
        """Nearest dot centre on the unrolled reference membrane.

        Parameters
        ----------
        theta, Y : array_like
            Surface coordinates (rad, mm), broadcastable.

        Returns
        -------
        distance : numpy.ndarray
            (...,) distance in mm from ``(radius * theta, Y)`` to the nearest dot
            centre, measured on the unrolled membrane.
        target : numpy.ndarray
            (...,) int index (into :meth:`targets`) of that dot.

        Notes
        -----
        The nearest dot lies in one of the two rows bracketing ``Y`` (rows farther
        away have the same column arrangement as one of these, at a larger vertical
        distance), at the nearest column of that row.
        """
        theta, Y = np.broadcast_arrays(
            np.asarray(theta, dtype=np.float64), np.asarray(Y, dtype=np.float64)
        )
        d2, flat = self._nearest(theta, Y)
        return np.sqrt(d2), self._luts()[0][flat]

    def _coverage(self, theta, Y, footprint):
        d2, flat = self._nearest(theta, Y)
        d = np.sqrt(d2, out=d2)
        np.subtract(0.5 * self.dot_diameter, d, out=d)
        cov = _ramp(d, footprint)
        cov *= self._luts()[2][flat]
        return cov, flat

    def dot_coverage(self, theta, Y, footprint=0.0):
        """Fraction of a pixel footprint covered by a (visible) dot.

        Parameters
        ----------
        theta, Y : array_like
            Surface coordinates (rad, mm) of the footprint centre, broadcastable.
        footprint : float or array_like
            Width of the pixel footprint on the membrane, mm (0 = point sample).

        Returns
        -------
        coverage : numpy.ndarray
            (...,) in [0, 1]: ``clip(0.5 + (r_dot - d) / footprint, 0, 1)``, the box
            filter of a straight edge at the local distance ``d`` to the dot centre;
            exact for an axis-aligned edge, second order in
            ``footprint / dot_diameter`` for the curved outline (the integrated area
            is 0.34 % large at 10 footprints per diameter). Hidden dots give 0.
        target : numpy.ndarray
            (...,) int index of the nearest dot.
        """
        theta, Y = np.broadcast_arrays(
            np.asarray(theta, dtype=np.float64), np.asarray(Y, dtype=np.float64)
        )
        cov, flat = self._coverage(theta, Y, footprint)
        return cov, self._luts()[0][flat]

    def texture(self, theta, Y, footprint=0.0) -> np.ndarray:
        """Membrane colour at reference surface points.

        Parameters
        ----------
        theta, Y : array_like
            Surface coordinates (rad, mm), broadcastable; heights outside
            ``[0, height]`` get the membrane colour (platens are the renderer's).
        footprint : float or array_like
            Pixel footprint on the membrane, mm, for anti-aliasing (see
            :meth:`dot_coverage`).

        Returns
        -------
        numpy.ndarray
            (..., 3) RGB in [0, 1]: membrane blended with the nearest dot's colour by
            its coverage; strips painted over the dots (``strips_hide_dots``) or under
            them, and the tube over everything, each by its own coverage.
        """
        theta, Y = np.broadcast_arrays(
            np.asarray(theta, dtype=np.float64), np.asarray(Y, dtype=np.float64)
        )
        cov, flat = self._coverage(theta, Y, footprint)
        base = np.asarray(self.membrane_colour)
        # sparse updates: dots and bands cover a small part of the membrane
        rgb = np.empty((cov.size, 3))
        rgb[:] = base
        cov = cov.reshape(-1)
        m = np.flatnonzero(cov)
        rgb[m] += cov[m, None] * (self._luts()[1][flat.reshape(-1)[m]] - base)
        layers = []
        if self.strip_angles:
            layers.append((self._strip_distance(theta), self.strip_colour, self.strips_hide_dots))
        if self.tube_angle is not None:
            layers.append((self._tube_distance(theta, Y), self.tube_colour, True))
        for dist, colour, over in layers:
            c = _ramp(dist, footprint).reshape(-1)
            m = np.flatnonzero(c)
            if m.size == 0:
                continue
            colour = np.asarray(colour)
            if over:
                rgb[m] += c[m, None] * (colour - rgb[m])
            else:  # under the membrane: blend into the background around the dots
                rgb[m] += ((1 - cov[m]) * c[m])[:, None] * (colour - base)
        return rgb.reshape((*theta.shape, 3))
