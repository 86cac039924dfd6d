"""The pipeline: a face is cameras plus a cell; a test is faces; ``measure`` runs it all.

For each face, the first frame of every camera is detected and numbered
(:class:`~stereotriax.targets.TargetGrid`), every camera is tracked
(:class:`~stereotriax.tracking.HybridTracker`), the views are matched by their
``(row, col)`` labels and triangulated per time (through the cell when there is one),
and strains are computed per element (:class:`~stereotriax.strain.StrainMesh`). The
faces are merged into one Dataset over ``(time, face, target)``.

Long series are tracked in chunks of frames. After each chunk of each camera, its
results and the tracking state (a :class:`~stereotriax.tracking.TrackingSession`)
are written to the checkpoint folder atomically; a run that is interrupted and
started again with the same checkpoint folder loads the finished chunks and the
last state and goes on from the first missing chunk, with results identical to a
run that never stopped. Checkpoints are pickles: open only your own.
"""

from __future__ import annotations

import hashlib
import json
import logging
import re
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pandas as pd
import xarray as xr

from stereotriax import assess, io
from stereotriax._version import __version__
from stereotriax.camera import PinholeCamera
from stereotriax.errors import (
    CheckpointError,
    CorruptImageError,
    DetectionError,
    ResultsReadError,
    TrackingError,
)
from stereotriax.strain import StrainMesh, regression_axial_strain
from stereotriax.targets import TargetGrid
from stereotriax.tracking import HybridTracker
from stereotriax.triangulate import triangulate
from stereotriax.vocabulary import STATUS, annotate

__all__ = ["Face", "Measurement", "Test", "match_views"]

log = logging.getLogger(__name__)

_TRACKED = (STATUS["tracking"].tracked, STATUS["tracking"].corrected)
_SPLITS = ("cameras", "time")
_UNLABELLED = np.iinfo(np.int64).min


@dataclass(frozen=True, kw_only=True)
class Face:
    """One face of the specimen: its cameras (two or more) and the cell between.

    Parameters
    ----------
    name
        Face name, e.g. ``"front"``.
    cameras
        Calibrated cameras by name, in a fixed order (a dict keeps it).
    cell
        :class:`~stereotriax.refraction.RefractiveCell`, a
        :class:`~stereotriax.refraction.FlatWindow`, or None in air.
    """

    name: str
    cameras: Mapping[str, PinholeCamera]
    cell: object | None = None

    def __post_init__(self):
        if not isinstance(self.name, str) or not self.name:
            raise ValueError(f"name must be a non-empty string; got {self.name!r}")
        cams = dict(self.cameras)
        if len(cams) < 2:
            raise ValueError(
                f"face {self.name!r} has {len(cams)} camera(s); stereo needs at least two"
            )
        for key, cam in cams.items():
            if not isinstance(cam, PinholeCamera):
                raise TypeError(f"camera {key!r} of face {self.name!r} is not a PinholeCamera")
        object.__setattr__(self, "cameras", cams)
        if self.cell is not None and not hasattr(self.cell, "trace_pixels"):
            raise TypeError("cell must be a RefractiveCell, a FlatWindow or None")


def match_views(tracks: Sequence[xr.Dataset]) -> tuple[pd.MultiIndex, np.ndarray]:
    """Match the targets of several cameras by their ``(row, col)`` labels.

    Parameters
    ----------
    tracks
        Tracking results, one per camera, over ``(time, target)`` with ``u``, ``v``,
        ``status`` and coordinates ``row``, ``col``; all with the same times.

    Returns
    -------
    labels : pandas.MultiIndex
        The ``(row, col)`` labels seen by at least two cameras, sorted.
    uv : ndarray, shape (n_camera, n_time, n_label, 2)
        Pixel coordinates; NaN where a camera does not see the target or its track is
        not a measurement (status other than tracked or corrected).
    """
    keys = []
    for tr in tracks:
        rc = pd.MultiIndex.from_arrays([tr["row"].values, tr["col"].values])
        keys.append(rc)
    counts = pd.Series(np.concatenate([k.to_numpy() for k in keys])).value_counts()
    common = sorted(k for k, n in counts.items() if n >= 2 and _UNLABELLED not in k)
    labels = pd.MultiIndex.from_tuples(common, names=["row", "col"])
    n_time = tracks[0].sizes["time"]
    uv = np.full((len(tracks), n_time, len(labels), 2), np.nan)
    for i, (tr, rc) in enumerate(zip(tracks, keys, strict=True)):
        if tr.sizes["time"] != n_time:
            raise ValueError("all cameras of a face need the same number of frames")
        pos = labels.get_indexer(rc)
        ok = pos >= 0
        good = np.isin(tr["status"].values, _TRACKED)
        u = np.where(good, tr["u"].values, np.nan)[:, ok]
        v = np.where(good, tr["v"].values, np.nan)[:, ok]
        uv[i][:, pos[ok], 0] = u
        uv[i][:, pos[ok], 1] = v
    return labels, uv


