"""Checkpoint folders: what a run's chunks were made from, checked before they are used.

:meth:`stereotriax.rig.Test.measure` with ``checkpoint=`` keeps its finished work in a
folder, as data only (layout 2; nothing in it is ever executed or unpickled)::

    checkpoint.json                  the run key and its SHA-256 digest
    <camera>.chunk<k>.nc             the tracks of chunk k (netCDF)
    <camera>.chunk<k>.state.npz      the tracking session after it (NumPy arrays)
    <camera>.chunk<k>.json           its manifest, written last: the chunk's frames, the
                                     SHA-256 of every photo (or array) it was tracked
                                     from, their flags, the times, the two files'
                                     SHA-256 and the session's numbers

The key (:func:`run_key`) holds what determines every chunk: the stereotriax version
and the versions of the libraries that change results (:func:`code_versions`), the
chunk and split settings, the tracker and the grid, each face's calibrations and
cell, ``first``. A run with another key is refused, naming what changed. A chunk is
used only if its manifest checks out: the digests of its files, its times and the
content of every photo, hashed again. A photo measured in a chunk that has changed
since is refused by name; a frame that was not tracked (unreadable, missing, of
another size or camera) and has changed since -- the photo became readable -- is
tracked again, with every later chunk of its camera, so the result equals a fresh
run. A series that only grew (photos appended) resumes: the last, partial chunk is
extended from its saved session and the new frames tracked, nothing else.
"""

from __future__ import annotations

import functools
import glob
import hashlib
import json
import logging
import os
import re
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np
import xarray as xr

from stereotriax import _session_state, io
from stereotriax._version import __version__
from stereotriax.errors import CheckpointError, ImageReadError, ResultsReadError
from stereotriax.vocabulary import STATUS

__all__ = ["LAYOUT", "CameraChunks", "Checkpoint", "code_versions", "package_version"]

log = logging.getLogger("stereotriax.rig")

#: Layout of the checkpoint folder this version writes and reads.
LAYOUT = 2
_FORMAT = "stereotriax checkpoint"
_FRAME = STATUS["frame"]
#: Frame flags of photos whose pixels the tracker never used: when such a photo has
#: changed since its chunk was written, the chunk is tracked again.
SKIPPED = ("unreadable", "wrong_size", "wrong_camera", "missing")
_MAX_JSON = 64 << 20  # bytes: a checkpoint's JSON documents are far smaller
_CHUNK_FILE = re.compile(r"(?P<cam>.+)\.chunk(?P<k>\d{5})\.(?P<ext>nc|state\.npz|json)")
_REF_FILE = re.compile(r"(?P<cam>.+)\.reference\.(?P<d>[0-9a-f]{16})\.npz")


# --- what the results depend on -------------------------------------------------------


@functools.cache  # the code of a running process does not change
def package_version() -> str:
    """The stereotriax version: its installed metadata, else the source tree's.

    From ``importlib.metadata`` when the package is installed and its metadata agrees
    with the code being run. A source checkout that is not installed (or whose code
    has moved on from the version it was installed as) gets ``<version>+source``.
    Either way, when the code runs from a source tree (a ``pyproject.toml`` beside the
    package: a clone, an editable install) the SHA-256 of its ``.py`` files is
    appended, since a commit changes results without changing the version string.
    """
    from importlib import metadata

    try:
        installed = metadata.version("stereotriax")
    except metadata.PackageNotFoundError:
        installed = None
    version = installed if installed == __version__ else f"{__version__}+source"
    package = Path(__file__).resolve().parent
    if (package.parent / "pyproject.toml").is_file():
        h = hashlib.sha256()
        for path in sorted(package.rglob("*.py")):
            h.update(path.relative_to(package).as_posix().encode() + b"\0")
            h.update(path.read_bytes())
        version += f" (source {h.hexdigest()[:16]})"
    return version


