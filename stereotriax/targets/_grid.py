"""The facade, :class:`~stereotriax.targets.TargetGrid`: the pattern and its ``detect``.

It runs steps 1 to 4 of :mod:`stereotriax.targets` (the other private modules).
"""

from __future__ import annotations

import logging
import math
import warnings
from dataclasses import dataclass

import numpy as np
import xarray as xr
from scipy.spatial import cKDTree

from stereotriax import vocabulary
from stereotriax._validation import check_choice
from stereotriax.errors import ConfigurationError, DetectionError
from stereotriax.targets._blobs import _RING_HOLE, _Blobs, _check_options, _find_blobs
from stereotriax.targets._colour import (
    _blob_colours,
    _classify_colours,
    _fit_curve,
    _nearest_chain,
    _rgb01,
)
from stereotriax.targets._numbering import (
    _FINAL_TOL,
    _NO_LABEL,
    _basis_at,
    _grow,
    _lattice_xy,
    _loo_residual,
    _seed_from_basis,
)
from stereotriax.targets._threshold import _as_grey
from stereotriax.vocabulary import STATUS, TARGET_KINDS

log = logging.getLogger("stereotriax.targets")

LAYOUTS = ("square", "staggered")


_D4_ROTATIONS = (
    np.array([[1, 0], [0, 1]]),
    np.array([[0, -1], [1, 0]]),
    np.array([[-1, 0], [0, -1]]),
    np.array([[0, 1], [-1, 0]]),
)


