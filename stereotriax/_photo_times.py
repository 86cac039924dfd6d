"""When each photo was taken: from EXIF, the file name, a times file, a trigger, or mtime.

Frames are matched across cameras by time (:func:`stereotriax.io.align_series`), so
every photo needs one. Cameras that write EXIF (compact and reflex cameras) carry it
in the file; machine-vision cameras saving PNG or TIFF do not, and their time is in the
file name, in a file the acquisition software writes, or in the trigger itself (every
camera fires on one pulse: photo ``i`` of every camera at ``start + i * interval``).
:class:`PhotoTimes` says which, and reads one photo at a time
(:meth:`PhotoTimes.time_of`), so a folder that is still filling can be read photo by
photo. The public names are imported from :mod:`stereotriax.io`.

Times come in one of two kinds: date-times (``datetime64[ns]``, the cameras' wall
clock, what EXIF, date-time patterns, date-time CSVs, mtime and a trigger with a
``start`` give) or elapsed seconds of an unstated origin (``timedelta64[ns]``, what a
``seconds`` group, a CSV of numbers or a trigger without ``start`` give). Frames are
matched with either; a test log with date-times needs date-times (docs/measuring.md,
"Photo times").
"""

from __future__ import annotations

import csv
import datetime as _dt
import logging
import math
import os
import re
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from stereotriax._validation import check_choice, parse_datetime
from stereotriax.errors import ImageReadError, SeriesError

__all__ = ["SOURCES", "PhotoTimes", "exif_time", "photo_time"]

log = logging.getLogger("stereotriax.io")

#: Where photo times come from (:class:`PhotoTimes` ``source``).
SOURCES = ("exif", "name", "csv", "index", "mtime")

EXIF_IFD = 0x8769
DATETIME_ORIGINAL = 36867
SUBSEC_ORIGINAL = 37521

_NAT = np.datetime64("NaT", "ns")
_NAT_DELTA = np.timedelta64("NaT", "ns")
_DATE_GROUPS = ("year", "month", "day", "hour", "minute", "second")
_GROUPS = {*_DATE_GROUPS, "fraction", "seconds", "index"}
# strftime directives a file-name pattern may hold, as regular expressions
_STRFTIME = {
    "Y": r"(?P<year>\d{4})",
    "y": r"(?P<year2>\d{2})",
    "m": r"(?P<month>\d{1,2})",
    "d": r"(?P<day>\d{1,2})",
    "H": r"(?P<hour>\d{1,2})",
    "M": r"(?P<minute>\d{1,2})",
    "S": r"(?P<second>\d{1,2})",
    "f": r"(?P<fraction>\d{1,9})",
    "%": "%",
}


# --- EXIF ----------------------------------------------------------------------------


def exif_stamp(ifd) -> np.datetime64:
    """DateTimeOriginal plus SubsecTimeOriginal of an EXIF IFD; NaT when absent or bad."""
    stamp = ifd.get(DATETIME_ORIGINAL)
    if not stamp:
        return _NAT
    date, _, clock = str(stamp).strip().partition(" ")
    try:
        t = np.datetime64(f"{date.replace(':', '-')}T{clock}", "ns")
    except ValueError:
        return _NAT
    sub = str(ifd.get(SUBSEC_ORIGINAL, "")).strip()
    if sub.isdigit():
        t = t + np.timedelta64(round(float(f"0.{sub}") * 1e9), "ns")
    return t


def exif_time(path: str | os.PathLike) -> np.datetime64 | None:
    """EXIF DateTimeOriginal (+ SubsecTimeOriginal) of an image, or None if absent."""
    from PIL import Image, UnidentifiedImageError

    try:
        with Image.open(path) as im:
            ifd = im.getexif().get_ifd(EXIF_IFD)
    except (OSError, UnidentifiedImageError) as exc:
        raise ImageReadError(f"cannot read EXIF of {str(path)!r}: {exc}") from exc
    t = exif_stamp(ifd)
    return None if np.isnat(t) else t


# --- file-name patterns --------------------------------------------------------------