def code_versions() -> dict:
    """The versions of stereotriax and of the libraries that change tracking results.

    Returns
    -------
    dict
        ``stereotriax`` (:func:`package_version`) and: ``opencv``, which decodes every
        photo (its bundled libjpeg-turbo, libpng, libtiff) and binarises the dots;
        ``numpy`` and ``scipy``, whose linear algebra (the neighbours' affine fits, the
        IC-GN bases), B-spline prefilter and k-d trees the tracker and the detection
        run on; ``numba`` and ``llvmlite``, which compile the IC-GN kernels (with
        floating-point contraction, so the code generator changes the last bits), and
        ``kernels``: whether the compiled kernels or the NumPy path run. Pillow is not
        keyed: it reads only the photo headers, whose outcome (the times, the flags)
        the checkpoint compares frame by frame. xarray, h5netcdf and h5py only store
        the results, in formats that read back the same values.
    """
    import cv2
    import scipy

    from stereotriax.subpixel import has_compiled_kernels

    try:
        import llvmlite
        import numba
    except ImportError:  # pragma: no cover - numba is a dependency
        numba = llvmlite = None
    return {
        "stereotriax": package_version(),
        "opencv": cv2.__version__,
        "numpy": np.__version__,
        "scipy": scipy.__version__,
        "numba": None if numba is None else numba.__version__,
        "llvmlite": None if llvmlite is None else llvmlite.__version__,
        "kernels": "numba" if has_compiled_kernels() else "numpy",
    }


def run_key(test, images, first, *, versions: dict) -> dict:
    """The key of a run of ``test`` (a :class:`~stereotriax.rig.Test`): its settings.

    Nothing about the frames: each chunk's manifest says what it was made from, so a
    series may grow and resume.
    """
    tracker = re.sub(r",? ?progress=\w+", "", repr(test.tracker))
    faces = {}
    for f in test.faces:
        cell = f.cell.to_dict() if hasattr(f.cell, "to_dict") else repr(f.cell)
        faces[f.name] = {
            "cameras": {c: _digest(json.dumps(cam.to_dict(), sort_keys=True))
                        for c, cam in f.cameras.items()},
            "cell": _digest(json.dumps(cell, sort_keys=True, default=repr)),
        }  # fmt: skip
    return {
        "versions": versions,
        "chunk": test.chunk,
        "split": test.split,
        "tracker": tracker,
        "grid": repr(test.grid),
        "faces": faces,
        "first": {
            c: None if first is None or c not in first else _array_digest(first[c]) for c in images
        },
    }


def key_digest(key: dict) -> str:
    """SHA-256 of a key's canonical JSON."""
    return hashlib.sha256(json.dumps(key, sort_keys=True).encode()).hexdigest()


# --- the folder -----------------------------------------------------------------------


