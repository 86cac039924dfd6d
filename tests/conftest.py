from pathlib import Path

import numpy as np
import pytest

SHARED_DATA = Path(__file__).resolve().parents[1].parent / "shared" / "data"

RUN_LOG = """\
t_min,F_N,q_kPa,cell,pore,disp_cm,dV_cm3
0.0,0.0,0.0,450.0,200.0,0.0,0.0
1.0,100.0,22.6,450.0,201.0,0.01,-1.5
2.0,180.0,40.7,450.0,202.0,0.02,-3.0
"""

RUN_TOML = """\
[output]
path = "out/results.nc"
checkpoint = "ck"
report = "report"
report_frames = [0, -1]

[grid]
layout = "square"
row_colour = "red"

[tracker]
method = "icgn"

[test]
chunk = 4
stationary = [0, 2]

[specimen]
height = 150.0
diameter = 75.0

[log]
path = "log.csv"
time_offset = 12.0
negate = ["volume_change"]
[log.columns]
time = "t_min"
axial_load = "F_N"
cell_pressure = "cell"
pore_pressure = "pore"
ram_displacement = "disp_cm"
volume_change = "dV_cm3"
[log.units]
time = "min"
axial_load = "N"
ram_displacement = "cm"
volume_change = "cm3"

[photo_times]
source = "exif"

[uncertainty]
print_scale = 0.001
[uncertainty.cell]
n_water = 0.002
[uncertainty.log]
[uncertainty.log.axial_load]
resolution = 0.001

[[faces]]
name = "front"
calibration = "cameras.json"
cell = { outer_radius = 133.0, inner_radius = 115.0 }

[[faces.cameras]]
name = "front_left"
images = "photos/front_left"
clock_offset = 0.0

[[faces.cameras]]
name = "front_right"
images = "photos/front_right"
"""


@pytest.fixture(scope="session")
def write_run_project():
    """Write a small run project into a folder; returns its ``run.toml``.

    ``run.toml`` holds every table of the run file; beside it a cameras file with RMS
    facts (the synthetic rig's cameras: configuration tests only, nothing measured),
    two tiny photos per camera with EXIF times 60 s apart, and the test log.
    """

    def write(root: Path) -> Path:
        from stereotriax import io
        from stereotriax.synthetic.rig import paper_rig

        rig = paper_rig(scale=0.1, faces=("front",))
        facts = {"front_left": {"rms_px": 0.12}, "front_right": {"rms_px": 0.2}}
        io.save_cameras(root / "cameras.json", rig.cameras, calibration=facts)
        t0 = np.datetime64("2026-03-01T10:00:00")
        for cam in rig.cameras:
            folder = root / "photos" / cam
            folder.mkdir(parents=True)
            for k in range(2):
                img = np.full((8, 8), 100 + k, np.uint8)
                io.write_jpeg(folder / f"img{k}.jpg", img, time=t0 + np.timedelta64(60 * k, "s"))
        (root / "log.csv").write_text(RUN_LOG)
        (root / "run.toml").write_text(RUN_TOML)
        return root / "run.toml"

    return write


@pytest.fixture
def rng():
    """A seeded generator: every random test is reproducible."""
    return np.random.default_rng(20261213)


@pytest.fixture
def shared_data():
    """Path to ../shared/data; tests using it skip cleanly where it is absent."""
    if not SHARED_DATA.is_dir():
        pytest.skip("../shared/data is not available (only CI and developers have it)")
    return SHARED_DATA
