import numpy as np
import pytest
import xarray as xr
from numpy.testing import assert_array_equal

from stereotriax import io
from stereotriax.errors import ConfigurationError, ImageReadError
from stereotriax.vocabulary import STATUS, annotate


def _image(rng, shape=(48, 64)):
    return rng.integers(0, 256, size=shape, dtype=np.uint8)


def test_natural_sort(tmp_path):
    for name in ["img10.jpg", "img2.jpg", "img1.jpg", "notes.txt"]:
        (tmp_path / name).write_bytes(b"x")
    assert [p.name for p in io.list_images(tmp_path)] == ["img1.jpg", "img2.jpg", "img10.jpg"]


def test_list_images_errors(tmp_path):
    with pytest.raises(FileNotFoundError, match="does not exist"):
        io.list_images(tmp_path / "missing")
    with pytest.raises(FileNotFoundError, match="no images"):
        io.list_images(tmp_path)


def test_jpeg_exif_time_round_trip(tmp_path, rng):
    t = np.datetime64("2026-12-13T10:20:30.125")
    path = io.write_jpeg(tmp_path / "a.jpg", _image(rng), quality=90, time=t)
    assert io.exif_time(path) == np.datetime64(t, "ns")
    img = io.read_image(path)
    assert img.shape == (48, 64) and img.dtype == np.uint8


def test_jpeg_without_time_has_no_exif_time(tmp_path, rng):
    path = io.write_jpeg(tmp_path / "a.jpg", _image(rng))
    assert io.exif_time(path) is None


def test_jpeg_colour_is_rgb(tmp_path):
    img = np.zeros((16, 16, 3), np.uint8)
    img[..., 0] = 255  # red
    path = io.write_jpeg(tmp_path / "red.jpg", img, quality=100)
    back = io.read_image(path, grey=False)
    assert back[8, 8, 0] > 240 and back[8, 8, 2] < 15


