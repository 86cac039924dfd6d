"""Photos from any camera: frame times from EXIF, the file name, a times file, a trigger's
index and interval, or the files' modification times.

Ground truth: the times the synthetic cameras took their photos at (the demo's photo
schedule) and the date-times written into the file names and times files here; end to
end, the demo's photos re-saved as PNG (no EXIF) measured through ``stereotriax run``
with each source give the same points as one another and the photos' true times.
"""

import datetime as dt
import doctest
import logging
import os
import re
import shutil

import numpy as np
import pytest
from numpy.testing import assert_array_equal

from stereotriax import io
from stereotriax.errors import ConfigurationError, SeriesError

T0 = np.datetime64("2026-03-01T10:15:00.250", "ns")


def _touch(folder, names):
    folder.mkdir(parents=True, exist_ok=True)
    for name in names:
        io.write_jpeg(folder / name, np.full((6, 6), 90, np.uint8))  # no EXIF time
    return [folder / n for n in names]


def test_docstring_examples():
    runner = doctest.DocTestRunner()
    for test in doctest.DocTestFinder().find(io.PhotoTimes, globs={"PhotoTimes": io.PhotoTimes}):
        runner.run(test)
    assert runner.failures == 0 and runner.tries >= 4
    assert io.PhotoTimes.__module__ == "stereotriax.io"  # documented and pickled there


def test_names_by_strftime_pattern():
    times = io.PhotoTimes(source="name", pattern="%Y%m%d_%H%M%S_%f")
    # searched anywhere in the name: a camera prefix and a suffix do not matter
    assert times.time_of("left_20260301_101500_250.png") == T0
    assert times.time_of("right-20260301_101500_25.tif") == T0  # %f: digits after the point
    assert times.time_of("20260301_101500_000123456.png") == np.datetime64(
        "2026-03-01T10:15:00.000123456"
    )
    assert np.isnat(times.time_of("left_2026-03-01.png"))
    assert np.isnat(times.time_of("x_20261301_101500_0.png"))  # month 13: no time
    short = io.PhotoTimes(source="name", pattern="img%y%m%d-%H%M%S")
    assert short.time_of("img260301-101500.png") == np.datetime64("2026-03-01T10:15:00")
    assert times.absolute and short.absolute


def test_names_by_regular_expression():
    rx = r"(?P<year>\d{4})-(?P<month>\d\d)-(?P<day>\d\d)T(?P<hour>\d\d)(?P<minute>\d\d)"
    times = io.PhotoTimes(source="name", pattern=rx + r"(?P<second>\d\d)\.(?P<fraction>\d+)")
    assert times.time_of("cam2_2026-03-01T101500.25.png") == T0
    elapsed = io.PhotoTimes(source="name", pattern=r"_t(?P<seconds>[0-9.]+)s")
    assert elapsed.time_of("frame_t12.5s.png") == np.timedelta64(12_500_000_000, "ns")
    assert not elapsed.absolute
    for bad, what in (
        ("img_%Y%m%d", "whole date-time"),
        ("%Y%m%d_%H%M%S_%q", "%q is not supported"),
        ("%Y%Y%m%d%H%M%S", "one field twice"),
        ("img_(?P<when>\\d+)", "unknown group"),
        ("img_(?P<index>\\d+)", "needs source = 'index'"),
        ("img_(?P<seconds>[0-9", "not a regular expression"),
        ("img_\\d+", "strftime pattern"),
    ):
        with pytest.raises(ValueError, match=re.escape(what)):
            io.PhotoTimes(source="name", pattern=bad)


def test_a_name_without_time_is_named(tmp_path):
    paths = _touch(tmp_path, ["a_20260301_101500_0.jpg", "a_20260301_101600_0.jpg", "a_x.jpg"])
    times = io.PhotoTimes(source="name", pattern="%Y%m%d_%H%M%S_%f")
    with pytest.raises(SeriesError, match=r"1 of 3 photo\(s\) have no time .*'a_x\.jpg'"):
        io.ImageSeries(paths=paths, camera="a").with_times(times)
    series = io.ImageSeries(paths=paths[:2], camera="a").with_times(times)
    assert_array_equal(series.times - series.times[0], np.array([0, 60], "m8[s]"))