class Checkpoint:
    """A checkpoint folder, as one or more runs in this process use it.

    Give ``Test.measure(..., checkpoint=)`` a path, and every call checks the whole
    folder again: the content of every photo its finished chunks were tracked from is
    hashed. Give it a ``Checkpoint`` and the calls share what this object has seen: a
    photo or checkpoint file is hashed again only when its file changed since (its
    inode, size, modification or status-change time differ; copying tools such as
    ``cp -p`` and ``rsync -a`` keep the modification time but cannot keep the
    status-change time), and the first-frame detections, the chunks' tracks and the
    tracking sessions it read or wrote are kept in memory, each used again only while
    the checkpoint's files still are what it read or wrote. That is the call for a
    series that grows while it is measured: each call then hashes and tracks only the
    new frames (``benchmarks/checkpoint.py`` prints what a call costs).

    Parameters
    ----------
    folder
        The checkpoint folder (created when needed).

    Examples
    --------
    >>> ck = Checkpoint("ckpt")  # doctest: +SKIP
    >>> m = test.measure(images, times=times, checkpoint=ck)  # doctest: +SKIP
    >>> # ... more photos arrive ...
    >>> m = test.measure(more_images, times=more_times, checkpoint=ck)  # doctest: +SKIP
    """

    def __init__(self, folder):
        self.folder = Path(folder)
        # what this process has seen: path -> (stat identity, sha256) of hashed files;
        # path -> (sha256, Dataset) of chunk tracks; camera -> (state sha256, session)
        # and camera -> (IcgnReference, digest) last written; first-frame detections
        self._memo: dict = {"hashes": {}, "tracks": {}, "sessions": {}, "refs": {}}
        self._detections: dict = {}

    def detect(self, camera: str, image, grid):
        """``grid.detect`` of a camera's first frame, once per frame content and grid."""
        key = (_fingerprint(image, self._memo["hashes"])["sha256"], repr(grid))
        known = self._detections.get(camera)
        if known is None or known[0] != key:
            if isinstance(image, str | os.PathLike):
                image = io.read_image(image, grey=False)
            known = self._detections[camera] = (key, grid.detect(image))
        return known[1]

    def __repr__(self) -> str:
        return f"Checkpoint({str(self.folder)!r})"

    def clear(self) -> None:
        """Remove what a run wrote to the folder (and nothing else)."""
        clear(self.folder)
        for seen in self._memo.values():
            seen.clear()

    def open(self, test, images, times, first) -> dict:
        """Check the folder against a run; return each camera's :class:`CameraChunks`.

        Raises
        ------
        CheckpointError
            The folder holds the work of another run (other settings, a measured photo
            changed since, other times, fewer frames), of an older stereotriax, or
            files that are not what its manifests say.
        ResultsReadError
            A chunk file whose digest differs from its manifest's (damaged on disk).
        """
        ckpt = self.folder
        ckpt.mkdir(parents=True, exist_ok=True)
        old_sessions = sorted(p.name for p in ckpt.glob("*.session.pkl"))
        if old_sessions:
            raise CheckpointError(
                f"checkpoint folder {str(ckpt)!r} holds pickled tracking sessions "
                f"({old_sessions[0]}, ...) of an older stereotriax; they are never read (a "
                "pickle can run code). Start afresh with restart=True (`stereotriax run "
                "--restart`), or use a new checkpoint folder"
            )
        key = run_key(test, images, first, versions=code_versions())
        digest = _stamp(ckpt, key)
        n = len(next(iter(images.values())))
        out, changes = {}, []
        for cam, frames in images.items():
            chunks = CameraChunks(
                folder=ckpt, camera=cam, key=digest, split=test.split, chunk=test.chunk, n=n,
                memo=self._memo,
            )  # fmt: skip
            changes += chunks.verify(frames, times)
            out[cam] = chunks
        if changes:
            raise CheckpointError(
                f"checkpoint folder {str(ckpt)!r} holds the work of another run; changed "
                f"since: {'; '.join(changes)}. Resuming would mix the two. Start afresh "
                "with Test.measure(..., restart=True) (`stereotriax run --restart`), or use "
                "a new checkpoint folder"
            )
        return out


def _stamp(ckpt: Path, key: dict) -> str:
    """Refuse a folder made for another key, else stamp it; return the key's digest."""
    path = ckpt / "checkpoint.json"
    digest = key_digest(key)
    if path.exists():
        doc = _read_json(path)
        if not isinstance(doc, dict) or doc.get("format") != _FORMAT:
            raise CheckpointError(
                f"checkpoint folder {str(ckpt)!r} was made by an older stereotriax (its "
                "tracking sessions are pickles, which this version never reads) or is not "
                "a checkpoint folder; start afresh with restart=True (`stereotriax run "
                "--restart`), or use a new folder"
            )
        if doc.get("layout") != LAYOUT:
            raise CheckpointError(
                f"{str(path)!r} has layout {doc.get('layout')!r}; this stereotriax reads "
                f"layout {LAYOUT}: start afresh with restart=True, or use a new folder"
            )
        old = doc.get("key")
        if not isinstance(old, dict) or doc.get("digest") != key_digest(old):
            raise CheckpointError(
                f"{str(path)!r} is damaged or was edited: its digest does not match its "
                "key. Start afresh with restart=True (`stereotriax run --restart`)"
            )
        changes = _key_changes(old, key)
        if changes:
            raise CheckpointError(
                f"checkpoint folder {str(ckpt)!r} holds the work of another run; "
                f"changed since: {'; '.join(changes)}. Resuming would mix the two. "
                "Start afresh with Test.measure(..., restart=True) (`stereotriax run "
                "--restart`), or use a new checkpoint folder"
            )
        return digest
    ours = (_CHUNK_FILE, _REF_FILE)
    leftovers = sorted(p.name for p in ckpt.iterdir() if any(r.fullmatch(p.name) for r in ours))
    if leftovers:
        raise CheckpointError(
            f"checkpoint folder {str(ckpt)!r} holds chunks ({leftovers[0]}, ...) but no "
            "checkpoint.json saying what they were made from; start afresh with "
            "restart=True (`stereotriax run --restart`) or use a new folder"
        )
    doc = {"format": _FORMAT, "layout": LAYOUT, "digest": digest, "key": key}
    _write_json(path, doc)
    return digest


