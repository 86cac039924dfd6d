"""Colour references: white balance, classification, reference chains (step 3).

Step 3 of :mod:`stereotriax.targets`, whose docstring describes the method.
"""

from __future__ import annotations

import logging
import math

import numpy as np
from scipy.spatial import cKDTree

from stereotriax.targets._blobs import _Blobs, _mad
from stereotriax.vocabulary import TARGET_KINDS

log = logging.getLogger("stereotriax.targets")

#: Named reference colours (RGB in [0, 1]).
NAMED_COLOURS = {
    "red": (0.85, 0.12, 0.10),
    "green": (0.10, 0.75, 0.20),
    "blue": (0.10, 0.20, 0.85),
    "yellow": (0.85, 0.80, 0.10),
    "cyan": (0.10, 0.75, 0.80),
    "magenta": (0.80, 0.10, 0.75),
    "orange": (0.90, 0.50, 0.10),
}


def _rgb01(name: str, value) -> np.ndarray | None:
    if value is None:
        return None
    if isinstance(value, str):
        if value not in NAMED_COLOURS:
            raise ValueError(
                f"{name} must be an RGB triple or one of {sorted(NAMED_COLOURS)}; got {value!r}"
            )
        return np.array(NAMED_COLOURS[value])
    arr = np.asarray(value, dtype=np.float64)
    if arr.shape != (3,) or not np.isfinite(arr).all() or arr.min() < 0:
        raise ValueError(f"{name} must be an RGB triple (0-1 or 0-255); got {value!r}")
    return arr / 255.0 if arr.max() > 1.0 else arr


def _chroma(ratio: np.ndarray) -> np.ndarray:
    """Zero-sum log-chromaticity of channel ratios (..., 3) -> (..., 3)."""
    lr = np.log(np.clip(ratio, 1e-3, None))
    return lr - lr.mean(axis=-1, keepdims=True)


def _blob_colours(colour: np.ndarray, blobs: _Blobs, diameter: float) -> np.ndarray:
    """Per blob, mean colour ratio blob / surrounding membrane, (n, 3).

    The surround is an annulus between 0.75 and 1.25 diameters from the centre,
    which on any plausible grid is membrane; its median is the local neutral.
    """
    h, w = colour.shape[:2]
    n = blobs.u.size
    out = np.full((n, 3), np.nan)
    r_out = 1.25 * diameter
    for k in range(n):
        _x0, _y0, _bw, _bh = blobs.bbox[k]
        cx, cy = blobs.u[k], blobs.v[k]
        xa, xb = max(0, int(cx - r_out)), min(w, int(cx + r_out) + 2)
        ya, yb = max(0, int(cy - r_out)), min(h, int(cy + r_out) + 2)
        st = max(1, int(diameter // 16))  # ~16 samples per diameter suffice
        patch = colour[ya:yb:st, xa:xb:st].reshape(-1, 3).astype(np.float64)
        yy, xx = np.mgrid[ya:yb:st, xa:xb:st]
        rr = np.hypot(xx - cx, yy - cy).ravel()
        r_dot = 0.5 * math.sqrt(blobs.filled[k] / math.pi) * 2
        core = rr <= 0.6 * r_dot
        ring = (rr >= 0.75 * diameter) & (rr <= r_out)
        if core.sum() == 0 or ring.sum() == 0:
            continue
        dot = patch[core].mean(axis=0) + 1.0
        bg = np.median(patch[ring], axis=0) + 1.0
        out[k] = dot / bg
    return out


def _classify_colours(ratios, row_ref, col_ref, origin_ref, polarity, membrane):
    """Kinds (int8) from colour ratios, by log-chromaticity direction."""
    n = ratios.shape[0]
    kinds = np.full(n, TARGET_KINDS.plain, dtype=np.int8)
    ok = np.isfinite(ratios).all(axis=1)
    if not ok.any():
        return kinds
    ch = _chroma(ratios[ok])
    sat = np.linalg.norm(ch, axis=1)
    med = np.median(sat)
    thr = max(med + 6 * 1.4826 * _mad(sat), 0.15)
    refs = []
    names = []
    for kind, ref in (
        (TARGET_KINDS.row_reference, row_ref),
        (TARGET_KINDS.column_reference, col_ref),
        (TARGET_KINDS.origin, origin_ref),
    ):
        if ref is None:
            continue
        # the expected ratio of that dot to the membrane, if the membrane is neutral
        refs.append(_chroma((ref + 1 / 255) / (membrane + 1 / 255)))
        names.append(kind)
    if not refs:
        return kinds
    refs = np.array(refs)
    refs /= np.linalg.norm(refs, axis=1, keepdims=True)
    cosines = (ch / np.maximum(sat[:, None], 1e-12)) @ refs.T
    best = np.argmax(cosines, axis=1)
    coloured = (sat > thr) & (cosines[np.arange(ch.shape[0]), best] > 0.8)
    sub = np.full(ch.shape[0], TARGET_KINDS.plain, dtype=np.int8)
    sub[coloured] = np.array(names, dtype=np.int8)[best[coloured]]
    kinds[ok] = sub
    return kinds


def _fit_curve(a: np.ndarray, b: np.ndarray, deg: int):
    """Robust polynomial b(a) (two passes, 3-sigma rejection); returns coefficients."""
    deg = min(deg, max(a.size - 2, 0))
    if a.size < 2:
        return None
    c = np.polyfit(a, b, deg)
    for _ in range(2):
        r = b - np.polyval(c, a)
        s = max(1.4826 * _mad(r), 1e-6)
        keep = np.abs(r) <= 3 * s + 1.0
        if keep.sum() < deg + 2:
            break
        c = np.polyfit(a[keep], b[keep], deg)
    return c


def _nearest_chain(P, idx, radius, centre, axis):
    """The chain (connected within ``radius``) of points ``idx`` nearest ``centre``.

    ``axis`` 0 measures the distance along u (columns), 1 along v (rows).
    """
    if idx.size <= 1:
        return idx
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components

    pairs = cKDTree(P[idx]).query_pairs(radius, output_type="ndarray")
    g = coo_matrix((np.ones(len(pairs)), (pairs[:, 0], pairs[:, 1])), shape=(idx.size, idx.size))
    n, lab = connected_components(g, directed=False)
    if n == 1:
        return idx
    sizes = np.bincount(lab, minlength=n)
    dist = np.array([np.median(np.abs(P[idx[lab == k], axis] - centre[axis])) for k in range(n)])
    dist[sizes < 2] = np.inf  # isolated misclassified blobs are not a chain
    return idx[lab == int(np.argmin(dist))]
