"""Follow a running test: measure every frame set as soon as its photos have arrived.

``stereotriax watch test.toml`` (or :class:`Watcher` from Python) polls every camera's
folder (a listing and a ``stat`` per new file: polling works on network shares, where
file-system events do not), takes a photo once it is complete, groups the photos of
all cameras into frame sets by their times, and measures each new frame set at once:
tracked, triangulated, strains, the analysis with the test log as it stands
(re-read as it grows), appended to the results store and committed. The report
figures are refreshed now and then, each PNG written whole and renamed over the old
one. The measurement is that of ``stereotriax run``: after the last photo the results
are identical (same values, same flags), and a watch that is stopped or killed goes
on where it was when started again (docs/measuring.md, "Watching a running test").

A photo is complete when its size has not changed over a poll (or its modification
time is older than ``settle``) and it decodes: a JPEG still being written (no end
marker yet) is waited for, never flagged. A photo that does not decode once a later
photo of its camera is complete is taken as it is, and flagged as ``stereotriax run``
flags it (``unreadable``).

Frame sets: the photos of all cameras in time order; a frame set starts at the
earliest photo not yet grouped and takes every camera's photo within ``tolerance``
seconds of it (``[photo_times] tolerance``; default half the smallest interval between
a camera's photos so far), the rule of :func:`stereotriax.io.align_series`. A frame
set is measured once every camera has a photo in it or a later one (a camera whose
next photo is later has skipped this one: a flagged gap, ``missing``). A camera that
has delivered nothing while a frame set has waited for it ``timeout`` seconds is
reported (:class:`Notice`), and the frame sets wait for it; with ``idle``, the watch
ends once no photo has arrived for that long, and the frame sets still waiting are
measured with the cameras they have (as ``stereotriax run`` would).
"""

from __future__ import annotations

import collections
import contextlib
import dataclasses
import logging
import os
import signal
import threading
import time as _time
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from stereotriax import io
from stereotriax.errors import ConfigurationError, CorruptImageError, ImageReadError, SeriesError

__all__ = ["FrameSet", "Notice", "Watcher", "format_line"]

log = logging.getLogger(__name__)

#: Seconds between polls of the camera folders (``stereotriax watch --poll``).
POLL = 0.5
#: Seconds a frame set waits for a camera before it is reported (``--timeout``).
TIMEOUT = 60.0
#: Seconds between refreshes of the report figures (``--report-interval``).
REPORT_INTERVAL = 60.0
#: Seconds between refreshes of the store's per-array metadata files (the consolidated
#: metadata is written with every frame set).
FLUSH_INTERVAL = 30.0
#: Seconds of measuring a backlog of frame sets between writes of the checkpoint's
#: chunks (otherwise written when no frame set is waiting).
CHECKPOINT_INTERVAL = 10.0


@dataclass(frozen=True)
class FrameSet:
    """A frame set measured: what :class:`Watcher` yields for each.

    Attributes
    ----------
    result : stereotriax._growing.FrameResult
        Its index, time (s since frame 0), local axial strain, q, E_sec, targets not
        measured and the cameras' frame flags.
    photos : dict
        Camera name -> the photo (None: a gap).
    stamp : numpy.datetime64 or None
        Its date-time, when the photos' times are date-times.
    arrived, done : float
        ``time.monotonic()`` when its last photo was found complete, and when its
        results were committed.
    line : str
        The summary line ``stereotriax watch`` prints (:func:`format_line`).
    """

    result: object
    photos: dict
    stamp: object
    arrived: float
    done: float
    line: str

    @property
    def index(self) -> int:
        """The frame set's index."""
        return self.result.index


@dataclass(frozen=True)
class Notice:
    """Something the operator should know: a camera that stopped delivering, a gap.

    Attributes
    ----------
    kind : {"stalled", "gap", "late"}
        ``stalled``: a frame set has waited ``timeout`` s for the camera; ``gap``: the
        camera skipped a photo (the frame set is measured without it, flagged
        ``missing``); ``late``: a photo arrived after later ones were measured (not
        measured; ``stereotriax run --restart`` measures it).
    camera : str
    line : str
    """

    kind: str
    camera: str
    line: str


