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
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pandas as pd
import xarray as xr

from stereotriax import assess, io
from stereotriax.camera import PinholeCamera
from stereotriax.errors import ImageReadError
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
            raise ImageReadError(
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
                session.label = f"tracking {name}"  # the progress bar names the camera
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
            img = frames[lo]
            img = io.read_image(img, grey=False) if isinstance(img, str | Path) else img
            det = self.grid.detect(img)  # the coarse pass: labelled positions at lo
            key = pd.MultiIndex.from_arrays([det["row"].values, det["col"].values])
            want = pd.MultiIndex.from_arrays([start["row"].values, start["col"].values])
            at = key.get_indexer(want)
            found = at >= 0
            u = np.where(found, det["u"].values[np.maximum(at, 0)], np.nan)
            v = np.where(found, det["v"].values[np.maximum(at, 0)], np.nan)
            session = session0.reseeded(u, v, lo)
            part = session.advance(frames[lo:hi], times[lo:hi])
        if ckpt_file is not None:
            io.write_results(part, ckpt_file)
        return part

    def measure(
        self,
        images: Mapping[str, Sequence],
        *,
        times=None,
        first: Mapping[str, np.ndarray] | None = None,
        stationary=None,
        checkpoint=None,
        executor=None,
    ) -> Measurement:
        """Detect, track, triangulate and compute strains for every face.

        Parameters
        ----------
        images
            Frames per camera name: sequences of image paths or 2D greyscale arrays,
            the same number per camera.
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
            Folder for per-chunk checkpoints; an interrupted run resumes from it.
        executor
            Anything with ``submit(fn, *args)`` returning futures with ``result()``:
            a :class:`concurrent.futures.ProcessPoolExecutor` or a
            ``dask.distributed.Client``. Cameras are then tracked in parallel; the
            results are identical to the serial run.

        Returns
        -------
        Measurement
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
            self._check_checkpoint(ckpt, images, n)

        # detection is quick and serial; tracking, the long part, runs per camera,
        # on the executor when one is given (processes, or a dask.distributed Client)
        def run(fn, *args):
            return fn(*args) if executor is None else executor.submit(fn, *args)

        jobs = {}
        for face in self.faces:
            for cam in face.cameras:
                frames = list(images[cam])
                img0 = first[cam] if first is not None and cam in first else frames[0]
                if isinstance(img0, str | Path):
                    img0 = io.read_image(img0, grey=False)
                start = self.grid.detect(img0)
                if self.split == "cameras":
                    jobs[cam] = [run(self._track_camera, cam, frames, start, times, ckpt)]
                    continue
                session0 = self.tracker.session(frames[0], start)
                session0.label = f"tracking {cam}"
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
        strains = mesh.strains(points, axis=self.axis)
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

    def _check_checkpoint(self, ckpt: Path, images, n: int) -> None:
        """Refuse to resume from a checkpoint made for other inputs or settings."""
        key = {
            "n_frames": n,
            "chunk": self.chunk,
            "split": self.split,
            "tracker": repr(self.tracker),
            "grid": repr(self.grid),
            "first": {c: str(images[c][0])[:200] for c in images},
        }
        digest = hashlib.sha256(json.dumps(key, sort_keys=True).encode()).hexdigest()
        stamp = ckpt / "checkpoint.json"
        if stamp.exists():
            old = json.loads(stamp.read_text()).get("digest")
            if old != digest:
                raise ValueError(
                    f"checkpoint folder {str(ckpt)!r} belongs to another run (other frames "
                    "or settings); use a new folder or delete it"
                )
        else:
            with io.atomic_path(stamp) as tmp:
                tmp.write_text(json.dumps({"digest": digest, **key}, indent=1))