def test_truncated_and_corrupt_images(tmp_path, rng):
    good = io.write_jpeg(tmp_path / "good.jpg", _image(rng))
    data = good.read_bytes()
    (tmp_path / "cut.jpg").write_bytes(data[: len(data) // 2])
    with pytest.raises(ImageReadError, match="truncated"):
        io.read_image(tmp_path / "cut.jpg")
    (tmp_path / "junk.png").write_bytes(b"not an image at all")
    with pytest.raises(ImageReadError, match="cannot decode"):
        io.read_image(tmp_path / "junk.png")
    (tmp_path / "empty.jpg").write_bytes(b"")
    with pytest.raises(ImageReadError, match="empty"):
        io.read_image(tmp_path / "empty.jpg")
    with pytest.raises(ImageReadError, match="cannot read"):
        io.read_image(tmp_path / "absent.jpg")


def test_image_series_times_and_clock_offset(tmp_path, rng):
    t0 = np.datetime64("2026-01-01T00:00:00.000")
    for i in range(3):
        t = t0 + np.timedelta64(10 * i, "s")
        io.write_jpeg(tmp_path / f"f{i + 1}.jpg", _image(rng), time=t)
    series = io.ImageSeries.from_folder(tmp_path, clock_offset=1.5)
    assert len(series) == 3
    dt = (series.times - np.datetime64(t0, "ns")) / np.timedelta64(1, "s")
    assert_array_equal(dt, [1.5, 11.5, 21.5])
    assert series[1].shape == (48, 64)


def test_image_series_rejects_duplicated_times(tmp_path, rng):
    t0 = np.datetime64("2026-01-01T00:00:00")
    for i in range(2):
        io.write_jpeg(tmp_path / f"f{i}.jpg", _image(rng), time=t0)
    with pytest.raises(ValueError, match="not increasing"):
        _ = io.ImageSeries.from_folder(tmp_path).times


def test_image_series_to_dask(tmp_path, rng):
    pytest.importorskip("dask")
    frames = [_image(rng) for _ in range(2)]
    for i, f in enumerate(frames):
        io.write_jpeg(tmp_path / f"f{i}.jpg", f, quality=100)
    arr = io.ImageSeries.from_folder(tmp_path).to_dask()
    assert arr.shape == (2, 48, 64)
    assert_array_equal(arr[1].compute(), io.read_image(tmp_path / "f1.jpg"))


def _results():
    ds = xr.Dataset(
        {
            "u": (("time", "target"), np.arange(6.0).reshape(2, 3)),
            "status": (("time", "target"), np.array([[0, 1, 2], [0, 0, 3]], np.int8)),
        },
        coords={
            "time": np.array(["2026-01-01T00:00:00", "2026-01-01T00:00:10"], "M8[ns]"),
            "row": ("target", [0, 0, 1]),
            "face": "front",
        },
    )
    return annotate(ds, status=STATUS["tracking"])


@pytest.mark.parametrize("suffix", [".nc", ".zarr"])
def test_results_round_trip(tmp_path, suffix):
    if suffix == ".zarr":
        pytest.importorskip("zarr")
    ds = _results()
    path = io.write_results(ds, tmp_path / f"out{suffix}")
    back = io.open_results(path)
    xr.testing.assert_identical(back, ds)
    # writing again over an existing result replaces it
    io.write_results(ds * 1, path)
    assert io.open_results(path).u.shape == (2, 3)


def test_atomic_write_keeps_old_file_on_failure(tmp_path):
    target = tmp_path / "result.txt"
    target.write_text("old")
    with pytest.raises(RuntimeError), io.atomic_path(target) as tmp:
        tmp.write_text("half")
        raise RuntimeError("disk full")
    assert target.read_text() == "old"
    assert [p.name for p in tmp_path.iterdir()] == ["result.txt"]


def test_config(tmp_path):
    good = tmp_path / "run.toml"
    good.write_text('[test]\nname = "NL"\n[[faces]]\nname = "front"\n')
    cfg = io.read_config(good)
    assert cfg["test"]["name"] == "NL" and cfg["faces"][0]["name"] == "front"
    bad = tmp_path / "bad.toml"
    bad.write_text("[test\nname = ")
    with pytest.raises(ConfigurationError, match="not valid TOML"):
        io.read_config(bad)
    with pytest.raises(ConfigurationError, match="does not exist"):
        io.read_config(tmp_path / "none.toml")


def test_calibration_info_round_trip(tmp_path):
    from stereotriax.camera import PinholeCamera

    cam = PinholeCamera.look_at(eye=[0, 75, -262.5], target=[0, 75, 0], f_px=900, size=(900, 1200))
    path = io.save_cameras(
        tmp_path / "cams.json", {"a": cam}, calibration={"a": {"rms_px": 0.12, "n_points": 40}}
    )
    assert io.load_calibration_info(path) == {"a": {"rms_px": 0.12, "n_points": 40}}
    assert list(io.load_cameras(path)) == ["a"]
    plain = io.save_cameras(tmp_path / "plain.json", {"a": cam})
    assert io.load_calibration_info(plain) == {}
    with pytest.raises(ValueError, match="not in cameras"):
        io.save_cameras(tmp_path / "bad.json", {"a": cam}, calibration={"b": {}})


def test_exif_camera_round_trip(tmp_path, rng):
    a = io.write_jpeg(tmp_path / "a.jpg", _image(rng), camera="front_left")
    b = io.write_jpeg(tmp_path / "b.jpg", _image(rng))
    assert io.exif_camera(a) == "stereotriax||front_left"
    assert io.exif_camera(b) is None


def test_image_series_streams_and_slices_without_decoding(tmp_path, rng, monkeypatch):
    import pickle

    frames = [_image(rng) for _ in range(6)]
    for i, f in enumerate(frames):
        io.write_jpeg(tmp_path / f"f{i}.jpg", f, quality=100)
    series = io.ImageSeries.from_folder(tmp_path, camera="c")
    decoded = []
    real = io.read_image
    monkeypatch.setattr(io, "read_image", lambda p, **k: decoded.append(p) or real(p, **k))
    part = series[2:5]
    assert isinstance(part, io.ImageSeries) and len(part) == 3 and decoded == []
    assert part.paths == series.paths[2:5] and part.camera == "c"
    assert_array_equal(part[-1], real(tmp_path / "f4.jpg"))
    assert decoded == [tmp_path / "f4.jpg"]  # one frame decoded, on demand
    assert pickle.loads(pickle.dumps(part)) == part  # for process executors
    with pytest.raises(IndexError):
        part[3]
    # the tracker takes a series as it takes a list of paths
    from stereotriax.tracking import _Frames

    src = _Frames(series)
    assert len(src) == 6 and src[1].shape == (48, 64)
    flagged = io.ImageSeries(paths=[*series.paths[:2], None], flags=[None, "wrong_size", None])
    assert _Frames(flagged)[1].status == "wrong_size"
    assert _Frames(flagged)[2].status == "missing"
    with pytest.raises(ValueError, match="flags must have one entry per path"):
        io.ImageSeries(paths=series.paths, flags=[None])
    with pytest.raises(ValueError, match="status must be a frame flag"):
        io.FrameFlag(status="ok", reason="")
