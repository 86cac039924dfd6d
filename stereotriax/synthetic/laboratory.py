"""The laboratory as it is, apart from the nominal one its user types.

A user types a nominal laboratory: the cell's radii and indices (``1.33`` for the
water), its axis where the calibration sheet put it, cameras without distortion
until told otherwise, a test log taken at its word. The real one departs from it:
the cell is lifted off to set up the specimen and put back a little off and
tilted; its wall is not the catalogue's; its water is warmer than the handbook's
20 degC and the camera sees it in green light, not the sodium line; the wall swells
under the cell pressure; the zoom lens distorts, the optics blur, the corners of the
frame are darker, the room light drifts and a lamp leaves a bright stripe on the
acrylic; the camera clocks disagree; the log's ram carries its bedding and noise.

:class:`Laboratory` describes those departures; the renderer
(:func:`~stereotriax.synthetic.render_series`, :func:`~stereotriax.synthetic.render_calibration`)
and the project writers (:func:`stereotriax.demo.make_project`) take one and render
the *actual* laboratory, while the configuration files they write hold only the
nominal values. :meth:`Laboratory.ideal` departs in nothing and renders exactly what
the renderer did before laboratories existed; :meth:`Laboratory.typical` is a named
preset of typical magnitudes, each with its source or reasoning.

Frames and times
----------------
The world frame is the calibration sheet's: at calibration the cell stands where
the nominal cell says (the sheet, wrapped on its actual outer surface, defines the
frame). ``cell_offset`` and ``cell_tilt`` are the cell's re-seating after
calibration, so the calibration photos see the cell as it was, the test photos as
it is. The specimen stands on the pedestal, at the world origin. Times ``t`` are
seconds since the first test photo (the calibration photos are taken at ``t = 0``
of their own, before the cell is filled and pressurised: no water, no pressure, no
lighting drift).

Order of the image effects (physical): the rendered scene is lit by the room
(``lighting_drift``, ``lighting_gradient``), the lamp's reflection off the wall is
added (``highlight``), the lens darkens the corners (``vignetting``), then the
camera (``camera_noise``: flicker, blur, shot and read noise, 8 bits, JPEG).
"""

from __future__ import annotations

import dataclasses
import functools
import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from types import MappingProxyType

import numpy as np

from .. import media
from .noise import CameraNoise
from .stages import Apparatus

__all__ = ["DEPARTURES", "CameraDeparture", "Highlight", "Laboratory"]


@dataclass(frozen=True, kw_only=True)
class CameraDeparture:
    """How one actual camera departs from the nominal one.

    Parameters
    ----------
    distortion : tuple of float or None
        OpenCV's Brown-Conrady coefficients ``(k1, k2, p1, p2, k3)`` of the lens
        (undistorted -> distorted, as :class:`~stereotriax.camera.PinholeCamera`
        takes them); None: no distortion.
    clock_offset : float
        Seconds the camera's clock is ahead of the log's: added to the EXIF times.
    """

    distortion: tuple[float, float, float, float, float] | None = None
    clock_offset: float = 0.0

    def __post_init__(self):
        if self.distortion is not None:
            d = tuple(float(x) for x in self.distortion)
            if len(d) != 5 or not all(math.isfinite(x) for x in d):
                raise ValueError(
                    f"distortion must be 5 finite numbers (k1, k2, p1, p2, k3) or None; "
                    f"got {self.distortion!r}"
                )
            object.__setattr__(self, "distortion", d)
        if not math.isfinite(self.clock_offset):
            raise ValueError(f"clock_offset must be finite seconds; got {self.clock_offset!r}")


