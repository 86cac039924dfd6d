"""A Zarr results store (format 2) that grows along ``time``, one commit per frame set.

``stereotriax watch`` appends each frame set's results (points, element strains,
regression strains, face averages, every camera's tracks) and rewrites the analysis
of the whole series (global strains, stiffness, degradation, precision) in a store
that ``Measurement.open``, :func:`xarray.open_zarr` and zarr read as any other. The
store is written here, not by :meth:`xarray.Dataset.to_zarr`: with zarr-python 3
that costs about 25 ms per array and call (a results store has about 80 arrays), which
alone would take a second per frame set. The metadata written is xarray's own
encoding of these Datasets (``tests/test_watch.py`` compares every ``.zarray``,
``.zattrs`` and ``.zgroup`` with what ``Dataset.to_zarr`` writes); the chunks are
uncompressed, ``time_chunk`` frames along ``time`` and whole along every other
dimension.

Safety
------
A frame set's arrays are written first and its commit last: the consolidated
metadata ``.zmetadata`` (written to a temporary name and renamed over the old one),
which holds the shape of every array and, in the ``_watch`` group's attributes, the
frames committed. A reader that opens the store with its consolidated metadata
(``Measurement.open``, ``xr.open_zarr``, ``zarr.open_consolidated``) sees the last
commit. A chunk file, once made (at its full size, renamed into place), is written
again in place: the values of the frames committed are written again unchanged, so
neither a reader nor a run killed mid-write ever finds them otherwise; the frames
appended after the commit lie beyond the shapes a reader knows. Only the analysis
groups, rewritten with every frame set, may for a moment hold the values of the next
commit. A run killed between its appends and its commit leaves arrays longer than
the commit says: :meth:`ResultsStore.truncate` cuts them back before the store grows
again. The arrays' own ``.zarray`` files (what a reader that ignores the consolidated
metadata reads) are brought up to date by :meth:`ResultsStore.flush`, which
``stereotriax watch`` calls when it has nothing else to do and when it ends; between
flushes they describe an earlier commit.
"""

from __future__ import annotations

import json
import os
import shutil
from pathlib import Path

import numpy as np
import xarray as xr

__all__ = ["ResultsStore", "encode_attrs"]

#: The group holding the store's own bookkeeping (attributes only).
WATCH_GROUP = "_watch"
_ZARR_FORMAT = 2


def encode_attrs(attrs: dict) -> dict:
    """Attributes as the JSON zarr stores them (NumPy scalars and arrays as Python)."""

    def enc(v):
        if isinstance(v, dict):
            return {str(k): enc(x) for k, x in v.items()}
        if isinstance(v, list | tuple):
            return [enc(x) for x in v]
        if isinstance(v, np.ndarray):
            return [enc(x) for x in v.tolist()]
        if isinstance(v, np.generic):
            return enc(v.item())
        if isinstance(v, float) and not np.isfinite(v):
            return "NaN" if np.isnan(v) else ("Infinity" if v > 0 else "-Infinity")
        return v

    return {str(k): enc(v) for k, v in attrs.items()}


def _stored(values: np.ndarray) -> np.ndarray:
    """An array as it is stored: strings fixed-width unicode, every other dtype as is."""
    if values.dtype.kind == "T":  # NumPy's variable-width strings (zarr 3 reads them so)
        return np.array(values.tolist(), dtype=str).reshape(values.shape)
    if values.dtype.kind == "O":
        if not all(isinstance(v, str) for v in values.ravel()):
            raise TypeError("only arrays of strings may hold Python objects in a results store")
        return values.astype(str)
    if values.dtype.kind not in "fiuU":
        raise TypeError(
            f"a results store holds float, integer and string arrays; got dtype {values.dtype}"
        )
    return values


def _fill(dtype: np.dtype):
    return "NaN" if dtype.kind == "f" else None


