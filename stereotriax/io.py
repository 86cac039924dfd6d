"""Reading and writing: image series, EXIF time, calibrations, results, configuration.

Everything written here is written atomically (to a temporary file in the same
folder, flushed, then renamed over the target), so an interrupted run never leaves a
half-written result behind: the old file or the new one, never a mixture.
"""

from __future__ import annotations

import contextlib
import json
import os
import re
import tempfile
from collections.abc import Iterator, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import xarray as xr

from stereotriax.errors import ConfigurationError, ImageReadError

__all__ = [
    "IMAGE_SUFFIXES",
    "ImageSeries",
    "atomic_path",
    "exif_time",
    "list_images",
    "load_calibration_info",
    "load_cameras",
    "natural_key",
    "open_results",
    "read_config",
    "read_image",
    "save_cameras",
    "write_jpeg",
    "write_results",
]

IMAGE_SUFFIXES = (".jpg", ".jpeg", ".png", ".tif", ".tiff", ".bmp")

_EXIF_IFD = 0x8769
_DATETIME_ORIGINAL = 36867
_SUBSEC_ORIGINAL = 37521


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
        If the file is missing, empty, truncated (a JPEG without its end marker) or
        cannot be decoded.
    """
    import cv2

    path = Path(path)
    try:
        data = path.read_bytes()
    except OSError as exc:
        raise ImageReadError(f"cannot read image {str(path)!r}: {exc}") from exc
    if not data:
        raise ImageReadError(f"image {str(path)!r} is empty (0 bytes)")
    if path.suffix.lower() in (".jpg", ".jpeg") and not data.rstrip(b"\0").endswith(b"\xff\xd9"):
        raise ImageReadError(
            f"JPEG {str(path)!r} is truncated (no end-of-image marker); re-copy the file"
        )
    flag = cv2.IMREAD_GRAYSCALE if grey else cv2.IMREAD_COLOR
    img = cv2.imdecode(np.frombuffer(data, np.uint8), flag)
    if img is None:
        raise ImageReadError(f"cannot decode image {str(path)!r}: not an image or corrupt")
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
) -> Path:
    """Write ``image`` (uint8 grey or RGB) as a JPEG, with EXIF time if given.

    ``time`` becomes EXIF DateTimeOriginal (to the second) plus SubsecTimeOriginal
    (milliseconds), the tags cameras write and :func:`exif_time` reads.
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
        exif_ifd = exif.get_ifd(_EXIF_IFD)
        exif_ifd[_DATETIME_ORIGINAL] = stamp
        exif_ifd[_SUBSEC_ORIGINAL] = f"{ms:03d}"
    path = Path(path)
    with atomic_path(path) as tmp:
        pil.save(tmp, format="JPEG", quality=int(quality), exif=exif.tobytes())
    return path


def exif_time(path: str | os.PathLike) -> np.datetime64 | None:
    """EXIF DateTimeOriginal (+ SubsecTimeOriginal) of an image, or None if absent."""
    from PIL import Image, UnidentifiedImageError

    try:
        with Image.open(path) as im:
            ifd = im.getexif().get_ifd(_EXIF_IFD)
    except (OSError, UnidentifiedImageError) as exc:
        raise ImageReadError(f"cannot read EXIF of {str(path)!r}: {exc}") from exc
    stamp = ifd.get(_DATETIME_ORIGINAL)
    if not stamp:
        return None
    date, _, clock = str(stamp).strip().partition(" ")
    try:
        t = np.datetime64(f"{date.replace(':', '-')}T{clock}", "ns")
    except ValueError:
        return None
    sub = str(ifd.get(_SUBSEC_ORIGINAL, "")).strip()
    if sub.isdigit():
        t = t + np.timedelta64(round(float(f"0.{sub}") * 1e9), "ns")
    return t


@dataclass(frozen=True, kw_only=True)
class ImageSeries:
    """An ordered series of image files from one camera, decoded lazily.

    Parameters
    ----------
    paths
        Image files in time order.
    camera
        Name of the camera that took them.
    clock_offset
        Seconds to add to this camera's EXIF clock to bring it onto the common clock.

    Examples
    --------
    >>> series = ImageSeries.from_folder("photos/front_left")  # doctest: +SKIP
    >>> frame = series[0]  # decoded now, greyscale uint8  # doctest: +SKIP
    """

    paths: tuple[Path, ...]
    camera: str = "camera"
    clock_offset: float = 0.0

    def __post_init__(self):
        object.__setattr__(self, "paths", tuple(Path(p) for p in self.paths))
        if not self.paths:
            raise ValueError("paths is empty: an image series needs at least one image")
        if not np.isfinite(self.clock_offset):
            raise ValueError(f"clock_offset must be finite seconds; got {self.clock_offset}")

    @classmethod
    def from_folder(cls, folder, *, camera: str | None = None, clock_offset: float = 0.0):
        """All images of ``folder`` in natural order."""
        folder = Path(folder)
        name = camera or folder.name
        return cls(paths=list_images(folder), camera=name, clock_offset=clock_offset)

    def __len__(self) -> int:
        return len(self.paths)

    def __getitem__(self, index: int) -> np.ndarray:
        return read_image(self.paths[index], grey=True)

    def __iter__(self) -> Iterator[np.ndarray]:
        for i in range(len(self)):
            yield self[i]

    @property
    def times(self) -> np.ndarray:
        """Frame times on the common clock: datetime64[ns] from EXIF, else NaT.

        Raises ``ValueError`` if the EXIF times are not strictly increasing (duplicated
        or out of order files), naming the first offending pair.
        """
        raw = np.array([exif_time(p) or np.datetime64("NaT") for p in self.paths], "M8[ns]")
        times = raw + np.timedelta64(round(self.clock_offset * 1e9), "ns")
        ok = ~np.isnat(times)
        if ok.sum() > 1:
            t = times[ok]
            bad = np.flatnonzero(np.diff(t) <= np.timedelta64(0, "ns"))
            if bad.size:
                names = [p.name for p in np.asarray(self.paths, dtype=object)[ok]]
                i = bad[0]
                raise ValueError(
                    f"EXIF times of camera {self.camera!r} are not increasing: "
                    f"{names[i]} ({t[i]}) then {names[i + 1]} ({t[i + 1]}); "
                    "remove duplicates or sort the files"
                )
        return times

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
    """Open a results file written by :func:`write_results`, loaded into memory."""
    path = Path(path)
    if not path.exists():
        raise FileNotFoundError(f"results file {str(path)!r} does not exist")
    fmt = _format(path, format)
    try:
        if fmt == "netcdf":
            with xr.open_dataset(path, engine="h5netcdf") as ds:
                return ds.load()
        with xr.open_zarr(path, consolidated=True) as ds:
            return ds.load()
    except (OSError, ValueError, KeyError) as exc:
        raise ImageReadError(
            f"cannot read results file {str(path)!r} as {fmt}: {exc}; it is corrupt or "
            "not written by write_results (delete it and write it again)"
        ) from exc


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
