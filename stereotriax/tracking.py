"""HybridTracker: a PTV estimate refined by sub-pixel correlation (paper Fig. 6).

For every frame and target the tracker

1. predicts the position from the last one and the last velocity;
2. binarises a window around the prediction and takes the centroid of the blob nearest
   the prediction (the PTV estimate, +/-0.3 px), each target judged against its own
   look in frame 0: the threshold halfway between the background and the target's own
   dot level, a blob of another size is no estimate (``_ptv_step``); with
   ``ptv="auto"`` (default) only where it can matter -- targets not measured cleanly
   in the last frame, fast movers, and on demand any target whose correlation from
   the prediction fails -- since where the prediction is good the estimate only
   confirms it (see ``ptv`` in :class:`HybridTracker`);
3. refines it by sub-pixel correlation searched only +/- ``search`` px around that
   estimate: ``"icgn"`` (inverse compositional Gauss-Newton, affine shape function,
   ZNSSD, cubic or quintic B-spline; at the noise bound, follows the dots' change of
   shape) or ``"biquadratic"`` (ZNCC at integer shifts and a 9-point quadric fit, the paper's
   method; pixel-locking bias of a few 0.01 px);
4. checks each target's displacement against the local affine motion of its ``k``
   nearest neighbours (over the last step; a target back from a prediction or a gap,
   by where its neighbours' motion since frame 0 puts it); mis-tracks and failed
   matches are searched again, correlated from the neighbour-predicted position
   first, and flagged ``corrected`` (``predicted`` at that position if no consistent
   match is found);
5. flags whole frames that cannot be tracked (a flash washing out the dots, a dark
   frame): their targets are ``lost`` and tracking goes on from the last good frame.

Which template
--------------
``template="reference"`` (default) correlates every frame with the first one, so
errors do not accumulate: the scatter stays at the single-pair noise bound however
long the series. With ``"icgn"`` the affine shape function follows the homogeneous
stretch of each dot (started from the neighbours' displacement gradient, so that the
warp directions a dot's template does not determine follow the surface too), and the
reference template holds to large strain. Measured on rendered series through the cell
at 1/4 scale, homogeneous strain with ``er = -ea/2``, both cameras of a face
(``benchmarks/large_strain.py``): in steps of 1 % or 2 % to 20 %, and in uneven steps
(1 % to 5 % then 2 %; 0, 0.5, 1, 2, 3.5, 5, 7, ... 15 %), every target, the
low-contrast coloured reference dots included, is measured in every frame (tested to
15 %), none even needs a second search, with displacement errors of 0.010 px RMS at
15 % and 0.012 px at 20 %; so too, to 15 %, with 3.5 mm dots (0.061-0.065 px, up to
0.30 px: the subset reaches the neighbouring dots, whose pixels the edge mask leaves
out) and with 1 px of optical blur (0.017-0.023 px). ``template="previous"``
correlates each frame with the one before (the paper's choice): it follows any change
of appearance, and measured every target too, but the per-step errors add up as a
random walk (0.036 px RMS at 15 % with 1 % steps, 3.6x the reference's; 0.016 px with
the uneven steps), so use it
only when the dots' look changes in ways an affine map cannot follow (lighting, strong
non-affine distortion of a dot) or beyond 20 %. ``template="auto"`` keeps the
reference template of a target until its ZNCC drops below ``zncc_threshold``, then
takes the current frame as that target's new template: on those series it never needed
to (ZNCC >= 0.98 to 20 %) and equals ``"reference"``; it is the right choice for
``"biquadratic"`` (translation only) beyond a few per cent of strain. Jumps between
frames larger than about half the dot pitch from a standstill (5 % steps in that
series) defeat every policy: split such a series into chunks seeded by a detection
(:meth:`TrackingSession.reseeded`). The Algorithms page ("Tracking to large strain")
has what lost coloured dots before and what the neighbour check allows.
"""

from __future__ import annotations

import logging
import math

import numpy as np
import xarray as xr
from scipy.spatial import cKDTree
from tqdm.auto import tqdm

from stereotriax import _ptv_step
from stereotriax import _tracking_errors as errors
from stereotriax import subpixel as sp
from stereotriax._frames import _Frames
from stereotriax._neighbours import check_motion, neighbour_affine, search_again
from stereotriax._validation import check_choice
from stereotriax.errors import TrackingError
from stereotriax.vocabulary import STATUS, annotate

__all__ = ["HybridTracker", "TrackingSession"]

log = logging.getLogger(__name__)

#: Largest displacement gradient (|du/dx|, |du/dy|, ...) a shape estimate may carry into
#: the sizing of the search windows: 1.0 is a 100 % local stretch or shear between the
#: template and the current photo, far beyond a soil membrane's deformation.
_MAX_GRADIENT = 1.0

_T = STATUS["tracking"]
_F = STATUS["frame"]
METHODS = ("icgn", "biquadratic")
TEMPLATES = ("reference", "previous", "auto")
PTV_MODES = ("auto", "always")
GRADIENTS = ("central", "spline")
SUBSET_PIXELS = ("edge", "all")


def _take(ref: sp.IcgnReference, sel) -> sp.IcgnReference:
    if len(sel) == len(ref.center) and (np.diff(sel) == 1).all() and sel[0] == 0:
        return ref  # all targets, in order: no copy
    return sp.IcgnReference(*(np.asarray(a)[sel] for a in ref))