def _coordinates(ds: xr.Dataset, name: str) -> str | None:
    """A data variable's ``coordinates`` attribute, as xarray writes it: its coordinates."""
    dims = set(ds[name].dims)
    own = sorted(c for c in ds.coords if c not in ds.dims and set(ds[c].dims) <= dims)
    return " ".join(own) if own else None


def _group_coordinates(ds: xr.Dataset) -> str | None:
    """Non-dimension coordinates that no data variable carries (a group attribute)."""
    carried = set()
    for name in ds.data_vars:
        carried |= set((_coordinates(ds, name) or "").split())
    loose = sorted(c for c in ds.coords if c not in ds.dims and c not in carried)
    return " ".join(loose) if loose else None


class ResultsStore:
    """A results store on disk, its metadata in memory (see the module docstring).

    Parameters
    ----------
    path
        The store (a folder, ``.zarr``).
    """

    def __init__(self, path):
        self.path = Path(path)
        self.meta: dict = {}  # key ("group/var/.zarray", ...) -> its JSON document
        self._tails: dict = {}  # array key -> (chunk index, its buffer): the last chunk
        self._dirty: set = set()  # metadata files behind the consolidated metadata
        self._written: dict = {}  # chunk key -> the bytes last written (this process)
        mfile = self.path / ".zmetadata"
        if mfile.is_file():
            doc = json.loads(mfile.read_text(encoding="utf-8"))
            self.meta = dict(doc["metadata"])

    # -- reading the bookkeeping ---------------------------------------------------------

    def exists(self) -> bool:
        """Whether the store has a commit."""
        return f"{WATCH_GROUP}/.zattrs" in self.meta

    def state(self) -> dict:
        """The ``_watch`` group's attributes of the last commit (``{}`` without one)."""
        return dict(self.meta.get(f"{WATCH_GROUP}/.zattrs", {}))

    def arrays(self, group: str = "") -> list[str]:
        """The names of the arrays of ``group`` (its variables and coordinates)."""
        pre = f"{group}/" if group else ""
        out = []
        for key in self.meta:
            if key.startswith(pre) and key.endswith("/.zarray"):
                rest = key[len(pre) : -len("/.zarray")]
                if "/" not in rest:
                    out.append(rest)
        return sorted(out)

    def groups(self) -> list[str]:
        """Every group of the store (``""`` for the root)."""
        return sorted(k[: -len(".zgroup")].rstrip("/") for k in self.meta if k.endswith(".zgroup"))

    # -- files -------------------------------------------------------------------------

    def _write(self, key: str, data: bytes) -> None:
        path = self.path / key
        path.parent.mkdir(parents=True, exist_ok=True)
        tmp = path.with_name(f".{path.name}.{os.getpid()}.part")
        tmp.write_bytes(data)
        os.replace(tmp, path)

    def _put(self, key: str, doc, *, file: bool = True) -> None:
        """Set a metadata document; write its file now (``file``) or at :meth:`flush`."""
        if self.meta.get(key) == doc and key not in self._dirty:
            return
        self.meta[key] = doc
        if file:
            self._write(key, json.dumps(doc, indent=2, allow_nan=False).encode())
            self._dirty.discard(key)
        else:
            self._dirty.add(key)

    def _write_chunk(self, key: str, data: bytes) -> None:
        """A chunk file: made whole (renamed into place), then written again in place."""
        if self._written.get(key) == data:
            return
        path = self.path / key
        if key in self._written or (path.is_file() and path.stat().st_size == len(data)):
            fd = os.open(path, os.O_WRONLY)
            try:
                os.pwrite(fd, data, 0)
            finally:
                os.close(fd)
        else:
            self._write(key, data)
        self._written[key] = data

    def flush(self) -> None:
        """Write the metadata files that only the consolidated metadata holds up to date."""
        for key in sorted(self._dirty):
            if key in self.meta:
                self._write(key, json.dumps(self.meta[key], indent=2, allow_nan=False).encode())
        self._dirty.clear()

    def _group(self, group: str, attrs: dict) -> None:
        parts = group.split("/") if group else []
        for i in range(len(parts) + 1):
            g = "/".join(parts[:i])
            pre = f"{g}/" if g else ""
            if f"{pre}.zgroup" not in self.meta:
                self._put(f"{pre}.zgroup", {"zarr_format": _ZARR_FORMAT})
                self._put(f"{pre}.zattrs", {})
        pre = f"{group}/" if group else ""
        self._put(f"{pre}.zattrs", encode_attrs(attrs))

    def _chunk_key(self, key: str, index: tuple) -> str:
        return f"{key}/" + (".".join(map(str, index)) if index else "0")

    # -- writing -----------------------------------------------------------------------

    def write_group(self, group: str, ds: xr.Dataset, *, time_chunk: int = 32) -> None:
        """Write ``ds`` as ``group``, whole (a group written before is replaced).

        Each chunk file is replaced on its own, so a reader of the previous commit finds
        every file it expects. Arrays of an earlier write that ``ds`` no longer holds
        are removed.
        """
        self._group(group, dict(ds.attrs) | _with("coordinates", _group_coordinates(ds)))
        pre = f"{group}/" if group else ""
        for name in ds.variables:
            self._write_array(f"{pre}{name}", ds, name, time_chunk)
        for name in set(self.arrays(group)) - {str(n) for n in ds.variables}:
            for suffix in ("/.zarray", "/.zattrs"):
                self.meta.pop(f"{pre}{name}{suffix}", None)
            shutil.rmtree(self.path / f"{pre}{name}", ignore_errors=True)

    def _write_array(self, key: str, ds: xr.Dataset, name, time_chunk: int) -> None:
        var = ds[name].variable
        values = _stored(np.asarray(var.values))
        dims = list(var.dims)
        shape = values.shape
        chunks = [
            time_chunk if d == "time" else max(int(n), 1) for d, n in zip(dims, shape, strict=True)
        ]
        old = self.meta.get(f"{key}/.zarray")
        if (
            old is not None
            and old["dtype"] == values.dtype.str
            and len(old["chunks"]) == len(dims)
        ):
            chunks = list(old["chunks"])  # a rewrite keeps the chunks readers know
        attrs = dict(var.attrs)
        if name in ds.data_vars:
            attrs |= _with("coordinates", _coordinates(ds, name))
        attrs["_ARRAY_DIMENSIONS"] = dims
        self._put(f"{key}/.zattrs", encode_attrs(attrs))
        doc = _zarray(list(values.shape), chunks, values.dtype)
        same = old is not None and {**old, "shape": doc["shape"]} == doc
        self._put(f"{key}/.zarray", doc, file=not same)  # a new shape: at flush()
        self._tails.pop(key, None)
        if values.ndim == 0:
            self._write_chunk(self._chunk_key(key, ()), values.tobytes())
            return
        counts = [max(1, -(-s // c)) for s, c in zip(values.shape, chunks, strict=True)]
        for index in np.ndindex(*counts):
            sl = tuple(slice(i * c, (i + 1) * c) for i, c in zip(index, chunks, strict=True))
            buf = np.full(chunks, np.nan if values.dtype.kind == "f" else 0, values.dtype)
            part = values[sl]
            buf[tuple(slice(0, s) for s in part.shape)] = part
            self._write_chunk(self._chunk_key(key, index), buf.tobytes())

    def append(self, group: str, ds: xr.Dataset) -> None:
        """Append ``ds``'s frames to ``group``: every array over ``time`` grows by them.

        ``ds`` holds the group's variables over the new frames only; arrays without a
        ``time`` dimension are left as they are.
        """
        pre = f"{group}/" if group else ""
        for name in ds.variables:
            var = ds[name].variable
            if "time" not in var.dims:
                continue
            key = f"{pre}{name}"
            doc = self.meta.get(f"{key}/.zarray")
            if doc is None:
                raise KeyError(f"results store {str(self.path)!r} has no array {key!r}")
            axis = var.dims.index("time")
            values = _stored(np.asarray(var.values))
            if values.dtype.str != doc["dtype"]:
                values = values.astype(np.dtype(doc["dtype"]))
            self._append_rows(key, doc, axis, values)

    def _append_rows(self, key: str, doc: dict, axis: int, values: np.ndarray) -> None:
        shape, chunks = list(doc["shape"]), list(doc["chunks"])
        dtype = np.dtype(doc["dtype"])
        n, k, c = shape[axis], values.shape[axis], chunks[axis]
        for j in range(n // c, (n + k - 1) // c + 1):
            buf = self._tail(key, j, chunks, axis, dtype)
            lo, hi = max(n, j * c), min(n + k, (j + 1) * c)
            dst = [slice(None)] * len(chunks)
            src = [slice(None)] * len(chunks)
            dst[axis], src[axis] = slice(lo - j * c, hi - j * c), slice(lo - n, hi - n)
            buf[tuple(dst)] = values[tuple(src)]
            index = tuple(j if a == axis else 0 for a in range(len(chunks)))
            self._write_chunk(self._chunk_key(key, index), buf.tobytes())
        shape[axis] = n + k
        self._put(f"{key}/.zarray", {**doc, "shape": shape}, file=False)

    def _tail(self, key: str, j: int, chunks: list, axis: int, dtype) -> np.ndarray:
        """The buffer of chunk ``j`` along ``time`` (kept in memory while it fills)."""
        known = self._tails.get(key)
        if known is not None and known[0] == j:
            return known[1]
        if known is not None:  # that chunk is full: forget its bytes
            old = tuple(known[0] if a == axis else 0 for a in range(len(chunks)))
            self._written.pop(self._chunk_key(key, old), None)
        index = tuple(j if a == axis else 0 for a in range(len(chunks)))
        path = self.path / self._chunk_key(key, index)
        size = int(np.prod(chunks)) * dtype.itemsize
        if path.is_file() and path.stat().st_size == size:
            buf = np.fromfile(path, dtype=dtype).reshape(chunks).copy()
        else:
            buf = np.full(chunks, np.nan if dtype.kind == "f" else 0, dtype)
        self._tails[key] = (j, buf)
        return buf

    def truncate(self, n: int) -> None:
        """Cut every array over ``time`` back to ``n`` frames (uncommitted appends)."""
        for key in [k for k in self.meta if k.endswith("/.zarray")]:
            base = key[: -len("/.zarray")]
            dims = self.meta.get(f"{base}/.zattrs", {}).get("_ARRAY_DIMENSIONS", [])
            if "time" in dims:
                doc = self.meta[key]
                axis = dims.index("time")
                if doc["shape"][axis] > n:
                    shape = list(doc["shape"])
                    shape[axis] = n
                    self._put(key, {**doc, "shape": shape}, file=False)
                    self._tails.pop(base, None)

    def commit(self, state: dict) -> None:
        """Write the bookkeeping ``state`` and the consolidated metadata: the commit."""
        self._group(WATCH_GROUP, state)
        # sorted, so that every group's keys are contiguous: zarr-python 3 groups the
        # consolidated keys with itertools.groupby, and drops the children of a group
        # whose keys are split (an array added to a group after others were written)
        doc = {"metadata": dict(sorted(self.meta.items())), "zarr_consolidated_format": 1}
        self._write(".zmetadata", json.dumps(doc, indent=2, allow_nan=False).encode())

    def remove(self) -> None:
        """Delete the store."""
        shutil.rmtree(self.path, ignore_errors=True)
        self.meta, self._tails, self._dirty, self._written = {}, {}, set(), {}


def _zarray(shape: list, chunks: list, dtype: np.dtype) -> dict:
    return {
        "shape": shape,
        "chunks": chunks,
        "dtype": dtype.str,
        "fill_value": _fill(dtype),
        "order": "C",
        "filters": None,
        "dimension_separator": ".",
        "compressor": None,
        "zarr_format": _ZARR_FORMAT,
    }


def _with(key: str, value) -> dict:
    return {} if value is None else {key: value}
