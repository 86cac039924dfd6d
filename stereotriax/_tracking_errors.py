"""The tracker's random errors: each match's 2x2 covariance of ``(u, v)``.

What ``HybridTracker(covariance=True)`` adds to a tracked frame (:doc:`/uncertainty`):
:func:`match_covariance` reads a frame's matches in the state of a tracking run, and
:func:`covariance_variables` turns the covariances of a series into the tracking
Dataset's variables. The numerics are :mod:`stereotriax.subpixel`'s.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from stereotriax import subpixel as sp


@dataclass
class ErrorState:
    """The random errors' running state of one tracking run.

    ``unit`` the templates' part (:class:`~stereotriax.subpixel.IcgnErrorModel`, None
    until computed, again after a template changes); ``noise`` the camera's
    (:class:`~stereotriax.subpixel.NoiseModel`, estimated once); ``tmpl_cov (n, 2, 2)``
    the covariance of the position each template was taken at (zero for frame 0's);
    ``last (n, 2, 2)`` the last frame's covariance (None: a frame not tracked).
    """

    unit: object
    noise: object
    tmpl_cov: np.ndarray
    last: np.ndarray | None

    @classmethod
    def start(cls, n: int) -> ErrorState:
        """The state of ``n`` targets before any frame."""
        return cls(unit=None, noise=None, tmpl_cov=np.zeros((n, 2, 2)), last=None)


def track(run, img, zncc, measured, renewed) -> None:
    """A frame's covariances into ``run.errors.last``; ``renewed`` templates keep theirs.

    The position a new template is taken at carries its error into every later match
    from it (the random walk of ``template="previous"``).
    """
    run.errors.last = match_covariance(run, img, zncc, measured)
    run.errors.tmpl_cov[renewed] = run.errors.last[renewed]


def reference_covariance(tracked) -> np.ndarray:
    """``(n, 2, 2)`` of the reference photo: zero where tracked, NaN elsewhere.

    Every later position is measured from it.
    """
    return np.where(np.asarray(tracked)[:, None, None], 0.0, np.nan) * np.ones((1, 2, 2))


def match_covariance(run, img, zncc, measured) -> np.ndarray:
    """``(n, 2, 2)`` covariance of ``(u, v)`` of the targets ``measured`` at ``run.pos``.

    From each match's ZNCC (its residual) and its template (:doc:`/uncertainty`):
    "icgn" with the warp held in ``run.affine`` and the photos' noise correlations
    (estimated from the residual fields of the first frame measured, ``img``),
    "biquadratic" from the template alone; plus the error of the position the
    template was taken at (``run.errors.tmpl_cov``, zero for templates of frame 0). NaN
    where not measured.
    """
    cov = np.full((run.n, 2, 2), np.nan)
    idx = np.flatnonzero(measured)
    if not idx.size:
        return cov
    if run.cfg.method == "icgn":
        order = run.cfg.order
        c, d, a, pos = run.center[idx], run.delta[idx], run.affine[idx], run.pos[idx]
        p = np.zeros((idx.size, 6))
        p[:, [1, 2, 4, 5]] = a
        p[:, 0] = pos[:, 1] - c[:, 1] - d[:, 1] - (a[:, 0] * d[:, 1] + a[:, 1] * d[:, 0])
        p[:, 3] = pos[:, 0] - c[:, 0] - d[:, 0] - (a[:, 2] * d[:, 1] + a[:, 3] * d[:, 0])
        if run.errors.unit is None:  # the templates' part, once per template
            if run.errors.noise is None:  # the camera's noise, once per series
                ref = sp.IcgnReference(*(np.asarray(q)[idx] for q in run.ref))
                interp = sp.interpolation_correlation(order, p[:, [0, 3]])
                res = sp.icgn_residuals(ref, img, p, order)
                run.errors.noise = sp.estimate_noise(ref, res, interp)
            run.errors.unit = sp.icgn_error_model(run.ref, run.errors.noise)
        u = run.errors.unit
        err = sp.IcgnErrorModel(u.cov6[idx], u.trace_c[idx], u.w0, u.variance_factor)
        # the residual holds the photos' noise and what the warp and the
        # interpolation do not match (sub-pixel interpolation of edges): both move
        # the match, both are in this frame's residual
        rss = sp.residual_sum_of_squares(run.ref.fnorm[idx], zncc[idx])
        cov[idx] = sp.icgn_match_covariance(err, rss, p[:, [0, 3]], a, d, order)
    else:  # the windows searched, cut again about the match
        c, d = run.center[idx], run.delta[idx]
        s0 = np.rint(run.pos[idx] - c - d).astype(np.int64)
        win, _, _ = sp.extract_windows(img, c + s0, run.radius + run.cfg.search)
        shift = run.pos[idx] - c - d - s0
        cov[idx] = sp.biquadratic_covariance(run.tmpl[idx], win, shift)
    return cov + run.errors.tmpl_cov


def covariance_variables(frames, n: int) -> dict:
    """``u_random_error``, ``v_random_error``, ``uv_random_correlation`` over (time, target).

    ``frames`` one ``(n, 2, 2)`` covariance per frame, None for a frame not tracked.
    """
    cov = np.stack([np.full((n, 2, 2), np.nan) if c is None else c for c in frames])
    with np.errstate(invalid="ignore", divide="ignore"):
        su = np.sqrt(cov[..., 0, 0])
        sv = np.sqrt(cov[..., 1, 1])
        rho = np.where((su > 0) & (sv > 0), cov[..., 0, 1] / (su * sv), 0.0)
    rho = np.where(np.isfinite(su + sv), rho, np.nan)
    dims = ("time", "target")
    attrs = {"description": "the correlation's noise (both photos); 0 in the reference photo"}
    return {
        "u_random_error": (dims, su, attrs),
        "v_random_error": (dims, sv, attrs),
        "uv_random_correlation": (dims, rho),
    }