def test_times_file(tmp_path):
    paths = _touch(tmp_path / "a", ["p1.png", "p2.png"])
    _touch(tmp_path / "b", ["p1.png", "p2.png"])
    (tmp_path / "t.csv").write_text(
        "file,time,camera\n"
        "a/p1.png,2026-03-01T10:15:00.250,a\np2.png,2026-03-01 10:16:00.250,a\n"
        "p1.png,2026-03-01T10:15:00.300+01:00,b\np2.png,2026-03-01T10:16:00.300,b\n"
    )
    times = io.PhotoTimes(source="csv", csv=tmp_path / "t.csv")
    a = io.ImageSeries.from_folder(tmp_path / "a", times=times)
    assert_array_equal(a.times, [T0, T0 + np.timedelta64(60, "s")])
    b = io.ImageSeries.from_folder(tmp_path / "b", times=times)
    assert b.times[0] == T0 + np.timedelta64(50, "ms")  # the zone dropped: wall clock
    assert np.isnat(times.time_of(paths[0], camera="c"))
    (tmp_path / "s.csv").write_text("time,file\n0,p1.png\n2.5,p2.png\n")
    seconds = io.ImageSeries.from_folder(
        tmp_path / "a", times=io.PhotoTimes(source="csv", csv=tmp_path / "s.csv")
    )
    assert_array_equal(seconds.times, np.array([0, 2500], "m8[ms]"))
    with pytest.raises(SeriesError, match=r"no time from the times file .*\['p2\.png'\]"):
        (tmp_path / "one.csv").write_text("file,time\np1.png,0\n")
        io.ImageSeries.from_folder(
            tmp_path / "a", times=io.PhotoTimes(source="csv", csv=tmp_path / "one.csv")
        )
    for text, what in (
        ("name,when\np1.png,0\n", "needs the columns file and time"),
        ("file,time\np1.png,0\np1.png,1\n", "lists 'p1.png' twice (add a camera column"),
        ("file,time\np1.png,0\np2.png,2026-03-01T10:00:00\n", "mixes seconds and date-times"),
        ("file,time\np1.png,yesterday\n", "row 2: time 'yesterday' is neither"),
    ):
        (tmp_path / "bad.csv").write_text(text)
        with pytest.raises(ValueError, match=re.escape(what)):
            io.PhotoTimes(source="csv", csv=tmp_path / "bad.csv")


def test_trigger_by_position_and_by_frame_number(tmp_path, caplog):
    paths = _touch(tmp_path / "a", ["x.png", "y.png", "z.png"])
    start = "2026-03-01T10:15:00.250"
    by_position = io.PhotoTimes(source="index", interval=2.5, start=start)
    series = io.ImageSeries.from_folder(tmp_path / "a", times=by_position)
    assert_array_equal(series.times, T0 + np.array([0, 2500, 5000], "m8[ms]"))
    assert_array_equal(series[1:].times, series.times[1:])  # a slice keeps its photos' times
    relative = io.PhotoTimes(source="index", interval=2.5)
    assert not relative.absolute
    assert_array_equal(relative.read(paths), np.array([0, 2500, 5000], "m8[ms]"))
    with pytest.raises(TypeError, match="needs the photo's index"):
        relative.time_of(paths[0])
    numbered = _touch(tmp_path / "b", ["cam_0001.png", "cam_0002.png", "cam_0004.png"])
    counter = io.PhotoTimes(source="index", interval=60.0, start=start,
                            pattern=r"_(?P<index>\d+)\.png$", first_index=1)  # fmt: skip
    assert_array_equal(counter.read(numbered), T0 + np.array([0, 60, 180], "m8[s]"))
    zero = io.PhotoTimes(source="index", interval=60.0, start=start, pattern=r"_(?P<index>\d+)")
    with caplog.at_level(logging.WARNING, logger="stereotriax.io"):
        zero.read(numbered, camera="b")
    assert (
        "is frame 1, not first_index = 0" in caplog.text and "set first_index = 1" in caplog.text
    )
    for kw, what in (
        ({}, "needs interval"),
        ({"interval": 0.0}, "interval must be a positive number"),
        ({"interval": 1.0, "pattern": "%Y%m%d"}, "holds one group, (?P<index>"),
        ({"interval": 1.0, "first_index": -1}, "first_index must be >= 0"),
        ({"interval": 1.0, "start": "soon"}, "not an ISO 8601 date-time"),
        ({"interval": 1.0, "csv": "t.csv"}, "csv do(es) not apply to source 'index'"),
    ):
        with pytest.raises(ValueError, match=re.escape(what)):
            io.PhotoTimes(source="index", **kw)


def test_a_skipped_trigger_is_a_gap_not_a_shift(tmp_path):
    left = _touch(tmp_path / "left", [f"L_{i:04d}.png" for i in range(5)])
    right = _touch(tmp_path / "right", [f"R_{i:04d}.png" for i in (0, 1, 3, 4)])  # 2 missed
    times = io.PhotoTimes(source="index", interval=10.0, pattern=r"_(?P<index>\d+)\.png$")
    series = {
        c: io.ImageSeries.from_folder(tmp_path / c, camera=c, times=times)
        for c in ("left", "right")
    }
    aligned, frames = io.align_series(series)
    assert aligned["left"].paths == tuple(left)
    assert aligned["right"].paths == (right[0], right[1], None, right[2], right[3])
    assert_array_equal(frames, np.arange(5) * np.timedelta64(10, "s"))
    assert io.check_series(aligned["right"]).flags[2] == "missing"


