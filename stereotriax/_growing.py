"""A series measured frame set by frame set while it grows: the engine of ``stereotriax watch``.

:meth:`stereotriax.rig.Test.measure` measures a series whole; called again on a series
that grew (the checkpoint's growing series) it tracks only the new frames, but still
checks every photo's header, triangulates and analyses every frame and writes every
result again, and returns them all in memory: its cost and memory grow with the
series. :class:`GrowingSeries` does for each new frame set only the work that frame
set needs, with the same code and so the same values:

* tracking: each camera's :class:`~stereotriax.tracking.TrackingSession` goes on
  by the new frame, and the camera's chunk of the checkpoint
  (:class:`~stereotriax.rig.Checkpoint`, the same folder and files a batch run writes)
  is written again with it;
* points, element strains and regression strains of the new frame, computed by the
  pipeline's own functions on the first frame and the new one (every frame's values
  depend only on itself and the first frame, its reference);
* the analysis that spans the series (global strains from the log, stiffness,
  degradation, precision) on the face averages over ``time``, small arrays kept in
  memory;
* the results store (:class:`~stereotriax._zarr_store.ResultsStore`): the new frame
  appended, the analysis rewritten, then committed.

Killed at any moment, :meth:`GrowingSeries.start` resumes from the checkpoint and the
store's last commit: the frames the checkpoint holds beyond that commit come from its
chunks, the store is cut back to its commit, and the rest is measured again; the
results are those of a run that never stopped (``tests/test_watch.py``).
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, field

import numpy as np
import xarray as xr

from stereotriax import _analysis, assess, io
from stereotriax._zarr_store import ResultsStore
from stereotriax.errors import CheckpointError, CorruptImageError
from stereotriax.rig import Checkpoint
from stereotriax.strain import StrainMesh
from stereotriax.vocabulary import STATUS

__all__ = ["FramePhotos", "FrameResult", "GrowingSeries"]

log = logging.getLogger("stereotriax.watch")

_FRAME = STATUS["frame"]
_OK = STATUS["triangulation"].ok
#: Frames per chunk of the appended arrays in the store (whole along other dims).
TIME_CHUNK = 32
#: Frames per chunk of the analysis arrays, rewritten whole with every frame set.
SERIES_CHUNK = 4096
_APPENDED = ("", "strains", "axial", "average")
_SERIES = ("precision", "global_strains", "stiffness", "degradation")


@dataclass(frozen=True)
class FramePhotos:
    """One frame set as the photos give it: its index, time and photo per camera.

    Attributes
    ----------
    index
        Frame index (0 is the reference).
    time
        Seconds since frame 0's time (the results' ``time`` coordinate).
    photos
        Camera name -> its photo, or None where the camera has none (a gap).
    images
        Camera name -> the photo decoded in greyscale, where the caller has it.
    """

    index: int
    time: float
    photos: dict
    images: dict = field(default_factory=dict, repr=False, compare=False)


@dataclass(frozen=True)
class FrameResult:
    """What one frame set gave: the values of its summary line, and the series so far.

    Attributes
    ----------
    index, time
        As :class:`FramePhotos`.
    eps_a
        Local axial strain (1): the face-averaged regression over the specimen height.
    q
        Deviator stress (kPa), from the test log; NaN without one (or before it
        reaches this frame's time).
    E_sec
        Secant Young's modulus from the local axial strain (MPa); NaN before it is
        defined.
    not_measured, measured0
        Targets measured in frame 0 but not in this frame, and in frame 0.
    flags
        Camera name -> the frame's flag (``STATUS["frame"]`` meaning) where not ok.
    """

    index: int
    time: float
    eps_a: float
    q: float
    E_sec: float
    not_measured: int
    measured0: int
    flags: dict


def _value(ds, name, **sel) -> float:
    if ds is None or name not in ds:
        return float("nan")
    da = ds[name].sel(**sel) if sel else ds[name]
    return float(da.isel(time=-1).values)


class GrowingSeries:
    """A test's series measured frame set by frame set (see the module docstring).

    Parameters
    ----------
    test : stereotriax.rig.Test
        The pipeline (``split="cameras"``: each camera one continuous session).
    checkpoint
        The checkpoint folder.
    store
        The results store (a ``.zarr`` folder).
    stationary
        Frames at rest (a slice), for the precision.
    analysis
        ``height``, ``diameter``, ``mid_height``, ``reference_frames``, ``max_gap``
        as :meth:`~stereotriax.rig.Measurement.analyse` takes them.
    attrs
        Attributes of the points (``dot_diameter_mm``, ``photo_start``), as
        ``stereotriax run`` adds them.
    """

    def __init__(self, test, *, checkpoint, store, stationary=None, analysis=None, attrs=None):
        if test.split != "cameras":
            raise ValueError(
                f"a growing series is tracked camera by camera, each one continuous session "
                f"(split='cameras'); got split={test.split!r}"
            )
        self.test = test
        self.cameras = [c for f in test.faces for c in f.cameras]
        self.ck = Checkpoint(checkpoint)
        self.store = ResultsStore(store)
        self.stationary = stationary
        self.analysis = {"height": None, "diameter": None, "mid_height": None,
                         "reference_frames": 1, "max_gap": None, **(analysis or {})}  # fmt: skip
        self.attrs = dict(attrs or {})
        self.n = 0  # frame sets measured and committed
        self.times: list[float] = []
        self._cam: dict = {}  # camera -> its tracking state (see _CameraState)
        self._key = None
        self._still: list = []  # points of the stationary frames, until the precision
        self.precision = None
        self.average = None
        self.series: dict = {}
        self._log = None
        self._faces = None  # the faces through their cells refined from frame 0
        self._cell = None  # Measurement.cell

    # -- starting ----------------------------------------------------------------------

    def start(self, known: list[FramePhotos], *, restart: bool = False) -> int:
        """Start afresh on frame set 0, or resume what the checkpoint and store hold.

        Parameters
        ----------
        known
            The frame sets found so far, in order, at least frame set 0.
        restart
            Clear the checkpoint and the store first.

        Returns
        -------
        int
            The frame sets measured: the index of the next one to :meth:`add`.

        Raises
        ------
        CheckpointError
            The checkpoint holds another run (other photos, settings, times), or the
            store results of a run the checkpoint does not know.
        """
        if restart:
            self.ck.clear()
            self.store.remove()
        times = np.array([fs.time for fs in known], float)
        images = {c: self._checked([fs.photos[c] for fs in known], c, times) for c in self.cameras}
        chunks = self.ck.open(self.test, images, times, None)
        self._key = next(iter(chunks.values())).key
        state = self.store.state()
        if self.store.meta and state.get("key") != self._key:
            raise CheckpointError(
                f"results store {str(self.store.path)!r} holds results that the checkpoint "
                f"{str(self.ck.folder)!r} does not know (another run, or a store written by "
                "`stereotriax run`); measure afresh with --restart (restart=True), or give "
                "another [output] path"
            )
        first = {c: [known[0].photos[c]] for c in self.cameras}
        # the cells refined from frame 0 and the stereo guard, as Test.measure does
        starts, self._faces, self._cell, _ = self.test._detect_first(first, None, None, self.ck)
        done = {c: _finished(ch) for c, ch in chunks.items()}
        self.n = min([int(state.get("frames", 0)), *done.values()])
        for c in self.cameras:
            self._cam[c] = _CameraState.resume(
                self.test, c, chunks[c], starts[c], times, self.n, known[0].photos[c]
            )
        self.times = list(times[: self.n])
        if self.n == 0:
            self.store.remove()  # frame set 0 is measured by add()
        else:
            self.store.truncate(self.n)  # frames stored beyond the checkpoint: again
            self.store.commit({"frames": self.n, "key": self._key})
            self._reload()
        log.info("growing series: %d frame set(s) measured, %d known", self.n, len(known))
        return self.n

    def _checked(self, paths, camera, times):
        """A camera's photos with their flags, as :func:`io.check_series` gives them.

        Their times are the frame sets' (``times``, s), already read from the
        ``[photo_times]`` source the caller was given; the photos' EXIF is not read
        for them (it may be absent, or repeat).
        """
        stamps = tuple(np.timedelta64(round(t * 1e9), "ns") for t in times)
        series = io.ImageSeries(paths=paths, camera=camera, photo_times=stamps)
        return io.check_series(series, camera=camera)

    def _first(self, fs: FramePhotos) -> FrameResult:
        """Frame set 0: every session starts on it; the store is made."""
        rows = {c: self._cam[c].start(self.test, fs, self.ck) for c in self.cameras}
        self._frame0 = rows
        points = self._points(rows, [fs.time])
        self._mesh = StrainMesh.from_grid(points, layout=self.test.grid.layout)
        return self._finish_frame(fs, rows, points, first=True)

    def _reload(self) -> None:
        """The state of the frames committed before a restart, from the store."""
        self._frame0 = {c: self._cam[c].track0 for c in self.cameras}
        points = self._points(self._frame0, self.times[:1])
        self._mesh = StrainMesh.from_grid(points, layout=self.test.grid.layout)
        m = _analysis.Measurement.open(self.store.path, lazy=True)
        self.average = m.average
        self.precision = m.precision
        still = self._still_frames()
        if self.precision is None and still is not None:
            have = [i for i in still if i < self.n]
            self._still = [m.points.isel(time=[i]).load() for i in have]

    # -- one frame set -----------------------------------------------------------------

    def add(self, fs: FramePhotos, test_log=None) -> FrameResult:
        """Measure frame set ``fs`` (the next one), append it, analyse and commit."""
        if fs.index != self.n:
            raise ValueError(f"frame set {fs.index} given; the next one is {self.n}")
        self._log = test_log
        if self.n == 0:
            return self._first(fs)
        rows = {c: self._cam[c].row(self.test, fs, self.ck, self.times[0]) for c in self.cameras}
        frames = {c: xr.concat([self._frame0[c], rows[c]], "time") for c in self.cameras}
        points = self._points(frames, [self.times[0], fs.time])
        return self._finish_frame(fs, rows, points)

    def _points(self, tracks: dict, times) -> xr.Dataset:
        points = self.test._points(tracks, np.asarray(times, float), self._faces)
        points.attrs.update(self.attrs)
        return points

    def _finish_frame(self, fs, rows, points, first=False) -> FrameResult:
        """Strains and reductions of the frame (the last of ``points``), stored."""
        a = self.analysis
        strains = self._mesh.strains(points, axis=self.test.axis, cell_axis=self.test._cell_axes())
        axial = None if a["height"] is not None else _analysis.regression_strains(points)
        axial, average = _analysis.frame_reductions(
            points, strains, axial, a["height"], a["diameter"], a["mid_height"]
        )
        last = {"time": [-1]}
        parts = {
            "": points.isel(last),
            "strains": strains.isel(last),
            "axial": axial.isel(last),
            "average": average.isel(last),
        }
        parts |= {f"tracks/{c}": rows[c] for c in self.cameras}
        if first:
            for group, ds in parts.items():
                self.store.write_group(group, ds, time_chunk=TIME_CHUNK)
            if self._cell is not None:  # the cells refined from frame 0 (over face)
                self.store.write_group("cell", self._cell)
            self.average = parts["average"]
        else:
            for group, ds in parts.items():
                self.store.append(group, ds)
            self.average = xr.concat([self.average, parts["average"]], "time")
        self.times.append(float(fs.time))
        self.n += 1
        still = self._still_frames()
        if still is not None and self.precision is None and fs.index in still:
            self._still.append(parts[""])
        self._precision()
        self._analyse()
        self.store.commit({"frames": self.n, "key": self._key})
        return self._result(fs, points, rows)

    def _still_frames(self):
        if self.stationary is None:
            return None
        start, stop = self.stationary.start or 0, self.stationary.stop
        return range(start, stop)

    def _precision(self, *, final: bool = False) -> None:
        """The precision of the frames at rest, once the last of them is measured."""
        still = self._still_frames()
        if still is None or self.precision is not None:
            return
        if self.n < still.stop and not final:
            return
        if len(self._still) < 2:
            return
        frames = xr.concat(self._still, "time")
        windows = (1, 5) if frames.sizes["time"] > 5 else (1,)
        self.precision = assess.precision(frames, windows=windows)
        self._still = []
        self.store.write_group("precision", self.precision, time_chunk=SERIES_CHUNK)

    def _analyse(self) -> None:
        """The analysis of the whole series: global strains, stiffness, degradation."""
        a = self.analysis
        if self.n < a["reference_frames"]:
            return
        t = np.asarray(self.times)
        time = xr.DataArray(t, dims="time", coords={"time": t}, name="time")
        self.series = _analysis.series_analysis(
            self.average, time, self._log, a["height"], a["diameter"], 0,
            a.get("bins_per_decade", 10), a["max_gap"], a["reference_frames"],
        )  # fmt: skip
        for name in ("global_strains", "stiffness", "degradation"):
            ds = self.series[name]
            if ds is not None:
                self.store.write_group(name, ds, time_chunk=SERIES_CHUNK)

    def flush(self, *, store: bool = False) -> None:
        """Write what is kept for later: every camera's open chunk of the checkpoint.

        Each frame set is committed to the store at once; the checkpoint's chunks
        (the tracking sessions, what a restart goes on from) are written here, when the
        caller has a moment, and before a chunk is left. A run killed before resumes
        from the chunks written and measures the frame sets after them again (the store
        is cut back to them): nothing is lost. ``store``: bring the store's per-array
        metadata files up to date too (:meth:`ResultsStore.flush`).
        """
        for c in self.cameras:
            if c in self._cam:
                self._cam[c].flush(self.test)
        if store:
            self.store.flush()

    def reanalyse(self, test_log) -> None:
        """The analysis of the series again, with the test log as it is now; committed."""
        if self.n == 0:
            return
        self._log = test_log
        self._analyse()
        self.store.commit({"frames": self.n, "key": self._key})

    def finish(self) -> None:
        """At the end of a test: the precision of fewer frames at rest than named."""
        if self.precision is None and self._still:
            self._precision(final=True)
            if self.precision is not None:
                self.store.commit({"frames": self.n, "key": self._key})

    def _result(self, fs, points, rows) -> FrameResult:
        status = points["status"].values
        ok0 = status[0] == _OK
        lost = ok0 & (status[-1] != _OK)
        gs, st = self.series.get("global_strains"), self.series.get("stiffness")
        flags = {}
        for c, row in rows.items():
            s = int(row["frame_status"].values[-1])
            if s != _FRAME.ok:
                flags[c] = _FRAME.meanings[s]
        e_sec = float("nan")
        if st is not None and "E_sec" in st:
            e_sec = _value(st, "E_sec", source="local_whole")
        return FrameResult(
            index=fs.index,
            time=float(fs.time),
            eps_a=_value(self.average, "eps_a_regression", domain="whole"),
            q=_value(gs, "q"),
            E_sec=e_sec,
            not_measured=int(lost.sum()),
            measured0=int(ok0.sum()),
            flags=flags,
        )

    def measurement(self, *, lazy: bool = True):
        """The series so far, from the store (points, strains, tracks left on disk)."""
        return _analysis.Measurement.open(self.store.path, lazy=lazy)


def _finished(chunks) -> int:
    """The frames a camera's checkpoint holds, from the first, in finished chunks."""
    k = chunks.finished()
    return 0 if k == 0 else chunks.manifests[k - 1]["frames"][1]


@dataclass(eq=False)
class _CameraState:
    """One camera's tracking: its session, its open chunk, and the frames after a restart."""

    name: str
    chunks: object  # its CameraChunks
    start_ds: xr.Dataset  # frame 0's detection
    session: object = None
    part: xr.Dataset | None = None  # the open chunk's tracks so far
    prints: list = field(default_factory=list)  # the open chunk's photos (name, sha256)
    flags: list = field(default_factory=list)
    ctimes: list = field(default_factory=list)
    track0: xr.Dataset | None = None
    done: int = 0  # frames tracked (in the checkpoint)
    stored: dict = field(default_factory=dict)  # frame -> its row, tracked before a restart
    path0: object = None  # frame 0's photo: the reference of every photo's header
    dirty: bool = False  # frames recorded since the open chunk was last written

    @classmethod
    def resume(cls, test, name, chunks, start_ds, times, n, path0) -> _CameraState:
        """The camera as its checkpoint left it; rows of frames ``n..`` it already holds."""
        st = cls(name=name, chunks=chunks, start_ds=start_ds, path0=path0)
        st.done = _finished(chunks)
        if st.done == 0:
            return st
        k_last = chunks.finished() - 1
        first = chunks.load_tracks(0, start_ds, times)
        st.track0 = first.isel(time=[0])
        for k in range(n // test.chunk, k_last + 1):
            tracks = first if k == 0 else chunks.load_tracks(k, start_ds, times)
            lo = k * test.chunk
            for j in range(max(n, lo), lo + tracks.sizes["time"]):
                st.stored[j] = tracks.isel(time=[j - lo])
            if k == k_last and st.done % test.chunk:
                st.part = tracks
                m = chunks.manifests[k]
                st.prints = [{"name": p["name"], "sha256": p["sha256"]} for p in m["photos"]]
                st.flags = [p["flag"] for p in m["photos"]]
                st.ctimes = list(np.asarray(times)[lo : lo + tracks.sizes["time"]])
        st.session = chunks.load_session(k_last, test.tracker, start_ds)
        chunks.memo.get("tracks", {}).clear()  # never read again in this process
        return st

    def start(self, test, fs: FramePhotos, ck) -> xr.Dataset:
        """Frame 0: the session starts on it."""
        if self.done:
            return self.track0
        path = fs.photos[self.name]
        image = fs.images.get(self.name)
        self.session = test.tracker.session(image if image is not None else path, self.start_ds)
        self.session.label = f"tracking {self.name}"
        row = self.session.first(fs.time)
        self.track0 = row
        self._record(test, 0, row, path, None, fs.time)
        return row

    def row(self, test, fs: FramePhotos, ck, t0: float) -> xr.Dataset:
        """The camera's tracks of frame set ``fs``: tracked now, or held from before."""
        f = fs.index
        if f in self.stored:
            return self.stored.pop(f)
        if f % test.chunk == 0:
            self.flush(test)  # the chunk before, with the session that ends it
        path = fs.photos[self.name]
        flag = self._flag(path)
        if flag is not None:
            frame = io.FrameFlag(status=flag, reason=f"{path} flagged {flag}")
        else:
            frame = fs.images.get(self.name)
            if frame is None:
                try:
                    frame = io.read_image(path, grey=True)
                except CorruptImageError as exc:
                    log.warning("camera %s: %s; frame flagged unreadable", self.name, exc)
                    frame = io.FrameFlag(status="unreadable", reason=str(exc))
        row = self.session.advance([frame], np.array([fs.time]))
        self._record(test, f, row, path, flag, fs.time)
        return row

    def _flag(self, path):
        """The photo's flag from its header against frame 0's (:func:`io.check_series`)."""
        if path is None:
            return "missing"
        stamps = (np.timedelta64(0, "ns"), np.timedelta64(1, "ns"))  # times are not checked here
        pair = io.ImageSeries(paths=[self.path0, path], camera=self.name, photo_times=stamps)
        return io.check_series(pair).flags[1]

    def _record(self, test, f: int, row, path, flag, t) -> None:
        """Frame ``f`` joins the camera's open chunk (written by :meth:`flush`)."""
        if f % test.chunk == 0:  # a new chunk
            self.part, self.prints, self.flags, self.ctimes = row, [], [], []
        else:
            self.part = xr.concat([self.part, row], "time")
        keep = ("name", "sha256")
        self.prints += [{k: p[k] for k in keep} for p in self.chunks.prints({f: path}, f, f + 1)]
        self.flags.append(flag)
        self.ctimes.append(t)
        self.done = f + 1
        self.dirty = True
        if path is not None:
            self.chunks.memo.get("hashes", {}).pop(str(path), None)  # never hashed again here

    def flush(self, test) -> None:
        """Write the camera's open chunk (tracks, session, manifest) if it changed."""
        if not self.dirty:
            return
        ch = self.chunks
        k = (self.done - 1) // test.chunk
        start = ch.manifests[k]["start"] if k in ch.manifests else ch.previous_state(k)
        ch.save(k, self.part, self.session, list(self.prints), list(self.flags),
                np.asarray(self.ctimes, float), start)  # fmt: skip
        ch.memo.get("tracks", {}).clear()  # the chunks' tracks: never read again here
        self.dirty = False
