"""A test that is still running: its photos written into folders as its cameras would.

:class:`LiveTest` takes the photos of a test (rendered by the laboratory, e.g. with
:func:`stereotriax.demo.write_test`, or any folders of photos) and writes them again
into camera folders at a given rate, as the cameras and the loading frame of a running
test write them: one frame set every ``interval`` seconds; each photo written in
``pieces`` with ``piece_delay`` seconds between them (a reader that polls meanwhile
finds a JPEG without its end); each camera ``lag`` seconds after the one before (out
of step); the frame sets ``skip`` names never written by that camera (a missed
trigger); and the test log's rows appended, a row at a time in two pieces, up to each
frame set just before its photos. ``stereotriax watch`` is tested end to end and
benchmarked against it (``tests/test_watch.py``, ``benchmarks/watch.py``).

With ``schedule`` the same photos are written several times (e.g. back and forth
through a loading cycle, for a long stream of small frames), named by ``names`` with
the frame set's index, for a ``[photo_times]`` source that reads the index from the
name (their EXIF times repeat).
"""

from __future__ import annotations

import threading
import time as _time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path

__all__ = ["LiveTest"]


@dataclass(frozen=True, kw_only=True)
class LiveTest:
    """Write a test's photos and log as a running test does (see the module docstring).

    Parameters
    ----------
    photos
        Camera name -> its photos in order (the source).
    folders
        Camera name -> the folder the running test writes that camera's photos to.
    interval
        Seconds between frame sets.
    pieces
        Each photo is written in this many pieces, flushed one by one.
    piece_delay
        Seconds between the pieces.
    lag
        Seconds each camera starts after the one before it.
    skip
        Camera name -> indices of the frame sets that camera misses.
    schedule
        The source photo of each frame set (default: each photo once, in order).
    names
        File name of frame set ``i``'s photo, a format with ``camera``, ``index`` and
        ``suffix`` (e.g. ``"{camera}_{index:05d}{suffix}"``); default the source's name.
    log, log_to
        The test's log (a CSV: a header line, one row per line) and the file the running
        test appends it to.
    log_upto
        Rows of ``log`` (after its header) written before frame set ``i``'s photos
        (default: the rows timed up to frame set ``i``'s photo of the first camera,
        by its EXIF time, as a loading frame logs while the photos are taken; ``i + 1``
        where the log's first column or the photos carry no time).
    """

    photos: Mapping[str, Sequence[Path]]
    folders: Mapping[str, Path]
    interval: float = 1.0
    pieces: int = 3
    piece_delay: float = 0.05
    lag: float = 0.05
    skip: Mapping[str, Sequence[int]] = field(default_factory=dict)
    schedule: Sequence[int] | None = None
    names: str | None = None
    log: Path | None = None
    log_to: Path | None = None
    log_upto: Sequence[int] | None = None

    def __post_init__(self):
        if set(self.photos) != set(self.folders):
            raise ValueError(
                f"photos and folders must name the same cameras; got {sorted(self.photos)} "
                f"and {sorted(self.folders)}"
            )
        lengths = {c: len(p) for c, p in self.photos.items()}
        if len(set(lengths.values())) != 1:
            raise ValueError(f"every camera needs as many photos; got {lengths}")
        for name in ("interval", "piece_delay", "lag"):
            if not getattr(self, name) >= 0:
                raise ValueError(f"{name} must be >= 0 seconds; got {getattr(self, name)!r}")
        if int(self.pieces) != self.pieces or self.pieces < 1:
            raise ValueError(f"pieces must be an integer >= 1; got {self.pieces!r}")
        unknown = sorted(set(self.skip) - set(self.photos))
        if unknown:
            raise ValueError(f"skip names camera(s) {unknown} that photos does not have")
        if (self.log is None) != (self.log_to is None):
            raise ValueError("give both log and log_to, or neither")

    @property
    def n_frames(self) -> int:
        """Frame sets written."""
        n = len(next(iter(self.photos.values())))
        return n if self.schedule is None else len(self.schedule)

    def name(self, camera: str, i: int) -> str:
        """The file name of frame set ``i``'s photo of ``camera``."""
        src = Path(self.photos[camera][self._source(i)])
        if self.names is None:
            return src.name
        return self.names.format(camera=camera, index=i, suffix=src.suffix)

    def _source(self, i: int) -> int:
        return i if self.schedule is None else int(self.schedule[i])

    def run(self, *, stop: threading.Event | None = None) -> list[dict]:
        """Write every frame set at its time; return when each was written.

        Parameters
        ----------
        stop
            Set it to end early (after the photo being written).

        Returns
        -------
        list of dict
            Per frame set written: ``index``, ``written`` (``time.time()`` when its last
            photo was complete), ``photos`` (camera -> the file written, None where
            skipped).
        """
        lines, header = self._log_lines()
        for folder in self.folders.values():
            Path(folder).mkdir(parents=True, exist_ok=True)
        done, rows = [], 0
        t0 = _time.monotonic()
        for i in range(self.n_frames):
            if not _wait(t0 + i * self.interval, stop):
                break
            if lines is not None:
                upto = int(self._upto(lines)[i])
                rows = self._append_log(header if rows == 0 else "", lines[rows:upto], rows)
            written = {}
            for k, cam in enumerate(self.photos):
                if not _wait(t0 + i * self.interval + k * self.lag, stop):
                    return done
                if i in set(self.skip.get(cam, ())):
                    written[cam] = None
                    continue
                written[cam] = self._write_photo(cam, i)
            done.append({"index": i, "written": _time.time(), "photos": written})
        return done

    def start(self) -> tuple[threading.Thread, threading.Event, list]:
        """Run in a thread of its own: ``(thread, stop, result)``, ``result`` filled at its end."""
        stop, result = threading.Event(), []
        thread = threading.Thread(target=lambda: result.extend(self.run(stop=stop)), daemon=True)
        thread.start()
        return thread, stop, result

    def _write_photo(self, camera: str, i: int) -> Path:
        data = Path(self.photos[camera][self._source(i)]).read_bytes()
        dest = Path(self.folders[camera]) / self.name(camera, i)
        step = -(-len(data) // self.pieces)
        with open(dest, "wb") as fh:
            for j in range(0, len(data), step):
                if j:
                    _time.sleep(self.piece_delay)
                fh.write(data[j : j + step])
                fh.flush()
        return dest

    def _log_lines(self):
        if self.log is None:
            return None, ""
        text = Path(self.log).read_text(encoding="utf-8")
        header, _, body = text.partition("\n")
        Path(self.log_to).parent.mkdir(parents=True, exist_ok=True)
        Path(self.log_to).write_text("", encoding="utf-8")
        return [ln + "\n" for ln in body.splitlines() if ln.strip()], header + "\n"

    def _upto(self, lines: list) -> list[int]:
        """Rows of the log written before each frame set's photos (``log_upto``)."""
        if self.log_upto is not None:
            return [int(k) for k in self.log_upto]
        import numpy as np

        from stereotriax import io

        fallback = [i + 1 for i in range(self.n_frames)]
        first = next(iter(self.photos))
        try:
            rows = np.array([ln.split(",", 1)[0].strip() for ln in lines], "datetime64[ms]")
            shots = [
                io.exif_time(self.photos[first][self._source(i)]) for i in range(self.n_frames)
            ]
        except (ValueError, TypeError, OSError):
            return fallback
        if any(t is None for t in shots):
            return fallback
        shots = np.array(shots, "datetime64[ms]")
        return np.searchsorted(rows, shots, side="right").tolist()

    def _append_log(self, header: str, lines: list, rows: int) -> int:
        with open(self.log_to, "a", encoding="utf-8") as fh:
            if header:
                fh.write(header)
            for line in lines:  # each row in two pieces: half a line is seen for a moment
                half = len(line) // 2
                fh.write(line[:half])
                fh.flush()
                _time.sleep(min(self.piece_delay, 0.01))
                fh.write(line[half:])
                fh.flush()
        return rows + len(lines)


def _wait(until: float, stop) -> bool:
    """Sleep until ``time.monotonic() >= until``; False if ``stop`` was set meanwhile."""
    while True:
        left = until - _time.monotonic()
        if stop is not None and stop.is_set():
            return False
        if left <= 0:
            return True
        _time.sleep(min(left, 0.02))
