"""The printed calibration sheet: its layout, its dots once wrapped on the cell, its files.

A calibration sheet is a flat sheet of paper printed with a square grid of dots,
``n_rows`` by ``n_columns``, ``pitch`` apart in both directions, wrapped round the outer
surface of the triaxial cell (paper Fig. 3c) and photographed by every camera of a
face. One row (the *reference row*) is printed red and one column (the *reference
column*) green; their intersection, green, is the origin of the numbering that
:class:`~stereotriax.targets.TargetGrid` gives the detected dots.

Numbering and frame
-------------------
``row`` counts rows from the reference row, positive **upward** (towards the top edge
of the printed sheet, world ``+y`` once wrapped); ``col`` counts columns from the
reference column, positive to the **right** as the sheet is seen from outside the cell
(increasing ``theta``). Row 0 / col 0 is the green dot at the intersection of the red
row and the green column. This is :class:`~stereotriax.targets.TargetGrid`'s numbering,
so the ``(row, col)`` a camera detects is the key into the sheet's coordinates.

Once wrapped, the world frame is the library's (docs/conventions.md): millimetres,
``y`` up along the cell axis, the origin on the cell axis, ``theta = atan2(x, z)``.
The dots lie on the cylinder of radius ``outer_radius + thickness`` (the paper's
thickness lifts them off the acrylic); the circumferential pitch printed on the flat
sheet is the arc length on that cylinder, so column ``col`` sits at
``theta = reference_angle + col * pitch / (outer_radius + thickness)`` and row ``row``
at ``y = reference_height + row * pitch``. The user places the sheet so that its
reference column is at ``reference_angle`` (default pi: the centre of the front face,
the point ``(0, y, -R)``, see :mod:`stereotriax.synthetic.specimen`) and its
reference row at ``reference_height`` above the bottom platen.

Files
-----
:meth:`CalibrationSheet.write_svg` and :meth:`CalibrationSheet.write_pdf` write the
sheet at true scale (print at 100 %, "actual size"): dots of ``dot_diameter`` at
``pitch``, the red row, the green column, the sheet's name and a scale bar to check
the print with a ruler. :meth:`CalibrationSheet.write_csv` writes every dot's
``row, col, x, y, z`` in mm once wrapped; ``stereotriax calibrate`` reads it back with
:func:`read_sheet_csv`.
"""

from __future__ import annotations

import csv
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import xarray as xr

from stereotriax.errors import ConfigurationError

__all__ = ["CalibrationSheet", "read_sheet_csv", "sheet_csv_parameters"]

#: Printed colours (RGB in [0, 1]): background and plain dots (the reference row and
#: column take their named colours from :data:`stereotriax.targets.NAMED_COLOURS`).
_PAPER = (0.10, 0.10, 0.10)
_DOT = (0.95, 0.95, 0.95)
_LABEL_BAND = 16.0  # mm below the grid for the name and the scale bar


def _positive(name, value):
    if not (isinstance(value, (int, float)) and math.isfinite(value) and value > 0):
        raise ValueError(f"{name} must be a positive finite number (mm); got {value!r}")


def _hex(rgb) -> str:
    return "#" + "".join(f"{round(255 * c):02x}" for c in rgb)