def test_modification_times_only_when_asked_with_a_warning(tmp_path, caplog):
    paths = _touch(tmp_path, ["a.png", "b.png"])
    for i, p in enumerate(paths):
        local = dt.datetime(2026, 3, 1, 10, 15, 0, 250000) + dt.timedelta(seconds=30 * i)
        ns = round(local.timestamp() * 1e6) * 1000
        os.utime(p, ns=(ns, ns))
    with caplog.at_level(logging.WARNING, logger="stereotriax.io"):
        series = io.ImageSeries.from_folder(tmp_path, times=io.PhotoTimes(source="mtime"))
    assert_array_equal(series.times, T0 + np.array([0, 30], "m8[s]"))
    assert "modification times" in caplog.text and "a copy" in caplog.text
    default = io.ImageSeries.from_folder(tmp_path)  # EXIF: none, and mtime is not used
    assert np.isnat(default.times).all()


def test_photos_without_times_name_every_option(tmp_path):
    for cam in ("a", "b"):
        _touch(tmp_path / cam, ["1.png", "2.png"])
    series = {c: io.ImageSeries.from_folder(tmp_path / c, camera=c) for c in "ab"}
    with pytest.raises(SeriesError) as info:
        io.align_series(series)
    msg = str(info.value)
    assert "2 of 2 photo(s) carry no EXIF time" in msg and "[photo_times]" in msg
    for option in ('source = "name"', 'source = "csv"', 'source = "index"', 'source = "mtime"'):
        assert option in msg, option


def test_cameras_timed_two_ways_are_refused(tmp_path):
    for cam in ("a", "b"):
        _touch(tmp_path / cam, ["x_0.png", "x_1.png"])
    trigger = io.PhotoTimes(source="index", interval=1.0)
    series = {
        "a": io.ImageSeries.from_folder(tmp_path / "a", camera="a", times=trigger),
        "b": io.ImageSeries.from_folder(
            tmp_path / "b", camera="b", times=io.PhotoTimes(source="mtime")
        ),
    }
    with pytest.raises(SeriesError, match="not of one kind"):
        io.align_series(series)


def test_a_log_of_date_times_needs_photos_with_date_times(tmp_path):
    from stereotriax.config import read_log

    (tmp_path / "log.csv").write_text("t,q\n2026-03-01T10:00:00,1.0\n")
    spec = {"path": tmp_path / "log.csv", "separator": ",", "decimal": ".",
            "columns": {"time": "t", "deviator_stress": "q"}, "units": {}, "negate": [],
            "time_offset": 0.0}  # fmt: skip
    with pytest.raises(ConfigurationError, match=r"\[photo_times\] start"):
        read_log(spec, photo_start=np.datetime64("NaT"))


# --- end to end: the demo's photos re-saved as PNG, through stereotriax run ------------


@pytest.fixture(scope="module")
def png_project(tmp_path_factory):
    """The demo's project (5 frames, 600 s apart, calibrated from its sheet photos), its
    test photos re-saved as PNG (no EXIF), and the true time of each photo."""
    from PIL import Image

    from stereotriax.config import calibrate_config
    from stereotriax.demo import DemoSettings, make_project

    root = tmp_path_factory.mktemp("png")
    settings = DemoSettings(
        n_stationary=2, stationary_interval=600.0, monotonic_max=0.002,
        monotonic_intervals=((0.002, 600.0),),
    )  # fmt: skip
    truth = make_project(root, settings=settings)
    calibrate_config(root / "calibrate.toml")
    start = {}
    for cam in ("front_left", "front_right"):
        (root / "png" / cam).mkdir(parents=True)
        jpegs = io.list_images(root / "photos" / cam)
        start[cam] = io.exif_time(jpegs[0])
        for p in jpegs:
            Image.fromarray(io.read_image(p, grey=False)).save(
                root / "png" / cam / f"{p.stem}.png"
            )
    assert start["front_left"] == start["front_right"]
    return {"root": root, "times": truth.times, "start": start["front_left"]}


def _true_time(project, i):
    """When the synthetic cameras took photo ``i`` (the date-time EXIF gave it)."""
    return project["start"] + np.timedelta64(round(project["times"][i] * 1e3), "ms")


def _photos(project, folder, name):
    """The PNGs copied into ``folder``, each named ``name(camera, i, its true time)``."""
    root = project["root"]
    out = {}
    for cam in ("front_left", "front_right"):
        (root / folder / cam).mkdir(parents=True)
        out[cam] = []
        for i, p in enumerate(io.list_images(root / "png" / cam)):
            t = _true_time(project, i)
            out[cam].append(root / folder / cam / name(cam, i, t))
            shutil.copyfile(p, out[cam][-1])
    return out


