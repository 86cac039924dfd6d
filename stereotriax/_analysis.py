"""The results of a run and the analysis after the points.

:class:`~stereotriax.rig.Measurement` (imported from :mod:`stereotriax.rig`) holds what
:meth:`~stereotriax.rig.Test.measure` found, writes and reads it as one netCDF file,
and its :meth:`~stereotriax.rig.Measurement.analyse` runs :func:`analyse`: the
regression axial strains over the specimen height, the face averages of the element
strains, the global strains and deviator stress from the test log
(:mod:`stereotriax.triaxial`), secant moduli and Poisson's ratios per strain source,
and the stiffness degradation curves.
"""

from __future__ import annotations

import logging
import warnings
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import xarray as xr

from stereotriax import io, triaxial
from stereotriax.errors import ResultsReadError
from stereotriax.strain import face_average, regression_axial_strain
from stereotriax.vocabulary import STATUS, annotate

log = logging.getLogger("stereotriax.rig")


def regression_strains(
    points: xr.Dataset, *, height: float | None = None, mid_height: float | None = None
) -> xr.Dataset:
    """Regression axial strain over the whole height and its middle third, by face."""
    return xr.concat(
        [
            regression_axial_strain(
                points, domain=d, specimen_height=height, mid_height=mid_height
            ).expand_dims(domain=[d])
            for d in ("whole", "middle_third")
        ],
        "domain",
        combine_attrs="drop_conflicts",
    )


_SOURCES = ("local_whole", "local_middle_third", "external")
#: Axial strain increments below this (0.01 %) give no secant Poisson's ratio (NaN):
#: near the strain resolution (about 1e-5 at 1/4 of the paper's resolution) the ratio
#: of two strains is noise.
_NU_MIN_STRAIN = 1e-4


def _face_averages(strains: xr.Dataset, axial: xr.Dataset) -> xr.Dataset:
    avg = face_average(strains)
    avg = avg.drop_vars([v for v in ("Y0", "theta0") if v in avg])
    if "eps_r" in avg and "eps_theta" in avg:
        avg["eps_lat"] = ("time", 0.5 * (avg["eps_r"].values + avg["eps_theta"].values))
    reg = face_average(axial)["eps_a"].assign_coords(domain=axial["domain"].values)
    avg["eps_a_regression"] = reg.transpose("domain", "time")
    return annotate(avg)


def _deviator(aligned: xr.Dataset, gs: xr.Dataset | None, diameter) -> np.ndarray | None:
    if gs is not None and "q" in gs:
        return gs["q"].values
    if "deviator_stress" in aligned:
        return aligned["deviator_stress"].values
    if "axial_load" in aligned and diameter is not None:
        log.warning(
            "q = axial load / initial area: the log lacks ram_displacement or "
            "volume_change, so the area is not corrected"
        )
        return triaxial.q(aligned["axial_load"].values, np.pi * float(diameter) ** 2 / 4.0)
    return None


def _global(test_log, times, height, diameter, reference, max_gap):
    aligned = triaxial.align(test_log, times, max_gap=max_gap)
    gs = None
    if height is not None and diameter is not None:
        if "ram_displacement" in aligned and "volume_change" in aligned:
            gs = triaxial.global_strains(aligned, H0=height, D0=diameter, reference=reference)
        else:
            log.warning("no global strains: the test log lacks ram_displacement or volume_change")
    q = _deviator(aligned, gs, diameter)
    out = aligned if gs is None else xr.merge([aligned, gs], combine_attrs="override")
    if q is not None and "q" not in out:
        out["q"] = ("time", np.asarray(q, dtype=float))
    if gs is not None:
        out.attrs.update(H0=float(height), D0=float(diameter))
    return annotate(out, status=STATUS["alignment"]), q