def format_line(r, stamp=None) -> str:
    """The summary line of a frame set (:class:`stereotriax._growing.FrameResult` ``r``)."""

    def num(v, fmt):
        return f"{v + 0.0:{fmt}}" if np.isfinite(v) else f"{'-':>{int(fmt.split('.')[0])}}"

    when = str(stamp)[11:23] if stamp is not None else f"{r.time:12.1f}"
    text = (
        f"{r.index:6d}  {when:>12s}  eps_a {num(r.eps_a * 100, '8.4f')} %"
        f"  q {num(r.q, '8.2f')} kPa  E_sec {num(r.E_sec, '8.2f')} MPa"
        f"  not measured {r.not_measured} of {r.measured0}"
    )
    if r.flags:
        text += "  " + ", ".join(f"{c}: {f}" for c, f in r.flags.items())
    return text


# --- the photos of one camera ---------------------------------------------------------


@dataclass
class _Photo:
    path: Path
    time: np.datetime64  # on the common clock (the camera's clock offset added)
    ready: float  # time.monotonic() when found complete


class _Times:
    """Every camera's photo times: the ``[photo_times]`` source, a times file re-read."""

    def __init__(self, source):
        self.source = source or io.PhotoTimes()
        self._stat = None
        if self.source.source == "csv":
            self._stat = _stat(Path(self.source.csv))

    def time_of(self, path: Path, index: int, camera: str):
        t = self.source.time_of(path, index=index, camera=camera)
        if np.isnat(t) and self.source.source == "csv":
            st = _stat(Path(self.source.csv))
            if st != self._stat:  # the acquisition software added rows: read it again
                try:
                    self.source = dataclasses.replace(self.source)
                    self._stat = st
                except ValueError as exc:  # a row being written: the next poll
                    log.info("times file not read yet (%s)", exc)
                t = self.source.time_of(path, index=index, camera=camera)
        return t

    def require(self, path: Path, camera: str) -> None:
        """Refuse a photo without a time from a name pattern (as ``stereotriax run`` does)."""
        if self.source.source in ("name", "index"):
            self.source.read([path], camera=camera)  # raises SeriesError naming it


def _stat(path: Path):
    try:
        st = path.stat()
    except OSError:
        return None
    return (st.st_size, st.st_mtime_ns)


class _Camera:
    """One camera's folder: its photos found, those complete, in order."""

    def __init__(self, name, folder, clock_offset, times: _Times, settle: float):
        self.name = name
        self.folder = Path(folder)
        self.offset = np.timedelta64(round(clock_offset * 1e9), "ns")
        self.times = times
        self.settle = settle
        self.taken = 0  # photos taken so far (the index of the next one)
        self.last = None  # name of the last photo taken
        self.sizes: dict = {}  # name -> (size, mtime) at the last poll, not yet taken
        self.queue: collections.deque = collections.deque()  # _Photo, not yet grouped
        self.decoded: dict = {}  # path -> the greyscale photo, for the first queued
        self.late_names: dict = {}  # photos found after later ones were taken -> reported
        self.names_taken: set = set()
        self.last_ready = None

    def _names(self) -> list[str]:
        """The photos after the last one taken, in natural order (late ones noted)."""
        try:
            names = [e.name for e in os.scandir(self.folder) if e.is_file()]
        except OSError:
            return []
        names = sorted(
            (n for n in names if Path(n).suffix.lower() in io.IMAGE_SUFFIXES and n[0] != "."),
            key=io.natural_key,
        )
        if self.last is None:
            return names
        k = io.natural_key(self.last)
        for n in names:
            if n not in self.names_taken and n not in self.late_names and io.natural_key(n) < k:
                self.late_names[n] = False  # not reported yet
        return [n for n in names if io.natural_key(n) > k]

    def poll(self, now: float, wall: float) -> list[_Photo]:
        """Take the photos completed since the last poll, in order; return them.

        A photo is complete when its size is that of the last poll (or its modification
        time older than ``settle`` s) and it decodes; one that does not is still taken,
        as it is, once the photo after it is complete (the camera has moved on).
        """
        names = self._names()
        stats = {n: _stat(self.folder / n) for n in names}
        seen, self.sizes = self.sizes, {}

        def complete(n):
            st = stats[n]
            if st is None or st[0] == 0:
                return False, None
            if not (seen.get(n) == st or wall - st[1] / 1e9 > self.settle):
                return False, None
            image = self._decode(self.folder / n)
            return image is not None, image

        new = []
        for i, name in enumerate(names):
            ok, image = complete(name)
            if not ok and not (i + 1 < len(names) and complete(names[i + 1])[0]):
                self.sizes = {n: stats[n] for n in names[i:]}
                break
            if not self._take(self.folder / name, image, now):
                self.sizes = {n: stats[n] for n in names[i:]}
                break
            new.append(self.queue[-1])
        return new

    def _decode(self, path: Path):
        try:
            return io.read_image(path, grey=True)
        except (CorruptImageError, ImageReadError):
            return None

    def _take(self, path: Path, image, now: float) -> bool:
        t = self.times.time_of(path, self.taken, self.name)
        if np.isnat(t):
            if self.times.source.source == "csv":
                return False  # not in the times file yet
            self.times.require(path, self.name)
        self.queue.append(_Photo(path=path, time=t + self.offset, ready=now))
        if image is not None and len(self.decoded) < 2:
            self.decoded[path] = image
        self.taken += 1
        self.last = path.name
        self.names_taken.add(path.name)
        self.last_ready = now
        return True

    def late(self) -> list[str]:
        """Photos that arrived after later ones of this camera were taken (reported once)."""
        out = [n for n, done in self.late_names.items() if not done]
        for n in out:
            self.late_names[n] = True
        return out


