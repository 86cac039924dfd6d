"""A tracking session as data: arrays in an ``.npz`` file plus JSON, declared and checked.

A checkpoint keeps the state of a :class:`~stereotriax.tracking.TrackingSession` after
each chunk so that a resumed run goes on exactly where the interrupted one stopped.
The state is written as plain data, never as a pickle: every array the session holds
goes to an uncompressed ``.npz`` file (NumPy's own format, read here without
``allow_pickle``), every number, flag and shape to a JSON document. Reading checks
both against the declaration below before anything is built from them: the members
of the ``.npz`` file are exactly the declared arrays, each array's dtype and shape
(from its header, before its data is read) are the declared ones, with the number of
targets ``n`` and the other sizes consistent across arrays, and the JSON values have
the declared types. A file that is not such data is refused with a
:class:`~stereotriax.errors.CheckpointError` naming it.

The declaration is the list of the tracker's state fields (``tracking._Run``): a field
added there without being declared here fails on the first write, so the format cannot
drift silently (``docs/reliability.md``, "Checkpoints").
"""

from __future__ import annotations

import contextlib
import hashlib
import io as _io
import math
import re
import zipfile
from pathlib import Path

import numpy as np

from stereotriax import io, subpixel
from stereotriax.errors import CheckpointError
from stereotriax.tracking import HybridTracker, TrackingSession, _Run

__all__ = [
    "SCHEMA",
    "arrays_digest",
    "read_session",
    "session_arrays",
    "write_arrays",
    "write_session",
]

#: Version of the declared layout below; a state of another version is refused.
SCHEMA = 1

# Arrays of the tracker's state: name -> (dtype, dims). A dim is a fixed size, "n"
# (the targets) or a name bound by the first array that uses it (the same in all).
_RUN_ARRAYS = {
    "pos0": ("f8", ("n", 2)),
    "pos": ("f8", ("n", 2)),
    "vel": ("f8", ("n", 2)),
    "t_last": ("i8", ("n",)),
    "visible": ("?", ("n",)),
    "center": ("i8", ("n", 2)),
    "delta": ("f8", ("n", 2)),
    "affine": ("f8", ("n", 4)),
    "t_template": ("i8", ("n",)),
    "polarity": ("f8", ("n",)),
    "contrast_t0": ("f8", ("n",)),
    "estimated": ("?", ("n",)),
}
# ... the arrays that are None in some states (before the first step, or by method)
_RUN_OPTIONAL = {
    "nbr": ("i8", ("n", "k")),
    "trusted": ("?", ("n",)),
    "ext": ("f8", ("n",)),
    "tmpl": ("f8", ("n", "t", "t")),
    "tmpl_ok": ("?", ("n",)),
    "level_t0": ("f8", ("n",)),
    "area_t0": ("f8", ("n",)),
}
# the reference subsets of method "icgn" (subpixel.IcgnReference), stored as "ref.<field>"
_REF = {
    "center": ("i8", ("n", 2)),
    "xi": ("f8", ("n", "K")),
    "eta": ("f8", ("n", "K")),
    "weight": ("f8", ("n", "K")),
    "f": ("f8", ("n", "K")),
    "fnorm": ("f8", ("n",)),
    "jac": ("f8", ("n", "K", 6)),
    "hess": ("f8", ("n", 6, 6)),
    "jsum": ("f8", ("n", 6)),
    "jf": ("f8", ("n", 6)),
    "scale": ("f8", ("n", 6)),
    "basis": ("f8", ("n", 6, 6)),
    "keep": ("?", ("n", 6)),
    "sum_fx2": ("f8", ("n",)),
    "sum_fy2": ("f8", ("n",)),
    "status": ("i1", ("n",)),
    "sgrad": ("f8", ("n", "K", 2)),
    "jsum_s": ("f8", ("n", 6)),
}
# numbers of the tracker's state: name -> JSON type
_RUN_SCALARS = {
    "r_dot": float,
    "radius": int,
    "reseeded": bool,
    "contrast0": float,
    "level0": float,
}
# fields rebuilt from the run's own settings rather than stored
_RUN_REBUILT = ("cfg", "shape", "n", "first")
# the session's own arrays: frame 0's result and the target coordinates
_FIRST = {
    "first.u": ("f8", ("n",)),
    "first.v": ("f8", ("n",)),
    "first.zncc": ("f8", ("n",)),
    "first.status": ("i1", ("n",)),
}
_COORDS = ("target", "row", "col")
_COORD_KINDS = "iuf"  # coordinates are numbers (any integer or float width)