def clear(ckpt: Path) -> None:
    """Remove what a run wrote to a checkpoint folder (and nothing else)."""
    removed = 0
    if not Path(ckpt).is_dir():
        return
    for p in Path(ckpt).iterdir():
        if p.is_file() and (
            p.name == "checkpoint.json"
            or _CHUNK_FILE.fullmatch(p.name)
            or _REF_FILE.fullmatch(p.name)
            or re.fullmatch(r".+\.chunk\d+\.session\.pkl", p.name)  # layout 1
            or (p.name.startswith(".") and p.name.endswith(".part"))
        ):
            p.unlink()
            removed += 1
    log.info("checkpoint folder %s cleared (%d files)", ckpt, removed)


# --- one camera's chunks --------------------------------------------------------------


@dataclass
class CameraChunks:
    """One camera's chunks in a checkpoint folder: which are finished, and writing more.

    Made by :meth:`Checkpoint.open`, which checks the finished chunks; small and
    picklable, it goes with the camera's tracking job to a worker process.
    """

    folder: Path
    camera: str
    key: str
    split: str
    chunk: int
    n: int
    memo: dict = field(default_factory=dict, repr=False)  # shared with its Checkpoint
    manifests: dict = field(default_factory=dict, repr=False)  # k -> checked manifest
    last_state: str | None = None  # digest of the state file last saved

    def _seen(self, what: str) -> dict:
        return self.memo.setdefault(what, {})

    def detached(self) -> CameraChunks:
        """A copy without what this process keeps in memory, for a job in another one."""
        return replace(self, memo={}, manifests=dict(self.manifests))

    def files(self, k: int) -> dict:
        """The paths of chunk ``k``: ``tracks`` (.nc), ``state`` (.npz), ``manifest``."""
        stem = self.folder / f"{self.camera}.chunk{k:05d}"
        return {
            "tracks": stem.with_name(stem.name + ".nc"),
            "state": stem.with_name(stem.name + ".state.npz"),
            "manifest": stem.with_name(stem.name + ".json"),
        }

    def reference_file(self, digest: str) -> Path:
        """The file of the reference subsets with content ``digest`` (shared by chunks)."""
        return self.folder / f"{self.camera}.reference.{digest[:16]}.npz"

    def done(self, k: int) -> int:
        """The end of chunk ``k``'s finished frames (its first frame if none are)."""
        m = self.manifests.get(k)
        return k * self.chunk if m is None else m["frames"][1]

    def finished(self) -> int:
        """How many chunks from the first are finished, in a row."""
        k = 0
        while k in self.manifests:
            k += 1
        return k

    # -- checking -----------------------------------------------------------------------

    def verify(self, frames, times) -> list[str]:
        """Check every manifest of this camera; keep the usable ones; what changed."""
        found = {}
        for p in self.folder.glob(f"{glob.escape(self.camera)}.chunk*.json"):
            match = _CHUNK_FILE.fullmatch(p.name)
            if match and match["cam"] == self.camera:
                found[int(match["k"])] = p
        changes, referenced = [], set()
        for k in sorted(found):
            m = self._manifest(found[k], k)
            referenced.add(m["reference"])
            lo, hi = m["frames"]
            if hi > self.n:
                changes.append(
                    f"the number of frames (camera {self.camera!r} was measured to frame "
                    f"{hi - 1} in the checkpoint; the series has {self.n})"
                )
                continue
            if m["times"] != _array_digest(np.asarray(times)[lo:hi]):
                changes.append(f"the frame times (frames {lo}..{hi - 1})")
                continue
            if not self._files_ok(k, m):
                continue
            why = self._compare_frames(frames, m, changes)
            if why is not None:
                log.warning(
                    "camera %s: %s; chunk %d is tracked again%s", self.camera, why, k,
                    " with every later chunk" if self.split == "cameras" else "",
                )  # fmt: skip
                continue
            self.manifests[k] = m
        if self.split == "cameras":  # one session: a chunk holds only after its forerunner
            k, state = 0, "frame0"
            while k in self.manifests and self.manifests[k]["start"] == state:
                state = self.manifests[k]["files"]["state"]
                k += 1
            self.manifests = {j: self.manifests[j] for j in range(k)}
        for p in self.folder.glob(f"{glob.escape(self.camera)}.reference.*.npz"):
            match = _REF_FILE.fullmatch(p.name)  # a reference no chunk uses any more
            if (
                match
                and match["cam"] == self.camera
                and not any(d and d.startswith(match["d"]) for d in referenced)
            ):
                p.unlink()
        return changes

    def _manifest(self, path: Path, k: int) -> dict:
        """A chunk's manifest, checked for layout, types and consistency."""
        doc = _read_json(path)
        where = f"checkpoint manifest {str(path)!r}"
        _check_doc(doc, _MANIFEST, where)
        if doc["format"] != _FORMAT or doc["layout"] != LAYOUT:
            raise CheckpointError(f"{where} is not of layout {LAYOUT}; restart=True")
        if doc["key"] != self.key:
            raise CheckpointError(
                f"{where} belongs to another run than checkpoint.json's (key "
                f"{doc['key'][:12]}..., not {self.key[:12]}...); delete it or start afresh "
                "with restart=True"
            )
        lo, hi = doc["frames"]
        if doc["camera"] != self.camera or doc["chunk"] != k or lo != k * self.chunk:
            raise CheckpointError(f"{where} describes another chunk ({doc['camera']!r}, {lo})")
        if not (lo < hi <= lo + self.chunk) or len(doc["photos"]) != hi - lo:
            raise CheckpointError(f"{where}: frames {doc['frames']} do not fit the chunk")
        for p in doc["photos"]:
            _check_doc(p, _PHOTO, where)
            if p["flag"] not in (None, *_FRAME.meanings) or p["status"] not in _FRAME.meanings:
                raise CheckpointError(f"{where}: unknown frame flag {p['flag'] or p['status']!r}")
        return doc

    def _files_ok(self, k: int, m: dict) -> bool:
        """The chunk's files are there and are those its manifest names."""
        paths = self.files(k)
        for part in ("tracks", "state"):
            path = paths[part]
            if not path.exists():  # deleted by hand: the chunk is simply not finished
                log.warning("camera %s: chunk %d has no %s; tracked again", self.camera, k, path)
                return False
            if self._hash_file(path) != m["files"][part]:
                raise ResultsReadError(
                    f"checkpoint file {str(path)!r} is corrupt or was changed after it was "
                    f"written (its SHA-256 differs from the one in {paths['manifest'].name}); "
                    "delete it (the chunk is then tracked again) or start afresh with "
                    "restart=True"
                )
        if m["reference"] is not None and not self.reference_file(m["reference"]).exists():
            log.warning("camera %s: chunk %d has no reference file; tracked again", self.camera, k)
            return False
        return True

    def _compare_frames(self, frames, m: dict, changes: list) -> str | None:
        """Compare a finished chunk's frames with the series now.

        Appends to ``changes`` the measured frames that changed (refused); returns why
        the chunk must be tracked again (a skipped frame changed), or None.
        """
        lo, hi = m["frames"]
        flags = frames.flags if isinstance(frames, io.ImageSeries) else None
        changed, retrack = [], None
        for i, old in zip(range(lo, hi), m["photos"], strict=True):
            new = self._print(frames, i)
            flag = None if flags is None else flags[i]
            if new["sha256"] == old["sha256"] and flag == old["flag"]:
                continue
            if old["status"] in SKIPPED or new["sha256"] == old["sha256"]:
                # never tracked, or the same photo flagged otherwise now: track again
                retrack = retrack or (
                    f"frame {i} ({new['name'] or 'an array'}) was {old['status']} and has "
                    f"changed since ({flag or 'readable'} now)"
                )
                continue
            changed.append((i, new["name"] or old["name"] or "an array"))
        if changed:
            i, name = changed[0]
            changes.append(
                f"{len(changed)} frame(s) of camera {self.camera!r}, first frame {i} ({name})"
            )
        return retrack

    # -- fingerprints ------------------------------------------------------------------

    def prints(self, frames, lo: int, hi: int) -> list[dict]:
        """The fingerprints of frames ``lo:hi`` (photos hashed), before they are tracked.

        Raises
        ------
        ImageReadError
            A photo that cannot be read now (finished chunks are kept).
        """
        return [self._print(frames, i) for i in range(lo, hi)]

    def _print(self, frames, i: int) -> dict:
        """``{"name", "sha256"}`` of frame ``i``: a photo's content, an array's bytes."""
        item = frames.paths[i] if isinstance(frames, io.ImageSeries) else frames[i]
        return _fingerprint(item, self._seen("hashes"))

    def _hash_file(self, path: Path) -> str:
        return _hash_file(path, self._seen("hashes"))

    # -- loading and writing ------------------------------------------------------------

    def load_tracks(self, k: int, start: xr.Dataset, times) -> xr.Dataset:
        """The tracks of finished chunk ``k``, checked against the run."""
        path = self.files(k)["tracks"]
        sha = self.manifests[k]["files"]["tracks"]
        known = self._seen("tracks").get(str(path))
        if known is not None and known[0] == sha:  # read or written by this process
            return known[1]
        ds = io.open_results(path)
        lo, hi = self.manifests[k]["frames"]
        where = f"checkpoint chunk {str(path)!r}"
        n_target = start.sizes["target"]
        want = {"u": "f8", "v": "f8", "zncc": "f8", "status": "i1"}
        for name, dtype in want.items():
            if name not in ds or ds[name].dims != ("time", "target") or ds[name].dtype != dtype:
                raise CheckpointError(f"{where}: no {dtype} variable {name!r} over (time, target)")
        fs = ds.get("frame_status")
        if fs is None or fs.dims != ("time",) or fs.dtype != np.int8:
            raise CheckpointError(f"{where}: no int8 variable 'frame_status' over time")
        if ds.sizes["time"] != hi - lo or ds.sizes["target"] != n_target:
            raise CheckpointError(
                f"{where} holds {dict(ds.sizes)}; expected {hi - lo} frames of {n_target} targets"
            )
        same = np.array_equal(ds["time"].values, np.asarray(times)[lo:hi])
        for name in ("row", "col"):
            if name in start:
                same &= name in ds.coords and np.array_equal(ds[name].values, start[name].values)
        if not same:
            raise CheckpointError(f"{where}: its times or target labels are not this run's")
        self._seen("tracks")[str(path)] = (sha, ds)
        return ds

    def load_session(self, k: int, tracker, start: xr.Dataset):
        """The tracking session after finished chunk ``k``."""
        m = self.manifests[k]
        known = self._seen("sessions").pop(self.camera, None)  # advanced by the caller
        if known is not None and known[0] == m["files"]["state"]:
            session = known[1]  # the one this process wrote
            session.tracker = session._run.cfg = tracker
            return session
        paths = [self.files(k)["state"]]
        if m["reference"] is not None:
            paths.append(self.reference_file(m["reference"]))
        session = _session_state.read_session(
            paths, m["session"], tracker, n=start.sizes["target"]
        )
        if session.frames_done != m["frames"][1]:
            raise CheckpointError(
                f"tracking state of chunk {k} of camera {self.camera!r} is at frame "
                f"{session.frames_done}, its manifest at {m['frames'][1]}"
            )
        if m["reference"] is not None:
            ref = session._run.ref
            if ref is None or _reference_digest(ref) != m["reference"]:
                raise ResultsReadError(
                    f"checkpoint file {str(paths[1])!r} is corrupt or was changed after it "
                    "was written (its content differs from its name's digest); delete it "
                    "(the chunks are then tracked again) or start afresh with restart=True"
                )
            self._seen("refs")[self.camera] = (ref, m["reference"])
        return session

    def save(self, k: int, part: xr.Dataset, session, prints, flags, times, start: str) -> None:
        """Write chunk ``k`` (tracks, state, then its manifest) atomically.

        ``prints`` and ``flags`` cover the chunk's frames (see :meth:`prints`);
        ``start``: ``"frame0"``, ``"coarse"`` or the state digest it went on from. The
        reference subsets (``IcgnReference``, most of a state's bytes) go to a file
        named by their content, written once and shared by the chunks that use them.
        """
        paths = self.files(k)
        if paths["manifest"].exists():  # a chunk being extended: unfinished until rewritten
            paths["manifest"].unlink()
        self.manifests.pop(k, None)
        io.write_results(part, paths["tracks"])
        arrays, meta = _session_state.session_arrays(session)
        ref = {name: arrays.pop(name) for name in list(arrays) if name.startswith("ref.")}
        digest = None
        if ref:
            known = self._seen("refs").get(self.camera)
            same = known is not None and known[0] is session._run.ref  # never changed in place
            digest = known[1] if same else _session_state.arrays_digest(ref)
            if not self.reference_file(digest).exists():
                _session_state.write_arrays(self.reference_file(digest), ref)
            self._seen("refs")[self.camera] = (session._run.ref, digest)
        _session_state.write_arrays(paths["state"], arrays)
        lo = k * self.chunk
        hi = lo + part.sizes["time"]
        status = part["frame_status"].values
        photos = [
            {**p, "flag": f, "status": _FRAME.meanings[s]}
            for p, f, s in zip(prints, flags, status, strict=True)
        ]
        doc = {
            "format": _FORMAT,
            "layout": LAYOUT,
            "key": self.key,
            "camera": self.camera,
            "chunk": k,
            "frames": [lo, hi],
            "start": start,
            "times": _array_digest(np.asarray(times)),
            "photos": photos,
            "files": {p: self._hash_file(paths[p]) for p in ("tracks", "state")},
            "reference": digest,
            "session": meta,
        }
        _write_json(paths["manifest"], doc)
        self.manifests[k] = doc
        self._seen("tracks")[str(paths["tracks"])] = (doc["files"]["tracks"], part)
        self.last_state = doc["files"]["state"]

    def keep(self, session) -> None:
        """Keep the session just saved by :meth:`save` for the next call in this process.

        Call it only when the session will not be advanced any more by this run: the
        next :meth:`load_session` of that state hands it out (once) instead of reading.
        """
        if self.last_state is not None:
            self._seen("sessions")[self.camera] = (self.last_state, session)

    def previous_state(self, k: int) -> str:
        """What chunk ``k`` of a continuous session goes on from."""
        return "frame0" if k == 0 else self.manifests[k - 1]["files"]["state"]