def _points_dataset(face: Face, labels, tri, times) -> xr.Dataset:
    pts = tri.points
    ds = xr.Dataset(
        {
            "x": (("time", "target"), pts[..., 0]),
            "y": (("time", "target"), pts[..., 1]),
            "z": (("time", "target"), pts[..., 2]),
            "miss_distance": (("time", "target"), tri.miss_distance),
            "status": (("time", "target"), tri.status.astype(np.int8)),
        },
        coords={
            "time": times,
            "row": ("target", labels.get_level_values(0).to_numpy(np.int64)),
            "col": ("target", labels.get_level_values(1).to_numpy(np.int64)),
        },
    )
    return ds.expand_dims(face=[face.name])


def _merge_faces(per_face: list[xr.Dataset]) -> xr.Dataset:
    """Put faces on one ``target`` index: the union of their ``(row, col)`` labels."""
    keys = [pd.MultiIndex.from_arrays([d["row"].values, d["col"].values]) for d in per_face]
    union = keys[0]
    for k in keys[1:]:
        union = union.union(k)
    union = union.sort_values()
    aligned = []
    for d, k in zip(per_face, keys, strict=True):
        d = d.drop_vars(["row", "col"]).assign_coords(target=union.get_indexer(k))
        aligned.append(d.reindex(target=np.arange(len(union))))
    out = xr.concat(aligned, "face", join="outer", fill_value={"status": -1})
    out["status"] = out["status"].where(out["status"] >= 0, STATUS["triangulation"].too_few_views)
    out["status"] = out["status"].astype(np.int8)
    out = out.assign_coords(
        row=("target", union.get_level_values(0).to_numpy(np.int64)),
        col=("target", union.get_level_values(1).to_numpy(np.int64)),
    )
    first = out.isel(time=0)
    out = out.assign_coords(
        Y0=first["y"].drop_vars("time"),
        theta0=np.arctan2(first["x"], first["z"]).drop_vars("time"),
    )
    return annotate(out.transpose("time", "face", "target"), status=STATUS["triangulation"])


@dataclass(frozen=True)
class Measurement:
    """Results of :meth:`Test.measure`.

    Attributes
    ----------
    points
        ``x``, ``y``, ``z`` (mm), ``miss_distance`` (mm), ``status`` over
        ``(time, face, target)``; coordinates ``row``, ``col``, ``Y0``, ``theta0``.
    strains
        Element strains over ``(time, face, element)`` (see
        :meth:`~stereotriax.strain.StrainMesh.strains`).
    axial
        Regression axial strain over the whole height and its middle third.
    tracks
        Tracking results per camera name, over ``(time, target)`` (pixels).
    precision
        Scatter of the stationary frames (:func:`~stereotriax.assess.precision`), or
        None when no stationary frames were named.
    """

    points: xr.Dataset
    strains: xr.Dataset
    axial: xr.Dataset
    tracks: dict[str, xr.Dataset] = field(default_factory=dict)
    precision: xr.Dataset | None = None

    _GROUPS = ("strains", "axial", "precision")

    def to_netcdf(self, path) -> Path:
        """Write everything to one netCDF file (groups), atomically."""
        path = Path(path)
        with io.atomic_path(path) as tmp:
            self.points.to_netcdf(tmp, engine="h5netcdf", mode="w")
            for name in self._GROUPS:
                ds = getattr(self, name)
                if ds is not None:
                    ds.to_netcdf(tmp, engine="h5netcdf", mode="a", group=name)
            for cam, ds in self.tracks.items():
                ds.to_netcdf(tmp, engine="h5netcdf", mode="a", group=f"tracks/{cam}")
        return path

    @classmethod
    def open(cls, path) -> Measurement:
        """Read a file written by :meth:`to_netcdf`."""
        import h5py

        path = Path(path)
        if not path.exists():
            raise FileNotFoundError(f"results file {str(path)!r} does not exist")

        def load(group=None):
            with xr.open_dataset(path, engine="h5netcdf", group=group) as ds:
                return ds.load()

        try:
            with h5py.File(path, "r") as h5:
                groups = set(h5.keys())
                cams = list(h5["tracks"].keys()) if "tracks" in h5 else []
        except OSError as exc:
            raise ResultsReadError(
                f"results file {str(path)!r} is corrupt or not a stereotriax results file "
                f"({exc}); write it again"
            ) from exc
        parts = {name: load(name) if name in groups else None for name in cls._GROUPS}
        tracks = {cam: load(f"tracks/{cam}") for cam in cams}
        return cls(points=load(), tracks=tracks, **parts)