def _declared(meta: dict) -> dict:
    """``name -> (dtype, dims)`` of every array a state with ``meta`` holds."""
    out = dict(_RUN_ARRAYS)
    out.update({k: v for k, v in _RUN_OPTIONAL.items() if k not in meta["absent"]})
    if "ref" not in meta["absent"]:
        out.update({f"ref.{k}": v for k, v in _REF.items()})
    out.update(_FIRST)
    for name in meta["coords"]:
        out[f"coord.{name}"] = (None, ("n",))  # dtype: a number (checked apart)
    return out


def session_arrays(session: TrackingSession) -> tuple[dict, dict]:
    """A session's state as ``(arrays, meta)``: NumPy arrays and JSON-able values.

    Raises
    ------
    TypeError
        If the tracker's state holds a field this module does not declare (a field
        added to ``tracking._Run`` must be declared here as well).
    """
    run = session._run
    fields = dict(vars(run))
    known = set(_RUN_ARRAYS) | set(_RUN_OPTIONAL) | set(_RUN_SCALARS) | set(_RUN_REBUILT)
    extra = sorted(set(fields) - known - {"ref"})
    if extra:
        raise TypeError(
            f"the tracking state has field(s) {extra} that stereotriax._session_state does "
            "not declare; declare them (dtype and dims) so checkpoints can hold them"
        )
    if tuple(subpixel.IcgnReference._fields) != tuple(_REF):
        raise TypeError("IcgnReference's fields changed; update _session_state._REF")
    arrays, absent = {}, []
    for name in (*_RUN_ARRAYS, *_RUN_OPTIONAL):
        if fields.get(name) is None:
            if name in _RUN_ARRAYS:
                raise TypeError(f"tracking state field {name!r} is None")
            absent.append(name)
        else:
            arrays[name] = np.asarray(fields[name])
    if run.ref is None:
        absent.append("ref")
    else:
        arrays.update({f"ref.{k}": np.asarray(a) for k, a in zip(_REF, run.ref, strict=True)})
    for k, a in zip(("u", "v", "zncc", "status"), session._first, strict=True):
        arrays[f"first.{k}"] = np.asarray(a)
    coords = {}
    for name, value in session.coords.items():
        coords[name] = name
        arrays[f"coord.{name}"] = np.asarray(value[1] if isinstance(value, tuple) else value)
    scalars = {}
    for name, kind in _RUN_SCALARS.items():
        value = fields[name]
        scalars[name] = bool(value) if kind is bool else kind(value)
    meta = {
        "schema": SCHEMA,
        "frames_done": int(session.frames_done),
        "shape": [int(s) for s in session.shape],
        "n": int(run.n),
        "label": getattr(session, "label", None),
        "tracker": repr(session.tracker),
        "scalars": scalars,
        "absent": absent,
        "coords": sorted(coords),
    }
    _check_arrays(
        {k: (a.dtype, a.shape) for k, a in arrays.items()}, meta, "the tracking state to write"
    )
    return arrays, meta


def write_arrays(path: Path, arrays: dict) -> None:
    """Write arrays to an uncompressed ``.npz`` file, atomically."""
    for name, a in arrays.items():
        if a.dtype.hasobject:  # never write what only a pickle could read back
            raise TypeError(f"array {name!r} holds Python objects")
    with io.atomic_path(path) as tmp, open(tmp, "wb") as fh:
        np.savez(fh, **arrays)


def arrays_digest(arrays: dict) -> str:
    """SHA-256 of named arrays: their names, dtypes, shapes and bytes, in name order."""
    h = hashlib.sha256()
    for name in sorted(arrays):
        a = np.ascontiguousarray(arrays[name])
        h.update(f"{name}|{a.dtype.str}|{a.shape}|".encode())
        h.update(a.view(np.uint8).reshape(-1))
    return h.hexdigest()


def write_session(session: TrackingSession, path: Path) -> dict:
    """Write a session's arrays to ``path`` (``.npz``, atomically); return its JSON part."""
    arrays, meta = session_arrays(session)
    write_arrays(path, arrays)
    return meta


