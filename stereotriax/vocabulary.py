"""One vocabulary for dimensions, variables, units and status flags.

Every public result of stereotriax is an :class:`xarray.Dataset` built from the
names in this module, so that a variable called ``u`` always means the same thing,
in the same unit, whichever step produced it. xarray drops attributes in many
operations; :func:`annotate` puts them back from this one registry.

Conventions
-----------
* World frame in mm: ``y`` up along the specimen axis, origin on the cell axis;
  radius is ``sqrt(x**2 + z**2)`` as in the paper.
* Pixels: ``u`` to the right, ``v`` down, pixel centres at integer coordinates
  (OpenCV's convention).
* Strain is a fraction (unit ``"1"``), compression positive (soil mechanics sign).
* Stress in kPa, force in kN, time in s (or datetime64 when photos carry EXIF time).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Final

import numpy as np
import xarray as xr

__all__ = [
    "DIMS",
    "STATUS",
    "VARIABLES",
    "StatusFlags",
    "Variable",
    "annotate",
    "flag_attrs",
    "make_dataarray",
]

# --- dimensions -------------------------------------------------------------------

TIME: Final = "time"
FACE: Final = "face"
TARGET: Final = "target"
ELEMENT: Final = "element"
CAMERA: Final = "camera"
AXIS: Final = "axis"  # spatial component x, y, z
UV: Final = "uv"  # image component u, v
NODE: Final = "node"  # the four nodes of a quad element

DIMS: Final = (TIME, FACE, TARGET, ELEMENT, CAMERA, AXIS, UV, NODE)


@dataclass(frozen=True)
class Variable:
    """Metadata of one named variable: CF ``long_name`` and ``units``."""

    long_name: str
    units: str
    description: str = ""

    @property
    def attrs(self) -> dict[str, str]:
        """The attributes to attach to a DataArray of this variable."""
        out = {"long_name": self.long_name, "units": self.units}
        if self.description:
            out["description"] = self.description
        return out


V = Variable

#: Registry of every variable name used in public Datasets.
VARIABLES: Final[dict[str, Variable]] = {
    # image space
    "u": V("image column coordinate", "pixel", "right-positive, pixel centres at integers"),
    "v": V("image row coordinate", "pixel", "down-positive, pixel centres at integers"),
    "du": V("displacement along u", "pixel"),
    "dv": V("displacement along v", "pixel"),
    "area": V("blob area", "pixel2"),
    "circularity": V("blob circularity 4*pi*area/perimeter**2", "1"),
    "intensity": V("mean blob intensity", "1"),
    "zncc": V("zero-normalised cross-correlation coefficient", "1"),
    "row": V("grid row counted from the reference row", "1"),
    "col": V("grid column counted from the reference column", "1"),
    "kind": V("target kind", "1"),
    "reprojection_error": V("reprojection error", "pixel"),
    "u_centroid": V(
        "u of the dot's image centroid", "pixel", "area centroid of the projected outline"
    ),
    "v_centroid": V(
        "v of the dot's image centroid", "pixel", "area centroid of the projected outline"
    ),
    "u_offset": V(
        "eccentricity offset along u", "pixel", "dot's image centroid minus image of its centre"
    ),
    "v_offset": V(
        "eccentricity offset along v", "pixel", "dot's image centroid minus image of its centre"
    ),
    "obliquity": V("angle between a dot's normal and the line of sight", "degree"),
    "drift_u": V("synthetic image drift along u", "pixel", "camera warming, tripod creep"),
    "drift_v": V("synthetic image drift along v", "pixel", "camera warming, tripod creep"),
    # world space
    "x": V("world X coordinate", "mm", "horizontal"),
    "y": V("world Y coordinate", "mm", "vertical, along the specimen axis"),
    "z": V("world Z coordinate", "mm", "horizontal"),
    "dx": V("displacement along world X", "mm"),
    "dy": V("displacement along world Y", "mm"),
    "dz": V("displacement along world Z", "mm"),
    "radius": V("distance from the specimen axis", "mm"),
    "theta": V("angle about the specimen axis", "rad", "atan2(x, z)"),
    "Y0": V("initial height of the target or element centre", "mm"),
    "theta0": V("initial angle about the specimen axis", "rad", "atan2(x, z)"),
    "miss_distance": V("ray miss distance at triangulation", "mm"),
    "expected_miss": V(
        "ray miss distance the calibration allows",
        "mm",
        "max(rms_px, 0.1) * (distance to the camera) / (focal length in pixels), "
        "RMS over the views",
    ),
    # the cell's pose refined from the first frame (stereotriax.cellfit)
    "cell_offset_x": V("refined cell axis offset along x", "mm", "at cell_reference_height"),
    "cell_offset_z": V("refined cell axis offset along z", "mm", "at cell_reference_height"),
    "cell_tilt_x": V("refined cell axis tilt toward +x", "degree"),
    "cell_tilt_z": V("refined cell axis tilt toward +z", "degree"),
    **{
        f"cell_{p}_{kind}": V(f"standard error of cell_{p}{what}", unit)
        for p, unit in zip(
            ("offset_x", "offset_z", "tilt_x", "tilt_z"),
            ("mm", "mm", "degree", "degree"),
            strict=True,
        )
        for kind, what in (("stderr", ""), ("data_stderr", " from the photos alone"))
    },
    **{
        f"cell_{p}_confounding": V(
            f"change of cell_{p} an error of the typed water index causes", u
        )
        for p, u in zip(
            ("offset_x", "offset_z", "tilt_x", "tilt_z"),
            ("mm", "mm", "degree", "degree"),
            strict=True,
        )
    },
    **{
        f"cell_{p}_held": V(f"cell_{p} held at the typed value (1) or refined (0)", "1")
        for p in ("offset_x", "offset_z", "tilt_x", "tilt_z")
    },
    "cell_axis_point": V("point of the refined cell axis", "mm", "at cell_reference_height"),
    "cell_axis_direction": V("unit direction of the refined cell axis", "1"),
    "cell_reference_height": V("height at which the cell axis offsets are given", "mm"),
    "cell_residual_px": V("rms reprojection residual of the cell fit", "pixel"),
    "cell_residual_nominal_px": V("rms reprojection residual through the nominal cell", "pixel"),
    "cell_position_stderr": V(
        "rms standard error of the targets' positions from the cell pose", "mm"
    ),
    "cell_fit_targets": V("number of targets the cell fit used", "1"),
    "cell_fit_status": V("cell fit status flag", "1"),
    "miss_ratio_nominal": V("median first-frame miss over expected through the nominal cell", "1"),
    "miss_ratio": V("median first-frame miss over expected through the cell used", "1"),
    "axis_x": V("fitted specimen axis X position", "mm"),
    "axis_z": V("fitted specimen axis Z position", "mm"),
    # strain (fraction, compression positive)
    "eps_a": V("axial strain", "1", "nominal, compression positive"),
    "eps_r": V("radial strain", "1", "nominal, compression positive"),
    "eps_theta": V("circumferential strain", "1", "nominal, compression positive"),
    "eps_v": V("volumetric strain", "1", "compression positive"),
    "eps_s": V("shear (deviatoric) strain", "1", "2/3 (eps_a - eps_r)"),
    "gamma": V("engineering shear strain on the surface", "1"),
    "eps_a_surface": V(
        "axial strain from the surface deformation gradient", "1", "compression positive"
    ),
    "eps_theta_surface": V(
        "circumferential strain from the surface deformation gradient",
        "1",
        "compression positive",
    ),
    "eps_a_regression": V(
        "regression axial strain", "1", "slope of dy against Y0, compression positive"
    ),
    "dy0": V("regression intercept of vertical displacement", "mm"),
    "n_targets": V("number of targets used", "1"),
    "n_points": V("number of samples used", "1"),
    "axis_tilt": V("tilt of the fitted specimen axis from vertical", "rad"),
    "axis_rms": V("rms residual of the specimen axis fit", "mm"),
    # triaxial
    "axial_load": V("axial load", "kN"),
    "ram_displacement": V("axial ram displacement", "mm", "downward positive"),
    "volume_change": V("specimen volume change", "mm3", "expulsion (compression) positive"),
    "cell_pressure": V("cell pressure", "kPa"),
    "pore_pressure": V("pore water pressure", "kPa"),
    "back_pressure": V("back pressure", "kPa"),
    "area_corrected": V("area-corrected cross section", "mm2"),
    "q": V("deviator stress", "kPa"),
    "deviator_stress": V("deviator stress as logged", "kPa"),
    "nu_sec": V(
        "secant Poisson's ratio",
        "1",
        "-(eps_lat - eps_lat0)/(eps_a - eps_a0), eps_lat = (eps_r + eps_theta)/2",
    ),
    "eps_lat": V("lateral strain (eps_r + eps_theta)/2", "1", "compression positive"),
    "p_eff": V("mean effective stress p'", "kPa"),
    "E_sec": V("secant Young's modulus", "MPa"),
    "E_tan": V("tangent Young's modulus", "MPa"),
    "G_sec": V("secant shear modulus", "MPa"),
    "nu": V("Poisson's ratio", "1"),
    "nu_stderr": V("standard error of Poisson's ratio", "1"),
    "sigma1_eff": V("axial effective stress", "kPa"),
    "sigma3_eff": V("radial effective stress", "kPa"),
    "gamma_u": V("undrained shear strain", "1", "1.5 eps_a"),
    "E_sec_std": V("standard deviation of secant Young's modulus in the bin", "MPa"),
    "E0": V("maximum (small-strain) Young's modulus", "MPa"),
    "E0_stderr": V("standard error of E0", "MPa"),
    "eps_ref": V("reference strain of the modified hyperbola", "1"),
    "eps_ref_stderr": V("standard error of eps_ref", "1"),
    "curvature": V("curvature exponent a of the modified hyperbola", "1"),
    "curvature_stderr": V("standard error of the curvature exponent", "1"),
    "bin_lower": V("lower edge of the strain bin", "1"),
    "bin_upper": V("upper edge of the strain bin", "1"),
    "elapsed": V("time since the first frame", "s"),
    # synthetic laboratory (stereotriax.synthetic)
    "colour": V("displayed target colour", "1", "RGB in [0, 1]"),
    "hidden": V("target hidden by a filter-paper strip or the drainage tube", "1"),
    "face_row": V("grid row counted from the face's reference row", "1"),
    "face_col": V("grid column counted from the face's reference column", "1"),
    "visible": V("target seen by the face", "1"),
    "ram_bedding": V("bedding error in the ram displacement", "mm", "synthetic truth"),
    "ram_compliance": V(
        "apparatus compliance error in the ram displacement", "mm", "synthetic truth"
    ),
    "status": V("status flag", "1"),
    "frame_status": V("frame status flag", "1"),
    "ring": V("blob has a hole (ring marker dot)", "1"),
}

# --- status flags -----------------------------------------------------------------


@dataclass(frozen=True)
class StatusFlags:
    """A CF flag set: integer values with space-free meanings."""

    name: str
    meanings: tuple[str, ...]

    @property
    def values(self) -> np.ndarray:
        """The flag values ``0..n-1`` as int8."""
        return np.arange(len(self.meanings), dtype=np.int8)

    def __getattr__(self, item: str) -> int:
        try:
            return self.meanings.index(item)
        except ValueError:
            raise AttributeError(
                f"{self.name} has no flag {item!r}; flags are {self.meanings}"
            ) from None

    def attrs(self) -> dict[str, object]:
        """CF ``flag_values``/``flag_meanings`` attributes for a status variable."""
        return flag_attrs(self)


#: Status flags of each stage. Value 0 is always success.
STATUS: Final[dict[str, StatusFlags]] = {
    # RefractiveCell.trace / project, FlatWindow
    "ray": StatusFlags(
        "ray",
        ("ok", "missed_cell", "total_internal_reflection", "not_converged", "invalid_input"),
    ),
    # triangulate
    "triangulation": StatusFlags(
        "triangulation",
        (
            "ok",
            "too_few_views",
            "parallel_rays",
            "not_converged",
            "behind_camera",
            # rig.Test.measure: the rays miss each other by more than the calibration
            # allows (see docs/reliability.md, "Stereo consistency")
            "large_miss_distance",
        ),
    ),
    # stereotriax.cellfit, per face: the cell's pose refined, or the nominal cell used
    "cell_fit": StatusFlags("cell_fit", ("fitted", "not_fitted")),
    # TargetGrid.detect
    "detection": StatusFlags("detection", ("ok", "unlabelled", "ambiguous")),
    # HybridTracker.track
    "tracking": StatusFlags(
        "tracking", ("tracked", "predicted", "lost", "out_of_view", "corrected")
    ),
    # HybridTracker.track, per frame: frames too flat, saturated or dark to track, and
    # photos the tracker skipped (io.check_series, io.ImageSeries): a corrupt file,
    # another size or camera than frame 0, no photo, no finite pixel
    "frame": StatusFlags(
        "frame",
        ("ok", "flash", "dark", "unreadable", "wrong_size", "wrong_camera", "missing", "no_data"),
    ),
    # stereotriax.subpixel kernels, per target
    "subpixel": StatusFlags(
        "subpixel",
        (
            "ok",
            "not_converged",
            "no_maximum",
            "peak_outside",
            "out_of_window",
            "flat",
            "no_blob",
        ),
    ),
    # stereotriax.eccentricity.dot_offsets, per target and camera
    "eccentricity": StatusFlags(
        "eccentricity",
        ("ok", "too_oblique", "facing_away", "projection_failed", "invalid_input"),
    ),
    # StrainMesh.strains
    "strain": StatusFlags("strain", ("ok", "missing_node", "degenerate")),
    # triaxial.align (test log interpolated to photo times)
    "alignment": StatusFlags("alignment", ("ok", "outside_log", "gap")),
    # triaxial.secant_modulus / tangent_modulus
    "modulus": StatusFlags("modulus", ("ok", "strain_too_small", "missing")),
}

#: Target kinds in TargetGrid.detect.
TARGET_KINDS: Final = StatusFlags(
    "kind", ("plain", "row_reference", "column_reference", "origin", "marker")
)


def flag_attrs(flags: StatusFlags) -> dict[str, object]:
    """Return CF flag attributes for ``flags``.

    Examples
    --------
    >>> flag_attrs(STATUS["ray"])["flag_meanings"]
    'ok missed_cell total_internal_reflection not_converged invalid_input'
    """
    return {
        "long_name": f"{flags.name} status flag",
        "units": "1",
        "flag_values": flags.values,
        "flag_meanings": " ".join(flags.meanings),
    }


def make_dataarray(name: str, data, dims, *, coords=None) -> xr.DataArray:
    """Build a DataArray named ``name`` with its registered attributes.

    Raises
    ------
    KeyError
        If ``name`` is not in :data:`VARIABLES` (register it there first).
    """
    if name not in VARIABLES:
        raise KeyError(f"variable {name!r} is not in stereotriax.vocabulary.VARIABLES")
    return xr.DataArray(data, dims=dims, coords=coords, name=name, attrs=VARIABLES[name].attrs)


def annotate(ds: xr.Dataset | xr.DataArray, **flags: StatusFlags):
    """Restore ``long_name``/``units`` attributes from the registry.

    Variables and coordinates whose names are registered get their attributes back
    (existing extra attributes are kept); status variables named in ``flags`` get
    CF flag attributes. Returns a shallow copy; the input is not modified.

    Examples
    --------
    >>> ds = xr.Dataset({"u": ("target", [1.0, 2.0])})
    >>> annotate(ds)["u"].attrs["units"]
    'pixel'
    """
    out = ds.copy(deep=False)
    if isinstance(out, xr.DataArray):
        if out.name in VARIABLES:
            out.attrs = {**out.attrs, **VARIABLES[out.name].attrs}
        return out
    for name in list(out.variables):
        if name in flags:
            out[name].attrs = {**out[name].attrs, **flag_attrs(flags[name])}
        elif name in VARIABLES:
            out[name].attrs = {**out[name].attrs, **VARIABLES[name].attrs}
    return out
