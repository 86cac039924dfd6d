"""Reading and writing: image series, photo times, calibrations, results, configuration.

Everything written here is written atomically (to a temporary file in the same
folder, flushed, then renamed over the target), so an interrupted run never leaves a
half-written result behind: the old file or the new one, never a mixture.
"""

from __future__ import annotations

import contextlib
import json
import logging
import os
import re
import tempfile
from collections.abc import Iterator, Mapping, Sequence
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np
import xarray as xr

from stereotriax._photo_times import (
    DATETIME_ORIGINAL,
    EXIF_IFD,
    SUBSEC_ORIGINAL,
    PhotoTimes,
    exif_stamp,
    exif_time,
    photo_time,
)
from stereotriax.errors import (
    ConfigurationError,
    CorruptImageError,
    ImageReadError,
    ResultsReadError,
    SeriesError,
)

__all__ = [
    "IMAGE_SUFFIXES",
    "NO_TIME_HELP",
    "FrameFlag",
    "ImageSeries",
    "PhotoTimes",
    "align_series",
    "atomic_path",
    "check_series",
    "exif_camera",
    "exif_time",
    "list_images",
    "load_calibration_info",
    "load_cameras",
    "natural_key",
    "open_results",
    "photo_time",
    "read_config",
    "read_image",
    "save_cameras",
    "write_jpeg",
    "write_results",
]

IMAGE_SUFFIXES = (".jpg", ".jpeg", ".png", ".tif", ".tiff", ".bmp")

_MAKE = 0x010F
_MODEL = 0x0110
_BODY_SERIAL = 0xA431

log = logging.getLogger(__name__)

for _f in (PhotoTimes, exif_time, photo_time):
    _f.__module__ = __name__  # documented and pickled where users import them
del _f


# --- paths and atomic writes ---------------------------------------------------------


def natural_key(path: str | os.PathLike) -> tuple:
    """Sort key that orders ``img2`` before ``img10`` (natural sort on the name)."""
    parts = re.split(r"(\d+)", Path(path).name)
    return tuple(int(p) if p.isdigit() else p.lower() for p in parts)


def list_images(folder: str | os.PathLike, *, suffixes: Sequence[str] = IMAGE_SUFFIXES) -> list:
    """Image files in ``folder``, naturally sorted.

    Raises
    ------
    FileNotFoundError
        If ``folder`` does not exist or holds no image with one of ``suffixes``.
    """
    folder = Path(folder)
    if not folder.is_dir():
        raise FileNotFoundError(f"image folder {str(folder)!r} does not exist")
    suffixes = tuple(s.lower() for s in suffixes)
    files = [p for p in folder.iterdir() if p.is_file() and p.suffix.lower() in suffixes]
    if not files:
        raise FileNotFoundError(
            f"no images ({', '.join(suffixes)}) in {str(folder)!r}; check the path or suffixes"
        )
    return sorted(files, key=natural_key)