# --- frame sets -----------------------------------------------------------------------


def _seconds(a, b) -> float:
    return float((a - b) / np.timedelta64(1, "s"))


class _Grouper:
    """Frame sets from the cameras' queues, by time (the rule of ``io.align_series``)."""

    def __init__(self, cameras: list[_Camera], tolerance: float | None):
        self.cameras = cameras
        self.tolerance = tolerance
        self.steps: list[float] = []
        self._last: dict = {}

    def _tol(self):
        if self.tolerance is not None:
            return self.tolerance
        return 0.5 * min(self.steps) if self.steps else None

    def note(self, camera: _Camera, photo: _Photo) -> None:
        prev = self._last.get(camera.name)
        if prev is not None and not np.isnat(photo.time) and not np.isnat(prev):
            step = _seconds(photo.time, prev)
            if step > 0:
                self.steps.append(step)
        if not np.isnat(photo.time):
            self._last[camera.name] = photo.time

    def take(self, *, final: bool = False, first: bool = False) -> list[dict]:
        """The frame sets complete now: ``{camera: _Photo or None}`` each."""
        out = []
        while True:
            queues = {c.name: c.queue for c in self.cameras}
            if not any(queues.values()):
                return out
            if first and not out:
                if not all(queues.values()):
                    return out
                out.append({n: q.popleft() for n, q in queues.items()})
                continue
            if not final and not all(queues.values()):
                return out
            tol = self._tol()
            if tol is None and not final:
                return out
            heads = [q[0].time for q in queues.values() if q and not np.isnat(q[0].time)]
            if not heads:
                return out
            start = min(heads)
            limit = start + np.timedelta64(round((tol or 0.0) * 1e9), "ns")
            members = {}
            for name, q in queues.items():
                if q and (np.isnat(q[0].time) or q[0].time <= limit):
                    members[name] = q.popleft()
                    if q and not np.isnat(q[0].time) and q[0].time <= limit:
                        raise SeriesError(
                            f"camera {name!r} has two photos within {tol:g} s of one frame "
                            f"({members[name].path.name}, {q[0].path.name}); give a smaller "
                            "[photo_times] tolerance or remove the extra shot"
                        )
                else:
                    members[name] = None
            out.append(members)


# --- the test log as it grows ---------------------------------------------------------


class _LogTail:
    """The test log, read again only where it grew (complete lines)."""

    def __init__(self, spec: dict, photo_start):
        self.spec = spec
        self.photo_start = photo_start
        self.path = Path(spec["path"])
        self._offset = 0
        self._header = None
        self._rows = None
        self._ds = None
        self._stat = None

    def update(self) -> bool:
        """Read the lines added since; True when the log changed."""
        import io as _io

        import pandas as pd

        from stereotriax.config import log_rows

        st = _stat(self.path)
        if st is None or st == self._stat:
            return False
        if st[0] < self._offset:  # rewritten from the start
            self._offset, self._header, self._rows = 0, None, None
        with open(self.path, "rb") as fh:
            fh.seek(self._offset)
            data = fh.read()
        cut = data.rfind(b"\n")
        if cut < 0:
            return False
        self._stat = st
        text = data[: cut + 1].decode("utf-8-sig" if self._offset == 0 else "utf-8")
        self._offset += cut + 1
        if self._header is None:
            self._header, _, text = text.partition("\n")
            self._header += "\n"
        if not text.strip():
            return False
        sep, dec = self.spec["separator"], self.spec["decimal"]
        frame = pd.read_csv(_io.StringIO(self._header + text), sep=sep, decimal=dec)
        rows = log_rows(frame, self.spec, self.photo_start)
        if self._rows is not None:
            rows = pd.concat([self._rows, rows], ignore_index=True)
        self._rows = rows
        self._ds = None
        return True

    def dataset(self):
        """The log so far (:func:`stereotriax.config.read_log`'s Dataset), or None."""
        from stereotriax.config import log_dataset

        if self._rows is None or len(self._rows) < 2:
            return None
        if self._ds is None:
            self._ds = log_dataset(self._rows, self.spec)
        return self._ds


