"""The pipeline: a face is cameras plus a cell; a test is faces; ``measure`` runs it all.

For each face, the first frame of every camera is detected and numbered
(:class:`~stereotriax.targets.TargetGrid`), every camera is tracked
(:class:`~stereotriax.tracking.HybridTracker`), the views are matched by their
``(row, col)`` labels and triangulated per time (through the cell when there is one),
and strains are computed per element (:class:`~stereotriax.strain.StrainMesh`). The
faces are merged into one Dataset over ``(time, face, target)``.

Long series are tracked in chunks of frames. After each chunk of each camera, its
results and the tracking state (a :class:`~stereotriax.tracking.TrackingSession`)
are written to the checkpoint folder atomically, as data (netCDF, NumPy arrays and
JSON; nothing in a checkpoint is ever executed); a run that is interrupted and
started again with the same checkpoint folder loads the finished chunks and the
last state and goes on from the first missing chunk, with results identical to a
run that never stopped. A series that has grown since (photos appended) is
extended the same way: only the new frames are tracked.
"""

from __future__ import annotations

import logging
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np
import pandas as pd
import xarray as xr

from stereotriax import _checkpoint, assess, cellfit, io
from stereotriax._analysis import Measurement, regression_strains
from stereotriax._checkpoint import Checkpoint
from stereotriax._validation import check_choice
from stereotriax.camera import PinholeCamera
from stereotriax.errors import (
    CorruptImageError,
    DetectionError,
    TrackingError,
)
from stereotriax.stereo import (
    DEFAULT_RMS_PX,
    FACE_MISS_RATIO,
    MIN_RMS_PX,
    _detections_as_tracks,
    _flag_large_miss,
    check_stereo,
    expected_miss_distance,
    match_views,
)
from stereotriax.strain import StrainMesh
from stereotriax.targets import TargetGrid
from stereotriax.tracking import HybridTracker
from stereotriax.vocabulary import STATUS, annotate

__all__ = [
    "DEFAULT_RMS_PX",
    "FACE_MISS_RATIO",
    "MIN_RMS_PX",
    "Checkpoint",
    "Face",
    "Measurement",
    "Test",
    "check_stereo",
    "expected_miss_distance",
    "match_views",
]

log = logging.getLogger(__name__)