def _merge(old: sp.IcgnReference, new: sp.IcgnReference, sel) -> sp.IcgnReference:
    """Replace the rows ``sel`` of ``old`` by ``new``, padding the point axis."""
    k = max(old.xi.shape[1], new.xi.shape[1])

    def pad(a):
        a = np.asarray(a)
        width = [(0, 0), (0, k - a.shape[1])] + [(0, 0)] * (a.ndim - 2)
        return np.pad(a, width)

    fields = []
    for name, a, b in zip(old._fields, old, new, strict=True):
        if name in ("xi", "eta", "weight", "f", "jac", "sgrad"):
            a, b = pad(a), pad(b)
        a = a.copy()
        a[sel] = b
        fields.append(a)
    return sp.IcgnReference(*fields)


# --- the tracker ------------------------------------------------------------------------


class HybridTracker:
    """Track targets through an image series: PTV estimate + sub-pixel correlation.

    Parameters
    ----------
    method : {"icgn", "biquadratic"}
        Sub-pixel method (see the module docstring).
    template : {"reference", "previous", "auto"}
        Where the correlation template comes from (measured in "Which template" in
        the module docstring). ``"reference"`` (default), frame 0: no accumulated
        error; with ``"icgn"`` every target, coloured ones included, stays measured
        to 20 % axial strain at steps of 1 % or 2 % (tested to 15 %). ``"previous"``, the
        frame before: follows any change of a dot's look, at a random-walk error
        (2.5x the reference's at 15 %); for lighting changes, non-affine distortion of
        the dots, or strains beyond 20 %. ``"auto"``: the reference until a target's
        ZNCC falls below ``zncc_threshold``, then that frame; the choice for
        ``"biquadratic"`` beyond a few per cent of strain.
    subset_radius : int, optional
        Half side (pixel) of the square correlation subset; default
        ``ceil(1.2 r + 5)`` with ``r`` the dot radius from ``start``'s ``area``. With
        the default ``subset_pixels="edge"`` the subset need only hold the dot's edge
        band: a tighter (``ceil(r + 4)``) and a wider (``ceil(1.6 r + 8)``) rule give
        the same errors to 1e-4 px at every dot size from 5 to 40 px
        (``benchmarks/subpixel_real.py``).
    search : int
        Sub-pixel correlation is searched only +/- ``search`` px around the PTV estimate
        (paper: 1 or 2).
    zncc_threshold : float
        ``template="auto"``: a target whose ZNCC falls below this gets a new template.
    min_zncc : float
        Below this ZNCC a match is rejected (searched again, then ``predicted``).
    mistrack_tol : float
        Largest departure (pixel) of a target's frame-to-frame displacement from the
        local affine motion of its neighbours before it is searched again.
    neighbours : int
        ``k`` nearest neighbours for the consistency check.
    min_contrast : float
        A frame whose median window contrast falls below this fraction of the first
        frame's is untrackable (flash or dark frame) and flagged; a target whose window
        contrast falls below this fraction of its own in the first frame is not
        measured in that frame (its match is rejected). Each target is judged against
        itself: coloured reference dots, of a fraction of a black dot's grey-level
        contrast, are measured like the others.
    order : {3, 5}
        B-spline order of the ``"icgn"`` interpolant. Quintic (default): on real
        photographs of dots 5 to 40 px across moved by exact sub-pixel steps
        (``benchmarks/subpixel_real.py``) max ``|bias|`` <= 0.0017 px at 5 px and
        <= 0.001 px from 7 px up, and an RMS error 0.75-1.03x that of a plain
        full-subset quintic IC-GN; on synthetic sharp dots ``|bias|`` <= 0.0005 px
        (``benchmarks/subpixel.py``). Cubic: the fast option, about 0.75x the
        per-frame cost (``benchmarks/tracking.py``), with up to 0.0037 px of
        phase-locked bias on real photographs (5 px dots) and an RMS error up to 1.7x
        the reference (dots 20-28 px across).
    max_iter : int
        IC-GN iteration limit.
    tol : float
        IC-GN convergence: largest point motion of the last update (pixel). From a
        start at the prediction the Gauss-Newton steps shrink about 50-fold per
        iteration (the first, about the frame-to-frame noise, ~0.01 px; the second
        ~1e-4 px), so stopping after a step below 1e-3 px leaves the position within
        ~1e-5 px of the fully converged one (measured on ``benchmarks/tracking.py``'s
        frames; tested), a hundredth of the noise bound or less, at two iterations
        instead of three. ``icgn``'s own default stays 1e-4.
    progress : bool
        Show a tqdm progress bar over frames.
    gradient : {"central", "spline"}
        Reference gradients of the ``"icgn"`` template: central differences
        (default) or the derivative of the B-spline interpolant; the latter raises the
        RMS error on real photographs 1.0-1.7x at dots 5-28 px across and 6x at 40 px,
        and the largest bias up to 0.0028 px (``benchmarks/subpixel_real.py``).
    subset_pixels : {"edge", "all"}
        ``"edge"`` (default): only the pixels of the edge band of the dot at the
        subset's centre enter the correlation, none of a neighbouring dot
        (``subpixel.icgn_reference``); ``"all"``: every pixel of the square subset (a
        plain full-subset IC-GN). Measured on real photographs resampled to dots 5 to
        40 px across, 2.4 diameters apart (``benchmarks/subpixel_real.py``): where the
        subset holds the dot alone (dots 7-28 px) the two agree (max ``|bias|``
        <= 0.0015 px, RMS within 1 % of each other; at 40 px ``"all"`` has 1.2x the
        RMS error), ``"all"`` at 1.5-2x the time per target; where the dots are small
        and close, the square subset cuts the neighbours' edges and ``"all"`` is biased
        (5 px dots: max ``|bias|`` 0.0087 px and 2.4x the RMS error of a plain IC-GN on
        a 21 x 21 subset, against 0.0017 px and 0.75x for ``"edge"``).
    covariance : bool
        Also give each measured position its random error: the 2x2 covariance of
        ``(u, v)`` from the correlation itself (the match's residual and the
        template's Gauss-Newton matrix; ``subpixel.icgn_position_covariance``,
        :doc:`/uncertainty`), as ``u_random_error``, ``v_random_error`` and
        ``uv_random_correlation`` in the result. False (default): the result holds the
        positions only, bit for bit as without the option.
    ptv : {"auto", "always"}
        When the PTV estimate (binarised centroid) is computed. ``"always"``: for
        every target in every frame, the paper's hybrid taken literally. ``"auto"``
        (default): only where it can matter -- targets not measured cleanly in the
        previous frame (not tracked or corrected, ZNCC below ``zncc_threshold``, missed
        frames, a reseeded session) or predicted to move more than 1 px -- and, on
        demand, for any other target whose correlation from the prediction fails or
        matches below ``zncc_threshold``. The PTV step only guards the correlation
        against jumps it cannot follow; where the prediction is good the estimate is
        within 1 px of it and the correlation starts from the prediction anyway, so
        ``"auto"`` gives the same positions at a fraction of the cost
        (``benchmarks/tracking.py``).
    """

    covariance = False  # trackers pickled before the option existed

    def __init__(
        self,
        method: str = "icgn",
        *,
        template: str = "reference",
        subset_radius: int | None = None,
        search: int = 2,
        zncc_threshold: float = 0.9,
        min_zncc: float = 0.5,
        mistrack_tol: float = 0.5,
        neighbours: int = 8,
        min_contrast: float = 0.3,
        order: int = 5,
        max_iter: int = 20,
        tol: float = 1e-3,
        progress: bool = True,
        ptv: str = "auto",
        gradient: str = "central",
        subset_pixels: str = "edge",
        covariance: bool = False,
    ):
        self.method = check_choice("method", method, METHODS)
        self.template = check_choice("template", template, TEMPLATES)
        if subset_radius is not None and (
            int(subset_radius) != subset_radius or subset_radius < 3
        ):
            raise ValueError(
                f"subset_radius must be an integer >= 3 or None; got {subset_radius!r}"
            )
        if int(search) != search or not 1 <= search <= 5:
            raise ValueError(f"search must be an integer from 1 to 5 pixels; got {search!r}")
        for name, val in (("zncc_threshold", zncc_threshold), ("min_zncc", min_zncc)):
            if not 0 < val < 1:
                raise ValueError(f"{name} must be in (0, 1); got {val!r}")
        if order not in (3, 5):
            raise ValueError(f"order must be 3 or 5; got {order!r}")
        if not mistrack_tol > 0:
            raise ValueError(f"mistrack_tol must be > 0 pixel; got {mistrack_tol!r}")
        if int(neighbours) != neighbours or neighbours < 3:
            raise ValueError(f"neighbours must be an integer >= 3; got {neighbours!r}")
        if not 0 < min_contrast < 1:
            raise ValueError(f"min_contrast must be in (0, 1); got {min_contrast!r}")
        self.subset_radius = None if subset_radius is None else int(subset_radius)
        self.search = int(search)
        self.zncc_threshold = float(zncc_threshold)
        self.min_zncc = float(min_zncc)
        self.mistrack_tol = float(mistrack_tol)
        self.neighbours = int(neighbours)
        self.min_contrast = float(min_contrast)
        self.order = int(order)
        self.max_iter = int(max_iter)
        self.tol = float(tol)
        self.progress = bool(progress)
        self.ptv = check_choice("ptv", ptv, PTV_MODES)
        self.gradient = check_choice("gradient", gradient, GRADIENTS)
        self.subset_pixels = check_choice("subset_pixels", subset_pixels, SUBSET_PIXELS)
        if not isinstance(covariance, bool | np.bool_):
            raise TypeError(f"covariance must be True or False; got {covariance!r}")
        self.covariance = bool(covariance)

    def __repr__(self) -> str:
        keys = [
            "template",
            "subset_radius",
            "search",
            "zncc_threshold",
            "min_zncc",
            "mistrack_tol",
            "neighbours",
            "min_contrast",
            "order",
            "max_iter",
            "tol",
            "progress",
            "ptv",
            "gradient",
            "subset_pixels",
        ]
        if self.covariance:  # shown only when on: the repr of a default tracker is unchanged
            keys.append("covariance")
        opts = ", ".join(f"{k}={getattr(self, k)!r}" for k in keys)
        return f"HybridTracker({self.method!r}, {opts})"

    # -- public ------------------------------------------------------------------------

    def track(self, frames, start: xr.Dataset, *, times=None) -> xr.Dataset:
        """Track the targets of ``start`` through ``frames``.

        Parameters
        ----------
        frames : sequence of (H, W) arrays or image paths, (T, H, W) array or dask array
            The series; frame 0 is the one ``start`` was detected on. Paths are read
            lazily, one at a time, as greyscale (``cv2.IMREAD_GRAYSCALE``).
        start : xarray.Dataset
            ``TargetGrid.detect`` result on frame 0: ``u``, ``v`` (pixel) over
            ``target``, optionally ``area`` (pixel2) and coordinates ``row``, ``col``.
        times : (T,) array, optional
            ``time`` coordinate; default the frame index.

        Returns
        -------
        xarray.Dataset
            Over ``(time, target)``: ``u``, ``v`` (pixel; NaN where lost or out of
            view), ``zncc`` (1), ``status`` (int8, ``STATUS["tracking"]``: tracked,
            predicted -- no measurement, position predicted from the neighbours --,
            lost, out_of_view, corrected -- a mis-track or failed match found again
            at the neighbour-predicted position); over ``time``: ``frame_status``
            (int8, ``STATUS["frame"]``: ok, flash, dark). Coordinates ``time``,
            ``target``, ``row``, ``col`` (from ``start``).

        Raises
        ------
        ValueError
            Empty or malformed ``start``, frames that are not 2D, bad ``times``.
        TrackingError
            A frame whose size differs from frame 0's.
        ImageReadError
            An image file that cannot be read.
        """
        src = _Frames(frames)
        n_t = len(src)
        if n_t == 0:
            raise ValueError("frames is empty; give at least the frame start was detected on")
        if times is None:
            times = np.arange(n_t)
        times = np.asarray(times)
        if times.shape != (n_t,):
            raise ValueError(f"times must have shape ({n_t},) like frames; got {times.shape}")
        session = self.session(src[0], start)
        return session._collect(src, range(1, n_t), times, with_first=True)

    def session(self, first_frame, start: xr.Dataset) -> TrackingSession:
        """Start tracking ``start``'s targets from ``first_frame``, to go on in chunks.

        :meth:`track` is one session run over a whole series. A session instead keeps
        the tracking state (positions, velocities, templates) between calls of
        :meth:`TrackingSession.advance`; a checkpointed run writes that state as data
        after every chunk (arrays and JSON, never a pickle) and resumes exactly where
        it stopped, with results identical to a run that never stopped.

        Parameters
        ----------
        first_frame : (H, W) array or image path
            The frame ``start`` was detected on.
        start : xarray.Dataset
            As for :meth:`track`.

        Returns
        -------
        TrackingSession
        """
        return TrackingSession(self, _Frames([first_frame])[0], start)

    # -- helpers ---------------------------------------------------------------------

    @staticmethod
    def _check_start(start):
        if not isinstance(start, xr.Dataset):
            raise TypeError(
                "start must be the xarray.Dataset of TargetGrid.detect; "
                f"got {type(start).__name__}"
            )
        for name in ("u", "v"):
            if name not in start or start[name].dims != ("target",):
                raise ValueError(f"start must have a variable {name!r} over dim 'target'")
        n = start.sizes["target"]
        if n == 0:
            raise ValueError("start has no targets; detect targets on the first frame first")
        pos = np.stack([start["v"].values, start["u"].values], axis=1).astype(np.float64)
        if not np.isfinite(pos).all():
            raise ValueError("start u, v contain NaN or inf; drop undetected targets first")
        area = None
        if "area" in start and start["area"].dims == ("target",):
            area = np.asarray(start["area"].values, dtype=np.float64)
            if not (np.isfinite(area) & (area > 0)).any():
                area = None
        coords = {"target": start["target"].values if "target" in start.coords else np.arange(n)}
        for name in ("row", "col"):
            if name in start.coords or name in start:
                coords[name] = ("target", np.asarray(start[name].values))
        return pos, area, coords