@dataclass(frozen=True, kw_only=True)
class Highlight:
    """A distant vertical lamp (a window, a fluorescent tube) mirrored in the cell wall.

    Each pixel whose ray meets the wall's outer surface is brightened by the lamp's
    radiance in the mirror direction: ``intensity * exp(-delta^2 / (2 sigma^2))``
    with ``delta`` the horizontal angle between the reflected ray and the lamp's
    direction and ``sigma`` from the lamp's angular size (its FWHM). The lamp reaches
    over the whole height, so the highlight is a band down the image.

    Parameters
    ----------
    azimuth_deg : float
        Direction of the lamp seen from the cell axis: world ``theta = atan2(x, z)``
        in degrees (the Front face is at 180).
    angular_size_deg : float
        The lamp's angular width seen from the cell (FWHM), degrees.
    intensity : float
        Added linear intensity at the band's centre (1 = white).
    """

    azimuth_deg: float
    angular_size_deg: float = 3.0
    intensity: float = 0.5

    def __post_init__(self):
        if not math.isfinite(self.azimuth_deg):
            raise ValueError(f"azimuth_deg must be finite; got {self.azimuth_deg!r}")
        if not 0 < self.angular_size_deg < 90:
            raise ValueError(
                f"angular_size_deg must be in (0, 90) degrees; got {self.angular_size_deg!r}"
            )
        if not 0 <= self.intensity <= 10:
            raise ValueError(f"intensity must be in [0, 10]; got {self.intensity!r}")

    @property
    def direction(self) -> np.ndarray:
        """Unit horizontal vector from the cell toward the lamp, (3,)."""
        a = math.radians(self.azimuth_deg)
        return np.array([math.sin(a), 0.0, math.cos(a)])

    @property
    def sigma(self) -> float:
        """Standard deviation of the lamp's angular profile, rad."""
        return math.radians(self.angular_size_deg) / (2.0 * math.sqrt(2.0 * math.log(2.0)))


#: The departures by name, each the fields (``camera_noise.x`` for a field of the
#: camera noise) that :meth:`Laboratory.only` takes from a laboratory.
DEPARTURES: Mapping[str, tuple[str, ...]] = MappingProxyType(
    {
        "cell_pose": ("cell_offset", "cell_tilt"),
        "cell_radii": ("outer_radius_error", "wall_thickness_error"),
        "print_scale": ("print_scale",),
        "wall_pressure": ("wall_modulus", "wall_poisson"),
        "water": ("water_temperature", "water_warming", "wavelength_nm"),
        "wall_index": ("wall_index",),
        "distortion": ("cameras.distortion",),
        "clocks": ("cameras.clock_offset",),
        "blur": ("camera_noise.psf_sigma",),
        "camera_noise": (
            "camera_noise.full_well",
            "camera_noise.read_noise",
            "camera_noise.flicker",
            "camera_noise.drift_rate",
        ),
        "jpeg": ("camera_noise.jpeg_quality",),
        "vignetting": ("vignetting",),
        "lighting": ("lighting_drift", "lighting_gradient"),
        "highlight": ("highlight",),
        "log": ("apparatus", "log_noise", "thermometer_noise"),
    }
)