# --- documents ------------------------------------------------------------------------

_HEX = re.compile(r"[0-9a-f]{64}")
_PHOTO = {"name": (str, type(None)), "sha256": (str, type(None)), "flag": (str, type(None)),
          "status": str}  # fmt: skip
_MANIFEST = {
    "format": str,
    "layout": int,
    "key": str,
    "camera": str,
    "chunk": int,
    "frames": [int, int],
    "start": str,
    "times": str,
    "photos": list,
    "files": {"tracks": str, "state": str},
    "reference": (str, type(None)),
    "session": dict,
}


def _check_doc(doc, schema: dict, where: str) -> None:
    """Refuse a JSON object without exactly ``schema``'s keys, of its types."""
    if not isinstance(doc, dict) or set(doc) != set(schema):
        got = sorted(doc) if isinstance(doc, dict) else type(doc).__name__
        raise CheckpointError(
            f"{where} is damaged or not written by stereotriax: expected keys "
            f"{sorted(schema)}, got {got}; delete it or start afresh with restart=True"
        )
    for key, kind in schema.items():
        value = doc[key]
        if isinstance(kind, dict):
            _check_doc(value, kind, f"{where}[{key!r}]")
            continue
        if isinstance(kind, list):
            ok = isinstance(value, list) and len(value) == len(kind)
            ok = ok and all(
                isinstance(v, t) and not isinstance(v, bool)
                for v, t in zip(value, kind, strict=True)
            )
        else:
            ok = isinstance(value, kind) and not (isinstance(value, bool) and kind is int)
        if not ok:
            raise CheckpointError(f"{where}: {key!r} has the wrong type ({value!r:.80})")
        hexes = ("key", "times", "tracks", "state", "sha256", "reference")
        if isinstance(value, str) and key in hexes and not _HEX.fullmatch(value):
            raise CheckpointError(f"{where}: {key!r} is not a SHA-256 digest")
        if key == "start" and value not in ("frame0", "coarse") and not _HEX.fullmatch(value):
            raise CheckpointError(f"{where}: 'start' is {value!r:.80}")