class TrackingSession:
    """The running state of one tracked series; see :meth:`HybridTracker.session`.

    Attributes
    ----------
    frames_done : int
        Frames tracked so far, the first frame included.
    """

    def __init__(self, tracker: HybridTracker, first: np.ndarray, start: xr.Dataset):
        pos0, area, coords = tracker._check_start(start)
        self.tracker = tracker
        self.coords = coords
        self.shape = first.shape
        self._run = _Run(tracker, first, pos0, area)
        self._first = self._run.first_frame()
        self._run.first = None  # frame 0 is not needed again: keep checkpoints small
        self.frames_done = 1

    def __repr__(self) -> str:
        return (
            f"TrackingSession({self._run.n} targets, {self.frames_done} frames done, "
            f"{self.tracker!r})"
        )

    def reseeded(self, u, v, frame_index: int) -> TrackingSession:
        """A copy that goes on at ``frame_index`` from positions ``u, v`` (pixel).

        For series split into independent time chunks: the copy keeps this session's
        templates (from frame 0 when this session is fresh) and starts the chunk at the
        given positions, e.g. a detection of the chunk's first frame (the coarse pass).
        Targets with NaN seeds are placed by the local affine motion of their seeded
        neighbours; the dots' initial shape change (the affine warp) is estimated the
        same way, so the correlation starts close at large strain too.

        Parameters
        ----------
        u, v : (n_target,) arrays
            Seed positions in frame ``frame_index``, NaN where unknown.
        frame_index : int
            Index in the series of the next frame :meth:`advance` will be given.
        """
        import copy

        run = self._run
        seed = np.stack([np.asarray(v, float), np.asarray(u, float)], axis=1)
        if seed.shape != (run.n, 2):
            raise ValueError(f"u and v must have shape ({run.n},); got {seed.shape[:1]}")
        if int(frame_index) != frame_index or frame_index < 1:
            raise ValueError(f"frame_index must be an integer >= 1; got {frame_index!r}")
        good = np.isfinite(seed).all(axis=1)
        if good.sum() < 3:
            raise TrackingError("fewer than three seeded targets: cannot start the chunk")
        new = copy.deepcopy(self)
        nrun = new._run
        disp = np.where(good[:, None], seed - run.pos0, 0.0)
        if run.nbr is not None:
            coef, valid = neighbour_affine(run.pos0, disp, good, run.nbr)
            fill = ~good & valid
            seed[fill] = run.pos0[fill] + coef[fill, 0, :]
            grad = np.where(valid[:, None, None], coef[:, 1:, :], 0.0)  # d(dv, du)/d(row, col)
            nrun.affine = np.stack(
                [grad[:, 1, 1], grad[:, 0, 1], grad[:, 1, 0], grad[:, 0, 0]], axis=1
            )
        placed = np.isfinite(seed).all(axis=1)
        nrun.pos = np.where(placed[:, None], seed, run.pos0)
        nrun.vel = np.zeros_like(run.vel)
        nrun.t_last = np.full_like(run.t_last, int(frame_index) - 1)
        nrun.visible = run.visible & placed
        nrun.reseeded = True
        new.frames_done = int(frame_index)
        return new

    def first(self, time=0) -> xr.Dataset:
        """The first frame's result (``time`` dimension of length 1)."""
        return self._collect(_Frames([]), range(0), np.asarray([time]), with_first=True)

    def advance(self, frames, times=None) -> xr.Dataset:
        """Track the frames that follow those done so far.

        Parameters
        ----------
        frames : sequence of (H, W) arrays or image paths, or a (T, H, W) array
            The next frames of the series.
        times : (T,) array, optional
            Their ``time`` coordinate; default their frame index in the series.

        Returns
        -------
        xarray.Dataset
            As :meth:`HybridTracker.track`, over these frames only.
        """
        src = _Frames(frames)
        n_t = len(src)
        if times is None:
            times = np.arange(self.frames_done, self.frames_done + n_t)
        times = np.asarray(times)
        if times.shape != (n_t,):
            raise ValueError(f"times must have shape ({n_t},) like frames; got {times.shape}")
        return self._collect(src, range(n_t), times, with_first=False)

    def _skip(self, img) -> int | None:
        """The frame flag of a frame that is not tracked, or None to track it."""
        if not isinstance(img, np.ndarray):  # an io.FrameFlag
            log.info("frame %d flagged %s: %s", self.frames_done, img.status, img.reason)
            return _F.meanings.index(img.status)
        if img.shape != self.shape:
            raise TrackingError(
                f"frame {self.frames_done} has shape {img.shape} but frame 0 has "
                f"{self.shape}; all frames of a series must have the same size"
            )
        if img.dtype.kind == "f" and not np.isfinite(img).any():
            log.info("frame %d flagged no_data: no finite pixel", self.frames_done)
            return _F.no_data
        return None

    def _collect(self, src, indices, times, *, with_first: bool) -> xr.Dataset:
        run = self._run
        n = run.n
        n_t = len(indices) + int(with_first)
        u = np.full((n_t, n), np.nan)
        v = np.full((n_t, n), np.nan)
        zn = np.full((n_t, n), np.nan)
        st = np.full((n_t, n), _T.lost, np.int8)
        fs = np.zeros(n_t, np.int8)
        cov = [] if self.tracker.covariance else None  # one (n, 2, 2) or None a frame
        k0 = 0
        if with_first:
            u[0], v[0], zn[0], st[0] = self._first
            if cov is not None:  # the reference photo: every later one is measured from it
                cov.append(errors.reference_covariance(st[0] == _T.tracked))
            k0 = 1
        desc, quiet = getattr(self, "label", "tracking"), not self.tracker.progress or not indices
        bar = tqdm(indices, disable=quiet, desc=desc, unit="frame")
        for k, i in enumerate(bar, start=k0):
            img = src[i]
            flag = self._skip(img)
            if flag is not None:  # not tracked: targets lost (NaN), state kept
                cov is None or cov.append(None)
                fs[k] = flag
                self.frames_done += 1
                continue
            fs[k], pos, zn[k], st[k] = run.step(img, self.frames_done)
            v[k], u[k] = pos[:, 0], pos[:, 1]
            cov is None or cov.append(run.errors.last)
            self.frames_done += 1
        bar.close()
        ds = xr.Dataset(
            {
                "u": (("time", "target"), u),
                "v": (("time", "target"), v),
                "zncc": (("time", "target"), zn),
                "status": (("time", "target"), st),
                "frame_status": ("time", fs),
            },
            coords={"time": times, **self.coords},
        )
        cfg = self.tracker
        ds.attrs.update(
            method=cfg.method,
            template=cfg.template,
            subset_radius=run.radius,
            search=cfg.search,
            tracker=repr(cfg),
        )
        if cov is not None:
            ds = ds.assign(errors.covariance_variables(cov, n))
        return annotate(ds, status=_T, frame_status=_F)