# --- the report -----------------------------------------------------------------------


def _draw(store, folder, frames, radius) -> int:
    """Draw the report of a results store (in a process of its own)."""
    from stereotriax.report import write_report
    from stereotriax.rig import Measurement

    m = Measurement.open(store, lazy=True)
    n = m.points.sizes["time"]
    if frames is not None:
        frames = [f for f in frames if -n <= f < n] or None
    write_report(m, folder, frames=frames, radius=radius)
    return n


def _lower_priority() -> None:
    with contextlib.suppress(OSError):  # not permitted: the same priority
        os.nice(10)  # the figures wait; the measurement does not


class _Reporter:
    """The report figures, redrawn in a process of their own at most every ``interval`` s."""

    def __init__(self, store, folder, frames, radius, interval):
        self.args = (str(store), str(folder), frames, radius)
        self.interval = interval
        self.pool = None
        self.future = None
        self.last = -np.inf
        self.drawn = 0

    def maybe(self, n: int, now: float) -> None:
        if self.interval is None or n <= self.drawn or now - self.last < self.interval:
            return
        if self.future is not None and not self.future.done():
            return
        if self.future is not None:
            self._collect()
        if self.pool is None:
            import multiprocessing
            from concurrent.futures import ProcessPoolExecutor

            ctx = multiprocessing.get_context("spawn")
            self.pool = ProcessPoolExecutor(1, mp_context=ctx, initializer=_lower_priority)
        self.future = self.pool.submit(_draw, *self.args)
        self.last = now

    def _collect(self) -> None:
        try:
            self.drawn = max(self.drawn, self.future.result())
        except Exception as exc:  # a figure failed: say so, keep measuring
            log.warning("report figures not refreshed: %s", exc)
        self.future = None

    def close(self, n: int) -> None:
        """The last figures, drawn now."""
        if self.future is not None:
            self._collect()
        if self.pool is not None:
            self.pool.shutdown()
            self.pool = None
        if n > self.drawn:
            self.drawn = _draw(*self.args)


# --- the watcher ----------------------------------------------------------------------