def _read_json(path: Path):
    """A JSON document of a checkpoint folder, or a CheckpointError naming it."""
    try:
        if path.stat().st_size > _MAX_JSON:
            raise CheckpointError(f"{str(path)!r} is too large for a checkpoint document")
        return json.loads(path.read_text(encoding="utf-8"))
    except (OSError, ValueError) as exc:
        raise CheckpointError(
            f"{str(path)!r} cannot be read as JSON ({exc}); it is damaged: delete it or "
            "start afresh with restart=True"
        ) from exc


def _write_json(path: Path, doc) -> None:
    with io.atomic_path(path) as tmp:
        tmp.write_text(json.dumps(doc, allow_nan=False), encoding="utf-8")


def _digest(text: str) -> str:
    return hashlib.sha256(text.encode()).hexdigest()[:16]


def _array_digest(a) -> str:
    """SHA-256 of an array's dtype, shape and bytes."""
    a = np.ascontiguousarray(np.asarray(a))
    h = hashlib.sha256(f"{a.dtype.str}{a.shape}".encode())
    h.update(a.view(np.uint8) if a.dtype.kind != "O" else repr(a.tolist()).encode())
    return h.hexdigest()


def _reference_digest(ref) -> str:
    """The content digest of an ``IcgnReference``, as :meth:`CameraChunks.save` names it."""
    return _session_state.arrays_digest(
        {f"ref.{name}": np.asarray(a) for name, a in zip(ref._fields, ref, strict=True)}
    )