def _run(project, folder, photo_times: str):
    from stereotriax.config import run_config
    from stereotriax.rig import Measurement

    root = project["root"]
    text = (root / "test.toml").read_text().replace('"photos/', f'"{folder}/')
    text = text.replace('path = "results.nc"', f'path = "{folder}.nc"\nreport = false')
    text = text.replace("[[faces]]", f"[photo_times]\n{photo_times}\n\n[[faces]]", 1)
    (root / f"{folder}.toml").write_text(text)
    return Measurement.open(run_config(root / f"{folder}.toml", progress=False))


@pytest.fixture(scope="module")
def by_name(png_project):
    def name(cam, i, t):  # front_left_20260301_101500_250.png
        stamp = str(t.astype("datetime64[ms]")).replace("-", "").replace(":", "")
        return f"{cam}_{stamp.replace('T', '_').replace('.', '_')}.png"

    _photos(png_project, "by_name", name)
    return _run(png_project, "by_name", 'source = "name"\npattern = "%Y%m%d_%H%M%S_%f"')


def _same_measurement(m, ref):
    for var in ("x", "y", "z", "status"):
        assert_array_equal(m.points[var].values, ref.points[var].values, err_msg=var)
    assert_array_equal(m.points["time"].values, ref.points["time"].values)
    assert_array_equal(m.stiffness["E_sec"].values, ref.stiffness["E_sec"].values)
    assert m.points.attrs.get("photo_start") == ref.points.attrs.get("photo_start")


def test_png_photos_without_times_stop_naming_the_options(png_project):
    from stereotriax.config import run_config

    root = png_project["root"]
    text = (root / "test.toml").read_text().replace('"photos/', '"png/')
    (root / "untimed.toml").write_text(text.replace('path = "results.nc"', 'path = "u.nc"'))
    with pytest.raises(ConfigurationError, match="cannot be matched") as info:
        run_config(root / "untimed.toml", progress=False)
    for option in ('source = "name"', 'source = "csv"', 'source = "index"', 'source = "mtime"'):
        assert option in str(info.value)
    assert not (root / "u.nc").exists()


def test_png_timed_by_their_names(png_project, by_name):
    t = by_name.points["time"].values
    true = png_project["times"] - png_project["times"][0]
    np.testing.assert_allclose(t, true, rtol=0, atol=1e-3)  # the names hold milliseconds
    assert by_name.points.attrs["photo_start"] == str(png_project["start"])
    assert np.isfinite(by_name.stiffness["E_sec"].values).any()  # the log aligned


def test_png_timed_by_a_times_file(png_project, by_name):
    photos = _photos(png_project, "by_csv", lambda cam, i, t: f"{cam}_{i:05d}.png")
    rows = ["file,time"]
    for cam, paths in photos.items():
        for i, p in enumerate(paths):
            t = _true_time(png_project, i)
            rows.append(f"{cam}/{p.name},{t}")
    (png_project["root"] / "times.csv").write_text("\n".join(rows) + "\n")
    m = _run(png_project, "by_csv", 'source = "csv"\ncsv = "times.csv"')
    _same_measurement(m, by_name)


def test_png_timed_by_the_trigger(png_project, by_name):
    # the demo's photos are 600 s apart: a trigger at that interval, started at the first
    start = str(png_project["start"].astype("datetime64[ms]"))
    assert np.all(np.diff(png_project["times"]) == 600.0)
    _photos(png_project, "by_position", lambda cam, i, t: f"img{i}.png")
    m = _run(png_project, "by_position", f'source = "index"\ninterval = 600.0\nstart = {start}')
    _same_measurement(m, by_name)
    _photos(png_project, "by_number", lambda cam, i, t: f"{cam}-{i + 1:04d}.png")
    m = _run(
        png_project, "by_number",
        f'source = "index"\ninterval = 600.0\nstart = "{start}"\n'
        "pattern = '-(?P<index>\\d+)\\.png$'\nfirst_index = 1",
    )  # fmt: skip
    _same_measurement(m, by_name)


def test_png_timed_by_modification_times(png_project, by_name, caplog):
    photos = _photos(png_project, "by_mtime", lambda cam, i, t: f"{cam}_{i}.png")
    for paths in photos.values():
        for i, p in enumerate(paths):
            t = _true_time(png_project, i)
            local = t.astype("datetime64[us]").item()  # the camera's wall clock
            ns = round(local.timestamp() * 1e6) * 1000
            os.utime(p, ns=(ns, ns))
    with caplog.at_level(logging.WARNING, logger="stereotriax.io"):
        m = _run(png_project, "by_mtime", 'source = "mtime"')
    assert "modification times" in caplog.text
    _same_measurement(m, by_name)
