"""Checkpoint identity: what a run's checkpoint folder was made from.

:meth:`stereotriax.rig.Test.measure` writes ``checkpoint.json`` in its checkpoint folder:
a key holding everything that determines the result (version, frames, times, chunking,
tracker and grid settings, calibrations, cell). A run resumes only from a folder whose
key matches; otherwise :func:`stamp` says, in words, what changed.
"""

from __future__ import annotations

import hashlib
import json
import logging
import re
from pathlib import Path

import numpy as np

from stereotriax import io
from stereotriax.errors import CheckpointError

log = logging.getLogger("stereotriax.rig")


def run_key(test, images, n, times, first, *, version: str) -> dict:
    """The key of a run of ``test`` (a :class:`~stereotriax.rig.Test`) on ``n`` frames."""
    tracker = re.sub(r",? ?progress=\w+", "", repr(test.tracker))
    bounds = set(range(0, n, test.chunk))
    bounds |= {min(n, lo + test.chunk) - 1 for lo in bounds}
    faces = {}
    for f in test.faces:
        cell = f.cell.to_dict() if hasattr(f.cell, "to_dict") else repr(f.cell)
        faces[f.name] = {
            "cameras": {c: _digest(json.dumps(cam.to_dict(), sort_keys=True))
                        for c, cam in f.cameras.items()},
            "cell": _digest(json.dumps(cell, sort_keys=True, default=repr)),
        }  # fmt: skip
    return {
        "version": version,
        "n_frames": n,
        "chunk": test.chunk,
        "split": test.split,
        "tracker": tracker,
        "grid": repr(test.grid),
        "times": _array_digest(np.asarray(times)),
        "faces": faces,
        "first": {
            c: None if first is None or c not in first else _frame_print(first[c], True)
            for c in images
        },
        "frames": {
            c: [_frame_print(_item(images[c], i), i in bounds) for i in range(n)] for c in images
        },
    }


def stamp(ckpt: Path, key: dict) -> None:
    """Refuse to resume from a checkpoint made for other inputs or settings, else stamp it.

    ``key`` (from :func:`run_key`) holds everything that determines the result (see
    ``checkpoint`` in :meth:`stereotriax.rig.Test.measure`); a mismatch raises
    :class:`~stereotriax.errors.CheckpointError` naming each part that changed and how
    to start afresh.
    """
    path = ckpt / "checkpoint.json"
    if path.exists():
        try:
            old = json.loads(path.read_text())
        except (OSError, ValueError):
            old = {}
        changes = _key_changes(old.get("key"), key)
        if changes:
            raise CheckpointError(
                f"checkpoint folder {str(ckpt)!r} holds the work of another run; "
                f"changed since: {'; '.join(changes)}. Resuming would mix the two. "
                "Start afresh with Test.measure(..., restart=True) (`stereotriax run "
                "--restart`), or use a new checkpoint folder"
            )
        if old.get("key") == key:
            return
        # photos that could not be read before can now: no finished chunk holds them
    else:
        leftovers = sorted(p.name for p in ckpt.glob("*.chunk*"))
        if leftovers:
            raise CheckpointError(
                f"checkpoint folder {str(ckpt)!r} holds chunks ({leftovers[0]}, ...) but "
                "no checkpoint.json saying what they were made from; start afresh with "
                "restart=True (`stereotriax run --restart`) or use a new folder"
            )
    digest = hashlib.sha256(json.dumps(key, sort_keys=True).encode()).hexdigest()
    with io.atomic_path(path) as tmp:
        tmp.write_text(json.dumps({"digest": digest, "key": key}))


def _digest(text: str) -> str:
    return hashlib.sha256(text.encode()).hexdigest()[:16]


def _array_digest(a: np.ndarray) -> str:
    a = np.ascontiguousarray(a)
    h = hashlib.sha256(f"{a.dtype.str}{a.shape}".encode())
    h.update(a.view(np.uint8) if a.dtype.kind != "O" else repr(a.tolist()).encode())
    return h.hexdigest()[:16]


def _item(frames, i):
    """Frame ``i`` without decoding it: its path for a photo series."""
    if isinstance(frames, io.ImageSeries):
        return frames.paths[i]
    item = frames[i]
    return item.compute() if type(item).__module__.split(".")[0] == "dask" else item


def _frame_print(item, content: bool) -> str:
    """A frame's fingerprint: a photo's name, size, mtime (+ content); an array's bytes."""
    if item is None:
        return "missing"
    if isinstance(item, str | Path):
        p = Path(item)
        try:
            st = p.stat()
        except OSError:
            return f"{p.name}|unreadable"
        out = f"{p.name}|{st.st_size}|{st.st_mtime_ns}"
        if content:
            out += "|" + hashlib.sha256(p.read_bytes()).hexdigest()[:16]
        return out
    return _array_digest(np.asarray(item))


def _key_changes(old, new) -> list[str]:
    """What differs between two checkpoint keys, in words."""
    if not isinstance(old, dict):
        return ["the folder was made by an older stereotriax (no checkpoint key)"]
    names = {
        "version": "the stereotriax version",
        "n_frames": "the number of frames",
        "chunk": "the chunk setting",
        "split": "the split setting",
        "tracker": "the tracker settings",
        "grid": "the grid settings",
        "times": "the frame times",
    }
    out = []
    for k, label in names.items():
        if old.get(k) != new[k]:
            out.append(f"{label} ({old.get(k)!r} -> {new[k]!r})"[:300])
    of, nf = old.get("faces") or {}, new["faces"]
    if set(of) != set(nf):
        out.append(f"the faces ({sorted(of)} -> {sorted(nf)})")
    for face in sorted(set(of) & set(nf)):
        oc, nc = of[face].get("cameras", {}), nf[face]["cameras"]
        if set(oc) != set(nc):
            out.append(f"the cameras of face {face!r} ({sorted(oc)} -> {sorted(nc)})")
        out += [f"the calibration of camera {c!r}" for c in nc if c in oc and oc[c] != nc[c]]
        if of[face].get("cell") != nf[face]["cell"]:
            out.append(f"the cell of face {face!r}")
    ofirst = old.get("first") or {}
    out += [f"`first` of camera {c!r}" for c, v in new["first"].items() if ofirst.get(c) != v]
    oframes = old.get("frames") or {}
    for c, prints in new["frames"].items():
        before = oframes.get(c)
        if before == prints:
            continue
        if before is None or len(before) != len(prints):
            out.append(f"the frames of camera {c!r}")
            continue
        # a photo that could not be read then is in no finished chunk: it may be back
        diff = [
            i
            for i, (a, b) in enumerate(zip(before, prints, strict=True))
            if a != b and not a.endswith("|unreadable")
        ]
        if not diff:
            continue
        i, k = diff[0], len(diff)
        what = prints[i].split("|")[0] if "|" in prints[i] else "an array"
        out.append(f"{k} frame(s) of camera {c!r}, first frame {i} ({what})")
    return out


def clear(ckpt: Path) -> None:
    """Remove what a run wrote to a checkpoint folder (and nothing else)."""
    removed = 0
    for p in ckpt.iterdir():
        if p.is_file() and (
            p.name == "checkpoint.json"
            or re.fullmatch(r".+\.chunk\d+\.(nc|session\.pkl)", p.name)
            or (p.name.startswith(".") and p.name.endswith(".part"))
        ):
            p.unlink()
            removed += 1
    log.info("checkpoint folder %s cleared (%d files)", ckpt, removed)