def _fingerprint(item, hashes: dict) -> dict:
    """``{"name", "sha256"}`` of a frame: a photo's content, an array's bytes, or None."""
    if item is None:
        return {"name": None, "sha256": None}
    if isinstance(item, str | os.PathLike):
        return {"name": Path(item).name, "sha256": _hash_file(Path(item), hashes)}
    if type(item).__module__.split(".")[0] == "dask":
        item = item.compute()
    return {"name": None, "sha256": _array_digest(np.asarray(item))}


def _hash_file(path: Path, hashes: dict) -> str:
    """SHA-256 of a file, again only if it changed since ``hashes`` saw it."""
    try:
        st = path.stat()
        ident = (st.st_dev, st.st_ino, st.st_size, st.st_mtime_ns, st.st_ctime_ns)
        known = hashes.get(str(path))
        if known is not None and known[0] == ident:
            return known[1]
        sha = _file_digest(path)
    except OSError as exc:
        raise ImageReadError(f"cannot read {str(path)!r}: {exc}") from exc
    hashes[str(path)] = (ident, sha)
    return sha


def _file_digest(path: Path) -> str:
    """SHA-256 of a file's content (the photos' hash: ``benchmarks/checkpoint.py``)."""
    with open(path, "rb") as fh:
        if hasattr(hashlib, "file_digest"):  # Python 3.11+
            return hashlib.file_digest(fh, "sha256").hexdigest()
        h = hashlib.sha256()  # pragma: no cover - Python 3.10
        for block in iter(lambda: fh.read(1 << 20), b""):
            h.update(block)
        return h.hexdigest()