@dataclass(frozen=True, kw_only=True)
class Laboratory:
    """The actual laboratory: how it departs from the nominal one the user types.

    Every default departs in nothing (:meth:`ideal`); :meth:`typical` is the preset
    of typical magnitudes. See the module docstring for the frames and times.

    Parameters
    ----------
    name : str
        Named in summaries and benchmark tables ("ideal", "typical", ...).
    cell_offset : (float, float)
        Shift of the cell axis at test time from its calibration position, along
        world ``x`` and ``z``, mm (at the cell base, ``y = 0``).
    cell_tilt : (float, float)
        Lean of the cell axis at test time toward ``+x`` and toward ``+z``, degrees,
        about the base.
    outer_radius_error, wall_thickness_error : float
        Actual minus nominal outer radius and wall thickness, mm (the calibration
        sheet is wrapped on the actual outer surface; the CSV says nominal).
    print_scale : float
        The printed calibration sheet's scale (1: printed at 100 %; a printer scales
        by up to +-0.2 %): its dots are this much farther apart than its CSV says.
    wall_modulus : float or None
        Young's modulus of the wall, MPa: the wall's radii follow the cell pressure
        of the log (Lame, :func:`stereotriax.media.lame_radii`; zero at calibration).
        None: a rigid wall.
    wall_poisson : float
        Poisson's ratio of the wall.
    water_temperature : float or None
        Temperature of the cell water at the first test photo, degC: the water's
        index is IAPWS's (:func:`stereotriax.media.water_index`) at
        ``wavelength_nm``, frame by frame. None: the nominal index.
    water_warming : float
        Rise of the water temperature, K per hour.
    wavelength_nm : float
        The wavelength at which the cameras see (for the water's index).
    wall_index : float or None
        The wall's actual index (None: the nominal).
    cameras : mapping of str to CameraDeparture
        Per camera name: lens distortion and clock offset.
    other_cameras : CameraDeparture
        For cameras not named in ``cameras``.
    camera_noise : CameraNoise
        Optical blur (``psf_sigma``), sensor noise, flicker, drift and JPEG quality
        of every camera (:class:`~stereotriax.synthetic.noise.CameraNoise`).
    vignetting : float
        Relative loss of light at the frame's farthest corner: the lens's gain is
        ``1 - vignetting (r / r_corner)^2``, ``r`` the distance to the principal point.
    lighting_drift : float
        Relative change of the room light per hour of the test (uniform).
    lighting_gradient : float
        Relative change per hour of a left-right gradient of the light: the gain at
        the image's right edge minus that at the principal point.
    highlight : Highlight or None
        A lamp mirrored in the wall's outer surface (test photos only: the
        calibration sheet is matte paper).
    apparatus : Apparatus
        Bedding, compliance and noise levels of the test log
        (:class:`~stereotriax.synthetic.stages.Apparatus`).
    log_noise : bool
        Whether the log carries the apparatus' noise.
    thermometer_noise : float
        Standard deviation of the logged water temperature, K.
    """

    name: str = "custom"
    cell_offset: tuple[float, float] = (0.0, 0.0)
    cell_tilt: tuple[float, float] = (0.0, 0.0)
    outer_radius_error: float = 0.0
    wall_thickness_error: float = 0.0
    print_scale: float = 1.0
    wall_modulus: float | None = None
    wall_poisson: float = media.ACRYLIC_POISSON
    water_temperature: float | None = None
    water_warming: float = 0.0
    wavelength_nm: float = 589.3
    wall_index: float | None = None
    cameras: Mapping[str, CameraDeparture] = field(default_factory=dict)
    other_cameras: CameraDeparture = field(default_factory=CameraDeparture)
    camera_noise: CameraNoise = field(default_factory=CameraNoise)
    vignetting: float = 0.0
    lighting_drift: float = 0.0
    lighting_gradient: float = 0.0
    highlight: Highlight | None = None
    apparatus: Apparatus = field(default_factory=Apparatus)
    log_noise: bool = False
    thermometer_noise: float = 0.0

    def __post_init__(self):
        for name in ("cell_offset", "cell_tilt"):
            v = tuple(float(x) for x in getattr(self, name))
            if len(v) != 2 or not all(math.isfinite(x) for x in v):
                raise ValueError(f"{name} must be two finite numbers; got {getattr(self, name)!r}")
            object.__setattr__(self, name, v)
        if max(abs(x) for x in self.cell_tilt) >= 10:
            raise ValueError(f"cell_tilt must be below 10 degrees; got {self.cell_tilt!r}")
        for name in ("outer_radius_error", "wall_thickness_error", "water_warming"):
            if not math.isfinite(getattr(self, name)):
                raise ValueError(f"{name} must be finite; got {getattr(self, name)!r}")
        if not (math.isfinite(self.print_scale) and 0.9 <= self.print_scale <= 1.1):
            raise ValueError(f"print_scale must be within 0.9..1.1; got {self.print_scale!r}")
        if self.wall_modulus is not None and not self.wall_modulus > 0:
            raise ValueError(
                f"wall_modulus must be positive MPa or None; got {self.wall_modulus!r}"
            )
        if self.water_temperature is not None and not 0 <= self.water_temperature <= 40:
            raise ValueError(
                f"water_temperature must be within 0..40 degC or None; got "
                f"{self.water_temperature!r}"
            )
        if not 0 <= self.vignetting < 1:
            raise ValueError(f"vignetting must be in [0, 1); got {self.vignetting!r}")
        for name in ("lighting_drift", "lighting_gradient", "thermometer_noise"):
            v = getattr(self, name)
            if not math.isfinite(v) or (name == "thermometer_noise" and v < 0):
                raise ValueError(f"{name} must be finite (and noise >= 0); got {v!r}")
        for k, v in self.cameras.items():
            if not isinstance(v, CameraDeparture):
                raise TypeError(
                    f"cameras[{k!r}] must be a CameraDeparture; got {type(v).__name__}"
                )
        object.__setattr__(self, "cameras", MappingProxyType(dict(self.cameras)))
        for name, cls in (("camera_noise", CameraNoise), ("apparatus", Apparatus)):
            if not isinstance(getattr(self, name), cls):
                raise TypeError(f"{name} must be a {cls.__name__}")

    # --- presets ------------------------------------------------------------------

    @classmethod
    def ideal(cls) -> Laboratory:
        """The laboratory exactly as its configuration says.

        Renders bit for bit what the renderer did without a laboratory: the
        nominal cell where the sheet put it, cameras without distortion, the camera
        noise ``CameraNoise()`` (no blur, JPEG 95), even light, and the log of
        ``Apparatus()`` (its 5 um bedding and compliance, as every stage has)
        without noise.
        """
        return cls(name="ideal")

    @classmethod
    def typical(cls, **changes) -> Laboratory:
        """A laboratory departing as real ones do, by typical magnitudes.

        Parameters
        ----------
        **changes
            Fields to override.

        Notes
        -----
        Each magnitude and its source or reasoning:

        * ``cell_offset = (0.5, -0.3)`` mm, ``cell_tilt = (0.1, -0.1)`` degrees: the
          acrylic cylinder sits in the base's O-ring groove with a radial play of a
          few tenths of a millimetre and is tightened down by tie rods; a lean of
          0.1 degrees is 0.5 mm over a 300 mm cylinder. Issue 21 measured the run
          with 0.5 mm sideways and 0.3 mm toward the (front) cameras (``-z``).
        * ``outer_radius_error = 0.2``, ``wall_thickness_error = -0.3`` mm: cast
          acrylic tube is sold to about +-0.5 % on the diameter (+-0.7 mm at 266 mm)
          and +-10 % on the wall (+-1.8 mm at 18 mm); a machined cell is closer.
        * ``print_scale`` stays 1: a printer scales by up to +-0.2 %, which the photos
          cannot tell from the wrap radius (:mod:`stereotriax.sheetfit`); the user
          measures the sheet's scale bar. ``typical(print_scale=1.002)`` renders the
          printer's worst case; :meth:`departures` of the preset leave it out.
        * ``wall_modulus = 3000`` MPa, ``wall_poisson = 0.37``: cast acrylic data
          sheets (2.4-3.3 GPa, 0.35-0.40); the paper's cell deflects about 0.005 mm
          per 100 kPa (Lame gives 0.026 mm on the radius).
        * ``water_temperature = 22`` degC rising ``0.1`` K/h: a laboratory held at
          20 +- 2 degC, the cell warmed by the press motor and lights; a multi-day
          test sees 1-3 K.
        * ``wavelength_nm = 550``: grey images of a colour camera under white light
          weigh the spectrum near the photopic peak (555 nm); the typed 1.33 is the
          sodium-line handbook value (1.3330 at 20 degC).
        * ``wall_index = acrylic_index(550 nm) = 1.4926`` (Sultanova et al. 2009)
          against the typed 1.49.
        * distortion: ``k1`` of -0.027 to -0.030 with ``k2`` about 0.01 and
          decentring ``p1, p2`` of 1e-4 to 2e-4: a 24 mm-equivalent compact zoom at
          its wide end shows 1-3 % barrel distortion at the frame's corner
          (-0.03 gives 2.0 % at the corner of the portrait frame); issue 21's
          hidden laboratory used ``k1 = -0.03``.
        * clocks: +2.0 s and -1.0 s (others +0.5 s): camera clocks set by hand agree
          to seconds and drift by about 20 ppm (1.7 s a day).
        * ``camera_noise = CameraNoise.paper(psf_sigma=0.8, jpeg_quality=92)``: the
          paper's camera noise (full well, read noise, 0.3 % flicker, 0.05 px/h
          drift; see :meth:`CameraNoise.paper`) with a system blur of 0.8 px (lens
          at f/5.6-8, the Bayer demosaicing and the anti-alias filter: 0.6-1 px)
          and the "fine" JPEG setting of compact cameras (quality about 90-95).
        * ``vignetting = 0.3``: a compact zoom stopped down loses a third to half a
          stop at the wide end's corners.
        * ``lighting_drift = -0.02``, ``lighting_gradient = 0.02`` per hour: daylight
          through a window changes by several per cent an hour and from one side.
        * ``highlight``: a lamp 35 degrees to the left of the Front face's axis,
          3 degrees wide (a 10 cm tube at 2 m), adding 0.5 of white at the band's
          centre (acrylic reflects 4 % at normal incidence; the lamp is some ten
          times brighter than the lit membrane).
        * ``apparatus = Apparatus(bedding=0.02, bedding_load=0.05)`` with noise:
          external axial displacement carries bedding and seating errors of tens of
          micrometres at the start of loading (Jardine, Symes and Burland, 1984,
          Geotechnique 34, 323), closing as the load builds; the load, ram, volume
          and pressure noise are the apparatus' resolutions.
        * ``thermometer_noise = 0.05`` K: a PT100 in the cell read to 0.1 K.
        """
        k1s = {"front_left": -0.030, "front_right": -0.027}
        ps = {"front_left": (2e-4, -1e-4), "front_right": (-1e-4, 2e-4)}
        clocks = {"front_left": 2.0, "front_right": -1.0}
        cams = {
            n: CameraDeparture(
                distortion=(k1s[n], 0.01 if n == "front_left" else 0.008, *ps[n], 0.0),
                clock_offset=clocks[n],
            )
            for n in k1s
        }
        opts = {
            "name": "typical",
            "cell_offset": (0.5, -0.3),
            "cell_tilt": (0.1, -0.1),
            "outer_radius_error": 0.2,
            "wall_thickness_error": -0.3,
            "wall_modulus": media.ACRYLIC_YOUNGS_MODULUS_MPA,
            "wall_poisson": media.ACRYLIC_POISSON,
            "water_temperature": 22.0,
            "water_warming": 0.1,
            "wavelength_nm": 550.0,
            "wall_index": float(media.acrylic_index(wavelength_nm=550.0)),
            "cameras": cams,
            "other_cameras": CameraDeparture(
                distortion=(-0.028, 0.009, 0.0, 0.0, 0.0), clock_offset=0.5
            ),
            "camera_noise": CameraNoise.paper(psf_sigma=0.8, jpeg_quality=92),
            "vignetting": 0.3,
            "lighting_drift": -0.02,
            "lighting_gradient": 0.02,
            "highlight": Highlight(azimuth_deg=145.0, angular_size_deg=3.0, intensity=0.5),
            "apparatus": Apparatus(bedding=0.02, bedding_load=0.05),
            "log_noise": True,
            "thermometer_noise": 0.05,
        }
        opts.update(changes)
        return cls(**opts)

    @classmethod
    def named(cls, name) -> Laboratory:
        """:meth:`ideal` or :meth:`typical` by name; a Laboratory is returned as it is."""
        if isinstance(name, Laboratory):
            return name
        presets = {"ideal": cls.ideal, "typical": cls.typical}
        if name not in presets:
            raise ValueError(
                f"laboratory must be one of {sorted(presets)} or a Laboratory; got {name!r}"
            )
        return presets[name]()

    def only(self, *departures: str, name: str | None = None) -> Laboratory:
        """The ideal laboratory with just some of this one's departures.

        Parameters
        ----------
        *departures : str
            Names from :data:`DEPARTURES` (e.g. ``"cell_pose"``, ``"distortion"``).
        name : str, optional
            The new laboratory's name (default the departures joined by "+").

        Examples
        --------
        >>> Laboratory.typical().only("cell_pose").cell_offset
        (0.5, -0.3)
        """
        ideal = Laboratory.ideal()
        top, noise, cams = {}, {}, set()
        for d in departures:
            if d not in DEPARTURES:
                raise ValueError(f"departure must be one of {sorted(DEPARTURES)}; got {d!r}")
            for f in DEPARTURES[d]:
                head, _, sub = f.partition(".")
                if head == "camera_noise":
                    noise[sub] = getattr(self.camera_noise, sub)
                elif head == "cameras":
                    cams.add(sub)
                else:
                    top[head] = getattr(self, head)

        def pick(dep: CameraDeparture) -> CameraDeparture:
            return CameraDeparture(**{k: getattr(dep, k) for k in cams})

        if cams:
            top["cameras"] = {n: pick(c) for n, c in self.cameras.items()}
            top["other_cameras"] = pick(self.other_cameras)
        if noise:
            top["camera_noise"] = ideal.camera_noise.replace(**noise)
        return dataclasses.replace(ideal, name=name or "+".join(departures) or "ideal", **top)

    # --- the actual cell, cameras and sheet ------------------------------------------

    @property
    def distorts(self) -> bool:
        """Whether any camera's lens distorts."""
        deps = [*self.cameras.values(), self.other_cameras]
        return any(d.distortion is not None and any(d.distortion) for d in deps)

    def camera_departure(self, name: str) -> CameraDeparture:
        """The departure of camera ``name`` (``other_cameras`` if not named)."""
        return self.cameras.get(name, self.other_cameras)

    def camera(self, name: str, nominal):
        """The actual camera ``name``: the nominal one with its lens distortion."""
        dist = self.camera_departure(name).distortion
        return nominal if dist is None else dataclasses.replace(nominal, dist=dist)

    def clock_offset(self, name: str) -> float:
        """Seconds camera ``name``'s clock is ahead of the log's."""
        return float(self.camera_departure(name).clock_offset)

    def water_temperature_at(self, t) -> np.ndarray | None:
        """Water temperature (degC) at photo times ``t`` (s); None without one."""
        if self.water_temperature is None:
            return None
        return self.water_temperature + self.water_warming * np.asarray(t, float) / 3600.0

    def calibration_cell(self, nominal):
        """The cell at calibration: actual radii, unpressurised, where the sheet put it."""
        return self._cell(nominal, 0.0, 0.0, pose=False)

    def test_cell(self, nominal, t: float = 0.0, pressure_kpa: float = 0.0):
        """The actual cell at test time ``t`` (s) under cell pressure ``pressure_kpa``.

        Re-seated (``cell_offset``, ``cell_tilt``), with the actual radii expanded by
        the pressure (Lame, if ``wall_modulus``), the wall's actual index and the
        water's at its temperature at ``t``. The nominal cell itself when nothing
        departs.
        """
        return self._cell(nominal, t, pressure_kpa, pose=True)

    def _cell(self, nominal, t, pressure_kpa, *, pose: bool):
        if nominal is None:
            return None
        changes = {}
        outer = nominal.outer_radius + self.outer_radius_error
        inner = nominal.inner_radius + self.outer_radius_error - self.wall_thickness_error
        if self.wall_modulus is not None and pressure_kpa:
            outer, inner = media.lame_radii(
                outer,
                inner,
                pressure_kpa,
                youngs_modulus_mpa=self.wall_modulus,
                poisson=self.wall_poisson,
            )
        if (outer, inner) != (nominal.outer_radius, nominal.inner_radius):
            changes.update(outer_radius=float(outer), inner_radius=float(inner))
        if self.wall_index is not None:
            changes["n_wall"] = float(self.wall_index)
        if self.water_temperature is not None and pose:
            temp = float(self.water_temperature_at(t))
            changes["n_water"] = float(media.water_index(temp, wavelength_nm=self.wavelength_nm))
        if pose and (any(self.cell_offset) or any(self.cell_tilt)):
            p = np.asarray(nominal.axis_point) + np.array(
                [self.cell_offset[0], 0.0, self.cell_offset[1]]
            )
            tx, tz = (math.tan(math.radians(a)) for a in self.cell_tilt)
            d = np.asarray(nominal.axis_direction) + np.array([tx, 0.0, tz])
            changes.update(axis_point=tuple(p), axis_direction=tuple(d))
        return dataclasses.replace(nominal, **changes) if changes else nominal

    def wrapped_sheet(self, sheet):
        """The printed :class:`~stereotriax.sheet.CalibrationSheet` as wrapped on the cell.

        The same paper (same dots, same name) printed at :attr:`print_scale` (its
        pitch, dots and margin scaled; placed with its reference row at the typed
        height and its reference column at the typed angle) on the actual outer
        radius: its dots' true coordinates; the CSV written from ``sheet`` keeps the
        nominal ones.
        """
        if not self.outer_radius_error and self.print_scale == 1.0:
            return sheet
        s = self.print_scale
        return dataclasses.replace(
            sheet,
            outer_radius=sheet.outer_radius + self.outer_radius_error,
            pitch=sheet.pitch * s,
            dot_diameter=sheet.dot_diameter * s,
            margin=sheet.margin * s,
        )

    # --- light ------------------------------------------------------------------------

    def light(self, image, camera, t: float = 0.0, *, cell=None, test: bool = True):
        """The scene's linear image as the light and the lens deliver it to the sensor.

        Parameters
        ----------
        image : (h, w, 3) array
            A noise-free rendering (linear RGB in [0, 1]) by ``camera``.
        camera : PinholeCamera
            The actual camera.
        t : float
            Seconds since the first test photo (the lighting drift).
        cell : RefractiveCell, optional
            The actual cell (the highlight is on its outer surface).
        test : bool
            A test photo (lighting drift and highlight) or a calibration photo
            (vignetting only).

        Returns
        -------
        numpy.ndarray
            float32, same shape; ``image`` itself when nothing applies.
        """
        h, w = image.shape[:2]
        hours = float(t) / 3600.0
        out = image
        if test and (self.lighting_drift or self.lighting_gradient) and hours:
            gain = (1.0 + self.lighting_drift * hours) * (
                1.0 + self.lighting_gradient * hours * (np.arange(w) - camera.cx) / (0.5 * w)
            )
            out = out * gain.astype(np.float32)[None, :, None]
        if test and self.highlight is not None and cell is not None:
            # keyed by the radius to 0.01 mm: the wall swells by micrometres with the
            # cell pressure frame by frame, which moves the band by far less than a pixel
            band = _highlight_band(
                camera, cell.axis_point, cell.axis_direction, round(cell.outer_radius, 2),
                self.highlight, (w, h),
            )  # fmt: skip
            out = out + band[:, :, None]
        if self.vignetting:
            out = out * _vignette(camera.cx, camera.cy, w, h, self.vignetting)[:, :, None]
        return out.astype(np.float32, copy=False)

    def actual_rig(self, rig):
        """``rig`` with its actual cameras (lens distortion); the cell stays nominal.

        The cell of a photo is :meth:`calibration_cell` or :meth:`test_cell`.
        """
        from .rig import Face, Rig

        faces = tuple(
            Face(name=f.name, cameras={n: self.camera(n, c) for n, c in f.cameras.items()})
            for f in rig.faces
        )
        return Rig(faces=faces, cell=rig.cell, scale=rig.scale)

    def departures(self) -> list[str]:
        """Names of the :data:`DEPARTURES` in which this laboratory differs from the ideal."""
        ideal = Laboratory.ideal()
        return [d for d in DEPARTURES if self.only(d) != ideal.only(d)]