_SPLITS = ("cameras", "time")
_AXES = ("cell", "fitted", "rigid")
_TRI = STATUS["triangulation"]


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
    rms_px
        Reprojection RMS (pixel) of each camera's calibration
        (``io.load_calibration_info(path)[name]["rms_px"]``); cameras without one are
        taken at :data:`DEFAULT_RMS_PX`. Sets the ray miss distance the face accepts
        (:func:`expected_miss_distance`).
    """

    name: str
    cameras: Mapping[str, PinholeCamera]
    cell: object | None = None
    rms_px: Mapping[str, float] | None = None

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
        rms = {} if self.rms_px is None else dict(self.rms_px)
        extra = sorted(set(rms) - set(cams))
        if extra:
            raise ValueError(
                f"rms_px of face {self.name!r} names camera(s) {extra} it does not have "
                f"({sorted(cams)})"
            )
        for key, value in rms.items():
            if isinstance(value, bool) or not (
                isinstance(value, int | float | np.floating) and np.isfinite(value) and value > 0
            ):
                raise ValueError(
                    f"rms_px[{key!r}] of face {self.name!r} must be a positive number of "
                    f"pixels; got {value!r}"
                )
        object.__setattr__(self, "rms_px", {k: float(v) for k, v in rms.items()})

    def pixel_error(self, camera: str) -> float:
        """The pixel error (pixel) assumed for ``camera``: ``max(rms_px, MIN_RMS_PX)``."""
        return max(self.rms_px.get(camera, DEFAULT_RMS_PX), MIN_RMS_PX)


def _points_dataset(face: Face, labels, tri, times, expected=None) -> xr.Dataset:
    pts = tri.points
    data = {
        "x": (("time", "target"), pts[..., 0]),
        "y": (("time", "target"), pts[..., 1]),
        "z": (("time", "target"), pts[..., 2]),
        "miss_distance": (("time", "target"), tri.miss_distance),
        "status": (("time", "target"), tri.status.astype(np.int8)),
    }
    if expected is not None:
        data["expected_miss"] = (("time", "target"), expected)
    ds = xr.Dataset(
        data,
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
    out["status"] = out["status"].where(out["status"] >= 0, _TRI.too_few_views)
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


def _default_axis(faces: Sequence[Face]) -> str:
    """``"fitted"`` when the faces surround the cell (no gap over 200 deg), else ``"cell"``."""
    az = []
    for f in faces:
        c = np.mean([cam.center for cam in f.cameras.values()], axis=0)
        az.append(np.degrees(np.arctan2(c[0], c[2])) % 360.0)
    if len(az) < 2:
        return "cell"
    a = np.sort(az)
    gaps = np.diff(np.concatenate([a, [a[0] + 360.0]]))
    return "fitted" if gaps.max() <= 200.0 else "cell"


def _stationary_frames(stationary, n: int) -> np.ndarray | None:
    """Check ``stationary`` against ``n`` frames; return its frame indices (or None)."""
    if stationary is None:
        return None
    if isinstance(stationary, slice):
        idx = np.arange(n)[stationary]
    else:
        try:
            raw = np.asarray(stationary)
        except (TypeError, ValueError) as exc:
            raise TypeError("stationary must be a slice or a sequence of frame indices") from exc
        if raw.ndim != 1 or not (raw.size == 0 or np.issubdtype(raw.dtype, np.integer)):
            raise TypeError(
                f"stationary must be a slice or a sequence of integer frame indices; "
                f"got {stationary!r}"
            )
        idx = raw.astype(np.int64)
        if idx.size and (idx.min() < 0 or idx.max() >= n):
            raise ValueError(
                f"stationary frame indices must lie in [0, {n}) (the series has {n} "
                f"frames); got {idx.min()}..{idx.max()}"
            )
        if np.unique(idx).size != idx.size:
            raise ValueError("stationary frame indices must not repeat")
    if idx.size < 2:
        raise ValueError(
            f"stationary names {idx.size} frame(s) of the {n}; the precision needs at "
            "least 2 frames at rest (e.g. stationary=slice(0, 10))"
        )
    return idx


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
    axis : {"fitted", "cell", "rigid"}, optional
        Frame of the radial strain (see :meth:`~stereotriax.strain.StrainMesh.strains`).
        ``"fitted"`` measures radii about the specimen axis fitted per frame, so a
        specimen that translates shows no radial strain; ``"cell"`` about the cell axis,
        which does not move. The fit needs targets around the circumference: with one
        face, or faces that all look from the same half of the cell, the fitted axis
        follows the noise of one arc and makes face-average radial strain ten or more
        times noisier (measured on a synthetic front face at 1/4 of the paper's
        resolution, 0.8 % homogeneous compression: an RMS error of the face-average
        radial strain of 0.014 % about the fitted axis against 0.0005 % about the cell
        axis). Default: ``"fitted"`` when the faces' viewing directions (the azimuths of
        their cameras' mean centre) leave no gap wider than 200 degrees around the cell
        (e.g. two opposite faces), else ``"cell"``, which is then exact unless the
        specimen moves sideways (a rigid translation ``d`` shows as radial strain of up
        to ``d/R`` on a face looking along it).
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
    dot_diameter
        Diameter of the membrane's dots, mm, for the eccentricity correction of the
        first-frame positions (:func:`stereotriax.eccentricity.correct_first_frame`):
        each camera's offset between a dot's image centroid and the image of its
        centre is predicted from the first frame's triangulated points (normals
        radial from the fitted axis, or the cell's with ``axis="cell"``) and
        subtracted from that camera's pixels of the dot in every frame; points are
        triangulated from the corrected pixels. None (default): no correction.
        Displacements and strains are unchanged to first order; absolute positions,
        radii and volumes gain (at 1/4 of the paper's resolution through the cell,
        about 0.02 mm per dot).
    miss_tolerance
        A triangulated point whose ray miss distance exceeds this many times
        :func:`expected_miss_distance` is NaN with status
        ``triangulation.large_miss_distance``.
    fit_cell
        Refine the pose of each :class:`~stereotriax.refraction.RefractiveCell` (its
        axis point and direction) from the first frame's targets, jointly over the
        faces that type the same cell, before anything is tracked
        (:func:`stereotriax.cellfit.fit_cell`); every later step looks through the
        refined cell, and ``Measurement.cell`` reports it with its standard errors.
        False: the cell as typed.
    face_miss_ratio
        The stereo guard's limit (:func:`check_stereo`, after the refinement): a face
        whose first-frame median ratio of the ray miss distance to
        :func:`expected_miss_distance` exceeds it stops the run.
    uncertainty
        Give every point and strain its standard uncertainty (:doc:`/uncertainty`):
        True for the random part and the systematic inputs of
        :class:`~stereotriax.uncertainty.SystematicInputs` (the calibrations'
        covariances, the cell's, stated tolerances) as given here; False (default): no
        uncertainty, results bit for bit as without the option. The tracker then also
        gives each position its covariance (``HybridTracker(covariance=True)``). With
        ``fit_cell``, a refined cell's pose takes the fit's covariance in place of a
        stated one (:func:`stereotriax.uncertainty.cell_fit_covariance`).

    Raises
    ------
    ValueError
        An unknown ``axis`` or ``split``, a ``chunk`` below 2, a ``miss_tolerance``
        or ``face_miss_ratio`` not above 1, duplicate face or camera names.
    """

    __test__ = False  # not a pytest test class

    def __init__(
        self,
        faces: Sequence[Face],
        *,
        grid: TargetGrid,
        tracker: HybridTracker | None = None,
        chunk: int = 50,
        axis: str | None = None,
        refine: bool = False,
        split: str = "cameras",
        dot_diameter: float | None = None,
        miss_tolerance: float = 5.0,
        fit_cell: bool = True,
        face_miss_ratio: float = FACE_MISS_RATIO,
        uncertainty=False,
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
        if isinstance(chunk, bool) or int(chunk) != chunk or chunk < 2:
            raise ValueError(f"chunk must be an integer >= 2 frames; got {chunk!r}")
        if not isinstance(grid, TargetGrid):
            raise TypeError(f"grid must be a TargetGrid; got {type(grid).__name__}")
        if axis is None:
            axis = _default_axis(faces)
        elif not isinstance(axis, str):
            raise TypeError(f"axis must be one of {list(_AXES)} or None; got {axis!r}")
        check_choice("axis", axis, _AXES)
        check_choice("split", split, _SPLITS)
        tol, ratio = float(miss_tolerance), float(face_miss_ratio)
        for name, value in (("miss_tolerance", tol), ("face_miss_ratio", ratio)):
            if not (np.isfinite(value) and value > 1.0):
                raise ValueError(
                    f"{name} must be a number above 1 (times the expected miss distance); "
                    f"got {value!r}"
                )
        if not isinstance(fit_cell, bool):
            raise TypeError(f"fit_cell must be True or False; got {fit_cell!r}")
        self.fit_cell, self.face_miss_ratio = fit_cell, ratio
        self.faces = faces
        self.grid = grid
        self.tracker = tracker if tracker is not None else HybridTracker(progress=False)
        self.chunk = int(chunk)
        self.axis = axis
        self.refine = bool(refine)
        self.split = split
        if dot_diameter is not None and not (
            isinstance(dot_diameter, int | float) and 0 < dot_diameter < float("inf")
        ):
            raise ValueError(
                f"dot_diameter must be the dots' diameter in mm (a positive number) or "
                f"None for no eccentricity correction; got {dot_diameter!r}"
            )
        self.dot_diameter = None if dot_diameter is None else float(dot_diameter)
        self.miss_tolerance = tol
        from stereotriax.uncertainty import SystematicInputs

        self.uncertainty = SystematicInputs.of(uncertainty)
        if self.uncertainty is not None and not self.tracker.covariance:
            import copy

            self.tracker = copy.copy(self.tracker)
            self.tracker.covariance = True

    def __repr__(self) -> str:
        return (
            f"Test(faces={[f.name for f in self.faces]}, grid={self.grid!r}, "
            f"tracker={self.tracker!r}, chunk={self.chunk}, axis={self.axis!r}, "
            f"split={self.split!r})"
        )

    # -- tracking one camera, in checkpointed chunks ----------------------------------

    def _track_camera(self, name, frames, start, times, chunks):
        """Track one camera chunk by chunk, checkpointing each finished chunk.

        ``chunks`` (a :class:`~stereotriax._checkpoint.CameraChunks`, or None without a
        checkpoint) holds the chunks already finished: they are loaded, the session
        goes on from the state saved after the last of them (a partial last chunk of a
        series that has grown since is extended), and every chunk tracked here is
        written as its tracks, its session state and its manifest, atomically. The
        result is that of a run that never stopped.
        """
        n = len(frames)
        bounds = [(lo, min(n, lo + self.chunk)) for lo in range(0, n, self.chunk)]
        parts, session = [], None
        if chunks is not None and chunks.finished():
            parts = [chunks.load_tracks(k, start, times) for k in range(chunks.finished())]
            log.info("camera %s: %d chunk(s) loaded from checkpoint", name, len(parts))
        for k in range(max(len(parts) - 1, 0), len(bounds)):
            lo, hi = bounds[k]
            done = lo + parts[k].sizes["time"] if k < len(parts) else lo
            if done == hi:
                continue
            prints = None if chunks is None else chunks.prints(frames, done, hi)
            if session is None and parts:  # go on from the state after the last chunk
                session = chunks.load_session(len(parts) - 1, self.tracker, start)
                session.label = f"tracking {name}"
            if session is None:  # the first chunk starts the session on frame 0
                session = self.tracker.session(frames[0], start)
                session.label = f"tracking {name}"  # the progress bar names the camera
                part = xr.concat(
                    [session.first(times[0]), session.advance(frames[1:hi], times[1:hi])],
                    "time",
                )
            else:
                part = session.advance(frames[done:hi], times[done:hi])
            if done > lo:  # a partial chunk of a series that has grown: extended
                part = xr.concat([parts[k], part], "time")
            if chunks is not None:
                self._save_chunk(chunks, k, part, session, frames, times, prints, lo, done)
            parts[k:] = [part]
        if chunks is not None and session is not None:
            chunks.keep(session)  # for the next call of a growing series, in this process
        return xr.concat(parts, "time")

    def _save_chunk(self, chunks, k, part, session, frames, times, prints, lo, done):
        """Checkpoint chunk ``k``: frames ``lo..done`` kept from before, the rest new."""
        hi = lo + part.sizes["time"]
        if done > lo:
            prints = chunks.manifests[k]["photos"][: done - lo] + prints
            start = chunks.manifests[k]["start"]
        else:
            start = chunks.previous_state(k) if self.split == "cameras" else (
                "frame0" if k == 0 else "coarse"
            )  # fmt: skip
        flags = frames.flags if isinstance(frames, io.ImageSeries) else None
        flags = [None] * (hi - lo) if flags is None else list(flags[lo:hi])
        prints = [{"name": p["name"], "sha256": p["sha256"]} for p in prints]
        chunks.save(k, part, session, prints, flags, np.asarray(times)[lo:hi], start)

    def _track_time_chunk(self, name, session0, frames, start, times, lo, hi, chunks):
        """Track frames ``lo:hi`` of one camera on their own (``split="time"``)."""
        import copy

        k = lo // self.chunk
        done = lo if chunks is None else chunks.done(k)
        prints = None if chunks is None else chunks.prints(frames, done, hi)
        if done > lo:  # a partial chunk of a series that has grown: extended
            session = chunks.load_session(k, self.tracker, start)
            old = chunks.load_tracks(k, start, times)
            part = xr.concat([old, session.advance(frames[done:hi], times[done:hi])], "time")
        elif lo == 0:
            session = copy.deepcopy(session0)
            part = xr.concat(
                [session.first(times[0]), session.advance(frames[1:hi], times[1:hi])], "time"
            )
        else:
            session = self._coarse_pass(name, session0, frames, start, lo, hi)
            part = session.advance(frames[lo:hi], times[lo:hi])
        if chunks is not None:
            self._save_chunk(chunks, k, part, session, frames, times, prints, lo, done)
            chunks.keep(session)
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
        cell_states: xr.Dataset | None = None,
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
            Folder for per-chunk checkpoints (a path, or a
            :class:`~stereotriax.rig.Checkpoint` to share what was hashed between
            calls); an interrupted run resumes from it, and a series that only grew
            (photos appended, every earlier one unchanged) is extended: only the new
            frames are tracked, from the last chunk's saved state. The folder remembers
            what its chunks were made from (the SHA-256 of every photo's content, or of
            an array's bytes; the times, ``first``, the cameras, cells, grid, tracker,
            chunk and split settings, the versions of stereotriax and of the libraries
            that change results); a run on anything else is refused with a
            :class:`~stereotriax.errors.CheckpointError` naming what changed. A frame
            that was not tracked (unreadable, missing) and whose photo has changed
            since is tracked again, so the result is that of a fresh run
            (``docs/reliability.md``, "Checkpoints").
        restart
            Clear the checkpoint folder's chunks first and measure afresh.
        executor
            Anything with ``submit(fn, *args)`` returning futures with ``result()``:
            a :class:`concurrent.futures.ProcessPoolExecutor` or a
            ``dask.distributed.Client``. Cameras are then tracked in parallel; the
            results are identical to the serial run.
        cell_states
            The cell's water index and wall radii per frame (``n_water``,
            ``outer_radius``, ``inner_radius`` over ``time``, NaN: as typed), from the
            log's water temperature and cell pressure
            (:func:`stereotriax.cellfit.cell_states`): the first frame's state is used
            to refine the pose, each frame's to triangulate it
            (:func:`stereotriax.cellfit.triangulate_states`).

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
        images, times, n = self._check_series(images, times)
        still = _stationary_frames(stationary, n)  # checked before any tracking
        if cell_states is not None and cell_states.sizes.get("time") != n:
            raise ValueError(f"cell_states must be over time with {n} frames; got {cell_states}")
        chunks = None
        if checkpoint is not None:
            if not isinstance(checkpoint, _checkpoint.Checkpoint):
                checkpoint = _checkpoint.Checkpoint(checkpoint)
            if restart:
                checkpoint.clear()
            chunks = checkpoint.open(self, images, times, first)  # refused before tracking
            if executor is not None:  # what this process keeps in memory stays here
                chunks = {c: ch.detached() for c, ch in chunks.items()}

        # detection is quick and serial; tracking, the long part, runs per camera,
        # on the executor when one is given (processes, or a dask.distributed Client)
        def run(fn, *args):
            return fn(*args) if executor is None else executor.submit(fn, *args)

        kept = checkpoint if chunks is not None else None
        starts, faces, cell, fits = self._detect_first(images, first, cell_states, kept)
        jobs = self._submit(images, starts, times, chunks, run)
        tracks = {
            c: xr.concat([j if isinstance(j, xr.Dataset) else j.result() for j in js], "time")
            for c, js in jobs.items()
        }
        views = {}
        points = self._points(tracks, times, faces, cell_states, views)
        mesh = StrainMesh.from_grid(points, layout=self.grid.layout)
        strains = mesh.strains(points, axis=self.axis, cell_axis=self._cell_axes())
        axial = regression_strains(points)
        propagation = None
        if self.uncertainty is not None:
            points, strains, axial, propagation = self._uncertainty(
                (points, strains, axial), mesh, views, tracks, faces, fits
            )
        precision = None
        if still is not None:
            frames_still = points.isel(time=still)
            windows = (1, 5) if frames_still.sizes["time"] > 5 else (1,)
            precision = assess.precision(frames_still, windows=windows)
        return Measurement(
            points=points, strains=strains, axial=axial, tracks=tracks, precision=precision,
            cell=cell, propagation=propagation,
        )  # fmt: skip

    def _check_series(self, images, times):
        """Every camera's frames, checked before any tracking, their times and number."""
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
        return images, times, n

    def _detect_first(
        self, images, first, states=None, checkpoint=None
    ) -> tuple[dict, list, xr.Dataset, dict]:
        """Detect and number the first frame of every camera; refine the cells; guard.

        With a :class:`Checkpoint`, a first frame it has detected before (the same
        content, the same grid) is not detected again. Returns the detections by
        camera, the faces looking through their refined cells, the ``cell`` Dataset
        of :class:`Measurement` and the fits by face (None: not refined).
        """
        starts = {}
        for face in self.faces:
            for cam in face.cameras:
                if first is not None and cam in first:
                    img0 = first[cam]
                elif isinstance(images[cam], io.ImageSeries):
                    img0 = images[cam].paths[0]  # in colour: the references are found by colour
                else:
                    img0 = images[cam][0]
                if checkpoint is not None:
                    starts[cam] = checkpoint.detect(cam, img0, self.grid)
                    continue
                if isinstance(img0, str | Path):
                    img0 = io.read_image(img0, grey=False)
                starts[cam] = self.grid.detect(img0)
        # swapped cameras or a wrong calibration stop here, before any tracking: the
        # rays through the typed cell, the cell's pose refined, the rays through it
        faces = [replace(f, cell=cellfit.state_at(f.cell, states, 0)) for f in self.faces]
        before = {f.name: check_stereo(f, starts, refine=self.refine, limit=np.inf)
                  for f in faces}  # fmt: skip
        fits = {f.name: None for f in faces}
        if self.fit_cell:  # on the first frame's pixels, corrected for eccentricity
            uvs = {}
            for f in faces:
                labels, uv = match_views([_detections_as_tracks(starts[c]) for c in f.cameras])
                uvs[f.name] = self._correct_eccentricity(f, labels, uv)[:, 0]
            faces, fits = cellfit.refine_faces(faces, uvs)
        after = {f.name: check_stereo(f, starts, refine=self.refine, limit=self.face_miss_ratio)
                 for f in faces}  # fmt: skip
        cell = cellfit.fits_dataset(fits).assign(
            miss_ratio_nominal=("face", [before[f]["median_ratio"] for f in fits]),
            miss_ratio=("face", [after[f]["median_ratio"] for f in fits]),
        )
        return starts, faces, annotate(cell, cell_fit_status=STATUS["cell_fit"]), fits

    def _submit(self, images, starts, times, chunks, run) -> dict:
        """Tracking jobs per camera: finished chunks loaded, the others run by ``run``."""
        jobs = {}
        for face in self.faces:
            for cam in face.cameras:
                frames = images[cam]  # streamed: never a list of decoded frames
                start = starts[cam]
                mine = None if chunks is None else chunks[cam]
                if self.split == "cameras":
                    jobs[cam] = [run(self._track_camera, cam, frames, start, times, mine)]
                    continue
                session0 = None  # frame 0's session: for the chunks that start afresh
                jobs[cam] = []
                for k, lo in enumerate(range(0, len(frames), self.chunk)):
                    hi = min(len(frames), lo + self.chunk)
                    done = lo if mine is None else mine.done(k)
                    if done == hi:
                        jobs[cam].append(mine.load_tracks(k, start, times))
                        continue
                    if done == lo and session0 is None:
                        session0 = self.tracker.session(frames[0], start)
                        session0.label = f"tracking {cam}"
                    job = (self._track_time_chunk, cam, session0, frames, start, times, lo, hi)
                    jobs[cam].append(run(*job, mine))
        return jobs

    def _points(
        self, tracks: Mapping[str, xr.Dataset], times, faces=None, states=None, views=None
    ):
        """Triangulate every face (through its refined cell) and flag wide misses.

        ``views``, a dict, receives per face the labels and pixels triangulated.
        """
        per_face = []
        views = {} if views is None else views
        for face in self.faces if faces is None else faces:
            labels, uv = match_views([tracks[c] for c in face.cameras])
            uv = self._correct_eccentricity(face, labels, uv)
            views[face.name] = (labels, uv)
            cams = list(face.cameras.values())
            tri = cellfit.triangulate_states(cams, uv, face.cell, states, refine=self.refine)
            expected = expected_miss_distance(face, tri.points, uv)
            tri = _flag_large_miss(tri, expected, self.miss_tolerance)
            n_bad = int((tri.status == _TRI.large_miss_distance).sum())
            if n_bad:
                log.warning(
                    "face %s: %d point(s) flagged large_miss_distance (over %g times the "
                    "miss distance the calibration allows)",
                    face.name,
                    n_bad,
                    self.miss_tolerance,
                )
            per_face.append(_points_dataset(face, labels, tri, times, expected))
        points = _merge_faces(per_face)
        points.attrs["eccentricity"] = self._eccentricity_note()
        points.attrs["miss_tolerance"] = self.miss_tolerance
        return points

    def _uncertainty(self, results, mesh, views, tracks, faces, fits):
        """Every point's, strain's and regression strain's random and systematic errors.

        ``results``: the points, strains and regression strains; ``faces`` look through
        the cells refined by ``fits`` (by face name, None: not refined), whose
        covariances stand in for the stated cell's (``cellfit``'s standard errors).
        """
        from stereotriax import uncertainty as unc

        points, strains, axial = results
        inputs = self.uncertainty.with_cell_fits(fits)
        views_of = []
        for face in faces:
            labels, uv = views[face.name]
            duv = None
            if self.dot_diameter is not None and inputs.dot_diameter > 0:
                h = 0.01 * self.dot_diameter  # the offsets are smooth in the diameter
                up = self._correct_eccentricity(face, labels, uv, self.dot_diameter + h)
                dn = self._correct_eccentricity(face, labels, uv, self.dot_diameter - h)
                duv = np.nan_to_num((up[:, 0] - dn[:, 0]) / (2 * h))
            cov = unc.matched_covariance([tracks[c] for c in face.cameras], labels)
            views_of.append(
                unc.FaceViews(face.name, face.cameras, face.cell, labels, uv, cov, duv)
            )
        points, prop = unc.points_uncertainty(points, views_of, inputs, refine=self.refine)
        strains, prop = unc.strains_uncertainty(
            strains, points, mesh, prop, axis=self.axis, cell_axis=self._cell_axes()
        )
        axial, _ = unc.regression_uncertainty(axial, points, prop)
        for ds in (strains, axial):
            ds.attrs["uncertainty_covers"] = prop.covers
        return points, strains, axial, prop

    def _correct_eccentricity(self, face: Face, labels, uv: np.ndarray, diameter=None):
        """Pixels ``(n_camera, n_time, n_label, 2)`` corrected for the dots' eccentricity.

        The identity without ``dot_diameter``. Otherwise the first frame is
        triangulated, each camera's per-target offsets are predicted from it and
        subtracted from every frame (see
        :func:`stereotriax.eccentricity.correct_first_frame` for why one correction
        per target serves every frame); views too oblique to trust stay uncorrected.
        ``diameter`` stands in for ``dot_diameter`` (the uncertainty's derivative).
        """
        if self.dot_diameter is None:
            return uv
        from stereotriax.eccentricity import correct_first_frame, correct_pixels

        # the offsets depend on frame 0 and the cell alone: a series measured frame set
        # by frame set (stereotriax watch) computes them once per face and cell
        rc = [labels.get_level_values(i).to_numpy(np.int64).tobytes() for i in (0, 1)]
        key = (repr(face.cell), np.ascontiguousarray(uv[:, 0]).tobytes(), *rc)
        memo = self.__dict__.setdefault("_eccentricity", {})
        if memo.get(face.name, (None,))[0] == key:
            offsets = memo[face.name][1]
            return np.stack(
                [correct_pixels(u, o, oblique="keep") for u, o in zip(uv, offsets, strict=True)]
            )
        out, offsets, used = correct_first_frame(
            list(face.cameras.values()),
            uv,
            dot_diameter=self.dot_diameter if diameter is None else diameter,
            cell=face.cell,
            rows=labels.get_level_values(0).to_numpy(),
            axis="cell" if self.axis == "cell" else "fitted",
            refine=self.refine,
        )
        memo[face.name] = (key, offsets)
        for name, off in zip(face.cameras, offsets, strict=True):
            if diameter is not None:  # a derivative's evaluation: nothing to report
                break
            size = np.linalg.norm(off.offset, axis=-1)
            log.info(
                "eccentricity %s (normals from the %s axis): median %.4f px, max %.4f px, "
                "%d of %d views uncorrected (too oblique or not seen)",
                name,
                used,
                np.nanmedian(size) if np.isfinite(size).any() else np.nan,
                np.nanmax(size) if np.isfinite(size).any() else np.nan,
                int((off.status != 0).sum()),
                off.status.size,
            )
        return out

    def _eccentricity_note(self) -> str:
        """The ``eccentricity`` attribute of the points: what was corrected."""
        if self.dot_diameter is None:
            return "none"
        return f"first-frame offsets of {self.dot_diameter} mm dots subtracted"

    def _cell_axes(self) -> dict:
        """The cell axis of each face, for radial strains: the typed cell's.

        The specimen stands on the cell's base, where the calibration sheet put the
        axis; a re-seated cell wall (:mod:`stereotriax.cellfit`) does not move it.
        """
        default = ((0.0, 0.0, 0.0), (0.0, 1.0, 0.0))
        return {
            f.name: (f.cell.axis_point, f.cell.axis_direction)
            if hasattr(f.cell, "axis_point")
            else default
            for f in self.faces
        }