def read_session(
    paths, meta: dict, tracker: HybridTracker, *, n: int, shape: tuple | None = None
) -> TrackingSession:
    """The session written by :func:`write_session`, checked against the declaration.

    Parameters
    ----------
    paths
        The ``.npz`` file, or several whose arrays together make the state (each
        array in one of them).
    meta
        Its JSON part (as :func:`write_session` returned it).
    tracker
        The tracker the session goes on with; its settings must be those the state
        was made with (its ``repr`` without the progress bar).
    n
        The number of targets the state must hold (the first frame's detection).
    shape
        The frames' shape ``(height, width)`` it must be for, when known.

    Raises
    ------
    CheckpointError
        If the file or ``meta`` is not a declared tracking state: missing or extra
        arrays, another dtype or shape, an object array (a pickle), wrong JSON types.
    """
    paths = [Path(paths)] if isinstance(paths, str | Path) else [Path(p) for p in paths]
    where = f"tracking state {str(paths[0])!r}"
    meta = _check_meta(meta, where)
    if meta["n"] != n or (shape is not None and tuple(meta["shape"]) != tuple(shape)):
        raise CheckpointError(
            f"{where} is for {meta['n']} targets in frames of {meta['shape']}; this run has "
            f"{n} targets{'' if shape is None else f' in frames of {list(shape)}'}"
        )
    if _settings(meta["tracker"]) != _settings(repr(tracker)):
        raise CheckpointError(
            f"{where} was made by {meta['tracker']}, not by this run's {tracker!r}"
        )
    arrays = _read_npz(paths, meta, where)
    return _build_session(arrays, meta, tracker)


def _build_session(arrays: dict, meta: dict, tracker: HybridTracker) -> TrackingSession:
    """Build the session from arrays and JSON that :func:`read_session` has checked."""
    run = _Run.__new__(_Run)
    state = {name: arrays.get(name) for name in (*_RUN_ARRAYS, *_RUN_OPTIONAL)}
    if "ref" in meta["absent"]:
        state["ref"] = None
    else:
        state["ref"] = subpixel.IcgnReference(*(arrays[f"ref.{k}"] for k in _REF))
    state.update(meta["scalars"])
    state.update(cfg=tracker, shape=tuple(meta["shape"]), n=meta["n"], first=None)
    vars(run).update(state)
    session = TrackingSession.__new__(TrackingSession)
    coords = {}
    for name in meta["coords"]:
        value = arrays[f"coord.{name}"]
        coords[name] = value if name == "target" else ("target", value)
    first = tuple(arrays[f"first.{k}"] for k in ("u", "v", "zncc", "status"))
    vars(session).update(
        tracker=tracker,
        coords=coords,
        shape=tuple(meta["shape"]),
        _run=run,
        _first=first,
        frames_done=meta["frames_done"],
    )
    if meta["label"] is not None:
        session.label = meta["label"]
    return session


def _settings(tracker_repr: str) -> str:
    """A tracker's ``repr`` without the progress bar, which changes no result."""
    return re.sub(r",? ?progress=\w+", "", tracker_repr)


def _check_meta(meta, where: str) -> dict:
    """Refuse a JSON part that is not what :func:`session_arrays` writes."""
    kinds = {
        "schema": int,
        "frames_done": int,
        "shape": list,
        "n": int,
        "label": (str, type(None)),
        "tracker": str,
        "scalars": dict,
        "absent": list,
        "coords": list,
    }
    if not isinstance(meta, dict) or set(meta) != set(kinds):
        got = sorted(meta) if isinstance(meta, dict) else type(meta).__name__
        raise CheckpointError(f"{where}: its description has keys {got}, not {sorted(kinds)}")
    for key, kind in kinds.items():
        if not isinstance(meta[key], kind) or (kind is int and isinstance(meta[key], bool)):
            raise CheckpointError(f"{where}: {key!r} has the wrong type ({meta[key]!r})")
    if meta["schema"] != SCHEMA:
        raise CheckpointError(
            f"{where} has layout {meta['schema']}, this stereotriax reads layout {SCHEMA}; "
            "start afresh with restart=True (`stereotriax run --restart`)"
        )
    shape = meta["shape"]
    if len(shape) != 2 or not all(isinstance(s, int) and s > 0 for s in shape):
        raise CheckpointError(f"{where}: 'shape' must be two positive integers; got {shape!r}")
    if meta["n"] < 1 or meta["frames_done"] < 1:
        raise CheckpointError(f"{where}: 'n' and 'frames_done' must be positive")
    radius = meta["scalars"].get("radius") if isinstance(meta["scalars"], dict) else None
    if not isinstance(radius, int) or isinstance(radius, bool) or not 0 < radius < min(shape):
        raise CheckpointError(f"{where}: the subset radius {radius!r} does not fit the frames")
    optional = {*_RUN_OPTIONAL, "ref"}
    if not all(isinstance(a, str) and a in optional for a in meta["absent"]):
        raise CheckpointError(f"{where}: 'absent' names arrays that are not optional")
    if sorted(meta["coords"]) != meta["coords"] or not set(meta["coords"]) <= set(_COORDS):
        raise CheckpointError(f"{where}: 'coords' must be some of {list(_COORDS)}, sorted")
    scalars = meta["scalars"]
    if set(scalars) != set(_RUN_SCALARS):
        raise CheckpointError(f"{where}: 'scalars' must have keys {sorted(_RUN_SCALARS)}")
    for name, kind in _RUN_SCALARS.items():
        value = scalars[name]
        ok = isinstance(value, bool) if kind is bool else (
            isinstance(value, int | float) and not isinstance(value, bool)
        )  # fmt: skip
        if not ok or (kind is int and not isinstance(value, int)):
            raise CheckpointError(f"{where}: {name!r} must be a {kind.__name__}; got {value!r}")
        if kind is float:
            scalars[name] = float(value)
            if not math.isfinite(scalars[name]):
                raise CheckpointError(f"{where}: scalar {name!r} is not finite")
    return meta