def _compile(pattern: str, source: str) -> re.Pattern:
    """A file-name pattern (strftime or a regex with named groups) as a regex."""
    if "(?P<" in pattern:
        try:
            rx = re.compile(pattern)
        except re.error as exc:
            raise ValueError(f"pattern {pattern!r} is not a regular expression: {exc}") from None
    elif "%" in pattern:
        rx = re.compile(_strftime_regex(pattern))
    else:
        raise ValueError(
            f"pattern {pattern!r} must be a strftime pattern (e.g. '%Y%m%d_%H%M%S_%f') or a "
            "regular expression with named groups (e.g. '_(?P<index>\\d+)\\.png$')"
        )
    groups = set(rx.groupindex) - {"year2"} | ({"year"} if "year2" in rx.groupindex else set())
    unknown = sorted(groups - _GROUPS)
    if unknown:
        raise ValueError(
            f"pattern {pattern!r} has unknown group(s) {unknown}; groups are {sorted(_GROUPS)}"
        )
    if source == "index":
        if groups != {"index"}:
            raise ValueError(
                f"pattern {pattern!r}: with source 'index' the pattern holds one group, "
                f"(?P<index>\\d+), the frame number; it has {sorted(groups)}"
            )
    elif groups == {"seconds"}:
        pass
    elif not set(_DATE_GROUPS) <= groups or groups - {*_DATE_GROUPS, "fraction"}:
        raise ValueError(
            f"pattern {pattern!r} must give a whole date-time (year, month, day, hour, "
            "minute, second, optional fraction: %Y %m %d %H %M %S %f) or elapsed "
            f"seconds alone ((?P<seconds>...)); it gives {sorted(groups)}"
            + ("; a frame number needs source = 'index'" if "index" in groups else "")
        )
    return rx


def _strftime_regex(pattern: str) -> str:
    out, i = [], 0
    while i < len(pattern):
        ch = pattern[i]
        if ch != "%":
            out.append(re.escape(ch))
            i += 1
            continue
        code = pattern[i + 1 : i + 2]
        if code not in _STRFTIME:
            raise ValueError(
                f"pattern {pattern!r}: %{code} is not supported; use "
                + " ".join(f"%{c}" for c in _STRFTIME)
            )
        out.append(_STRFTIME[code])
        i += 2
    try:
        re.compile("".join(out))
    except re.error:  # a directive given twice
        raise ValueError(f"pattern {pattern!r} gives one field twice") from None
    return "".join(out)


def _from_match(m: re.Match) -> np.datetime64 | np.timedelta64:
    g = m.groupdict()
    if g.get("seconds") is not None:
        try:
            s = float(g["seconds"])
        except ValueError:
            return _NAT_DELTA
        return np.timedelta64(round(s * 1e9), "ns") if math.isfinite(s) else _NAT_DELTA
    year = int(g["year"]) if g.get("year") else 2000 + int(g["year2"])
    try:
        t = np.datetime64(
            _dt.datetime(
                year, int(g["month"]), int(g["day"]), int(g["hour"]), int(g["minute"]),
                int(g["second"]),
            ),
            "ns",
        )  # fmt: skip
    except ValueError:  # month 13, second 61
        return _NAT
    frac = g.get("fraction")
    if frac:
        t = t + np.timedelta64(int(frac.ljust(9, "0")[:9]), "ns")
    return t


# --- times files ---------------------------------------------------------------------