class Watcher:
    """Follow the running test a configuration describes (see the module docstring).

    Iterating over a Watcher polls the cameras' folders and yields a :class:`FrameSet`
    for every frame set measured and a :class:`Notice` for a camera that stopped
    delivering or skipped a photo, until :meth:`stop` is called or, with ``idle``, no
    photo has arrived for ``idle`` seconds. :meth:`measurements` yields the
    :class:`~stereotriax.rig.Measurement` of the series so far instead, for a live plot.

    Parameters
    ----------
    config
        The test's TOML file, as ``stereotriax run`` reads it. The results go to the
        Zarr store ``[output] path`` (``.zarr``), appended frame set by frame set; for
        a ``.nc`` path, to the store beside it (``results.nc`` -> ``results.zarr``) and,
        when the watch ends, to the netCDF file too. The checkpoint folder is
        ``[output] checkpoint`` (default ``checkpoint`` beside the file).
    poll
        Seconds between polls of the folders.
    timeout
        Seconds a frame set waits for a camera before the camera is reported.
    idle
        End once no photo has arrived for this many seconds (None: never).
    settle
        A photo whose modification time is older than this many seconds needs no
        second poll to be seen complete (default ``2 * poll``).
    restart
        Clear the checkpoint and the results store, and measure afresh.
    report_interval
        Seconds between refreshes of the report figures (``[output] report``), drawn in
        a process of their own; None: only when the watch ends.

    Raises
    ------
    ConfigurationError
        A configuration ``stereotriax run`` refuses, ``[test] split = "time"`` (a series
        that arrives frame set by frame set is tracked camera by camera), the cell's
        state per photo from the log (``[log] expand_cell``, ``[log.columns]
        cell_temperature``: triangulated over the whole series at once), or no zarr.

    Examples
    --------
    >>> for m in Watcher("test.toml", idle=600).measurements():  # doctest: +SKIP
    ...     eps = m.average["eps_a_regression"].sel(domain="whole")
    """

    def __init__(
        self,
        config,
        *,
        poll: float = POLL,
        timeout: float = TIMEOUT,
        idle: float | None = None,
        settle: float | None = None,
        restart: bool = False,
        report_interval: float | None = REPORT_INTERVAL,
    ):
        from stereotriax.config import load_config

        for name, value in (("poll", poll), ("timeout", timeout), ("idle", idle)):
            if value is not None and not (isinstance(value, int | float) and value > 0):
                raise ValueError(f"{name} must be a positive number of seconds; got {value!r}")
        try:
            import zarr  # noqa: F401
        except ImportError as exc:
            raise ConfigurationError(
                "stereotriax watch appends its results to a Zarr store: install zarr "
                "(pip install zarr)"
            ) from exc
        self.config = Path(config)
        rc = load_config(self.config, photos=False)
        if rc.test.split != "cameras":
            raise ConfigurationError(
                f"{self.config}: [test] split = {rc.test.split!r}: watch tracks each camera "
                "as one continuous session, frame set by frame set; remove the key (or set "
                'split = "cameras") to watch this test'
            )
        if rc.log is not None and (
            rc.log["expand_cell"] or "cell_temperature" in rc.log["columns"]
        ):
            key = "expand_cell" if rc.log["expand_cell"] else "columns.cell_temperature"
            raise ConfigurationError(
                f"{self.config}: [log].{key}: the cell's state per photo (water index, wall "
                "radii) is triangulated over the whole series at once, which watch does not "
                "do frame set by frame set; remove the key to watch this test (and measure it "
                "with stereotriax run afterwards)"
            )
        if rc.test.uncertainty is not None:
            # the systematic part is propagated over the whole series at once
            log.warning(
                "%s: [test] uncertainty: watch measures the positions and strains without "
                "their standard uncertainties (the same values as with them); run "
                "`stereotriax run` on the folder afterwards for the uncertainties, or set "
                "[test] uncertainty = false to silence this", self.config,
            )  # fmt: skip
            rc.test.uncertainty = None
            rc.test.tracker.covariance = False
        self.rc = rc
        self.poll, self.timeout, self.idle = float(poll), float(timeout), idle
        self.restart = bool(restart)
        out = rc.output
        self.store = out if out.suffix == ".zarr" else out.with_suffix(".zarr")
        self.netcdf = None if out.suffix == ".zarr" else out
        self.checkpoint = rc.checkpoint or self.config.parent / "checkpoint"
        times = _Times(rc.photo_times)
        settle = 2.0 * self.poll if settle is None else float(settle)
        self.cameras = [
            _Camera(name, c["images"], c["clock_offset"], times, settle)
            for name, c in rc.cameras.items()
        ]
        self.grouper = _Grouper(self.cameras, rc.tolerance)
        self.report = None
        if rc.report is not None:
            radius = rc.specimen["diameter"] / 2 if "diameter" in rc.specimen else None
            frames = None if rc.report_frames is None else list(rc.report_frames)
            self.report = _Reporter(self.store, rc.report, frames, radius, report_interval)
        self._stop = False
        self._closed = False
        self._series = None
        self._log = None
        self._photo0 = None
        self._t0 = None  # frame 0's time: the origin of the results' time
        self._first = None  # frame set 0's photos, until their clocks are checked
        self._index = 0  # the index of the next frame set grouped
        self._pending: collections.deque = collections.deque()  # (FramePhotos, photos)
        self._flushed = self._saved = _time.monotonic()
        self.n = 0

    def __repr__(self) -> str:
        return f"Watcher({str(self.config)!r}, {len(self.cameras)} cameras, {self.n} frame sets)"

    def stop(self) -> None:
        """End the watch after the frame set being measured (thread- and signal-safe)."""
        self._stop = True

    def __iter__(self) -> Iterator[FrameSet | Notice]:
        return self.events()

    def measurements(self) -> Iterator:
        """The :class:`~stereotriax.rig.Measurement` so far, after each new frame set.

        When several frame sets were ready at once, one Measurement after the last of
        them. Its ``points``, ``strains`` and ``tracks`` stay in the store until used
        (a long series is never held in memory); the analysis over ``time`` is loaded.
        """
        pending = False
        for event in self.events(yield_idle=True):
            if isinstance(event, FrameSet):
                pending = True
            elif event is None and pending:
                pending = False
                yield self._series.measurement(lazy=True)
        if pending:
            yield self._series.measurement(lazy=True)

    # -- the loop ----------------------------------------------------------------------

    def events(self, *, yield_idle: bool = False) -> Iterator:
        """The frame sets measured and the notices, as they come (see the class).

        Run in the main thread (a terminal, a Jupyter cell), the first Ctrl-C (the
        kernel's interrupt) ends the watch cleanly after the frame set being measured,
        as :meth:`stop` does; a second one interrupts at once.
        """
        last_new = _time.monotonic()
        waited: dict = {}
        previous = _catch_interrupt(self)
        try:
            while not self._stop:
                now, wall = _time.monotonic(), _time.time()
                found = False
                for cam in self.cameras:
                    for photo in cam.poll(now, wall):
                        self.grouper.note(cam, photo)
                        found = True
                    for name in cam.late():
                        yield Notice("late", cam.name, _late_line(cam.name, name))
                if found:
                    last_new = now
                final = self.idle is not None and now - last_new >= self.idle
                if final:  # a camera given up on is reported first
                    yield from self._stalls(now, waited)
                yield from self._measure(self.grouper, final=final)
                yield from self._stalls(_time.monotonic(), waited)
                if self._series is not None:
                    if self._refresh_log():
                        self._series.reanalyse(self._log.dataset())
                    if not self._pending:  # a moment to spare: the checkpoint's chunks
                        store = now - self._flushed >= FLUSH_INTERVAL
                        self._series.flush(store=store)
                        self._saved = _time.monotonic()
                        self._flushed = now if store else self._flushed
                if self.report is not None and self._series is not None:
                    self.report.maybe(self.n, now)
                if final:
                    break
                if yield_idle:
                    yield None
                self._sleep(self.poll - (_time.monotonic() - now))
        finally:
            if previous is not None:
                signal.signal(signal.SIGINT, previous)
            self.close()

    def _sleep(self, seconds: float) -> None:
        end = _time.monotonic() + max(seconds, 0.0)
        while not self._stop and _time.monotonic() < end:
            _time.sleep(min(0.05, max(end - _time.monotonic(), 0.0)))

    def _measure(self, grouper: _Grouper, *, final: bool) -> Iterator:
        """Measure the frame sets complete now (the series started on the first)."""
        for members in grouper.take(final=final, first=self._t0 is None):
            self._pending.append((self._frame_photos(members), members))
        if not self._pending:
            return
        self._check_first()
        if self._series is None:
            self._begin()
        while self._pending and not self._stop:
            fs, members = self._pending.popleft()
            if fs.index < self.n:  # measured before a restart
                continue
            for name, photo in members.items():
                if photo is None:
                    yield Notice("gap", name, f"! camera {name}: no photo of frame set "
                                 f"{fs.index}; measured without it (flagged missing)")  # fmt: skip
            arrived = max(p.ready for p in members.values() if p is not None)
            self._refresh_log()
            r = self._series.add(fs, None if self._log is None else self._log.dataset())
            self.n = self._series.n
            stamp = None
            if not np.isnat(self._photo0):
                stamp = self._photo0 + np.timedelta64(round(r.time * 1e9), "ns")
            done = _time.monotonic()
            yield FrameSet(r, fs.photos, stamp, arrived, done, format_line(r, stamp))
            if self._pending and done - self._saved >= CHECKPOINT_INTERVAL:
                self._series.flush()  # a backlog: its progress kept now and then
                self._saved = _time.monotonic()
        if final and not self._stop:
            self._series.finish()

    def _frame_photos(self, members: dict):
        """A group of photos as the frame set to measure: its index, time, decoded photos."""
        from stereotriax._growing import FramePhotos

        first = self.cameras[0].name
        if self._t0 is None:
            self._t0 = members[first].time
            self._first = members
        lead = members.get(first)
        t = lead.time if lead is not None else min(p.time for p in members.values() if p)
        photos = {n: None if p is None else p.path for n, p in members.items()}
        images = {}
        for cam in self.cameras:
            p = members[cam.name]
            if p is not None and p.path in cam.decoded:
                images[cam.name] = cam.decoded.pop(p.path)
        fs = FramePhotos(index=self._index, time=_seconds(t, self._t0), photos=photos,
                         images=images)  # fmt: skip
        self._index += 1
        return fs

    def _begin(self) -> None:
        """The first frame sets: frame 0's clock; resume or start the series."""
        from stereotriax._growing import GrowingSeries

        rc = self.rc
        self._photo0 = self._t0 if self._t0.dtype.kind == "M" else np.datetime64("NaT", "ns")
        spec = rc.specimen
        attrs = {}
        if "dot_diameter" in spec:
            attrs["dot_diameter_mm"] = spec["dot_diameter"]
        if not np.isnat(self._photo0):
            attrs["photo_start"] = str(self._photo0)
        analysis = {k: spec.get(k) for k in ("height", "diameter", "mid_height")}
        analysis["reference_frames"] = rc.reference_frames
        analysis["max_gap"] = None if rc.log is None else rc.log["max_gap"]
        self._series = GrowingSeries(
            self._quiet_test(), checkpoint=self.checkpoint, store=self.store,
            stationary=rc.stationary, analysis=analysis, attrs=attrs,
        )  # fmt: skip
        if rc.log is not None:
            self._log = _LogTail(rc.log, self._photo0)
            self._log.update()
        known = [fs for fs, _ in self._pending]
        self.n = self._series.start(known, restart=self.restart)
        self.restart = False

    def _quiet_test(self):
        import copy

        test = copy.copy(self.rc.test)
        test.tracker = copy.copy(test.tracker)
        test.tracker.progress = False
        return test

    def _check_first(self) -> None:
        """Frame set 0 needs every camera, on one clock (checked once a tolerance is known)."""
        tol = self.grouper._tol()
        if self._first is None or tol is None:
            return
        members, self._first = self._first, None
        times = {n: p.time for n, p in members.items()}
        lead = self.cameras[0].name
        for n, t in times.items():
            off = abs(_seconds(t, times[lead]))
            if tol is not None and off > tol:
                raise ConfigurationError(
                    f"camera {n!r}'s first photo ({members[n].path.name}) is {off:.3g} s off "
                    f"camera {lead!r}'s ({members[lead].path.name}), more than the {tol:g} s "
                    "tolerance: set its clock_offset in the configuration"
                )

    def _refresh_log(self) -> bool:
        return self._log is not None and self._log.update()

    def _stalls(self, now: float, waited: dict) -> Iterator:
        """Notices for the cameras a frame set has waited ``timeout`` s for."""
        if not any(c.queue for c in self.cameras):
            waited.clear()
            return
        for cam in self.cameras:
            if cam.queue:
                waited.pop(cam.name, None)
                continue
            since = min(c.queue[0].ready for c in self.cameras if c.queue)
            if now - since >= self.timeout and not waited.get(cam.name):
                waited[cam.name] = True
                last = cam.last or "none yet"
                yield Notice(
                    "stalled", cam.name,
                    f"! camera {cam.name}: no photo for {now - since:.0f} s while the other "
                    f"cameras' are waiting (its last: {last}); the frame sets wait for it",
                )  # fmt: skip

    def close(self) -> None:
        """Finish: the analysis with the log as it is, the netCDF copy, the figures."""
        series = self._series
        if series is None or self._closed:
            return
        self._closed = True
        if self._refresh_log():
            series.reanalyse(self._log.dataset())
        series.flush(store=True)
        if self.netcdf is not None and series.n:
            series.measurement(lazy=False).to_netcdf(self.netcdf)
        if self.report is not None and series.n:
            self.report.close(series.n)


def _catch_interrupt(watcher: Watcher):
    """In the main thread: Ctrl-C stops ``watcher``; returns the handler it replaced."""
    if threading.current_thread() is not threading.main_thread():
        return None

    def stop(signum, frame):  # the first Ctrl-C ends the watch cleanly; a second aborts
        watcher.stop()
        signal.signal(signal.SIGINT, signal.default_int_handler)

    return signal.signal(signal.SIGINT, stop)


def _late_line(camera: str, name: str) -> str:
    return (
        f"! camera {camera}: {name} arrived after later photos were measured; it is not "
        "measured (stereotriax run --restart measures the folder again)"
    )