@functools.lru_cache(maxsize=4)
def _vignette(cx: float, cy: float, w: int, h: int, amount: float) -> np.ndarray:
    """The lens's relative illumination ``1 - amount (r / r_corner)^2``, (h, w) float32."""
    u = np.arange(w) - cx
    v = np.arange(h) - cy
    r_c2 = max((x * x + y * y) for x in (-cx, w - 1 - cx) for y in (-cy, h - 1 - cy))
    g = 1.0 - amount * (v[:, None] ** 2 + u[None, :] ** 2) / r_c2
    g = g.astype(np.float32)
    g.flags.writeable = False
    return g


@functools.lru_cache(maxsize=4)
def _highlight_band(camera, axis_point, axis_direction, R, highlight: Highlight, size):
    """The lamp's mirror image in the wall's outer surface (radius ``R``), (h, w) float32.

    Every pixel's ray (in air) is met with the outer cylinder; reflected about the
    surface normal, its horizontal angle to the lamp's direction sets the radiance.
    Rows are done in blocks to bound the memory. Cached by the outer surface alone
    (the water's index changes frame by frame, the band does not).
    """
    w, h = size
    out = np.zeros((h, w), dtype=np.float32)
    a = np.asarray(axis_direction)
    p0 = np.asarray(axis_point)
    L = highlight.direction
    Lh = np.array([L[0], L[2]])
    sig = highlight.sigma
    u = np.arange(w, dtype=np.float64)
    step = max(1, 2_000_000 // (3 * w))
    for v0 in range(0, h, step):
        v = np.arange(v0, min(h, v0 + step), dtype=np.float64)
        uv = np.stack(np.meshgrid(u, v), axis=-1).reshape(-1, 2)
        o, d = camera.rays(uv)
        # ray-cylinder: |(o + s d - p0) x a|^2 = R^2, nearest root in front
        wo = o - p0
        wp = wo - (wo @ a)[:, None] * a
        dp = d - (d @ a)[:, None] * a
        A = np.einsum("ij,ij->i", dp, dp)
        B = np.einsum("ij,ij->i", wp, dp)
        C = np.einsum("ij,ij->i", wp, wp) - R * R
        with np.errstate(invalid="ignore", divide="ignore"):
            s = (-B - np.sqrt(B * B - A * C)) / A
        hit = np.isfinite(s) & (s > 0)
        x = wp[hit] + s[hit, None] * dp[hit]
        n = x / np.linalg.norm(x, axis=-1, keepdims=True)
        dd = d[hit]
        r = dd - 2.0 * np.einsum("ij,ij->i", dd, n)[:, None] * n
        rh = r[:, [0, 2]]
        rh /= np.linalg.norm(rh, axis=-1, keepdims=True)
        delta = np.arctan2(rh[:, 0] * Lh[1] - rh[:, 1] * Lh[0], rh @ Lh)
        val = np.zeros(uv.shape[0])
        val[hit] = highlight.intensity * np.exp(-0.5 * (delta / sig) ** 2)
        out[v0 : v0 + v.size] = val.reshape(v.size, w)
    out.flags.writeable = False
    return out