def _read_csv(path: Path) -> tuple[dict, bool]:
    """A times file: ``{(camera or None, file name): time}``, and whether by camera."""
    try:
        with open(path, newline="", encoding="utf-8-sig") as fh:
            rows = list(csv.DictReader(fh))
            header = rows[0].keys() if rows else []
    except OSError as exc:
        raise ValueError(f"cannot read the times file {str(path)!r}: {exc}") from None
    header = [h.strip() for h in header if h is not None]
    if not {"file", "time"} <= set(header):
        raise ValueError(
            f"the times file {str(path)!r} needs the columns file and time (and optionally "
            f"camera); it has {header or 'no rows'}"
        )
    by_camera = "camera" in header
    values = [(r.get("time") or "").strip() for r in rows]
    numeric = [_is_number(v) for v in values]
    if any(numeric) and not all(numeric):
        i = numeric.index(not numeric[0])
        raise ValueError(
            f"the times file {str(path)!r} mixes seconds and date-times in its time column "
            f"(row {i + 2}: {values[i]!r}); use one kind"
        )
    table = {}
    for i, (row, value) in enumerate(zip(rows, values, strict=True)):
        name = Path((row.get("file") or "").strip()).name
        cam = (row.get("camera") or "").strip() if by_camera else None
        try:
            t = (
                np.timedelta64(round(float(value) * 1e9), "ns")
                if numeric[0]
                else parse_datetime(value)
            )
        except ValueError:
            raise ValueError(
                f"the times file {str(path)!r}, row {i + 2}: time {value!r} is neither seconds "
                "nor a date-time (2026-03-01T10:15:00.250)"
            ) from None
        if not name or (cam, name) in table:
            what = "has no file name" if not name else f"lists {name!r} twice"
            hint = "" if by_camera else " (add a camera column if cameras share file names)"
            raise ValueError(f"the times file {str(path)!r}, row {i + 2}, {what}{hint}")
        table[(cam, name)] = t
    return table, by_camera


def _is_number(text: str) -> bool:
    try:
        return math.isfinite(float(text))
    except ValueError:
        return False


# --- the times of photos -------------------------------------------------------------