@dataclass(frozen=True, kw_only=True)
class TargetGrid:
    """The dot pattern on the membrane, and how to find and number it.

    Parameters
    ----------
    layout : {"square", "staggered"}
        Grid layout; in a staggered grid odd rows sit half a column to the right
        (module docstring).
    dot_diameter : float, optional
        Dot diameter in pixels; estimated from each image when None.
    pitch : (float, float), optional
        Expected range ``(min, max)`` of the nearest-neighbour spacing, pixels; the
        detection fails clearly outside it. None: automatic.
    polarity : {"auto", "dark", "light"}
        Dots darker or lighter than the membrane, or guessed from the image.
    block_factor : float
        Block of the adaptive threshold in dot diameters (paper: 4-6).
    offset : float
        Threshold offset in grey levels (paper: 10-20).
    row_colour, column_colour : str or RGB, optional
        Colours of the reference row and column (names from ``NAMED_COLOURS`` or RGB
        in [0, 1] / [0, 255]); None disables that reference.
    origin_colour : str or RGB, optional
        Colour of the intersection dot if it has its own (None: it carries the row or
        column colour).
    membrane_colour : str or RGB
        Nominal membrane colour the reference colours are defined against (the
        actual image neutral is measured around each dot).
    markers : tuple of (col, row), optional
        Ring ("donut") marker dots, as grid labels relative to the origin, the first
        being the origin itself, e.g. DICe's plate ``((0, 0), (5, 0), (0, 3))``.
        With markers, the grid is numbered from the rings and colours are not used.
    min_circularity, area_factor : float
        Noise rejection (see :func:`find_blobs`).
    tolerance : float
        Largest distance, in lattice units, from a blob's fractional lattice
        coordinates to its site for it to be labelled.
    max_gap : int
        Largest number of missing sites crossed when growing the labels.
    centroid : {"weighted", "binary"}
        Blob centroid (see :func:`find_blobs`); "weighted" (default) is about twice
        as accurate as the paper's binary centroid on anti-aliased dots.
    method : {"fast", "opencv"}
        Adaptive threshold implementation.

    Notes
    -----
    Paper: "Stereo-matching and 3D reconstruction" (patterned targets, reference
    row and column by colour) and "Precision" (binarisation, Fig. 4 and 6).
    """

    layout: str = "square"
    dot_diameter: float | None = None
    pitch: tuple[float, float] | None = None
    polarity: str = "auto"
    block_factor: float = 5.0
    offset: float = 15.0
    row_colour: object = "red"
    column_colour: object = "green"
    origin_colour: object = None
    membrane_colour: object = (0.5, 0.5, 0.5)
    markers: tuple[tuple[int, int], ...] | None = None
    min_circularity: float = 0.7
    area_factor: float = 3.0
    tolerance: float = 0.3
    max_gap: int = 3
    centroid: str = "weighted"
    method: str = "fast"

    def __post_init__(self):
        check_choice("layout", self.layout, LAYOUTS)
        _check_options(self.polarity, self.method, self.centroid)
        if self.dot_diameter is not None and not (
            np.isfinite(self.dot_diameter) and self.dot_diameter > 1
        ):
            raise ValueError(f"dot_diameter must be > 1 pixel; got {self.dot_diameter!r}")
        if self.pitch is not None:
            lo, hi = (float(p) for p in self.pitch)
            if not 0 < lo < hi:
                raise ValueError(
                    f"pitch must be (min, max) pixels with 0 < min < max; got {self.pitch}"
                )
            object.__setattr__(self, "pitch", (lo, hi))
        if not 1.0 <= self.block_factor <= 20.0:
            raise ValueError(
                f"block_factor must be in [1, 20] (paper: 4-6); got {self.block_factor}"
            )
        if not 0 < self.tolerance < 0.5:
            raise ValueError(f"tolerance must be in (0, 0.5) lattice units; got {self.tolerance}")
        if int(self.max_gap) != self.max_gap or self.max_gap < 0:
            raise ValueError(f"max_gap must be a non-negative integer; got {self.max_gap!r}")
        if not 0 <= self.min_circularity < 1:
            raise ValueError(f"min_circularity must be in [0, 1); got {self.min_circularity}")
        if self.area_factor <= 1:
            raise ValueError(f"area_factor must be > 1; got {self.area_factor}")
        for name in ("row_colour", "column_colour", "origin_colour", "membrane_colour"):
            v = _rgb01(name, getattr(self, name))
            object.__setattr__(self, name, None if v is None else tuple(float(x) for x in v))
        if self.membrane_colour is None:
            raise ValueError("membrane_colour must be a colour")
        if self.markers is not None:
            m = tuple((int(c), int(r)) for c, r in self.markers)
            if len(m) < 2 or m[0] != (0, 0) or len(set(m)) != len(m):
                raise ConfigurationError(
                    "markers must list >= 2 distinct (col, row) labels, the first (0, 0) "
                    f"(the origin); got {self.markers!r}"
                )
            if self.layout != "square":
                raise ConfigurationError("ring markers are supported on square grids only")
            object.__setattr__(self, "markers", m)

    @property
    def staggered(self) -> bool:
        """Whether alternate rows are offset by half a column."""
        return self.layout == "staggered"

    # --- detection --------------------------------------------------------------

    def _find(self, grey, colour=None):
        block = None
        if self.dot_diameter is not None:
            block = round(self.block_factor * self.dot_diameter) | 1
        return _find_blobs(
            grey,
            dot_diameter=self.dot_diameter,
            block=block,
            offset=self.offset,
            polarity=self.polarity,
            method=self.method,
            centroid=self.centroid,
            min_circularity=self.min_circularity,
            area_factor=self.area_factor,
            border=True,
            colour=colour,
        )

    def detect(
        self,
        image,
        *,
        origin: tuple[float, float] | None = None,
        directions: tuple[tuple[float, float], tuple[float, float]] | None = None,
        keep_unlabelled: bool = False,
    ) -> xr.Dataset:
        """Find, classify and number the targets of one image.

        Parameters
        ----------
        image : array (h, w) or (h, w, 3)
            uint8 greyscale or RGB (as :func:`stereotriax.io.read_image` gives).
        origin : (u, v), optional
            Seed: pixel position of the reference intersection (its nearest blob). Needed
            for greyscale images without ``markers``; overrides colours.
        directions : ((du, dv), (du, dv)), optional
            Image directions of increasing ``col`` and increasing ``row`` at the origin.
            Default: from the reference colours, else ``((1, 0), (0, -1))``.
        keep_unlabelled : bool
            Also return blobs that fit no lattice site (``status`` "unlabelled",
            ``row``/``col`` the int64 minimum).

        Returns
        -------
        xarray.Dataset
            Over ``target`` (integer index, sorted by row then col): ``u``, ``v``
            (pixel), ``area`` (pixel2), ``circularity`` (1), ``kind`` (int8,
            :data:`stereotriax.vocabulary.TARGET_KINDS`), ``status`` (int8,
            ``STATUS["detection"]``); coordinates ``row``, ``col`` (int64, (0, 0) at
            the reference intersection). Attributes ``layout``, ``polarity``,
            ``dot_diameter`` (pixel), ``width``, ``height`` (image size, pixel).

        Raises
        ------
        DetectionError
            A greyscale image without ``origin`` or ``markers``; no reference colours,
            or markers not found; too few dots to start numbering.

        Warns
        -----
        UserWarning
            No dot found (an empty Dataset is returned), or reference dots that
            disagree with the numbering.
        """
        grey, colour = _as_grey("image", image)
        ds = self._detect(grey, colour, origin, directions, keep_unlabelled)
        ds.attrs.update(width=int(grey.shape[1]), height=int(grey.shape[0]))
        return ds

    def _detect(self, grey, colour, origin, directions, keep_unlabelled):
        if origin is not None:
            origin = tuple(float(x) for x in origin)
            if len(origin) != 2 or not all(map(math.isfinite, origin)):
                raise ValueError(f"origin must be a finite pixel position (u, v); got {origin!r}")
        if directions is not None:
            d = np.asarray(directions, dtype=np.float64)
            if d.shape != (2, 2) or not np.isfinite(d).all() or abs(np.linalg.det(d)) < 1e-9:
                raise ValueError(
                    "directions must be two non-parallel image vectors ((du, dv), (du, dv)) "
                    f"for increasing col and row; got {directions!r}"
                )
        if origin is None and self.markers is None and colour is None:
            raise DetectionError(
                "a greyscale image has no colour references: pass origin=(u, v) (and "
                "optionally directions=...) to detect(), or give the grid ring markers"
            )
        blobs, polarity, diameter, _ = self._find(grey, colour)
        n = blobs.u.size
        if n == 0:
            warnings.warn("no dot target found in the image", UserWarning, stacklevel=3)
            return self._dataset(blobs, np.zeros(0, np.int8), None, None, polarity, diameter)
        P = np.stack([blobs.u, blobs.v], axis=1)
        self._check_pitch(P)
        kinds = np.full(n, TARGET_KINDS.plain, dtype=np.int8)
        hint_a = np.array([1.0, 0.0])
        hint_b = np.array([0.0, -1.0])
        if directions is not None:
            d = np.asarray(directions, dtype=np.float64)
            hint_a, hint_b = d[0] / np.linalg.norm(d[0]), d[1] / np.linalg.norm(d[1])
        if self.markers is not None and origin is None:
            return self._detect_markers(
                blobs, P, polarity, diameter, hint_a, hint_b, keep_unlabelled
            )
        if colour is not None and origin is None:
            kinds = self._classify(colour, blobs, diameter, polarity)
            centre = 0.5 * np.array([grey.shape[1] - 1, grey.shape[0] - 1])
            i0, ta, tb = self._intersection(P, kinds, centre)
            kinds[i0] = TARGET_KINDS.origin
            if directions is None:
                hint_a, hint_b = ta, tb
        else:
            if colour is not None:
                kinds = self._classify(colour, blobs, diameter, polarity)
            i0 = int(np.argmin(np.hypot(P[:, 0] - origin[0], P[:, 1] - origin[1])))
            kinds[i0] = TARGET_KINDS.origin
        rows, cols = self._number(P, i0, hint_a, hint_b, blobs.filled)
        self._check_references(rows, cols, kinds)
        return self._assemble(blobs, kinds, rows, cols, polarity, diameter, keep_unlabelled)

    # --- pieces -------------------------------------------------------------------

    def _check_pitch(self, P):
        if self.pitch is None or P.shape[0] < 2:
            return
        d, _ = cKDTree(P).query(P, k=2)
        med = float(np.median(d[:, 1]))
        lo, hi = self.pitch
        if not lo <= med <= hi:
            raise DetectionError(
                f"median dot spacing {med:.1f} px is outside the expected pitch range "
                f"{self.pitch}; check the image scale or TargetGrid(pitch=...)"
            )

    def _classify(self, colour, blobs, diameter, polarity):
        ratios = _blob_colours(colour, blobs, diameter)
        return _classify_colours(
            ratios,
            None if self.row_colour is None else np.array(self.row_colour),
            None if self.column_colour is None else np.array(self.column_colour),
            None if self.origin_colour is None else np.array(self.origin_colour),
            polarity,
            np.array(self.membrane_colour),
        )

    def _intersection(self, P, kinds, centre):
        """Index of the reference intersection; unit directions of +col and +row.

        Reference blobs of each kind are grouped into chains (neighbours within 3.5
        dot spacings); a view may show other faces' reference columns near its
        edges, so the chain nearest the image ``centre`` is this face's.
        """
        is_row = kinds == TARGET_KINDS.row_reference
        is_col = kinds == TARGET_KINDS.column_reference
        is_org = kinds == TARGET_KINDS.origin
        if is_org.sum() != 1 and (is_row.sum() < 2 or is_col.sum() < 2):
            raise DetectionError(
                f"found {int(is_row.sum())} row-reference and {int(is_col.sum())} "
                "column-reference dots by colour; need at least 2 of each. Check "
                "TargetGrid(row_colour=..., column_colour=...) or pass origin=(u, v)"
            )
        nn = float(np.median(cKDTree(P).query(P, k=2)[0][:, 1]))
        rr = _nearest_chain(P, np.flatnonzero(is_row | is_org), 3.5 * nn, centre, axis=1)
        cc = _nearest_chain(P, np.flatnonzero(is_col | is_org), 3.5 * nn, centre, axis=0)
        crow = _fit_curve(P[rr, 0], P[rr, 1], 2) if rr.size >= 2 else None  # v(u)
        ccol = _fit_curve(P[cc, 1], P[cc, 0], 2) if cc.size >= 2 else None  # u(v)
        org = np.flatnonzero(is_org)
        if org.size == 1:
            i0 = int(org[0])
        elif crow is None or ccol is None:
            raise DetectionError(
                "could not fit the reference row and column through the coloured dots; "
                "pass origin=(u, v)"
            )
        else:
            cand = np.union1d(rr, cc)
            dr = np.abs(P[cand, 1] - np.polyval(crow, P[cand, 0]))
            dc = np.abs(P[cand, 0] - np.polyval(ccol, P[cand, 1]))
            i0 = int(cand[np.argmin(dr + dc)])
        u0, v0 = P[i0]
        ta = np.array([1.0, np.polyval(np.polyder(crow), u0) if crow is not None else 0.0])
        tb = np.array([np.polyval(np.polyder(ccol), v0) if ccol is not None else 0.0, 1.0])
        ta /= np.linalg.norm(ta)
        tb = -tb / np.linalg.norm(tb)  # rows increase upward (decreasing v)
        return i0, ta, tb

    def _number(self, P, i0, hint_a, hint_b, area=None):
        A, B = _basis_at(P, i0, hint_a, hint_b, self.staggered)
        seeds = _seed_from_basis(P, i0, A, B, self.staggered, self.tolerance)
        if len(seeds) < 3:
            raise DetectionError(
                "fewer than two lattice neighbours around the reference intersection; "
                "check layout, origin and directions"
            )
        excluded = np.zeros(P.shape[0], dtype=bool)
        for _ in range(4):
            rows, cols, _ = _grow(
                P,
                seeds,
                staggered=self.staggered,
                tolerance=self.tolerance,
                max_gap=self.max_gap,
                area=area,
                excluded=excluded,
            )
            # consistency: every label must be predicted by its labelled neighbours
            loo = _loo_residual(P, rows, cols, self.staggered)
            bad = (rows != _NO_LABEL) & (loo > _FINAL_TOL)
            # a label with no labelled lattice neighbour came from a jump into the void
            # (a spurious blob beyond the grid's edge): the real grid continues
            lab = np.flatnonzero(rows != _NO_LABEL)
            if lab.size > 1:
                Q = _lattice_xy(rows[lab], cols[lab], self.staggered)
                cnt = cKDTree(Q).query_ball_point(Q, r=1.5, return_length=True)
                bad[lab[cnt <= 1]] = True
            bad[list(seeds)] = False
            if not bad.any():
                break
            log.debug("rejecting %d blobs that do not fit the lattice", int(bad.sum()))
            excluded |= bad
            ok = (rows != _NO_LABEL) & ~bad
            seeds = {int(i): (int(rows[i]), int(cols[i])) for i in np.flatnonzero(ok)}
        return rows, cols

    def _check_references(self, rows, cols, kinds):
        lab = rows != _NO_LABEL
        # (other faces' reference columns may be in view, far from col 0)
        near_c = lab & (np.abs(cols) <= 3)
        bad_r = lab & (kinds == TARGET_KINDS.row_reference) & (rows != 0)
        bad_c = near_c & (kinds == TARGET_KINDS.column_reference) & (cols != 0)
        nr = int((lab & (kinds == TARGET_KINDS.row_reference)).sum())
        nc = int((near_c & (kinds == TARGET_KINDS.column_reference)).sum())
        if bad_r.sum() > max(1, 0.1 * nr) or bad_c.sum() > max(1, 0.1 * nc):
            warnings.warn(
                f"{int(bad_r.sum())} of {nr} row-reference dots are not on row 0 and "
                f"{int(bad_c.sum())} of {nc} column-reference dots not on col 0: the "
                "numbering or the colour classification is suspect",
                UserWarning,
                stacklevel=4,
            )

    def _detect_markers(self, blobs, P, polarity, diameter, hint_a, hint_b, keep_unlabelled):
        spec = np.array(self.markers)  # (m, 2) (col, row)
        m = spec.shape[0]
        ring_idx = np.flatnonzero(blobs.hole_fraction > _RING_HOLE)
        if ring_idx.size < m:
            raise DetectionError(
                f"found {ring_idx.size} ring marker dots, the grid has {m}; check the "
                "threshold (offset, dot_diameter) or the markers"
            )
        ring_idx = ring_idx[np.argsort(-blobs.hole_fraction[ring_idx])]
        rows, cols = self._number(P, int(ring_idx[0]), hint_a, hint_b, blobs.filled)
        known = ring_idx[rows[ring_idx] != _NO_LABEL]
        lab = np.stack([cols[known], rows[known]], axis=1)  # (k, 2) (col, row)
        want = {tuple(x) for x in spec}
        for o in range(known.size):
            for Rm in _D4_ROTATIONS:
                t = (Rm @ (lab - lab[o]).T).T
                hit = np.array([tuple(x) in want for x in t])
                if hit.sum() != m or {tuple(x) for x in t[hit]} != want:
                    continue
                ok = rows != _NO_LABEL
                cr = np.stack([cols[ok], rows[ok]], axis=1) - lab[o]
                new = (Rm @ cr.T).T
                cols2 = np.full_like(cols, _NO_LABEL)
                rows2 = np.full_like(rows, _NO_LABEL)
                cols2[ok], rows2[ok] = new[:, 0], new[:, 1]
                kinds = np.full(P.shape[0], TARGET_KINDS.plain, dtype=np.int8)
                kinds[known[hit]] = TARGET_KINDS.marker
                kinds[known[o]] = TARGET_KINDS.origin
                return self._assemble(
                    blobs, kinds, rows2, cols2, polarity, diameter, keep_unlabelled
                )
        raise DetectionError(
            f"the ring markers found at labels {lab.tolist()} (relative to one of "
            f"them) do not match the expected layout {spec.tolist()} under any rotation"
        )

    def _assemble(self, blobs, kinds, rows, cols, polarity, diameter, keep_unlabelled):
        labelled = rows != _NO_LABEL
        status = np.where(labelled, STATUS["detection"].ok, STATUS["detection"].unlabelled)
        status = status.astype(np.int8)
        sel = np.ones(rows.size, bool) if keep_unlabelled else labelled
        order = np.flatnonzero(sel)
        order = order[np.lexsort((cols[order], rows[order], ~labelled[order]))]
        sub = _Blobs(*(f[order] for f in blobs))
        return self._dataset(
            sub, kinds[order], rows[order], cols[order], polarity, diameter, status[order]
        )

    def _dataset(self, blobs, kinds, rows, cols, polarity, diameter, status=None):
        n = blobs.u.size
        if rows is None:
            rows = np.zeros(0, np.int64)
            cols = np.zeros(0, np.int64)
        if status is None:
            status = np.zeros(n, np.int8)
        ds = xr.Dataset(
            {
                "u": ("target", blobs.u.astype(np.float64)),
                "v": ("target", blobs.v.astype(np.float64)),
                "area": ("target", blobs.area.astype(np.float64)),
                "circularity": ("target", blobs.circularity.astype(np.float64)),
                "kind": ("target", kinds.astype(np.int8)),
                "status": ("target", status.astype(np.int8)),
            },
            coords={
                "target": np.arange(n),
                "row": ("target", rows.astype(np.int64)),
                "col": ("target", cols.astype(np.int64)),
            },
            attrs={"layout": self.layout, "polarity": polarity, "dot_diameter": diameter},
        )
        return vocabulary.annotate(ds, status=STATUS["detection"], kind=TARGET_KINDS)
