"""A camera noise model for the synthetic laboratory.

:class:`CameraNoise` turns a noise-free linear RGB rendering (float in [0, 1]) into
what a compact camera would save: illumination flicker, optical blur (PSF), photon
shot noise and read noise, 8-bit quantisation and JPEG compression, plus the slow
image drift the paper saw in stationary targets (camera warming, tripod creep).
All randomness comes from a passed :class:`numpy.random.Generator`.

Order of operations (physical)::

    scene * (1 + flicker)        illumination of this frame
    -> Gaussian PSF (psf_sigma)   optics, before the sensor
    -> electrons: * full_well     signal at the white level
    -> + shot noise  N(0, sqrt(e)) (Gaussian approximation of Poisson)
    -> + read noise  N(0, read_noise)
    -> DN = e / full_well * 255, clipped, rounded (8 bit)
    -> JPEG encode/decode at jpeg_quality (optional)

Drift is a deterministic sub-pixel image translation growing with time,
``(du, dv) = drift_rate * t / 3600`` px (t in s). It is best applied *exactly* by
shifting the camera's principal point before rendering (:meth:`CameraNoise.drifted`,
as :func:`~stereotriax.synthetic.render_series` does); :meth:`CameraNoise.apply`
can also shift an already rendered image by bicubic resampling
(``shift_image=True``, a cubic B-spline shift, exact for band-limited images).
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

import numpy as np

__all__ = ["CameraNoise", "jpeg_round_trip"]


def jpeg_round_trip(image: np.ndarray, quality: int) -> np.ndarray:
    """Encode and decode a uint8 grey or RGB image as JPEG (OpenCV), same shape.

    Raises
    ------
    ValueError
        If ``quality`` is not in 1..100 or the image is not uint8 (h, w) / (h, w, 3).
    """
    import cv2

    image = np.asarray(image)
    if image.dtype != np.uint8 or image.ndim not in (2, 3):
        raise ValueError(
            f"image must be uint8 (h, w) or (h, w, 3); got {image.dtype} {image.shape}"
        )
    if not 1 <= int(quality) <= 100:
        raise ValueError(f"jpeg quality must be in 1..100; got {quality}")
    bgr = image[..., ::-1] if image.ndim == 3 else image
    ok, buf = cv2.imencode(
        ".jpg", np.ascontiguousarray(bgr), [cv2.IMWRITE_JPEG_QUALITY, int(quality)]
    )
    if not ok:  # pragma: no cover - OpenCV failure
        raise RuntimeError("OpenCV could not encode the image as JPEG")
    flag = cv2.IMREAD_COLOR if image.ndim == 3 else cv2.IMREAD_GRAYSCALE
    out = cv2.imdecode(buf, flag)
    return out[..., ::-1].copy() if image.ndim == 3 else out


@dataclass(frozen=True, kw_only=True)
class CameraNoise:
    """Noise of a camera, frame by frame.

    Parameters
    ----------
    full_well : float
        Electrons at the white level (DN 255); shot noise at DN ``x`` has standard
        deviation ``sqrt(x / 255 * full_well) / full_well * 255`` DN. Default 10000
        (about 1.2 DN at mid-grey); ``inf`` disables shot noise.
    read_noise : float
        Read noise, electrons (default 4; 0.1 DN).
    psf_sigma : float
        Standard deviation of the Gaussian point-spread function, pixels (0: none).
    flicker : float
        Relative standard deviation of the frame-to-frame illumination (e.g. 0.005).
    drift_rate : (float, float)
        Image drift ``(du, dv)`` in pixels per hour (paper Fig. 5b: monotonic drift).
    quantise : bool
        Round to 8-bit integers (False: float DN output, for analysis).
    jpeg_quality : int or None
        JPEG quality 1..100 applied after quantisation (None: no compression). When
        frames are written with :func:`stereotriax.io.write_jpeg` the compression
        happens there instead, once.

    Examples
    --------
    >>> rng = np.random.default_rng(0)
    >>> clean = np.full((8, 8, 3), 0.5, dtype=np.float32)
    >>> frame = CameraNoise(jpeg_quality=None).apply(clean, rng=rng)
    >>> frame.dtype, frame.shape
    (dtype('uint8'), (8, 8, 3))
    """

    full_well: float = 10000.0
    read_noise: float = 4.0
    psf_sigma: float = 0.0
    flicker: float = 0.0
    drift_rate: tuple[float, float] = (0.0, 0.0)
    quantise: bool = True
    jpeg_quality: int | None = 95

    def __post_init__(self):
        if not self.full_well > 0:
            raise ValueError(
                f"full_well must be positive electrons (or inf); got {self.full_well}"
            )
        for name in ("read_noise", "psf_sigma", "flicker"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v >= 0):
                raise ValueError(f"{name} must be finite and >= 0; got {v!r}")
        dr = tuple(float(v) for v in self.drift_rate)
        if len(dr) != 2 or not all(math.isfinite(v) for v in dr):
            raise ValueError(f"drift_rate must be (du, dv) px/hour; got {self.drift_rate!r}")
        object.__setattr__(self, "drift_rate", dr)
        if self.jpeg_quality is not None:
            if not self.quantise:
                raise ValueError("jpeg_quality needs quantise=True (JPEG stores 8-bit images)")
            if not 1 <= int(self.jpeg_quality) <= 100:
                raise ValueError(
                    f"jpeg_quality must be in 1..100 or None; got {self.jpeg_quality}"
                )

    @classmethod
    def none(cls) -> CameraNoise:
        """No noise at all: only 8-bit quantisation, no JPEG."""
        return cls(full_well=math.inf, read_noise=0.0, jpeg_quality=None)

    @classmethod
    def paper(cls, **kwargs) -> CameraNoise:
        """A Lumix TX1-like camera at ISO 125, 1/5 s, low-compression JPEG.

        Full well 10000 e-, read noise 4 e-, PSF sigma 0.6 px (f/8 diffraction on
        2.4 um pixels), flicker 0.3 %, drift 0.05 px/hour along ``v``, JPEG 95.
        """
        opts = {
            "full_well": 10000.0,
            "read_noise": 4.0,
            "psf_sigma": 0.6,
            "flicker": 0.003,
            "drift_rate": (0.0, 0.05),
            "jpeg_quality": 95,
        }
        opts.update(kwargs)
        return cls(**opts)

    def replace(self, **changes) -> CameraNoise:
        """A copy with some fields changed."""
        return dataclasses.replace(self, **changes)

    def drift(self, time: float) -> np.ndarray:
        """Image drift ``(du, dv)`` in pixels at ``time`` seconds after the first frame."""
        return np.asarray(self.drift_rate) * (float(time) / 3600.0)

    def drifted(self, camera, time: float):
        """``camera`` with its principal point shifted by :meth:`drift` (exact drift)."""
        du, dv = self.drift(time)
        return dataclasses.replace(camera, cx=camera.cx + du, cy=camera.cy + dv)

    def apply(
        self,
        image: np.ndarray,
        *,
        rng: np.random.Generator,
        time: float = 0.0,
        shift_image: bool = False,
    ) -> np.ndarray:
        """One noisy frame of a noise-free rendering.

        Parameters
        ----------
        image : (h, w) or (h, w, 3) array
            Linear intensities in [0, 1] (e.g. :func:`render` output).
        rng : numpy.random.Generator
            Source of all randomness (flicker, shot and read noise).
        time : float
            Seconds since the first frame (for the drift with ``shift_image``).
        shift_image : bool
            Apply the drift here by cubic B-spline resampling (default False: apply
            it exactly when rendering, see :meth:`drifted`).

        Returns
        -------
        numpy.ndarray
            Same shape; uint8 if ``quantise`` else float32 DN (0-255).
        """
        import cv2

        if not isinstance(rng, np.random.Generator):
            raise TypeError(f"rng must be a numpy.random.Generator; got {type(rng).__name__}")
        img = np.asarray(image, dtype=np.float32)
        if img.ndim not in (2, 3) or (img.ndim == 3 and img.shape[2] != 3):
            raise ValueError(f"image must be (h, w) or (h, w, 3); got {img.shape}")
        gain = 1.0
        if self.flicker > 0:
            gain = 1.0 + self.flicker * float(rng.standard_normal())
        if shift_image:
            du, dv = self.drift(time)
            if du or dv:
                # a cubic B-spline shift moves the image by exactly (du, dv); OpenCV's
                # INTER_CUBIC (a tabulated kernel) biases sub-pixel shifts by up to 40 %
                from scipy import ndimage

                # channel by channel: a 3D shift also spline-filters across the three
                # channels, 5x the time for nothing
                planes = [img] if img.ndim == 2 else [img[..., c] for c in range(img.shape[2])]
                planes = [ndimage.shift(q, (dv, du), order=3, mode="reflect") for q in planes]
                img = (planes[0] if img.ndim == 2 else np.stack(planes, -1)).astype(np.float32)
        if self.psf_sigma > 0:
            img = cv2.GaussianBlur(
                img,
                (0, 0),
                sigmaX=self.psf_sigma,
                sigmaY=self.psf_sigma,
                borderType=cv2.BORDER_REFLECT,
            )
        img = img * np.float32(gain)
        dn = img * np.float32(255.0)
        noise_var = None
        if math.isfinite(self.full_well):
            # shot: var(e) = e  ->  var(DN) = DN * 255 / full_well
            noise_var = np.maximum(dn, 0.0) * np.float32(255.0 / self.full_well)
        if self.read_noise > 0:
            rv = (
                np.float32((self.read_noise * 255.0 / self.full_well) ** 2)
                if math.isfinite(self.full_well)
                else np.float32(0.0)
            )
            noise_var = rv if noise_var is None else noise_var + rv
        if noise_var is not None:
            z = rng.standard_normal(dn.shape, dtype=np.float32)
            dn = dn + np.sqrt(noise_var, dtype=np.float32) * z
        if not self.quantise:
            return dn.astype(np.float32, copy=False)
        out = np.clip(np.rint(dn), 0, 255).astype(np.uint8)
        if self.jpeg_quality is not None:
            out = jpeg_round_trip(out, int(self.jpeg_quality))
        return out