def _check_arrays(headers: dict, meta: dict, where: str) -> None:
    """Check ``name -> (dtype, shape)`` against the declaration for ``meta``."""
    declared = _declared(meta)
    missing, extra = sorted(set(declared) - set(headers)), sorted(set(headers) - set(declared))
    if missing or extra:
        raise CheckpointError(
            f"{where}: arrays missing {missing}, unexpected {extra}; it is not a tracking "
            "state written by this stereotriax"
        )
    sizes = {"n": meta["n"]}
    for name, (dtype, dims) in declared.items():
        got_dtype, shape = headers[name]
        got_dtype = np.dtype(got_dtype)
        if got_dtype.hasobject:
            raise CheckpointError(f"{where}: array {name!r} holds Python objects (a pickle)")
        ok = got_dtype.kind in _COORD_KINDS if dtype is None else got_dtype == np.dtype(dtype)
        if not ok:
            raise CheckpointError(
                f"{where}: array {name!r} has dtype {got_dtype}, expected {dtype or 'a number'}"
            )
        if len(shape) != len(dims):
            raise CheckpointError(f"{where}: array {name!r} has shape {shape}, expected {dims}")
        for size, dim in zip(shape, dims, strict=True):
            want = sizes.setdefault(dim, size) if isinstance(dim, str) else dim
            if size != want:
                raise CheckpointError(
                    f"{where}: array {name!r} has shape {shape}, expected {dims} with {sizes}"
                )
    # the free sizes are bounded by the subset: no file makes a reader allocate more
    side = 2 * meta["scalars"]["radius"] + 1
    limits = {"k": meta["n"] - 1, "t": side, "K": side * side}
    for dim, size in sizes.items():
        if dim in limits and size > limits[dim]:
            raise CheckpointError(
                f"{where}: size {dim}={size} exceeds {limits[dim]} (subset radius "
                f"{meta['scalars']['radius']}, {meta['n']} targets)"
            )


def _read_npz(paths: list, meta: dict, where: str) -> dict:
    """The arrays of ``.npz`` files, every header checked before any data is read."""
    try:
        with contextlib.ExitStack() as stack:
            members = {}
            for path in paths:
                zf = stack.enter_context(zipfile.ZipFile(path))
                for info in zf.infolist():
                    name = info.filename.removesuffix(".npy")
                    if name == info.filename or name in members:
                        raise CheckpointError(
                            f"{where}: member {info.filename!r} of {path.name} is not an "
                            "array, or is there twice"
                        )
                    with zf.open(info) as fh:
                        members[name] = (zf, info, *_npy_header(fh, info.filename, where))
            _check_arrays({k: v[2:] for k, v in members.items()}, meta, where)
            out = {}
            for name, (zf, info, _, _) in members.items():
                with zf.open(info) as fh:
                    data = _io.BytesIO(fh.read())
                out[name] = np.lib.format.read_array(data, allow_pickle=False)
            return out
    except CheckpointError:
        raise
    except (OSError, zipfile.BadZipFile, EOFError, ValueError) as exc:
        raise CheckpointError(
            f"{where} cannot be read ({exc}); it is damaged: delete the chunk's files or "
            "start afresh with restart=True"
        ) from exc


def _npy_header(fh, name: str, where: str):
    """``(dtype, shape)`` from a ``.npy`` header."""
    try:
        version = np.lib.format.read_magic(fh)
        if version == (1, 0):
            shape, _, dtype = np.lib.format.read_array_header_1_0(fh)
        elif version == (2, 0):
            shape, _, dtype = np.lib.format.read_array_header_2_0(fh)
        else:
            raise ValueError(f"npy format version {version}")
    except ValueError as exc:
        raise CheckpointError(f"{where}: member {name!r} is not a NumPy array ({exc})") from exc
    return dtype, shape