@contextlib.contextmanager
def atomic_path(path: str | os.PathLike) -> Iterator[Path]:
    """Yield a temporary path beside ``path``; rename it over ``path`` on success.

    On an exception the temporary file is removed and ``path`` is left as it was.
    Works for files and for directories (Zarr stores).
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".part", dir=path.parent)
    os.close(fd)
    os.unlink(tmp)  # writers create it themselves (a file or a directory)
    tmp = Path(tmp)
    try:
        yield tmp
        if tmp.is_file():
            with open(tmp, "rb+") as fh:
                os.fsync(fh.fileno())
        if path.is_dir() and tmp.is_dir():
            # directories cannot be renamed over a non-empty one: swap via a trash name
            trash = path.with_name(f".{path.name}.old")
            _remove(trash)
            os.replace(path, trash)
            os.replace(tmp, path)
            _remove(trash)
        else:
            os.replace(tmp, path)
    except BaseException:
        _remove(tmp)
        raise


def _remove(path: Path) -> None:
    import shutil

    if path.is_dir():
        shutil.rmtree(path, ignore_errors=True)
    elif path.exists():
        path.unlink()


# --- images ----------------------------------------------------------------------------


def read_image(path: str | os.PathLike, *, grey: bool = True) -> np.ndarray:
    """Decode one image as uint8, greyscale ``(h, w)`` or colour RGB ``(h, w, 3)``.

    Raises
    ------
    ImageReadError
        If the file is missing or cannot be read (an I/O fault).
    CorruptImageError
        (an :class:`~stereotriax.errors.ImageReadError`) if the file was read but is
        empty, truncated (a JPEG without its end marker) or cannot be decoded.
    """
    import cv2

    path = Path(path)
    try:
        data = path.read_bytes()
    except OSError as exc:
        raise ImageReadError(f"cannot read image {str(path)!r}: {exc}") from exc
    if not data:
        raise CorruptImageError(f"image {str(path)!r} is empty (0 bytes)")
    if path.suffix.lower() in (".jpg", ".jpeg") and not data.rstrip(b"\0").endswith(b"\xff\xd9"):
        raise CorruptImageError(
            f"JPEG {str(path)!r} is truncated (no end-of-image marker); re-copy the file"
        )
    flag = cv2.IMREAD_GRAYSCALE if grey else cv2.IMREAD_COLOR
    img = cv2.imdecode(np.frombuffer(data, np.uint8), flag)
    if img is None:
        raise CorruptImageError(f"cannot decode image {str(path)!r}: not an image or corrupt")
    if img.dtype != np.uint8:
        img = cv2.convertScaleAbs(img, alpha=255.0 / np.iinfo(img.dtype).max)
    if not grey:
        img = img[..., ::-1].copy()  # OpenCV's BGR -> RGB
    return img


def write_jpeg(
    path: str | os.PathLike,
    image: np.ndarray,
    *,
    quality: int = 95,
    time: np.datetime64 | None = None,
    camera: str | None = None,
) -> Path:
    """Write ``image`` (uint8 grey or RGB) as a JPEG, with EXIF time if given.

    ``time`` becomes EXIF DateTimeOriginal (to the second) plus SubsecTimeOriginal
    (milliseconds), the tags cameras write and :func:`exif_time` reads. ``camera``
    becomes the EXIF body serial number (with Make ``"stereotriax"``), which
    :func:`exif_camera` reads back.
    """
    from PIL import Image

    image = np.asarray(image)
    if image.dtype != np.uint8 or image.ndim not in (2, 3) or image.shape[2:] not in ((), (3,)):
        raise ValueError(
            f"image must be uint8 of shape (h, w) or (h, w, 3); got {image.dtype} {image.shape}"
        )
    if not 1 <= int(quality) <= 100:
        raise ValueError(f"quality must be in 1..100; got {quality}")
    pil = Image.fromarray(image)
    exif = Image.Exif()
    if time is not None:
        t = np.datetime64(time, "ms")
        whole = t.astype("datetime64[s]")
        ms = int((t - whole).astype(int))
        stamp = str(whole).replace("-", ":").replace("T", " ")
        exif_ifd = exif.get_ifd(EXIF_IFD)
        exif_ifd[DATETIME_ORIGINAL] = stamp
        exif_ifd[SUBSEC_ORIGINAL] = f"{ms:03d}"
    if camera is not None:
        exif[_MAKE] = "stereotriax"
        exif.get_ifd(EXIF_IFD)[_BODY_SERIAL] = str(camera)
    path = Path(path)
    with atomic_path(path) as tmp:
        pil.save(tmp, format="JPEG", quality=int(quality), exif=exif.tobytes())
    return path


def exif_camera(path: str | os.PathLike) -> str | None:
    """The camera that took a photo, from EXIF: ``"Make|Model|BodySerialNumber"``.

    None when the photo carries none of these tags. Two photos with different values
    come from different cameras (or different camera models).
    """
    from PIL import Image, UnidentifiedImageError

    try:
        with Image.open(path) as im:
            exif = im.getexif()
    except (OSError, UnidentifiedImageError) as exc:
        raise ImageReadError(f"cannot read EXIF of {str(path)!r}: {exc}") from exc
    parts = [exif.get(_MAKE), exif.get(_MODEL), exif.get_ifd(EXIF_IFD).get(_BODY_SERIAL)]
    parts = ["" if p is None else str(p).strip().rstrip("\0") for p in parts]
    return "|".join(parts) if any(parts) else None


@dataclass(frozen=True, kw_only=True)
class FrameFlag:
    """A frame that is not tracked, and why: what a checked series gives for a bad photo.

    The tracker gives every target of such a frame NaN and status ``lost``, sets the
    frame's ``frame_status`` to ``status``, and goes on with the next frame.

    Attributes
    ----------
    status : str
        A meaning of ``STATUS["frame"]``: ``"unreadable"``, ``"wrong_size"``,
        ``"wrong_camera"`` or ``"missing"``.
    reason : str
        What was found, naming the file.
    """

    status: str
    reason: str

    def __post_init__(self):
        from stereotriax.vocabulary import STATUS

        if self.status not in STATUS["frame"].meanings or self.status == "ok":
            raise ValueError(
                f"status must be a frame flag of {list(STATUS['frame'].meanings[1:])}; "
                f"got {self.status!r}"
            )


@dataclass(frozen=True, kw_only=True, repr=False)
class ImageSeries(Sequence):
    """An ordered series of image files from one camera, decoded lazily.

    Indexing decodes one frame (greyscale uint8); slicing gives a sub-series without
    decoding anything, so a long series streams through the tracker one frame at a
    time and is never held in memory.

    Parameters
    ----------
    paths
        Image files in time order; None where the camera has no photo of a frame
        (see :func:`align_series`).
    camera
        Name of the camera that took them.
    clock_offset
        Seconds to add to this camera's clock to bring it onto the common clock.
    photo_times
        Optional time of each photo on the camera's own clock (datetime64, or
        timedelta64 for elapsed seconds; NaT or None where there is none), as
        :meth:`PhotoTimes.read` gives them: see :meth:`from_folder` and
        :meth:`with_times`. None (default): each photo's EXIF time, read when asked.
    flags
        Optional per-frame flag (a ``STATUS["frame"]`` meaning, or None for a good
        frame), as :func:`check_series` finds them. A flagged frame, a None path, and,
        once ``flags`` is given, a photo that turns out corrupt when it is decoded, are
        returned as :class:`FrameFlag` instead of an image.

    Examples
    --------
    >>> series = ImageSeries.from_folder("photos/front_left")  # doctest: +SKIP
    >>> frame = series[0]  # decoded now, greyscale uint8  # doctest: +SKIP
    >>> trigger = PhotoTimes(source="index", interval=60.0, start="2026-03-01T10:00:00")
    >>> png = ImageSeries.from_folder("photos/left", times=trigger)  # doctest: +SKIP
    """

    paths: tuple[Path | None, ...]
    camera: str = "camera"
    clock_offset: float = 0.0
    flags: tuple[str | None, ...] | None = None
    photo_times: tuple | None = None

    def __post_init__(self):
        paths = tuple(None if p is None else Path(p) for p in self.paths)
        object.__setattr__(self, "paths", paths)
        if not paths:
            raise ValueError("paths is empty: an image series needs at least one image")
        if not np.isfinite(self.clock_offset):
            raise ValueError(f"clock_offset must be finite seconds; got {self.clock_offset}")
        if self.flags is not None:
            flags = tuple(None if f in (None, "ok") else str(f) for f in self.flags)
            if len(flags) != len(paths):
                raise ValueError(
                    f"flags must have one entry per path ({len(paths)}); got {len(flags)}"
                )
            object.__setattr__(self, "flags", flags)
        if self.photo_times is not None:
            stamps = _as_stamps(self.photo_times)
            if stamps.shape != (len(paths),):
                raise ValueError(
                    f"photo_times must have one entry per path ({len(paths)}); got {stamps.shape}"
                )
            object.__setattr__(self, "photo_times", tuple(stamps))

    def __repr__(self) -> str:
        return f"ImageSeries({len(self)} frames, camera={self.camera!r})"

    @classmethod
    def from_folder(
        cls,
        folder,
        *,
        camera: str | None = None,
        clock_offset: float = 0.0,
        times: PhotoTimes | None = None,
    ):
        """All images of ``folder`` in natural order, timed by ``times`` (default EXIF).

        Raises
        ------
        SeriesError
            ``times`` from names, a times file or frame numbers, and a photo without
            one (:meth:`PhotoTimes.read`).
        """
        folder = Path(folder)
        name = camera or folder.name
        series = cls(paths=list_images(folder), camera=name, clock_offset=clock_offset)
        return series if times is None else series.with_times(times)

    def with_times(self, times: PhotoTimes) -> ImageSeries:
        """The same photos, each timed by ``times`` (:meth:`PhotoTimes.read`).

        With ``source="index"`` and no pattern, a photo's index is its position in
        this series.
        """
        if not isinstance(times, PhotoTimes):
            raise TypeError(f"times must be a PhotoTimes; got {type(times).__name__}")
        stamps = times.read(self.paths, camera=self.camera)
        return replace(self, photo_times=tuple(stamps))

    def __len__(self) -> int:
        return len(self.paths)

    def __getitem__(self, index):
        if isinstance(index, slice):
            flags = None if self.flags is None else self.flags[index]
            stamps = None if self.photo_times is None else self.photo_times[index]
            return ImageSeries(
                paths=self.paths[index],
                camera=self.camera,
                clock_offset=self.clock_offset,
                flags=flags,
                photo_times=stamps,
            )
        index = range(len(self))[index]  # IndexError, negative indices
        path = self.paths[index]
        if path is None:
            return FrameFlag(status="missing", reason=f"camera {self.camera!r} has no photo")
        if self.flags is not None and self.flags[index] is not None:
            return FrameFlag(status=self.flags[index], reason=f"{str(path)!r} was flagged")
        if self.flags is None:
            return read_image(path, grey=True)
        try:
            return read_image(path, grey=True)
        except CorruptImageError as exc:
            log.warning("camera %s: %s; frame flagged unreadable", self.camera, exc)
            return FrameFlag(status="unreadable", reason=str(exc))

    def __iter__(self) -> Iterator[np.ndarray]:
        for i in range(len(self)):
            yield self[i]

    @property
    def times(self) -> np.ndarray:
        """Frame times on the common clock, ``photo_times`` (or EXIF) plus the offset.

        datetime64[ns] (or timedelta64[ns] for elapsed seconds), NaT for a photo
        without a time. Raises :class:`~stereotriax.errors.SeriesError` (a
        ``ValueError``) if the times are not strictly increasing (duplicated or out of
        order files), naming the first offending pair.
        """
        if self.photo_times is None:
            raw = np.array([_time_or_nat(p, self.camera) for p in self.paths], "M8[ns]")
        else:
            raw = _as_stamps(self.photo_times)
        times = raw + np.timedelta64(round(self.clock_offset * 1e9), "ns")
        _check_increasing(times, self.paths, self.camera, self._what())
        return times

    def _what(self) -> str:
        """What the times are, for messages."""
        return "EXIF times" if self.photo_times is None else "times"

    def to_dask(self):
        """Return the series as a lazy dask array ``(time, v, u)`` (needs dask)."""
        import dask
        import dask.array as da

        first = self[0]
        lazy = [
            da.from_delayed(dask.delayed(read_image)(p), shape=first.shape, dtype=np.uint8)
            for p in self.paths
        ]
        return da.stack(lazy)


def _as_stamps(values) -> np.ndarray:
    """Photo times as one array, datetime64[ns] or timedelta64[ns] (None: NaT)."""
    vals = list(values)
    kinds = {
        "M" if isinstance(v, np.datetime64) else "m"
        for v in vals
        if v is not None and not (isinstance(v, np.generic) and np.isnat(v))
    }
    if len(kinds) > 1:
        raise ValueError("photo_times mixes date-times and elapsed seconds; use one kind")
    kind = "m8[ns]" if kinds == {"m"} else "M8[ns]"
    nat = np.timedelta64("NaT") if kind == "m8[ns]" else np.datetime64("NaT")
    return np.array([nat if v is None or np.isnat(v) else v for v in vals], kind)


def _time_or_nat(path, camera) -> np.datetime64:
    """EXIF time of a photo; NaT without one, or for a photo that is not readable."""
    if path is None:
        return np.datetime64("NaT")
    try:
        t = exif_time(path)
    except ImageReadError as exc:
        log.warning("camera %s: no EXIF time (%s)", camera, exc)
        return np.datetime64("NaT")
    return np.datetime64("NaT") if t is None else t


def _check_increasing(times, paths, camera, what: str = "EXIF times") -> None:
    ok = ~np.isnat(times)
    if ok.sum() > 1:
        t = times[ok]
        bad = np.flatnonzero(np.diff(t) <= np.timedelta64(0, "ns"))
        if bad.size:
            names = [p.name for p in np.asarray(paths, dtype=object)[ok]]
            i = bad[0]
            why = "duplicated" if t[i] == t[i + 1] else "out of order"
            label = what
            raise SeriesError(
                f"{label} of camera {camera!r} are not increasing ({why}): "
                f"{names[i]} ({t[i]}) then {names[i + 1]} ({t[i + 1]}); "
                "remove duplicates or sort the files"
            )


def _header(path: Path):
    """``(size (w, h), camera id, EXIF time)`` from the header, or why it is bad.

    A string is the reason to flag the photo unreadable; None means the file cannot
    be read at all (an I/O fault).
    """
    from PIL import Image, UnidentifiedImageError

    try:
        st = path.stat()
    except OSError:
        return None  # not readable now: the run stops at it unless it comes back
    if st.st_size == 0:
        return f"{str(path)!r} is empty (0 bytes)"
    try:
        if path.suffix.lower() in (".jpg", ".jpeg"):
            with open(path, "rb") as fh:  # the end marker, as read_image checks it
                fh.seek(max(0, st.st_size - 4096))
                if not fh.read().rstrip(b"\0").endswith(b"\xff\xd9"):
                    return f"JPEG {str(path)!r} is truncated (no end-of-image marker)"
        with Image.open(path) as im:
            size = im.size
            exif = im.getexif()
    except (UnidentifiedImageError, SyntaxError, ValueError) as exc:
        return f"{str(path)!r} is not an image or is corrupt ({exc})"
    except OSError:
        return None  # an I/O fault, not the photo's content
    ifd = exif.get_ifd(EXIF_IFD)
    parts = [exif.get(_MAKE), exif.get(_MODEL), ifd.get(_BODY_SERIAL)]
    parts = ["" if p is None else str(p).strip().rstrip("\0") for p in parts]
    ident = "|".join(parts) if any(parts) else None
    return size, ident, exif_stamp(ifd)


def _place_untimed(k: np.ndarray, untimed: np.ndarray, n_frames: int, camera: str, what: str):
    """Frames of photos without a time (an unreadable photo), by their neighbours.

    A run of untimed photos goes to the frames between their timed neighbours when
    there are exactly as many free frames there as photos; otherwise it is ambiguous.
    """
    k = k.copy()
    prev = -1
    for i in range(k.size):
        if not untimed[i]:
            prev = k[i]
            continue
        nxt = next((k[j] for j in range(i + 1, k.size) if not untimed[j]), n_frames)
        n_untimed = next((j for j in range(i, k.size) if not untimed[j]), k.size) - i
        if nxt - prev - 1 != n_untimed:
            raise SeriesError(
                f"camera {camera!r}: photo {i} carries no {what} and its frame is not "
                f"certain ({nxt - prev - 1} frame(s) free between its neighbours for "
                f"{n_untimed} untimed photo(s)); remove it or fix its time"
            )
        prev = k[i] = prev + 1
    return k


def check_series(series, *, camera: str | None = None) -> ImageSeries:
    """Check a camera's photo series before any tracking, from the file headers only.

    Reads each file's size, header, EXIF camera and EXIF time, never the pixels, so
    it costs a small fraction of the tracking. Every photo gets a flag
    (``STATUS["frame"]``) that the tracker then honours: the photo's targets are
    lost and the series goes on.

    ========================================  ====================================
    Photo                                     Flag
    ========================================  ====================================
    empty, truncated JPEG, not an image       ``unreadable``
    another size than frame 0                 ``wrong_size``
    another EXIF camera than frame 0          ``wrong_camera``
    None in ``series`` (no photo)             ``missing``
    (corrupt pixels found when decoded)       ``unreadable``, at tracking time
    ========================================  ====================================

    Parameters
    ----------
    series
        An :class:`ImageSeries` or a sequence of image paths (None for a missing photo).
    camera
        Name for messages (default the series' camera).

    Returns
    -------
    ImageSeries
        The same photos with their ``flags``.

    Raises
    ------
    SeriesError
        If frame 0 is flagged (it is the reference every other frame is measured
        from), or if the EXIF times are duplicated or out of order (the order of the
        photos is then unknown: sort them or remove the duplicates).
    ImageReadError
        If frame 0 cannot be read at all (it does not exist, no permission). Any
        other such file is left unflagged: reading it stops the run there, with the
        finished chunks kept (an I/O fault may pass; a corrupt photo does not).
    """
    if not isinstance(series, ImageSeries):
        series = ImageSeries(paths=list(series), camera=camera or "camera")
    name = camera or series.camera
    flags, times, size0, ident0 = [], [], None, None
    for i, path in enumerate(series.paths):
        if path is None:
            flags.append("missing")
            times.append(np.datetime64("NaT"))
            continue
        head = _header(path)
        if head is None:
            log.warning(
                "camera %s, frame %d: %s cannot be read now; the run will stop there "
                "(finished chunks are kept) unless it can be read by then",
                name, i, path,
            )  # fmt: skip
            flags.append(None)
            times.append(np.datetime64("NaT"))
            if i == 0:
                raise ImageReadError(f"camera {name!r}: cannot read frame 0, {str(path)!r}")
            continue
        if isinstance(head, str):
            log.warning("camera %s, frame %d: %s; flagged unreadable", name, i, head)
            flags.append("unreadable")
            times.append(np.datetime64("NaT"))
            if i == 0:
                raise SeriesError(
                    f"camera {name!r}: frame 0, the reference, is unreadable: {head}; "
                    "replace it or start the series at the next good photo"
                )
            continue
        size, ident, t = head
        times.append(t)
        if i == 0:
            size0, ident0 = size, ident
            flags.append(None)
        elif size != size0:
            log.warning(
                "camera %s, frame %d: %s is %dx%d px, frame 0 is %dx%d; flagged wrong_size",
                name, i, path.name, *size, *size0,
            )  # fmt: skip
            flags.append("wrong_size")
        elif ident is not None and ident0 is not None and ident != ident0:
            log.warning(
                "camera %s, frame %d: %s was taken by camera %r, frame 0 by %r; "
                "flagged wrong_camera",
                name, i, path.name, ident, ident0,
            )  # fmt: skip
            flags.append("wrong_camera")
        else:
            flags.append(None)
    if series.photo_times is None:
        times = np.array(times, "M8[ns]")
    else:  # timed otherwise than by EXIF: those times
        times = _as_stamps(series.photo_times)
    _check_increasing(times, series.paths, name, series._what())
    return replace(series, camera=name, flags=flags)


def align_series(
    series: Mapping[str, ImageSeries], *, tolerance: float | None = None
) -> tuple[dict, np.ndarray]:
    """Put the photos of several cameras on common frames by their times.

    A photo missing from one camera only (a missed trigger, a deleted file) would
    shift every later frame of that camera by one; matched by time instead, that
    camera gets None there (flagged ``missing`` when tracked) and every other frame
    stays right.

    Parameters
    ----------
    series
        ``{camera: ImageSeries}``, each with its times (EXIF, or ``photo_times``: see
        :class:`PhotoTimes`) and clock offset; the times of every camera of one kind
        (date-times, or elapsed seconds).
    tolerance
        Largest time difference, s, between photos of one frame; default half the
        smallest interval between two photos of one camera (two photos of a camera are
        never one frame; a test whose photos grow sparser, 10 s at rest and 15 min
        later, keeps its first frames apart).

    Returns
    -------
    aligned : dict
        ``{camera: ImageSeries}`` of equal length, None where a camera has no photo.
    times : ndarray of datetime64[ns] (or timedelta64[ns])
        Time of each frame (the earliest photo of it).

    Raises
    ------
    SeriesError
        If most of a camera's photos carry no time (they cannot be matched: the
        message names the other sources of times, :data:`NO_TIME_HELP`), its times are
        duplicated or out of order, or the cameras' times are of different kinds.
    """
    names = list(series)
    stamps = {}
    for c in names:
        t = series[c].times
        if np.isnat(t).sum() * 2 > t.size:
            what = "EXIF time" if series[c].photo_times is None else "time"
            raise SeriesError(
                f"camera {c!r}: {int(np.isnat(t).sum())} of {t.size} photo(s) carry no "
                f"{what}; photos can only be matched across cameras by time. " + NO_TIME_HELP
            )
        stamps[c] = t
    kinds = {c: t.dtype.kind for c, t in stamps.items()}
    if len(set(kinds.values())) > 1:
        raise SeriesError(
            "the cameras' times are not of one kind (M: date-times, m: elapsed seconds): "
            f"{kinds}; time every camera the same way"
        )
    allt = np.sort(np.concatenate([t[~np.isnat(t)] for t in stamps.values()]))
    if tolerance is None:
        steps = np.concatenate([np.diff(t[~np.isnat(t)]) for t in stamps.values()])
        steps = steps / np.timedelta64(1, "s")
        steps = steps[steps > 0]
        tolerance = 0.5 * float(np.min(steps)) if steps.size else 0.0
    tol = np.timedelta64(round(tolerance * 1e9), "ns")
    # frames: clusters of photo times closer than the tolerance
    starts = [allt[0]]
    for t in allt[1:]:
        if t - starts[-1] > tol:
            starts.append(t)
    frames = np.array(starts, allt.dtype)
    aligned = {}
    for c in names:
        t = stamps[c]
        k = np.searchsorted(frames, t, side="right") - 1
        k = _place_untimed(k, np.isnat(t), frames.size, c, series[c]._what()[:-1])
        if np.unique(k).size != k.size:
            raise SeriesError(
                f"camera {c!r} has two photos within {tolerance:g} s of one frame; "
                "pass a smaller tolerance or remove the extra shot"
            )
        paths = [None] * frames.size
        own = series[c].photo_times
        kept = None if own is None else [None] * frames.size
        for i, (j, p) in enumerate(zip(k, series[c].paths, strict=True)):
            paths[j] = p
            if kept is not None:
                kept[j] = own[i]
        gaps = [j for j, p in enumerate(paths) if p is None]
        if gaps:
            log.warning("camera %s has no photo at frame(s) %s", c, gaps[:10])
        aligned[c] = ImageSeries(
            paths=paths,
            camera=series[c].camera,
            clock_offset=series[c].clock_offset,
            photo_times=kept,
        )
    return aligned, frames


#: What :func:`align_series` says of photos without times: where else times come from.
NO_TIME_HELP = (
    "Say where the photos' times are, in the run configuration's [photo_times] table "
    "(or io.PhotoTimes from Python; docs/measuring.md, 'Photo times'): "
    'source = "name" with pattern = "%Y%m%d_%H%M%S_%f" (the time in the file name: a '
    "strftime pattern or a regular expression with named groups); "
    'source = "csv" with csv = "times.csv" (a file of file,time rows); '
    'source = "index" with interval = 60.0 and optionally start = 2026-03-01T10:00:00 '
    "(hardware-triggered cameras: photo i of every camera at start + i * interval); "
    'or source = "mtime" (the files\' modification times, only if the photos were '
    "never copied)"
)


# --- calibrations -------------------------------------------------------------------


def save_cameras(
    path: str | os.PathLike,
    cameras: Mapping[str, object],
    *,
    calibration: Mapping[str, Mapping] | None = None,
) -> Path:
    """Write named cameras (PinholeCamera) to a JSON file, atomically.

    Parameters
    ----------
    path
        The JSON file.
    cameras
        ``{name: PinholeCamera}``.
    calibration
        Optional facts about each camera's calibration, ``{name: {key: value}}`` of
        JSON-serialisable values, e.g. ``{"front_left": {"rms_px": 0.12, "n_points": 180}}``
        (``rms_px``, the reprojection RMS in pixels, is what the pipeline uses to judge
        stereo miss distances). Read back with :func:`load_calibration_info`.
    """
    doc = {"format": "stereotriax-cameras", "version": 1}
    doc["cameras"] = {name: cam.to_dict() for name, cam in cameras.items()}
    if calibration is not None:
        unknown = sorted(set(calibration) - set(cameras))
        if unknown:
            raise ValueError(
                f"calibration names camera(s) {unknown} that are not in cameras "
                f"({sorted(cameras)})"
            )
        doc["calibration"] = {name: dict(info) for name, info in calibration.items()}
    path = Path(path)
    with atomic_path(path) as tmp:
        tmp.write_text(json.dumps(doc, indent=2))
    return path


def _read_cameras_doc(path) -> dict:
    try:
        doc = json.loads(Path(path).read_text())
    except (OSError, json.JSONDecodeError) as exc:
        raise ConfigurationError(f"cannot read calibration file {str(path)!r}: {exc}") from exc
    if not isinstance(doc, dict) or doc.get("format") != "stereotriax-cameras":
        raise ConfigurationError(
            f"{str(path)!r} is not a stereotriax calibration file (no 'format' key)"
        )
    return doc


def load_calibration_info(path: str | os.PathLike) -> dict:
    """The per-camera calibration facts :func:`save_cameras` stored: ``{name: dict}``.

    Empty for a file written without ``calibration``.
    """
    info = _read_cameras_doc(path).get("calibration", {})
    if not isinstance(info, dict):
        raise ConfigurationError(f"calibration file {str(path)!r}: 'calibration' is not a table")
    return info


def load_cameras(path: str | os.PathLike) -> dict:
    """Read cameras written by :func:`save_cameras`: ``{name: PinholeCamera}``."""
    from stereotriax.camera import PinholeCamera

    doc = _read_cameras_doc(path)
    if not isinstance(doc.get("cameras"), dict):
        raise ConfigurationError(
            f"calibration file {str(path)!r} has no 'cameras' table; write it with "
            "stereotriax.io.save_cameras"
        )
    return {name: PinholeCamera.from_dict(d) for name, d in doc["cameras"].items()}


# --- results -----------------------------------------------------------------------


def _format(path: Path, fmt: str | None) -> str:
    if fmt is None:
        fmt = "zarr" if path.suffix == ".zarr" else "netcdf"
    if fmt not in ("netcdf", "zarr"):
        raise ValueError(f"format must be 'netcdf' or 'zarr'; got {fmt!r}")
    return fmt


def write_results(ds: xr.Dataset, path: str | os.PathLike, *, format: str | None = None) -> Path:
    """Write a results Dataset to netCDF (h5netcdf) or Zarr, atomically.

    The format follows the suffix (``.zarr`` -> Zarr, else netCDF) unless given.
    :func:`open_results` reads it back identical, attributes included.
    """
    path = Path(path)
    fmt = _format(path, format)
    with atomic_path(path) as tmp:
        if fmt == "netcdf":
            ds.to_netcdf(tmp, engine="h5netcdf")
        else:
            # Zarr format 2: its string and datetime encodings are specified and stable
            ds.to_zarr(tmp, mode="w", consolidated=True, zarr_format=2)
    return path


def open_results(path: str | os.PathLike, *, format: str | None = None) -> xr.Dataset:
    """Open a results file written by :func:`write_results`, loaded into memory.

    A Zarr store whose metadata names a pickle codec is refused before any of its
    data is read: decoding it would unpickle, and so run, whatever the store holds.
    """
    path = Path(path)
    if not path.exists():
        raise FileNotFoundError(f"results file {str(path)!r} does not exist")
    fmt = _format(path, format)
    if fmt == "zarr":
        _check_zarr_codecs(path)
    try:
        if fmt == "netcdf":
            with xr.open_dataset(path, engine="h5netcdf") as ds:
                return ds.load()
        with xr.open_zarr(path, consolidated=True) as ds:
            return ds.load()
    except (OSError, ValueError, KeyError) as exc:
        raise ResultsReadError(
            f"cannot read results file {str(path)!r} as {fmt}: {exc}; it is corrupt or "
            "not written by write_results (delete it and write it again)"
        ) from exc


def _check_zarr_codecs(store: Path) -> None:
    """Raise ResultsReadError if a Zarr store's metadata names a pickle codec."""
    if not store.is_dir():
        raise ResultsReadError(
            f"results store {str(store)!r} is not a folder: not a Zarr store written by "
            "write_results"
        )
    names = (".zarray", ".zmetadata", "zarr.json")
    files = [p for p in store.rglob("*") if p.name in names]

    def codecs(node, key=None):
        if isinstance(node, dict):
            for k, v in node.items():
                if k != "attributes" and not str(k).endswith(".zattrs"):
                    yield from codecs(v, k)
        elif isinstance(node, list):
            for v in node:
                yield from codecs(v, key)
        elif key in ("id", "name", "object_codec_id") and isinstance(node, str):
            yield node

    for meta in files:
        try:
            doc = json.loads(meta.read_text(encoding="utf-8"))
        except (OSError, ValueError) as exc:
            raise ResultsReadError(
                f"results store {str(store)!r}: cannot read its metadata {meta.name} ({exc})"
            ) from exc
        bad = sorted({c for c in codecs(doc) if "pickle" in c.lower()})
        if bad:
            raise ResultsReadError(
                f"results store {str(store)!r} asks for codec(s) {bad} in {meta.name}: decoding "
                "would unpickle, and so run, what the store holds; it is not a store "
                "written by write_results and is not read"
            )


# --- configuration -----------------------------------------------------------------


def read_config(path: str | os.PathLike) -> dict:
    """Read a TOML configuration file into a dict, with a clear error if malformed."""
    try:
        import tomllib
    except ModuleNotFoundError:  # Python 3.10
        import tomli as tomllib

    path = Path(path)
    try:
        with open(path, "rb") as fh:
            return tomllib.load(fh)
    except FileNotFoundError:
        raise ConfigurationError(f"configuration file {str(path)!r} does not exist") from None
    except tomllib.TOMLDecodeError as exc:
        msg = f"configuration file {str(path)!r} is not valid TOML: {exc}"
        raise ConfigurationError(msg) from exc