def _stiffness(average: xr.Dataset, gs, q, reference: int, frames: int = 1) -> xr.Dataset:
    reg = average["eps_a_regression"]
    strains = {
        "local_whole": reg.sel(domain="whole").values,
        "local_middle_third": reg.sel(domain="middle_third").values,
    }
    if gs is not None and "H0" in gs.attrs:
        strains["external"] = gs["eps_a"].values
    time = average["time"]
    ds = xr.Dataset(coords={"time": time})
    if q is not None:
        parts = [
            triaxial.secant_modulus(q, e, start=reference, start_frames=frames)
            for e in strains.values()
        ]
        for name in ("E_sec", "eps_a", "status"):
            ds[name] = (("source", "time"), np.stack([p[name].values for p in parts]))
        ds["q"] = ("time", parts[0]["q"].values)
        ds = ds.assign_coords(source=list(strains))
    e = strains["local_whole"]
    if "eps_lat" in average:
        lat = average["eps_lat"].values
        zero = slice(reference, reference + frames)
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", RuntimeWarning)  # an all-NaN zero gives NaN
            de, dl = e - np.nanmean(e[zero]), lat - np.nanmean(lat[zero])
        with np.errstate(invalid="ignore", divide="ignore"):
            ds["nu_sec"] = ("time", np.where(np.abs(de) >= _NU_MIN_STRAIN, -dl / de, np.nan))
        use = np.isfinite(de) & np.isfinite(dl)
        nu = nu_se = np.nan
        if use.sum() >= 3:
            fit = triaxial.poisson_ratio(de[use], dl[use], measure="log")
            nu, nu_se = float(fit["nu"]), float(fit["nu_stderr"])
        ds["nu"], ds["nu_stderr"] = nu, nu_se
    return annotate(ds, status=STATUS["modulus"])


def _degradation(stiffness: xr.Dataset, q, bins_per_decade: int) -> xr.Dataset | None:
    if q is None or "E_sec" not in stiffness:
        return None
    curves = []
    for src in stiffness["source"].values:
        eps = stiffness["eps_a"].sel(source=src).values
        try:
            d = triaxial.degradation_curve(
                [(eps, stiffness["q"].values)], bins_per_decade=bins_per_decade
            )
        except ValueError as exc:  # no loading sample above the smallest strain bin
            log.info("no degradation curve for %s: %s", src, exc)
            continue
        k = np.round(np.log10(d["bin_lower"].values) * bins_per_decade).astype(np.int64)
        d = d.drop_vars(["bin_lower", "bin_upper"]).assign_coords(bin=k)
        curves.append(d.expand_dims(source=[str(src)]))
    if not curves:
        return None
    out = xr.concat(curves, "source", join="outer", fill_value={"n_points": 0})
    k = out["bin"].values
    out = out.assign_coords(
        bin_lower=("bin", 10.0 ** (k / bins_per_decade)),
        bin_upper=("bin", 10.0 ** ((k + 1) / bins_per_decade)),
    )
    out.attrs["bins_per_decade"] = int(bins_per_decade)
    return annotate(out)


def check_analysis(height, diameter, reference, reference_frames, n: int) -> int:
    """Check the arguments of an analysis of ``n`` frames; return ``reference`` as an int."""
    for name, value in (("height", height), ("diameter", diameter)):
        if value is not None and not (np.isfinite(float(value)) and float(value) > 0):
            raise ValueError(f"{name} must be a positive length in mm; got {value!r}")
    if isinstance(reference, bool) or not (0 <= int(reference) < n):
        raise ValueError(f"reference must be a time index in [0, {n}); got {reference!r}")
    triaxial._reference_window(int(reference), reference_frames, n)
    return int(reference)


def frame_reductions(points, strains, axial, height, diameter, mid_height):
    """The analysis frame by frame: regression strains over ``H0`` and face averages.

    Each frame's values depend on that frame and the first (the reference of the
    points) only, so a series that grows can reduce only its new frames (with the first
    frame in front) and append them. Returns ``(axial, average)``.
    """
    if height is not None:
        axial = regression_strains(points, height=height, mid_height=mid_height)
    average = _face_averages(strains, axial)
    for name, value in (("H0", height), ("D0", diameter)):
        if value is not None:
            average.attrs[name] = float(value)
    return axial, average


def series_analysis(
    average, time, test_log, height, diameter, reference, bpd, max_gap, reference_frames=1
) -> dict:
    """The analysis of the whole series from its face averages over ``time``.

    The global strains (the log aligned to ``time``, the photos' time coordinate), the
    stiffness and the degradation curve: ``{"global_strains", "stiffness",
    "degradation"}``, as :func:`analyse` fills them.
    """
    gs = q = None
    if test_log is not None:
        gs, q = _global(test_log, time, height, diameter, reference, max_gap)
    stiffness = _stiffness(average, gs, q, reference, int(reference_frames))
    for name, value in (("H0", height), ("D0", diameter)):
        if value is not None:
            stiffness.attrs[name] = float(value)
    return {
        "global_strains": gs,
        "stiffness": stiffness,
        "degradation": _degradation(stiffness, q, int(bpd)),
    }