class Test:
    """A triaxial test seen by one or more faces: the whole measurement pipeline.

    Parameters
    ----------
    faces
        The faces, each with its calibrated cameras and cell.
    grid
        How to find and number the targets (layout, reference colours).
    tracker
        How to track them (sub-pixel method, templates).
    chunk
        Frames per tracking chunk (and per checkpoint).
    axis
        Frame of the radial strain: ``"fitted"`` (default; immune to the specimen's
        rigid translation), ``"cell"`` or ``"rigid"`` (see
        :meth:`~stereotriax.strain.StrainMesh.strains`).
    refine
        Reprojection-optimal triangulation through the cell.
    split : {"cameras", "time"}
        How the work divides. ``"cameras"``: each camera is one continuous tracking
        session, checkpointed chunk by chunk; cameras run in parallel on an executor.
        ``"time"``: every chunk is tracked on its own, started from a coarse pass (a
        labelled detection of the chunk's first frame) with the templates of frame 0,
        so chunks of all cameras run in parallel; serial and parallel runs give
        identical results either way. ``"time"`` needs colour frames (paths or RGB
        arrays) for the coarse pass, as the first frame does.
    """

    __test__ = False  # not a pytest test class

    def __init__(
        self,
        faces: Sequence[Face],
        *,
        grid: TargetGrid,
        tracker: HybridTracker | None = None,
        chunk: int = 50,
        axis: str = "fitted",
        refine: bool = False,
        split: str = "cameras",
    ):
        faces = tuple(faces)
        if not faces or not all(isinstance(f, Face) for f in faces):
            raise TypeError("faces must be a non-empty sequence of Face")
        names = [f.name for f in faces]
        if len(set(names)) != len(names):
            raise ValueError(f"face names must be unique; got {names}")
        cams = [c for f in faces for c in f.cameras]
        if len(set(cams)) != len(cams):
            raise ValueError(f"camera names must be unique across faces; got {cams}")
        if int(chunk) != chunk or chunk < 2:
            raise ValueError(f"chunk must be an integer >= 2 frames; got {chunk!r}")
        self.faces = faces
        self.grid = grid
        self.tracker = tracker if tracker is not None else HybridTracker(progress=False)
        self.chunk = int(chunk)
        self.axis = axis
        self.refine = bool(refine)
        if split not in _SPLITS:
            raise ValueError(f"split must be one of {list(_SPLITS)}; got {split!r}")
        self.split = split

    def __repr__(self) -> str:
        return (
            f"Test(faces={[f.name for f in self.faces]}, grid={self.grid!r}, "
            f"tracker={self.tracker!r}, chunk={self.chunk}, split={self.split!r})"
        )

    # -- tracking one camera, in checkpointed chunks ----------------------------------

    def _track_camera(self, name, frames, start, times, checkpoint: Path | None):
        """Track one camera chunk by chunk, checkpointing each finished chunk.

        A chunk is checkpointed as its results (netCDF) and the tracking session after
        it (pickle), both written atomically; a resumed run loads the finished chunks,
        unpickles the last session and goes on exactly as an uninterrupted run would.
        """
        import pickle

        n = len(frames)
        bounds = [(lo, min(n, lo + self.chunk)) for lo in range(0, n, self.chunk)]

        def files(k):
            stem = f"{name}.chunk{k:05d}"
            return checkpoint / f"{stem}.nc", checkpoint / f"{stem}.session.pkl"

        parts, session = [], None
        if checkpoint is not None:
            for k in range(len(bounds)):
                nc, pkl = files(k)
                if not (nc.exists() and pkl.exists()):
                    break
                parts.append(io.open_results(nc))
            if parts:
                session = pickle.loads(files(len(parts) - 1)[1].read_bytes())
                log.info("camera %s: %d chunk(s) loaded from checkpoint", name, len(parts))
        for k in range(len(parts), len(bounds)):
            lo, hi = bounds[k]
            if session is None:  # the first chunk starts the session on frame 0
                session = self.tracker.session(frames[0], start)
                part = xr.concat(
                    [session.first(times[0]), session.advance(frames[1:hi], times[1:hi])],
                    "time",
                )
            else:
                part = session.advance(frames[lo:hi], times[lo:hi])
            if checkpoint is not None:
                nc, pkl = files(k)
                io.write_results(part, nc)
                with io.atomic_path(pkl) as tmp:
                    tmp.write_bytes(pickle.dumps(session))
            parts.append(part)
        return xr.concat(parts, "time")

    def _chunk_files(self, checkpoint, name, k):
        return None if checkpoint is None else checkpoint / f"{name}.chunk{k:05d}.nc"

    def _track_time_chunk(self, name, session0, frames, start, times, lo, hi, ckpt_file):
        """Track frames ``lo:hi`` of one camera on their own (``split="time"``)."""
        import copy

        if lo == 0:
            session = copy.deepcopy(session0)
            part = xr.concat(
                [session.first(times[0]), session.advance(frames[1:hi], times[1:hi])], "time"
            )
        else:
            session = self._coarse_pass(name, session0, frames, start, lo, hi)
            part = session.advance(frames[lo:hi], times[lo:hi])
        if ckpt_file is not None:
            io.write_results(part, ckpt_file)
        return part

    def _coarse_pass(self, name, session0, frames, start, lo, hi):
        """The session of chunk ``lo:hi`` seeded by a labelled detection.

        The first frame of the chunk that can be detected is used (a flagged or
        washed-out photo is passed over); the frames before it are then skipped by the
        tracker as the flags say, and the seeds stand for the first tracked one.
        """
        want = pd.MultiIndex.from_arrays([start["row"].values, start["col"].values])
        flags = getattr(frames, "flags", None)
        errors = []
        for j in range(lo, hi):
            if flags is not None and flags[j] is not None:
                continue
            item = frames.paths[j] if isinstance(frames, io.ImageSeries) else frames[j]
            try:
                img = io.read_image(item, grey=False) if isinstance(item, str | Path) else item
                if img is None or not isinstance(img, np.ndarray):
                    continue
                det = self.grid.detect(img)  # the coarse pass: labelled positions at j
                key = pd.MultiIndex.from_arrays([det["row"].values, det["col"].values])
                at = key.get_indexer(want)
                found = at >= 0
                u = np.where(found, det["u"].values[np.maximum(at, 0)], np.nan)
                v = np.where(found, det["v"].values[np.maximum(at, 0)], np.nan)
                return session0.reseeded(u, v, lo)
            except (CorruptImageError, DetectionError, TrackingError) as exc:
                log.warning("camera %s, frame %d: no coarse pass (%s)", name, j, exc)
                errors.append(f"frame {j}: {exc}")
        # no frame to seed from: the flagged frames need no seed, and any other one
        # is searched from the frame-0 positions
        import copy

        log.warning(
            "camera %s: no frame of the chunk %d..%d could seed it (%s); its frames are "
            "tracked from the frame-0 positions",
            name, lo, hi - 1, "; ".join(errors) or "every frame is flagged",
        )  # fmt: skip
        session = copy.deepcopy(session0)
        session.frames_done = lo
        return session

    def _frames(self, cam, frames):
        """A camera's frames as the tracker streams them.

        Paths (or an :class:`~stereotriax.io.ImageSeries`) are checked from their file
        headers before anything is tracked (:func:`~stereotriax.io.check_series`) and
        come back as a flagged ImageSeries that decodes one frame at a time; arrays are
        used as they are.
        """
        if isinstance(frames, io.ImageSeries) or (
            isinstance(frames, Sequence)
            and not isinstance(frames, str)
            and len(frames)
            and all(f is None or isinstance(f, str | Path) for f in frames)
        ):
            checked = io.check_series(frames, camera=cam)
            bad = {f: checked.flags.count(f) for f in set(checked.flags) - {None}}
            if bad:
                log.warning("camera %s: flagged photos %s (not tracked)", cam, bad)
            return checked
        return frames

    def measure(
        self,
        images: Mapping[str, Sequence],
        *,
        times=None,
        first: Mapping[str, np.ndarray] | None = None,
        stationary=None,
        checkpoint=None,
        restart: bool = False,
        executor=None,
    ) -> Measurement:
        """Detect, track, triangulate and compute strains for every face.

        Parameters
        ----------
        images
            Frames per camera name: sequences of image paths (None where a camera has
            no photo of a frame), :class:`~stereotriax.io.ImageSeries` (e.g. from
            :func:`~stereotriax.io.align_series`) or 2D greyscale arrays, the same
            number per camera. Photos are decoded one at a time, as they are tracked.
        times
            ``time`` coordinate (seconds or datetime64); default the frame index.
        first
            Optional colour image of the first frame per camera for detection (the
            reference row and column are found by colour); default: read the first
            path in colour, or use the first array as it is.
        stationary
            Frame indices (a slice or sequence) during which the specimen does not
            move: their scatter is reported as the measured precision.
        checkpoint
            Folder for per-chunk checkpoints; an interrupted run resumes from it. The
            folder remembers what its chunks were made from (every photo's name, size
            and modification time plus a content hash of the first and last photo of
            each chunk, or the arrays' bytes; the times, ``first``, the cameras, cells,
            grid, tracker, chunk and split settings, the library version); a run on
            anything else is refused with a
            :class:`~stereotriax.errors.CheckpointError` naming what changed.
        restart
            Clear the checkpoint folder's chunks first and measure afresh.
        executor
            Anything with ``submit(fn, *args)`` returning futures with ``result()``:
            a :class:`concurrent.futures.ProcessPoolExecutor` or a
            ``dask.distributed.Client``. Cameras are then tracked in parallel; the
            results are identical to the serial run.

        Returns
        -------
        Measurement

        Notes
        -----
        Bad photos are found before any tracking (``docs/reliability.md``): a photo that
        is empty, truncated or not an image, of another size or from another camera
        than frame 0, or missing (None) gets a ``frame_status`` flag in that camera's
        ``tracks`` and its targets are NaN there; duplicated or out-of-order EXIF
        times and a bad frame 0 raise :class:`~stereotriax.errors.SeriesError`.
        """
        names = [c for f in self.faces for c in f.cameras]
        missing = [c for c in names if c not in images]
        if missing:
            raise ValueError(f"images has no frames for camera(s) {missing}")
        lengths = {c: len(images[c]) for c in names}
        if len(set(lengths.values())) != 1:
            raise ValueError(f"cameras have different numbers of frames: {lengths}")
        n = next(iter(lengths.values()))
        if n < 1:
            raise ValueError("images holds no frames")
        images = {c: self._frames(c, images[c]) for c in names}  # before any tracking
        times = np.arange(n, dtype=float) if times is None else np.asarray(times)
        if times.shape != (n,):
            raise ValueError(f"times must have shape ({n},); got {times.shape}")
        if n > 1 and not np.all(times[1:] > times[:-1]):
            raise ValueError(
                "times must be strictly increasing, one per frame; duplicated or "
                "out-of-order times (check the EXIF clocks and the file order)"
            )
        ckpt = None
        if checkpoint is not None:
            ckpt = Path(checkpoint)
            ckpt.mkdir(parents=True, exist_ok=True)
            if restart:
                _clear_checkpoint(ckpt)
            self._check_checkpoint(ckpt, images, n, times=times, first=first)

        # detection is quick and serial; tracking, the long part, runs per camera,
        # on the executor when one is given (processes, or a dask.distributed Client)
        def run(fn, *args):
            return fn(*args) if executor is None else executor.submit(fn, *args)

        jobs = {}
        for face in self.faces:
            for cam in face.cameras:
                frames = images[cam]  # streamed: never a list of decoded frames
                if first is not None and cam in first:
                    img0 = first[cam]
                elif isinstance(frames, io.ImageSeries):
                    img0 = frames.paths[0]
                else:
                    img0 = frames[0]
                if isinstance(img0, str | Path):
                    img0 = io.read_image(img0, grey=False)
                start = self.grid.detect(img0)
                if self.split == "cameras":
                    jobs[cam] = [run(self._track_camera, cam, frames, start, times, ckpt)]
                    continue
                session0 = self.tracker.session(frames[0], start)
                jobs[cam] = []
                for k, lo in enumerate(range(0, len(frames), self.chunk)):
                    hi = min(len(frames), lo + self.chunk)
                    f = self._chunk_files(ckpt, cam, k)
                    if f is not None and f.exists():
                        jobs[cam].append(io.open_results(f))
                    else:
                        jobs[cam].append(
                            run(
                                self._track_time_chunk,
                                cam,
                                session0,
                                frames,
                                start,
                                times,
                                lo,
                                hi,
                                f,
                            )
                        )
        tracks = {
            c: xr.concat([j if isinstance(j, xr.Dataset) else j.result() for j in js], "time")
            for c, js in jobs.items()
        }
        per_face = []
        for face in self.faces:
            labels, uv = match_views([tracks[c] for c in face.cameras])
            tri = triangulate(list(face.cameras.values()), uv, face.cell, refine=self.refine)
            per_face.append(_points_dataset(face, labels, tri, times))
        points = _merge_faces(per_face)
        mesh = StrainMesh.from_grid(points, layout=self.grid.layout)
        strains = mesh.strains(points, axis=self.axis, cell_axis=self._cell_axes())
        axial = xr.concat(
            [
                regression_axial_strain(points, domain=d).expand_dims(domain=[d])
                for d in ("whole", "middle_third")
            ],
            "domain",
        )
        precision = None
        if stationary is not None:
            idx = np.arange(n)[stationary] if isinstance(stationary, slice) else stationary
            still = points.isel(time=np.asarray(idx))
            windows = (1, 5) if still.sizes["time"] > 5 else (1,)
            precision = assess.precision(still, windows=windows)
        return Measurement(
            points=points, strains=strains, axial=axial, tracks=tracks, precision=precision
        )

    def _cell_axes(self) -> dict:
        """The cell axis of each face (its RefractiveCell's), for radial strains."""
        default = ((0.0, 0.0, 0.0), (0.0, 1.0, 0.0))
        return {
            f.name: (f.cell.axis_point, f.cell.axis_direction)
            if hasattr(f.cell, "axis_point")
            else default
            for f in self.faces
        }

    def _check_checkpoint(self, ckpt: Path, images, n: int, *, times, first=None) -> None:
        """Refuse to resume from a checkpoint made for other inputs or settings.

        The key holds everything that determines the result (see ``checkpoint`` in
        :meth:`measure`); a mismatch raises :class:`~stereotriax.errors.CheckpointError`
        naming each part that changed and how to start afresh.
        """
        key = self._checkpoint_key(images, n, times, first)
        stamp = ckpt / "checkpoint.json"
        if stamp.exists():
            try:
                old = json.loads(stamp.read_text())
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
        with io.atomic_path(stamp) as tmp:
            tmp.write_text(json.dumps({"digest": digest, "key": key}))

    def _checkpoint_key(self, images, n, times, first) -> dict:
        tracker = re.sub(r",? ?progress=\w+", "", repr(self.tracker))
        bounds = set(range(0, n, self.chunk))
        bounds |= {min(n, lo + self.chunk) - 1 for lo in bounds}
        faces = {}
        for f in self.faces:
            cell = f.cell.to_dict() if hasattr(f.cell, "to_dict") else repr(f.cell)
            faces[f.name] = {
                "cameras": {c: _digest(json.dumps(cam.to_dict(), sort_keys=True))
                            for c, cam in f.cameras.items()},
                "cell": _digest(json.dumps(cell, sort_keys=True, default=repr)),
            }  # fmt: skip
        return {
            "version": __version__,
            "n_frames": n,
            "chunk": self.chunk,
            "split": self.split,
            "tracker": tracker,
            "grid": repr(self.grid),
            "times": _array_digest(np.asarray(times)),
            "faces": faces,
            "first": {
                c: None if first is None or c not in first else _frame_print(first[c], True)
                for c in images
            },
            "frames": {
                c: [_frame_print(_item(images[c], i), i in bounds) for i in range(n)]
                for c in images
            },
        }


# --- checkpoint identity ------------------------------------------------------------------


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


def _clear_checkpoint(ckpt: Path) -> None:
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