class _Run:
    """State of one ``track`` call (positions, templates); discarded afterwards.

    Every field is declared in ``__init__``; :meth:`first_frame` fills the per-target
    state from frame 0, :meth:`step` advances it. Checkpoints keep it between chunks as
    data, each field declared with its dtype and shape in ``_session_state`` (a field
    added here must be declared there too).
    """

    def __init__(self, cfg: HybridTracker, first: np.ndarray, pos0: np.ndarray, area):
        n = len(pos0)
        self.cfg = cfg
        self.shape = first.shape
        self.n = n
        self.pos0 = pos0
        self.first = first  # frame 0, until first_frame has used it
        if area is None:
            area = self._probe_area(first, pos0)
        self.r_dot = math.sqrt(float(np.nanmedian(area)) / math.pi)
        self.radius = cfg.subset_radius or math.ceil(1.2 * self.r_dot + 5)
        k = min(cfg.neighbours, n - 1)
        #: (n, k) indices of each target's nearest neighbours in frame 0, or None
        self.nbr = cKDTree(pos0).query(pos0, k=k + 1)[1][:, 1:] if k >= 3 else None
        # motion: position (row, col), velocity per frame, frame of the last measurement
        self.pos = pos0.copy()
        self.vel = np.zeros((n, 2))
        self.t_last = np.zeros(n, np.int64)
        self.visible = np.ones(n, bool)
        #: measured cleanly (ZNCC >= zncc_threshold) in the last frame; None before it
        self.trusted: np.ndarray | None = None
        #: where ``pos`` is the neighbours' estimate (``predicted``), not a measurement
        self.estimated = np.zeros(n, bool)
        self.reseeded = False  # the next step follows TrackingSession.reseeded
        # templates: integer centre, sub-pixel offset, affine shape, frame taken from
        self.center = np.zeros((n, 2), np.int64)
        self.delta = np.zeros((n, 2))
        self.affine = np.zeros((n, 4))  # u_x, u_y, v_x, v_y
        self.t_template = np.zeros(n, np.int64)
        self.ref: sp.IcgnReference | None = None  # method "icgn": reference subsets
        self.ext: np.ndarray | None = None  # ... and their largest point offset (n,)
        self.tmpl: np.ndarray | None = None  # method "biquadratic": (n, t, t) templates
        self.tmpl_ok: np.ndarray | None = None  # ... and which of them are usable (n,)
        # frame 0's look, the yardstick of the contrast checks (first_frame)
        self.polarity = np.ones(n)  # +1 bright dots, -1 dark dots
        self.contrast0 = 0.0  # median max - min of the windows
        self.level0 = 0.0  # median mean grey level of the windows
        self.contrast_t0 = np.zeros(n)  # each target's own max - min
        #: each target's own dot level and PTV blob area (pixel2) in frame 0 (_ptv_step)
        self.level_t0: np.ndarray | None = None
        self.area_t0: np.ndarray | None = None
        #: the random errors' state (HybridTracker(covariance=True)), else None
        self.errors = errors.ErrorState.start(n) if cfg.covariance else None

    def _probe_area(self, img, pos):
        half = int(min(40, (min(img.shape) - 1) // 2))
        win, org, _ = sp.extract_windows(img, np.rint(pos).astype(int), half)
        _, area, _ = sp.ptv_centroids(win, pos - org, _ptv_step.polarity(win))
        if not np.isfinite(area).any():
            raise ValueError("no target blobs found at start's u, v in frame 0")
        return area

    # -- templates -------------------------------------------------------------------

    def _set_templates(self, img, pos, sel, t=0):
        """(Re)build the templates of targets ``sel`` from frame ``t`` at ``pos[sel]``."""
        cfg = self.cfg
        self.t_template[sel] = t
        if self.errors is not None:  # the templates' part of the errors is to compute
            self.errors.unit = None
        center = np.rint(pos[sel]).astype(np.int64)
        if cfg.method == "icgn":
            half = self.radius + cfg.order + 3
            win, org, inside = sp.extract_windows(img, center, half)
            ref = sp.icgn_reference(
                win,
                org,
                self.radius,
                order=cfg.order,
                pixels=cfg.subset_pixels,
                gradient=cfg.gradient,
            )
            st = ref.status.copy()
            st[~inside] = sp.OUT_OF_WINDOW
            ref = ref._replace(status=st)
            self.ref = ref if self.ref is None else _merge(self.ref, ref, sel)
            if self.ext is None:
                self.ext = np.zeros(self.n)
            used = ref.weight > 0
            self.ext[sel] = np.max(
                np.where(used, np.maximum(np.abs(ref.xi), np.abs(ref.eta)), 0), axis=1
            )
        else:
            win, org, inside = sp.extract_windows(img, center, self.radius)
            if self.tmpl is None:
                self.tmpl = np.zeros((self.n, *win.shape[1:]))
                self.tmpl_ok = np.zeros(self.n, bool)
            self.tmpl[sel] = win
            self.tmpl_ok[sel] = inside & (win.max((1, 2)) > win.min((1, 2)))
        self.center[sel] = center
        self.delta[sel] = pos[sel] - center
        self.affine[sel] = 0.0

    def first_frame(self):
        """Polarity, contrast and templates from frame 0; frame 0's result."""
        n = self.n
        img = self.first
        half = self._window_half()
        win, _, inside = sp.extract_windows(img, np.rint(self.pos).astype(int), half)
        self.polarity = _ptv_step.polarity(win)
        self.contrast0 = (
            np.median((win.max((1, 2)) - win.min((1, 2)))[inside]) if inside.any() else 0
        )
        self.level0 = float(np.median(win.mean(axis=(1, 2))[inside])) if inside.any() else 0.0
        self._set_templates(img, self.pos, np.arange(n))
        # each target's own contrast in the windows it will be measured in: a coloured
        # dot has a fraction of a black dot's grey-level contrast, and must be judged
        # against itself, not against the frame's median
        half = self._window_half()
        org, _ = sp.window_origins(img.shape, np.rint(self.pos).astype(int), half)
        lo, hi, _ = sp.window_stats(img, org, half)
        self.contrast_t0 = hi - lo
        # ... and its own dot, as the PTV step will look for it
        self.level_t0 = _ptv_step.own_level(img, self.pos, self.polarity, self.r_dot)
        self.area_t0 = None  # no area check on frame 0's own blobs
        _, found, area = _ptv_step.estimates(img, self.pos, half, np.arange(n), self)
        self.area_t0 = np.where(found, area, np.nan)
        ok = self._template_ok() & inside
        self.visible = ok
        status = np.where(ok, _T.tracked, _T.out_of_view).astype(np.int8)
        u = np.where(ok, self.pos[:, 1], np.nan)
        v = np.where(ok, self.pos[:, 0], np.nan)
        return u, v, np.where(ok, 1.0, np.nan), status

    def _template_ok(self):
        if self.cfg.method == "icgn":
            return self.ref.status == sp.OK
        return self.tmpl_ok.copy()

    # -- one frame -------------------------------------------------------------------

    def _window_half(self, sel=None):
        """Half side of the current-frame windows.

        The warped subset points plus the spline support (``"icgn"``), or the dot
        plus the search range (``"biquadratic"``).
        """
        cfg = self.cfg
        if sel is None:
            sel = np.arange(self.n)
        # one target's wild shape estimate (a failed neighbour fit, a huge step between
        # photos) must not widen every window past the image: size for gradients up to
        # _MAX_GRADIENT; a target beyond that fails in its own window and is flagged
        each = np.abs(self.affine[sel]).reshape(-1, 2, 2).sum(2).max(1)
        a = float(each[each <= 2 * _MAX_GRADIENT].max(initial=0))
        if cfg.method == "icgn" and self.ext is not None:
            ext = float(self.ext[sel].max(initial=1.0))
            return math.ceil(ext * (1 + a) + 1.5) + cfg.order // 2 + 3
        return math.ceil(self.radius * (1 + a) + 1.5) + cfg.search + 2

    def _measure(self, img, pred, sel, *, ptv=None, half=None):
        """PTV estimate + sub-pixel correlation for targets ``sel`` near ``pred``.

        ``ptv (m,) bool``: targets that get a PTV estimate before the correlation
        (default all). The others are correlated straight from ``pred``; those whose
        match then fails (or whose ZNCC is below ``zncc_threshold``) are measured again
        with the PTV estimate, so that every target ends with what the full hybrid would
        give it.

        Returns positions (m, 2), zncc (m,), ok (m,), inside (m,), affine (m, 4), and
        the contrast (max - min) and mean of each target's window (m,).
        """
        cfg = self.cfg
        m = len(sel)
        if half is None:
            half = self._window_half(sel)
        half = min(half, (min(img.shape[:2]) - 1) // 2)  # a window never exceeds the image
        cen = np.rint(pred).astype(np.int64)
        org, inside = sp.window_origins(img.shape, cen, half)
        if cfg.method != "icgn":  # "icgn" gets them from the correlation kernel
            lo, hi, mean = sp.window_stats(img, org, half)
            contrast = hi - lo
        startp = pred.copy()
        do_ptv = np.ones(m, bool) if ptv is None else np.asarray(ptv, bool)
        pi = np.flatnonzero(do_ptv)
        if pi.size:
            est, found, _ = _ptv_step.estimates(img, pred[pi], half, sel[pi], self)
            near = found & (np.abs(est - pred[pi]).max(axis=1) <= 1.0)
            jump = ~(near | ~found)
            startp[pi[jump]] = est[jump]
        if cfg.method == "icgn":
            moved = np.flatnonzero(np.abs(np.rint(startp) - cen).max(axis=1) > 1)
            if moved.size:
                o2, i2 = sp.window_origins(img.shape, np.rint(startp[moved]).astype(int), half)
                org[moved], inside[moved] = o2, i2
            ref = _take(self.ref, sel)
            a = self.affine[sel]
            c, d = self.center[sel], self.delta[sel]
            p0 = np.zeros((m, 6))
            p0[:, [1, 2, 4, 5]] = a
            p0[:, 0] = startp[:, 1] - c[:, 1] - d[:, 1] - (a[:, 0] * d[:, 1] + a[:, 1] * d[:, 0])
            p0[:, 3] = startp[:, 0] - c[:, 0] - d[:, 0] - (a[:, 2] * d[:, 1] + a[:, 3] * d[:, 0])
            p, zncc, st, _, wstats = sp.icgn_image(
                ref,
                img,
                org,
                half,
                p0,
                order=cfg.order,
                max_iter=cfg.max_iter,
                tol=cfg.tol,
                active=inside,
            )
            lo, hi, mean = wstats
            contrast = hi - lo
            pos = np.stack(
                [
                    c[:, 0] + d[:, 0] + p[:, 3] + p[:, 4] * d[:, 1] + p[:, 5] * d[:, 0],
                    c[:, 1] + d[:, 1] + p[:, 0] + p[:, 1] * d[:, 1] + p[:, 2] * d[:, 0],
                ],
                axis=1,
            )
            aff = p[:, [1, 2, 4, 5]]
        else:
            c, d = self.center[sel], self.delta[sel]
            s0 = np.rint(startp - c - d).astype(np.int64)
            bw, _, bin_ = sp.extract_windows(img, c + s0, self.radius + cfg.search)
            shift, zncc, st = sp.biquadratic(self.tmpl[sel], bw)
            st[~self.tmpl_ok[sel]] = sp.FLAT
            inside &= bin_
            pos = c + d + s0 + shift
            aff = np.zeros((m, 4))
        ok = (st == sp.OK) & inside & (zncc >= cfg.min_zncc)
        # the hybrid search range: correlation only +/- search around the estimate
        ok &= np.abs(pos - startp).max(axis=1) <= cfg.search + 0.5
        ok &= contrast >= cfg.min_contrast * self.contrast_t0[sel]
        pos[~ok] = np.nan
        # PTV on demand: a target correlated without its PTV estimate must match well,
        # else it is measured again the full way (PTV estimate, then correlation)
        with np.errstate(invalid="ignore"):
            again = np.flatnonzero(~do_ptv & ~(ok & (zncc >= cfg.zncc_threshold)))
        if again.size:
            out = self._measure(img, pred[again], sel[again], half=half)
            for mine, theirs in zip(
                (pos, zncc, ok, inside, aff, contrast, mean), out, strict=True
            ):
                mine[again] = theirs
        return pos, zncc, ok, inside, aff, contrast, mean

    def _shape_from_neighbours(self):
        """Start the affine shape of frame-0 templates from the neighbours' motion.

        The Gauss-Newton steps leave out the warp directions that a dot's template
        does not determine (the rotation of a round dot, and for a small or
        low-contrast dot one more deformation direction whose information is below
        the rank tolerance): those keep their start value. Started from the last
        frame's warp they would stay at zero as the specimen deforms, and at large
        strain the mismatched shape drags the correlation down until the match fails
        (seen on the coloured reference dots beyond 15 % axial strain). The local
        affine fit of the good neighbours' displacements since frame 0 gives the
        surface's displacement gradient around each target: the start of all four
        shape parameters, of which the data then refine those they determine.
        """
        tmpl0 = self.t_template == 0
        good = self.visible & np.isfinite(self.pos).all(axis=1)
        good &= (good if self.trusted is None else self.trusted) & tmpl0
        if good.sum() < 3:
            return
        disp = np.where(good[:, None], self.pos - self.pos0, 0.0)
        coef, valid = neighbour_affine(self.pos0, disp, good, self.nbr)
        grad = coef[:, 1:, :]  # d(dv, du) / d(row, col)
        nb = np.stack([grad[:, 1, 1], grad[:, 0, 1], grad[:, 1, 0], grad[:, 0, 0]], axis=1)
        use = tmpl0 & valid & np.isfinite(nb).all(axis=1)
        use &= (np.abs(nb) <= _MAX_GRADIENT).all(axis=1)  # beyond: a failed fit, not a shape
        self.affine[use] = nb[use]

    def _needs_ptv(self, gap, reseeded):
        """Targets that get a PTV estimate before the correlation, ``(n,) bool``.

        The PTV step guards the correlation against jumps it cannot follow. A target
        measured cleanly in the previous frame (tracked or corrected, ZNCC at least
        ``zncc_threshold``) whose predicted motion is at most 1 px starts from its
        prediction alone; any failure of that match sends it through the PTV step
        after all (``_measure``). Everything else -- ``ptv="always"``, a fresh reseed,
        targets predicted, lost or missed in the last frame, fast movers -- gets the
        PTV estimate first.
        """
        if self.cfg.ptv == "always" or reseeded:
            return np.ones(self.n, bool)
        trusted = self.visible if self.trusted is None else self.trusted
        slow = np.abs(self.vel * gap[:, None]).max(axis=1) <= 1.0
        return ~(trusted & slow & (gap == 1))

    def step(self, img, t):
        cfg = self.cfg
        n = self.n
        gap = (t - self.t_last)[:, None]
        pred = self.pos + self.vel * gap
        allx = np.arange(n)
        # just after a reseed the "motion" is the seed's own error, not a motion the
        # neighbours could vouch for: the labelled seeds stand in for that check once
        reseeded = self.reseeded
        self.reseeded = False
        if self.errors is not None:
            self.errors.last = None
        if cfg.method == "icgn" and self.nbr is not None and not reseeded:
            self._shape_from_neighbours()
        pos, zncc, ok, inside, aff, contrast, mean = self._measure(
            img, pred, allx, ptv=self._needs_ptv(gap[:, 0], reseeded)
        )
        # whole-frame check: a flash or a dark frame washes the dots out everywhere
        level = np.median(contrast[inside]) if inside.any() else 0.0
        if level < cfg.min_contrast * self.contrast0:
            bright = np.median(mean[inside]) if inside.any() else 0.0
            flag = _F.flash if bright > self.level0 else _F.dark
            log.info("frame %d flagged %s: dots washed out", t, _F.meanings[flag])
            self.reseeded = reseeded  # not used up by a frame that was not tracked
            return flag, np.full((n, 2), np.nan), np.full(n, np.nan), np.full(n, _T.lost, np.int8)
        status = np.full(n, _T.tracked, np.int8)
        oov = ~inside | ~self.visible
        bad = ~ok & ~oov
        if self.nbr is not None and not reseeded:
            last = (self.visible & ~self.estimated, self.pos0, self.pos, gap[:, 0])
            out, dpred, valid, tol, late = check_motion(last, pos, ok & ~oov, self.nbr, cfg)
            bad |= out
            # a target back from a prediction or a gap, with no fresh neighbour to say
            # where it is, is not taken on its own word: lost, until one can
            unconfirmed = ok & ~oov & late & ~valid
            status[unconfirmed], pos[unconfirmed], zncc[unconfirmed] = _T.lost, np.nan, np.nan
        else:
            dpred, tol = np.full((n, 2), np.nan), np.full(n, cfg.mistrack_tol)
            valid, late = np.zeros(n, bool), np.zeros(n, bool)
        retry = np.flatnonzero(bad)
        if retry.size:
            out = (pos, zncc, aff, status)
            search_again(
                self._measure, img, t, self.pos, retry, pred, (dpred, valid, tol, late), out
            )
        status[oov] = _T.out_of_view
        pos[oov] = np.nan
        zncc[oov] = np.nan
        measured = (status == _T.tracked) | (status == _T.corrected)
        # state update
        newpos = np.where(measured[:, None], pos, np.nan)
        gap1 = gap[:, 0]
        self.vel[measured] = (newpos[measured] - self.pos[measured]) / gap1[measured, None]
        self.pos[measured] = newpos[measured]
        self.t_last[measured] = t
        self.affine[measured] = aff[measured]
        self.trusted = measured & (zncc >= cfg.zncc_threshold)
        pred_only = status == _T.predicted
        self.estimated[measured], self.estimated[pred_only] = False, True
        self.pos[pred_only] = pos[pred_only]
        self.vel[pred_only] = dpred[pred_only] / gap1[pred_only, None]
        self.t_last[pred_only] = t
        # template update
        if cfg.template == "previous":
            upd = np.flatnonzero(measured)
        elif cfg.template == "auto":
            upd = np.flatnonzero(measured & (zncc < cfg.zncc_threshold))
        else:
            upd = np.empty(0, np.int64)
        if self.errors is not None:
            errors.track(self, img, zncc, measured, upd)
        if upd.size:
            self._set_templates(img, self.pos, upd, t)
            bad_t = upd[~self._template_ok()[upd]]
            if bad_t.size:  # keep tracking, template could not be rebuilt there
                log.info("frame %d: %d templates could not be rebuilt", t, bad_t.size)
        out_pos = np.where(
            ((status == _T.tracked) | (status == _T.corrected) | pred_only)[:, None], pos, np.nan
        )
        return _F.ok, out_pos, zncc, status
