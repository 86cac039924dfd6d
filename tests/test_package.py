import subprocess
import sys

import numpy as np
import pytest
import xarray as xr

import stereotriax
from stereotriax import errors, vocabulary


def test_version_is_exported():
    assert isinstance(stereotriax.__version__, str)
    assert stereotriax.__version__.count(".") >= 2


def test_import_is_light():
    code = (
        "import sys, stereotriax; "
        "bad = [m for m in ('matplotlib', 'dask', 'cv2', 'skimage') if m in sys.modules]; "
        "print(','.join(bad))"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == ""


def test_unknown_attribute_raises():
    with pytest.raises(AttributeError, match="no attribute"):
        _ = stereotriax.NotAThing


@pytest.mark.parametrize(
    ("exc", "base"),
    [
        (errors.CalibrationError, ValueError),
        (errors.GeometryError, ValueError),
        (errors.DetectionError, ValueError),
        (errors.TrackingError, RuntimeError),
        (errors.ConfigurationError, ValueError),
        (errors.ImageReadError, OSError),
    ],
)
def test_error_tree(exc, base):
    assert issubclass(exc, errors.StereotriaxError)
    assert issubclass(exc, base)


def test_every_variable_has_units_and_long_name():
    for name, var in vocabulary.VARIABLES.items():
        assert var.units, name
        assert var.long_name, name


def test_status_flags_are_cf():
    flags = vocabulary.STATUS["tracking"]
    attrs = flags.attrs()
    assert list(attrs["flag_values"]) == list(range(len(flags.meanings)))
    assert attrs["flag_meanings"].split() == list(flags.meanings)
    assert flags.lost == 2
    with pytest.raises(AttributeError, match="has no flag"):
        _ = flags.exploded


def test_annotate_restores_attrs_after_arithmetic():
    ds = xr.Dataset({"u": ("target", np.arange(3.0)), "status": ("target", np.zeros(3, np.int8))})
    lost = (ds * 2).assign(status=ds.status)
    out = vocabulary.annotate(lost, status=vocabulary.STATUS["tracking"])
    assert out.u.attrs["units"] == "pixel"
    assert out.status.attrs["flag_meanings"].startswith("tracked")
    assert "units" not in lost.u.attrs  # the input is not modified


def test_make_dataarray_rejects_unregistered_names():
    with pytest.raises(KeyError, match="VARIABLES"):
        vocabulary.make_dataarray("not_registered", [1.0], ("target",))


def test_every_public_name_resolves():
    for name in stereotriax.__all__:
        assert getattr(stereotriax, name) is not None, name
    assert set(stereotriax._LAZY) <= set(stereotriax.__all__)