@dataclass(frozen=True, kw_only=True)
class PhotoTimes:
    r"""Where the time of each photo comes from, and how to read it.

    Parameters
    ----------
    source : {"exif", "name", "csv", "index", "mtime"}
        ``"exif"`` (default): EXIF DateTimeOriginal plus SubsecTimeOriginal, as
        cameras write them. ``"name"``: from the file name by ``pattern``. ``"csv"``:
        from the times file ``csv``. ``"index"``: hardware-triggered cameras, photo
        ``i`` of every camera taken at ``start + i * interval``, ``i`` its position in
        its camera's naturally sorted folder or, with ``pattern``, the frame number in
        its name. ``"mtime"``: the file's modification time (local clock); a copy, a
        sync or an edit changes it, so it is used only when asked for, with a warning.
    pattern : str, optional
        ``"name"``: a strftime pattern (``%Y %y %m %d %H %M %S %f``, e.g.
        ``"%Y%m%d_%H%M%S_%f"``) or a regular expression with named groups (``year``,
        ``month``, ``day``, ``hour``, ``minute``, ``second``, optional ``fraction``
        (the digits after the decimal point), or ``seconds`` alone for elapsed
        seconds). ``"index"``: a regular expression with one group ``index``, the
        frame number (e.g. ``"_(?P<index>\d+)\.png$"``). Searched anywhere in the
        file name, so one pattern serves cameras whose names differ by a prefix.
    csv : path, optional
        ``"csv"``: a CSV file with the columns ``file`` (the photo's file name) and
        ``time`` (ISO 8601 date-times, or seconds), and optionally ``camera`` (for
        cameras that share file names).
    interval : float, optional
        ``"index"``: seconds between trigger pulses.
    start : datetime64 or str, optional
        ``"index"``: date-time of the frame numbered ``first_index`` (the first photo
        by position). Without it the times are seconds, not date-times.
    first_index : int
        ``"index"`` with ``pattern``: the frame number of the photo taken at ``start``
        (default 0).

    Notes
    -----
    :meth:`time_of` reads one photo; :meth:`read` a camera's series (and refuses one
    whose photos do not all have a time from a name, a CSV or a frame number). The
    times file is read once, when the PhotoTimes is made: make a new one to see rows
    added since. The
    run configuration's ``[photo_times]`` table holds the same options
    (docs/measuring.md, "Photo times").

    Examples
    --------
    >>> times = PhotoTimes(source="name", pattern="%Y%m%d_%H%M%S_%f")
    >>> times.time_of("left_20260301_101500_250.png")
    np.datetime64('2026-03-01T10:15:00.250000000')
    >>> trigger = PhotoTimes(source="index", interval=2.0)
    >>> trigger.time_of("any.png", index=3)
    np.timedelta64(6000000000,'ns')
    """

    source: str = "exif"
    pattern: str | None = None
    csv: str | os.PathLike | None = None
    interval: float | None = None
    start: object = None
    first_index: int = 0
    _regex: re.Pattern | None = field(init=False, repr=False, compare=False, default=None)
    _table: dict | None = field(init=False, repr=False, compare=False, default=None)
    _by_camera: bool = field(init=False, repr=False, compare=False, default=False)

    def __post_init__(self):
        check_choice("source", self.source, SOURCES)
        given = {
            k: getattr(self, k)
            for k in ("pattern", "csv", "interval", "start")
            if getattr(self, k) is not None
        }
        if self.first_index != 0:
            given["first_index"] = self.first_index
        uses = {
            "exif": set(),
            "mtime": set(),
            "name": {"pattern"},
            "csv": {"csv"},
            "index": {"pattern", "interval", "start", "first_index"},
        }[self.source]
        extra = sorted(set(given) - uses)
        if extra:
            raise ValueError(
                f"{', '.join(extra)} do(es) not apply to source {self.source!r}; "
                f"it takes {sorted(uses) or 'no other option'}"
            )
        need = {"name": "pattern", "csv": "csv", "index": "interval"}.get(self.source)
        if need is not None and need not in given:
            raise ValueError(f"source {self.source!r} needs {need} ({self._needs(need)})")
        if self.pattern is not None:
            if not isinstance(self.pattern, str):
                raise TypeError(f"pattern must be a string; got {self.pattern!r}")
            object.__setattr__(self, "_regex", _compile(self.pattern, self.source))
        if self.interval is not None:
            iv = self.interval
            if isinstance(iv, bool) or not isinstance(iv, int | float) or not iv > 0:
                raise ValueError(f"interval must be a positive number of seconds; got {iv!r}")
            if not math.isfinite(iv):
                raise ValueError(f"interval must be finite seconds; got {iv!r}")
        if self.start is not None:
            start = self.start
            if not isinstance(start, np.datetime64):
                start = parse_datetime(start)
            if np.isnat(start):
                raise ValueError("start must be a date-time; got NaT")
            object.__setattr__(self, "start", np.datetime64(start, "ns"))
        fi = self.first_index
        if isinstance(fi, bool) or not isinstance(fi, int | np.integer):
            raise TypeError(f"first_index must be an integer; got {self.first_index!r}")
        if self.first_index < 0:
            raise ValueError(f"first_index must be >= 0; got {self.first_index!r}")
        if self.csv is not None:
            table, by_camera = _read_csv(Path(self.csv))
            object.__setattr__(self, "_table", table)
            object.__setattr__(self, "_by_camera", by_camera)

    @staticmethod
    def _needs(key: str) -> str:
        return {
            "pattern": "how the time is written in the file names, e.g. '%Y%m%d_%H%M%S_%f'",
            "csv": "the file of file,time rows",
            "interval": "the seconds between trigger pulses",
        }[key]

    @property
    def absolute(self) -> bool:
        """Whether the times are date-times (datetime64), not elapsed seconds."""
        if self.source in ("exif", "mtime"):
            return True
        if self.source == "index":
            return self.start is not None
        if self.source == "name":
            return "seconds" not in self._regex.groupindex
        return not self._table or isinstance(next(iter(self._table.values())), np.datetime64)

    def describe(self) -> str:
        """The source in words, for messages (``"the file names (pattern '...')"``)."""
        return {
            "exif": "EXIF",
            "name": f"the file names (pattern {self.pattern!r})",
            "csv": f"the times file {str(self.csv)!r}",
            "index": "the trigger (frame index x interval)",
            "mtime": "the files' modification times",
        }[self.source]

    def time_of(self, path, *, index: int | None = None, camera: str | None = None):
        """The time of one photo: datetime64[ns], timedelta64[ns], or NaT without one.

        Parameters
        ----------
        path
            The photo file (only its name is read for ``"name"``, ``"csv"`` and
            ``"index"``).
        index
            ``"index"`` without a pattern: the photo's position in its camera's series.
        camera
            The camera's name: a times file with a ``camera`` column needs it.

        Returns
        -------
        numpy.datetime64 or numpy.timedelta64
            NaT when the photo has no time this way: no EXIF time (or unreadable EXIF),
            a name the pattern does not match, a file the CSV does not list.
        """
        path = Path(path)
        nat = _NAT if self.absolute else _NAT_DELTA
        if self.source == "exif":
            try:
                t = exif_time(path)
            except ImageReadError as exc:
                log.warning("camera %s: no EXIF time (%s)", camera or "?", exc)
                return _NAT
            return _NAT if t is None else t
        if self.source == "mtime":
            try:
                ns = path.stat().st_mtime_ns
            except OSError:
                return _NAT
            local = _dt.datetime.fromtimestamp(ns // 10**9)  # the local wall clock, as EXIF
            return np.datetime64(local, "ns") + np.timedelta64(ns % 10**9, "ns")
        if self.source == "csv":
            key = (camera if self._by_camera else None, path.name)
            return self._table.get(key, nat)
        if self.source == "name":
            m = self._regex.search(path.name)
            return nat if m is None else _from_match(m)
        if self._regex is not None:  # the frame number in the name
            m = self._regex.search(path.name)
            if m is None:
                return nat
            index = int(m.group("index")) - self.first_index
        elif index is None:
            raise TypeError("source 'index' without a pattern needs the photo's index")
        offset = np.timedelta64(round(index * self.interval * 1e9), "ns")
        return offset if self.start is None else self.start + offset

    def read(self, paths, *, camera: str = "camera") -> np.ndarray:
        """The times of a camera's photos (None: no photo, NaT), in order.

        Raises
        ------
        SeriesError
            With ``"name"``, ``"csv"`` or ``"index"``: photos without a time (a name the
            pattern does not match, a file the CSV does not list), naming them.
        """
        paths = list(paths)
        if self.source == "mtime":
            log.warning(
                "camera %s: frame times from the files' modification times (source "
                "'mtime'): a copy, a sync or an edit of a photo changes them, and the "
                "frames of the cameras are matched by them; check them against the test",
                camera,
            )
        kind = "M8[ns]" if self.absolute else "m8[ns]"
        times = np.array(
            [
                np.datetime64("NaT") if p is None
                else self.time_of(p, index=i, camera=camera)
                for i, p in enumerate(paths)
            ],
            dtype=kind,
        )  # fmt: skip
        if self.source in ("name", "csv", "index"):
            bad = [p.name for p, t in zip(paths, times, strict=True) if p and np.isnat(t)]
            if bad:
                why = {
                    "name": "their names do not match the pattern",
                    "csv": "the times file does not list them",
                    "index": "their names do not match the pattern",
                }[self.source]
                cam = f" for camera {camera!r}" if self._by_camera else ""
                raise SeriesError(
                    f"camera {camera!r}: {len(bad)} of {len(paths)} photo(s) have no time "
                    f"from {self.describe()}{cam} ({why}): {bad[:5]}"
                    + ("..." if len(bad) > 5 else "")
                )
        ok = np.flatnonzero(~np.isnat(times))
        if self.source == "index" and self._regex is not None and ok.size:
            self._warn_first(paths[ok[np.argmin(times[ok])]], camera)
        return times

    def _warn_first(self, path, camera) -> None:
        """A first photo numbered other than first_index: say its time is shifted."""
        n = int(self._regex.search(Path(path).name).group("index"))
        if n != self.first_index and self.start is not None:
            log.warning(
                "camera %s: the first photo %s is frame %d, not first_index = %d: it is "
                "timed %g s after start; set first_index = %d if it was taken at start",
                camera, Path(path).name, n, self.first_index,
                (n - self.first_index) * self.interval, n,
            )  # fmt: skip


def photo_time(path, times: PhotoTimes | None = None, *, index=None, camera=None):
    """The time of one photo (:meth:`PhotoTimes.time_of`; default EXIF).

    Returns datetime64[ns] (a date-time), timedelta64[ns] (elapsed seconds) or NaT.
    """
    return (times or PhotoTimes()).time_of(path, index=index, camera=camera)