def _key_changes(old: dict, new: dict) -> list[str]:
    """What differs between two run keys, in words."""
    names = {
        "chunk": "the chunk setting",
        "split": "the split setting",
        "tracker": "the tracker settings",
        "grid": "the grid settings",
    }
    out = []
    ov, nv = old.get("versions") or {}, new["versions"]
    for lib in nv:
        if ov.get(lib) != nv[lib]:
            label = "the stereotriax version" if lib == "stereotriax" else f"the {lib} version"
            out.append(f"{label} ({ov.get(lib)!r} -> {nv[lib]!r})")
    for k, label in names.items():
        if old.get(k) != new[k]:
            out.append(f"{label} ({old.get(k)!r} -> {new[k]!r})"[:300])
    of, nf = old.get("faces") or {}, new["faces"]
    if set(of) != set(nf):
        out.append(f"the faces ({sorted(of)} -> {sorted(nf)})")
    for face in sorted(set(of) & set(nf)):
        oc = of[face].get("cameras", {}) if isinstance(of[face], dict) else {}
        nc = nf[face]["cameras"]
        if set(oc) != set(nc):
            out.append(f"the cameras of face {face!r} ({sorted(oc)} -> {sorted(nc)})")
        out += [f"the calibration of camera {c!r}" for c in nc if c in oc and oc[c] != nc[c]]
        if not isinstance(of[face], dict) or of[face].get("cell") != nf[face]["cell"]:
            out.append(f"the cell of face {face!r}")
    ofirst = old.get("first") if isinstance(old.get("first"), dict) else {}
    out += [f"`first` of camera {c!r}" for c, v in new["first"].items() if ofirst.get(c) != v]
    if not out and old != new:
        out.append("the run key (its layout)")
    return out


Checkpoint.__module__ = "stereotriax.rig"  # documented and imported there