def analyse(
    m, test_log, height, diameter, mid_height, reference, bpd, max_gap, reference_frames=1
) -> dict:
    """The analysis of a :class:`~stereotriax.rig.Measurement` ``m``: the fields it fills.

    The arguments are those of :meth:`~stereotriax.rig.Measurement.analyse`, in its order:
    :func:`frame_reductions`, then :func:`series_analysis`.
    """
    n = m.points.sizes["time"]
    reference = check_analysis(height, diameter, reference, reference_frames, n)
    axial, average = frame_reductions(m.points, m.strains, m.axial, height, diameter, mid_height)
    series = series_analysis(
        average, m.points["time"], test_log, height, diameter, reference, bpd, max_gap,
        reference_frames,
    )  # fmt: skip
    return {"axial": axial, "average": average, **series}


@dataclass(frozen=True)
class Measurement:
    """Results of :meth:`Test.measure`, and of :meth:`analyse` for the stiffness.

    Attributes
    ----------
    points
        ``x``, ``y``, ``z`` (mm), ``miss_distance`` (mm), ``expected_miss`` (mm, what
        the calibration allows: :func:`expected_miss_distance`), ``status``
        (``STATUS["triangulation"]``) over ``(time, face, target)``; coordinates
        ``row``, ``col``, ``Y0``, ``theta0``.
    strains
        Element strains over ``(time, face, element)`` (see
        :meth:`~stereotriax.strain.StrainMesh.strains`).
    axial
        Regression axial strain over ``(domain, time, face)``, ``domain`` in
        ``("whole", "middle_third")`` (:func:`~stereotriax.strain.regression_axial_strain`;
        of the specimen height ``H0`` once :meth:`analyse` knows it).
    tracks
        Tracking results per camera name, over ``(time, target)`` (pixels).
    precision
        Scatter of the stationary frames (:func:`~stereotriax.assess.precision`), or
        None when no stationary frames were named.
    average
        From :meth:`analyse`, over ``time``: the face averages of the element strains
        (``eps_a``, ``eps_r``, ``eps_theta``, ... (1)), ``eps_lat`` (1,
        ``(eps_r + eps_theta)/2``), and ``eps_a_regression`` (1) over
        ``(domain, time)``, the face-averaged regression axial strain.
    global_strains
        From :meth:`analyse` with a test log, over ``time`` (the photo times): the log
        interpolated (``axial_load`` kN, ``ram_displacement`` mm, ``volume_change``
        mm3, pressures kPa, ``status`` = ``STATUS["alignment"]``), the global strains
        ``eps_a``, ``eps_v``, ``eps_r`` (1, paper Eq. 7 corrected:
        ``eps_r = 1 - sqrt((1 - eps_v)/(1 - eps_a))``), ``area_corrected`` (mm2),
        ``q``, ``sigma3_eff``, ``sigma1_eff``, ``p_eff`` (kPa) where the log allows.
    stiffness
        From :meth:`analyse`: ``E_sec`` (MPa), ``eps_a`` (1, increment from the stage
        start) and ``status`` (``STATUS["modulus"]``) over ``(source, time)`` with
        ``source`` in ``("local_whole", "local_middle_third", "external")`` (external:
        the ram), ``q`` (kPa increment) over ``time`` when there is a ``q``;
        ``nu_sec`` (1) over ``time``, the secant Poisson's ratio of the face-averaged
        element strains against the local axial strain (NaN below 0.01 % axial
        strain, where it is the ratio of two noises); ``nu``, ``nu_stderr`` (1)
        scalars, the slope fitted to all frames in log strain.
    degradation
        From :meth:`analyse` with a ``q``: the secant stiffness on log-spaced strain
        bins (:func:`~stereotriax.triaxial.degradation_curve`), ``E_sec``,
        ``E_sec_std`` (MPa), ``eps_a`` (1), ``n_points`` over ``(source, bin)``;
        coordinates ``bin_lower``, ``bin_upper`` (1).
    cell
        The cell each face looked through, over ``face``: its pose refined from the
        first frame with standard errors (:func:`stereotriax.cellfit.fits_dataset`),
        ``cell_fit_status`` ``not_fitted`` where the typed cell was used, and the stereo
        guard's median ratio of miss distance to expected in the first frame through
        the nominal cell (``miss_ratio_nominal``) and through the cell used
        (``miss_ratio``).
    propagation
        With ``Test(uncertainty=...)``: the systematic part in memory
        (:class:`~stereotriax.uncertainty.Propagation`), for :meth:`analyse`; not
        written to the results file. Every Dataset above then carries
        ``<name>_random_error`` and ``<name>_systematic_error`` beside its quantities
        (:doc:`/uncertainty`).
    """

    points: xr.Dataset
    strains: xr.Dataset
    axial: xr.Dataset
    tracks: dict[str, xr.Dataset] = field(default_factory=dict)
    precision: xr.Dataset | None = None
    average: xr.Dataset | None = None
    global_strains: xr.Dataset | None = None
    stiffness: xr.Dataset | None = None
    degradation: xr.Dataset | None = None
    cell: xr.Dataset | None = None
    propagation: object | None = field(default=None, repr=False, compare=False)

    _GROUPS = (
        "strains",
        "axial",
        "precision",
        "average",
        "global_strains",
        "stiffness",
        "degradation",
        "cell",
    )

    def analyse(
        self,
        *,
        test_log: xr.Dataset | None = None,
        height: float | None = None,
        diameter: float | None = None,
        mid_height: float | None = None,
        reference: int = 0,
        bins_per_decade: int = 10,
        max_gap: float | None = None,
        reference_frames: int = 1,
        log_uncertainty=None,
    ) -> Measurement:
        """Go on to the stiffness: face averages, global strains, E_sec, Poisson's ratio.

        Parameters
        ----------
        test_log
            The loading frame's log over ``time`` on the photos' clock (same kind:
            seconds or datetime64), as :func:`~stereotriax.triaxial.read_test_log`
            gives; ``deviator_stress`` (kPa) may stand in for ``axial_load``.
        height, diameter
            The specimen's initial height ``H0`` and diameter ``D0`` (mm). ``H0`` sets
            the regression domains (the middle third of ``H0``, centred on
            ``mid_height``); both are needed for the global strains and the corrected
            area.
        mid_height
            World ``y`` (mm) of the specimen's mid-height; default the middle of the
            span the targets cover.
        reference
            Time index of the stage start.
        bins_per_decade
            Strain bins of the degradation curve.
        max_gap
            Longest interval of the test log (s) interpolated over
            (:func:`~stereotriax.triaxial.align`).
        reference_frames
            Photos at rest averaged for the stage start: the stiffness's strain and
            ``q`` increments and the secant Poisson's ratio count from the mean over
            frames ``reference`` to ``reference + reference_frames - 1``
            (:func:`~stereotriax.triaxial.secant_modulus` ``start_frames``), as a
            laboratory zeroes a local transducer over several readings. The first
            photo's measurement error enters every later strain increment; averaging
            ``N`` photos shrinks that part as ``1/sqrt(N)`` (at 1/4 of the paper's
            resolution through the cell, 4 photos take the scatter of the axial strain
            increment from 0.93e-6 to 0.75e-6: ``benchmarks/small_strain.py``). It is a
            random error, not the image path's small-strain bias. Default 1: the
            frame ``reference`` alone. ``average`` and ``axial`` stay counted from
            the first photo.
        log_uncertainty
            :class:`~stereotriax.uncertainty.LogUncertainty`: the stated resolution
            and calibration class of the log's channels, for the errors of the global
            strains, ``q`` and the stiffness (when the points carry errors).

        Returns
        -------
        Measurement
            A copy with ``axial`` recomputed over ``H0`` and ``average``,
            ``global_strains``, ``stiffness``, ``degradation`` filled where the inputs
            allow (see the class's attributes for their variables and units).
        """
        from dataclasses import replace

        parts = analyse(
            self, test_log, height, diameter, mid_height, reference, bins_per_decade,
            max_gap, reference_frames,
        )  # fmt: skip
        if "x_random_error" in self.points:
            from stereotriax.uncertainty import analysis_uncertainty

            parts = analysis_uncertainty(
                parts, self.points, self.propagation, reference=int(reference),
                frames=int(reference_frames), log_uncertainty=log_uncertainty,
            )  # fmt: skip
        return replace(self, **parts)

    def _parts(self):
        """``(group, Dataset)`` of everything written: the points at the root first."""
        yield "", self.points
        for name in self._GROUPS:
            ds = getattr(self, name)
            if ds is not None:
                yield name, ds
        for cam, ds in self.tracks.items():
            yield f"tracks/{cam}", ds

    def to_netcdf(self, path) -> Path:
        """Write everything to one netCDF file (groups), atomically."""
        path = Path(path)
        with io.atomic_path(path) as tmp:
            for group, ds in self._parts():
                mode = "a" if group else "w"
                ds.to_netcdf(tmp, engine="h5netcdf", mode=mode, group=group or None)
        return path

    def to_zarr(self, path) -> Path:
        """Write everything to one Zarr store (format 2, the groups of :meth:`to_netcdf`).

        Written atomically (a new store renamed over the old one), its metadata
        consolidated. ``stereotriax watch`` grows such a store frame set by frame set.
        """
        import zarr

        path = Path(path)
        with io.atomic_path(path) as tmp:
            for group, ds in self._parts():
                mode = "a" if group else "w"
                ds.to_zarr(tmp, group=group or None, mode=mode, consolidated=False, zarr_format=2)
            zarr.consolidate_metadata(str(tmp))
        return path

    def write(self, path) -> Path:
        """Write everything to ``path``: a Zarr store if it ends in ``.zarr``, else netCDF."""
        path = Path(path)
        return self.to_zarr(path) if path.suffix == ".zarr" else self.to_netcdf(path)

    @classmethod
    def open(cls, path, *, lazy: bool = False) -> Measurement:
        """Read a file written by :meth:`to_netcdf` or a store written by :meth:`to_zarr`.

        Parameters
        ----------
        path
            A netCDF file, or a Zarr store (a folder; also one that ``stereotriax watch``
            is growing: read as of its last commit).
        lazy
            Zarr only: leave ``points``, ``strains`` and ``tracks`` on disk, read when
            their values are used (the other groups, over ``time`` only, are read now).
        """
        path = Path(path)
        if not path.exists():
            raise FileNotFoundError(f"results file {str(path)!r} does not exist")
        if path.is_dir():
            return cls._open_zarr(path, lazy)
        import h5py

        def load(group=None):
            with xr.open_dataset(path, engine="h5netcdf", group=group) as ds:
                return ds.load()

        try:
            with h5py.File(path, "r") as h5:
                groups = set(h5.keys())
                cams = list(h5["tracks"].keys()) if "tracks" in h5 else []
        except OSError as exc:
            raise ResultsReadError(
                f"results file {str(path)!r} is corrupt or not a stereotriax results file "
                f"({exc}); write it again"
            ) from exc
        parts = {name: load(name) if name in groups else None for name in cls._GROUPS}
        tracks = {cam: load(f"tracks/{cam}") for cam in cams}
        return cls(points=load(), tracks=tracks, **parts)

    @classmethod
    def _open_zarr(cls, path: Path, lazy: bool) -> Measurement:
        """A Zarr store as of its last commit (read again if it changed while read)."""
        import time as _time

        import zarr

        io._check_zarr_codecs(path)
        big = ("", "strains") if lazy else ()
        error = None
        for attempt in range(4):  # a group rewritten while read: read the commit again
            try:
                root = zarr.open_consolidated(str(path), mode="r")
                groups = set(root.group_keys())
                cams = sorted(root["tracks"].group_keys()) if "tracks" in groups else []

                def load(group, keep=False):
                    ds = xr.open_zarr(path, group=group or None, consolidated=True, chunks=None)
                    return ds if keep else ds.load()

                parts = {n: load(n, n in big) if n in groups else None for n in cls._GROUPS}
                tracks = {c: load(f"tracks/{c}", lazy) for c in cams}
                m = cls(points=load("", lazy), tracks=tracks, **parts)
                lengths = {d.sizes["time"] for _, d in m._parts() if "time" in d.dims}
                if len(lengths) <= 1:
                    return m
                error = ValueError(f"its groups hold {sorted(lengths)} frames")
            except (KeyError, ValueError, OSError) as exc:
                error = exc
            _time.sleep(0.05 * (attempt + 1))
        raise ResultsReadError(
            f"cannot read results store {str(path)!r} ({error}); it is corrupt or not "
            "written by stereotriax"
        ) from error


Measurement.__module__ = "stereotriax.rig"  # documented and imported there