@dataclass(frozen=True, kw_only=True)
class CalibrationSheet:
    """A printed dot sheet and its dots once wrapped on the cell's outer surface.

    Parameters
    ----------
    outer_radius : float
        Outer radius of the cell the sheet is wrapped on, mm (paper: 133).
    pitch : float
        Distance between neighbouring dots, mm, in both directions (along a row it is
        the arc length once wrapped, i.e. the distance on the flat sheet).
    dot_diameter : float
        Printed dot diameter, mm.
    n_rows, n_columns : int
        Rows and columns of dots.
    reference_row, reference_column : int or None
        Index of the red row from the bottom and of the green column from the left
        (0-based); None: the middle one.
    reference_height : float
        World ``y`` of the reference row once wrapped, mm (height above the bottom
        platen, the world origin).
    reference_angle : float
        World ``theta = atan2(x, z)`` of the reference column once wrapped, rad
        (pi: the centre of the front face).
    thickness : float
        Thickness of the paper, mm: the dots lie at radius ``outer_radius + thickness``.
    margin : float
        Paper round the outer dots' centres, mm.
    row_colour, column_colour : str
        Names of the printed reference colours, from
        :data:`stereotriax.targets.NAMED_COLOURS` (as :class:`TargetGrid` takes them);
        the intersection dot has the column's colour.
    name : str or None
        Printed on the sheet and written in the CSV; None: built from the parameters.

    Examples
    --------
    >>> s = CalibrationSheet(outer_radius=133.0)
    >>> s.n_dots, s.size_mm
    (405, (280.0, 176.0))
    >>> t = s.dots()
    >>> o = t.where((t.row == 0) & (t.col == 0), drop=True)
    >>> round(float(o.x[0]), 9), float(o.y[0]), float(o.z[0])
    (0.0, 75.0, -133.1)
    """

    outer_radius: float = 133.0
    pitch: float = 10.0
    dot_diameter: float = 4.0
    n_rows: int = 15
    n_columns: int = 27
    reference_row: int | None = None
    reference_column: int | None = None
    reference_height: float = 75.0
    reference_angle: float = math.pi
    thickness: float = 0.1
    margin: float = 10.0
    row_colour: str = "red"
    column_colour: str = "green"
    name: str | None = None

    def __post_init__(self):
        for k in ("outer_radius", "pitch", "dot_diameter", "margin"):
            _positive(k, getattr(self, k))
        if not (math.isfinite(self.thickness) and self.thickness >= 0):
            raise ValueError(f"thickness must be >= 0 (mm); got {self.thickness!r}")
        if self.dot_diameter >= self.pitch:
            raise ValueError(
                f"dot_diameter ({self.dot_diameter} mm) must be smaller than pitch "
                f"({self.pitch} mm); reduce the dots or increase the pitch"
            )
        if self.margin < self.dot_diameter / 2:
            raise ValueError(f"margin must be at least half the dot diameter; got {self.margin}")
        for k in ("n_rows", "n_columns"):
            v = getattr(self, k)
            if not isinstance(v, (int, np.integer)) or isinstance(v, bool) or v < 3:
                raise ValueError(f"{k} must be an integer >= 3; got {v!r}")
        for k, n in (("reference_row", self.n_rows), ("reference_column", self.n_columns)):
            v = getattr(self, k)
            if v is None:
                object.__setattr__(self, k, int(n // 2))
            elif not isinstance(v, (int, np.integer)) or not 0 <= v < n:
                raise ValueError(f"{k} must be an index in [0, {n}); got {v!r}")
            else:
                object.__setattr__(self, k, int(v))
        span = (self.n_columns - 1) * self.pitch / self.radius
        if span >= math.pi:
            raise ValueError(
                f"the sheet's dots span {math.degrees(span):.0f} degrees of the cell; a "
                "sheet must cover less than half the circumference (fewer columns)"
            )
        from stereotriax.targets import NAMED_COLOURS

        for k in ("row_colour", "column_colour"):
            if getattr(self, k) not in NAMED_COLOURS:
                raise ValueError(
                    f"{k} must be one of {sorted(NAMED_COLOURS)}; got {getattr(self, k)!r}"
                )
        if self.row_colour == self.column_colour:
            raise ValueError("row_colour and column_colour must differ")
        for k in ("reference_height", "reference_angle"):
            if not math.isfinite(getattr(self, k)):
                raise ValueError(f"{k} must be finite; got {getattr(self, k)!r}")
        if self.name is None:
            object.__setattr__(
                self,
                "name",
                f"stereotriax sheet R{self.outer_radius:g} pitch {self.pitch:g} "
                f"dot {self.dot_diameter:g} mm, {self.n_rows}x{self.n_columns}",
            )

    # --- geometry ---------------------------------------------------------------

    @property
    def radius(self) -> float:
        """Radius of the dots once wrapped: ``outer_radius + thickness``, mm."""
        return float(self.outer_radius + self.thickness)

    @property
    def row_rgb(self) -> tuple[float, float, float]:
        """Printed RGB (in [0, 1]) of the reference row."""
        from stereotriax.targets import NAMED_COLOURS

        return tuple(NAMED_COLOURS[self.row_colour])

    @property
    def column_rgb(self) -> tuple[float, float, float]:
        """Printed RGB (in [0, 1]) of the reference column and the intersection."""
        from stereotriax.targets import NAMED_COLOURS

        return tuple(NAMED_COLOURS[self.column_colour])

    @property
    def n_dots(self) -> int:
        """Number of dots."""
        return self.n_rows * self.n_columns

    @property
    def size_mm(self) -> tuple[float, float]:
        """Printed page (width, height), mm: the grid, its margin and the label band."""
        w = (self.n_columns - 1) * self.pitch + 2 * self.margin
        h = (self.n_rows - 1) * self.pitch + 2 * self.margin + _LABEL_BAND
        return (float(w), float(h))

    @property
    def rows(self) -> np.ndarray:
        """Row labels, bottom to top, (n_rows,) int."""
        return np.arange(self.n_rows) - self.reference_row

    @property
    def cols(self) -> np.ndarray:
        """Column labels, left to right, (n_columns,) int."""
        return np.arange(self.n_columns) - self.reference_column

    def flat_xy(self, row, col) -> np.ndarray:
        """Dot centres on the printed page, mm from its bottom-left corner, ``(..., 2)``."""
        row, col = np.broadcast_arrays(np.asarray(row, float), np.asarray(col, float))
        x = self.margin + (col + self.reference_column) * self.pitch
        y = _LABEL_BAND + self.margin + (row + self.reference_row) * self.pitch
        return np.stack([x, y], axis=-1)

    def theta(self, col) -> np.ndarray:
        """World angle ``atan2(x, z)`` of columns once wrapped, rad."""
        return self.reference_angle + np.asarray(col, float) * self.pitch / self.radius

    def height(self, row) -> np.ndarray:
        """World ``y`` of rows once wrapped, mm."""
        return self.reference_height + np.asarray(row, float) * self.pitch

    def xyz(self, row, col) -> np.ndarray:
        """World coordinates of dots ``(row, col)`` once wrapped, ``(..., 3)`` mm."""
        row, col = np.broadcast_arrays(np.asarray(row, float), np.asarray(col, float))
        th = self.theta(col)
        return np.stack(
            [self.radius * np.sin(th), self.height(row), self.radius * np.cos(th)], axis=-1
        )

    def normals(self, row, col) -> np.ndarray:
        """Outward unit normals of the wrapped sheet at dots ``(row, col)``, ``(..., 3)``."""
        row, col = np.broadcast_arrays(np.asarray(row, float), np.asarray(col, float))
        th = self.theta(col)
        return np.stack([np.sin(th), np.zeros_like(th), np.cos(th)], axis=-1)

    def kinds(self, row, col) -> np.ndarray:
        """Target kind of dots (:data:`stereotriax.vocabulary.TARGET_KINDS` values)."""
        from stereotriax.vocabulary import TARGET_KINDS as K

        row, col = np.broadcast_arrays(np.asarray(row), np.asarray(col))
        kind = np.full(row.shape, K.plain, dtype=np.int8)
        kind[row == 0] = K.row_reference
        kind[col == 0] = K.column_reference
        kind[(row == 0) & (col == 0)] = K.origin
        return kind

    def dots(self) -> xr.Dataset:
        """Every dot, numbered, with its world coordinates once wrapped.

        Returns
        -------
        xarray.Dataset
            Over ``target`` (row by row from the bottom, left to right): ``x``, ``y``,
            ``z`` (mm, world frame, on the cylinder of :attr:`radius`), ``nx``, ``ny``,
            ``nz`` (1, outward normal), ``kind`` (int8); coordinates ``row``, ``col``
            (labels from the reference intersection; see the module docstring),
            ``target``.
        """
        r, c = np.meshgrid(self.rows, self.cols, indexing="ij")
        r, c = r.ravel(), c.ravel()
        p = self.xyz(r, c)
        n = self.normals(r, c)
        mm = {"units": "mm"}
        one = {"units": "1"}
        return xr.Dataset(
            {
                "x": ("target", p[:, 0], mm),
                "y": ("target", p[:, 1], mm),
                "z": ("target", p[:, 2], mm),
                "nx": ("target", n[:, 0], one),
                "ny": ("target", n[:, 1], one),
                "nz": ("target", n[:, 2], one),
                "kind": ("target", self.kinds(r, c)),
            },
            coords={"target": np.arange(r.size), "row": ("target", r), "col": ("target", c)},
            attrs={"sheet": self.name, "radius": self.radius, "pitch": self.pitch},
        )

    def known_xyz(self) -> dict[tuple[int, int], tuple[float, float, float]]:
        """``{(row, col): (x, y, z)}`` of every dot, for :func:`calibrate_from_targets`."""
        t = self.dots()
        return {
            (int(r), int(c)): (float(x), float(y), float(z))
            for r, c, x, y, z in zip(
                t.row.values, t.col.values, t.x.values, t.y.values, t.z.values, strict=True
            )
        }

    # --- files ------------------------------------------------------------------

    def _items(self):
        """(flat centres (n, 2) mm from bottom-left, colours (n, 3))."""
        r, c = np.meshgrid(self.rows, self.cols, indexing="ij")
        r, c = r.ravel(), c.ravel()
        colours = np.tile(np.array(_DOT), (r.size, 1))
        colours[r == 0] = self.row_rgb
        colours[c == 0] = self.column_rgb
        return self.flat_xy(r, c), colours

    def _scale_bar(self) -> tuple[float, float, float]:
        """(x0, y, length) of the scale bar, mm: 10 mm graduations."""
        length = 10.0 * max(1, min(10, math.floor(0.45 * self.size_mm[0] / 10.0)))
        return (self.margin, 5.0, length)

    def write_svg(self, path) -> Path:
        """Write the sheet as SVG at true scale (``width``/``height`` in mm).

        The drawing unit is the millimetre (``viewBox`` = page size in mm), ``y``
        down as SVG draws.
        """
        path = Path(path)
        w, h = self.size_mm
        xy, colours = self._items()
        r = 0.5 * self.dot_diameter
        out = [
            '<?xml version="1.0" encoding="UTF-8"?>',
            f'<svg xmlns="http://www.w3.org/2000/svg" width="{w:g}mm" height="{h:g}mm" '
            f'viewBox="0 0 {w:g} {h:g}">',
            f"<title>{self.name}</title>",
            f'<rect x="0" y="0" width="{w:g}" height="{h:g}" fill="{_hex(_PAPER)}"/>',
            '<g id="dots">',
        ]
        for (x, y), col in zip(xy, colours, strict=True):
            out.append(f'<circle cx="{x:.4f}" cy="{h - y:.4f}" r="{r:g}" fill="{_hex(col)}"/>')
        out.append("</g>")
        x0, yb, L = self._scale_bar()
        white = _hex(_DOT)
        out.append(
            f'<g id="scale_bar"><rect x="{x0:g}" y="{h - yb - 0.6:g}" width="{L:g}" '
            f'height="1.2" fill="{white}"/>'
        )
        for k in range(int(L // 10) + 1):
            out.append(
                f'<rect x="{x0 + 10 * k - 0.2:g}" y="{h - yb - 2.5:g}" width="0.4" '
                f'height="5" fill="{white}"/>'
            )
        out.append(
            f'<text x="{x0 + L + 3:g}" y="{h - yb + 1.5:g}" font-family="sans-serif" '
            f'font-size="4" fill="{white}">{L:g} mm</text></g>'
        )
        out.append(
            f'<text x="{x0:g}" y="{h - 11:g}" font-family="sans-serif" font-size="4" '
            f'fill="{white}">{self.name}; print at 100 % (actual size)</text>'
        )
        out.append("</svg>")
        path.write_text("\n".join(out) + "\n", encoding="utf-8")
        return path

    def write_pdf(self, path) -> Path:
        """Write the sheet as a one-page PDF at true scale (page = sheet, in mm / 25.4 in)."""
        from matplotlib.figure import Figure
        from matplotlib.patches import Circle, Rectangle

        path = Path(path)
        w, h = self.size_mm
        fig = Figure(figsize=(w / 25.4, h / 25.4))
        ax = fig.add_axes((0.0, 0.0, 1.0, 1.0))
        ax.set_xlim(0, w)
        ax.set_ylim(0, h)
        ax.set_axis_off()
        ax.add_patch(Rectangle((0, 0), w, h, facecolor=_PAPER, edgecolor="none"))
        xy, colours = self._items()
        for (x, y), col in zip(xy, colours, strict=True):
            ax.add_patch(Circle((x, y), 0.5 * self.dot_diameter, facecolor=col, edgecolor="none"))
        x0, yb, L = self._scale_bar()
        ax.add_patch(Rectangle((x0, yb - 0.6), L, 1.2, facecolor=_DOT, edgecolor="none"))
        for k in range(int(L // 10) + 1):
            ax.add_patch(
                Rectangle((x0 + 10 * k - 0.2, yb - 2.5), 0.4, 5, facecolor=_DOT, edgecolor="none")
            )
        pt = 4.0 / 25.4 * 72  # 4 mm text
        ax.text(x0 + L + 3, yb, f"{L:g} mm", color=_DOT, fontsize=pt, va="center")
        ax.text(
            x0, 11, f"{self.name}; print at 100 % (actual size)", color=_DOT, fontsize=pt,
            va="baseline",
        )  # fmt: skip
        fig.savefig(path, format="pdf", metadata={"Title": self.name})
        return path

    def write_csv(self, path) -> Path:
        """Write every dot: ``row, col, x_mm, y_mm, z_mm``, after a ``#`` header.

        The header states the sheet's parameters, the units (mm) and the frame, so the
        file alone is enough for :func:`read_sheet_csv`.
        """
        path = Path(path)
        t = self.dots()
        with open(path, "w", newline="", encoding="utf-8") as fh:
            fh.write(f"# {self.name}\n")
            fh.write(
                "# world coordinates of the dot centres once wrapped on the cell, mm: y up "
                "along the cell axis, origin on the axis, theta = atan2(x, z)\n"
            )
            fh.write(
                "# row from the red reference row, positive upward; col from the green "
                "reference column, positive to the right seen from outside\n"
            )
            fh.write(
                f"# outer_radius_mm={self.outer_radius:g} thickness_mm={self.thickness:g} "
                f"pitch_mm={self.pitch:g} dot_diameter_mm={self.dot_diameter:g} "
                f"reference_height_mm={self.reference_height:g} "
                f"reference_angle_rad={self.reference_angle:.12g}\n"
            )
            wr = csv.writer(fh)
            wr.writerow(["row", "col", "x_mm", "y_mm", "z_mm"])
            for r, c, x, y, z in zip(
                t.row.values, t.col.values, t.x.values, t.y.values, t.z.values, strict=True
            ):
                wr.writerow([int(r), int(c), f"{x:.6f}", f"{y:.6f}", f"{z:.6f}"])
        return path

    def write(self, folder, *, stem: str = "sheet") -> dict[str, Path]:
        """Write ``<stem>.pdf``, ``<stem>.svg`` and ``<stem>.csv`` into ``folder``."""
        folder = Path(folder)
        folder.mkdir(parents=True, exist_ok=True)
        return {
            "pdf": self.write_pdf(folder / f"{stem}.pdf"),
            "svg": self.write_svg(folder / f"{stem}.svg"),
            "csv": self.write_csv(folder / f"{stem}.csv"),
        }


def read_sheet_csv(path) -> dict[tuple[int, int], tuple[float, float, float]]:
    """Read a sheet CSV (:meth:`CalibrationSheet.write_csv`): ``{(row, col): (x, y, z)}``.

    Lines starting with ``#`` are comments; the columns are ``row, col, x_mm, y_mm,
    z_mm`` (any order; ``x, y, z`` are accepted too).

    Raises
    ------
    ConfigurationError
        Missing file or columns, a repeated ``(row, col)``, or a value that is not a
        number.
    """
    path = Path(path)
    if not path.is_file():
        raise ConfigurationError(f"sheet CSV {str(path)!r} does not exist")
    with open(path, encoding="utf-8") as fh:
        lines = [ln for ln in fh if ln.strip() and not ln.lstrip().startswith("#")]
    reader = csv.DictReader(lines)
    names = {n.strip(): n for n in (reader.fieldnames or [])}
    keys = []
    for k in ("x", "y", "z"):
        keys.append(names.get(f"{k}_mm", names.get(k)))
    if "row" not in names or "col" not in names or None in keys:
        raise ConfigurationError(
            f"sheet CSV {str(path)!r} needs columns row, col, x_mm, y_mm, z_mm; got "
            f"{sorted(names)}"
        )
    out = {}
    for i, rec in enumerate(reader):
        try:
            key = (int(rec[names["row"]]), int(rec[names["col"]]))
            val = tuple(float(rec[k]) for k in keys)
        except (TypeError, ValueError) as exc:
            raise ConfigurationError(f"sheet CSV {str(path)!r}, data line {i + 1}: {exc}") from exc
        if key in out:
            raise ConfigurationError(f"sheet CSV {str(path)!r} repeats (row, col) = {key}")
        out[key] = val
    if len(out) < 6:
        raise ConfigurationError(f"sheet CSV {str(path)!r} holds {len(out)} dots; need >= 6")
    return out


def sheet_csv_parameters(path) -> dict[str, float]:
    """The ``key=value`` parameters in a sheet CSV's ``#`` header, e.g. ``dot_diameter_mm``.

    Empty when the header has none (a CSV written by other software).
    """
    out = {}
    with open(Path(path), encoding="utf-8") as fh:
        for line in fh:
            if not line.startswith("#"):
                break
            for tok in line[1:].split():
                key, eq, val = tok.partition("=")
                if eq:
                    try:
                        out[key] = float(val)
                    except ValueError:
                        continue
    return out
