"""Dot targets: find, filter and number them (paper: stereo-matching and Figs. 4 and 6).

The measurement chain starts here. :class:`TargetGrid` describes the dot pattern on the
membrane (square or staggered, reference row and column colours or ring markers) and
:meth:`TargetGrid.detect` turns one image into a Dataset of numbered targets: the same
``(row, col)`` in two cameras of a pair *is* the stereo match (paper, Fig. 2-3).

Steps
-----
1. **Binarisation** (paper, Fig. 4b): adaptive Gaussian thresholding, block 4-6 times
   the dot diameter, offset 10-20 grey levels. OpenCV's ``adaptiveThreshold`` with a
   Gaussian of a 251 px block costs about a second on an 18 MP frame; the local mean
   is a smooth field (sigma = 38 px for that block), so :func:`adaptive_threshold`
   computes it on an image downsampled by area averaging (factor ``sigma // 3``),
   blurs it there with the matching sigma, and interpolates the threshold back
   bicubically in 1/16 grey-level fixed point: the same binary image to within a
   few edge pixels per frame, the same blobs, centroids equal to ~0.02 px. Colour
   images are binarised on the channel maximum (light dots) or minimum (dark dots).
2. **Blobs** (:func:`find_blobs`): ``cv2.connectedComponentsWithStats`` gives area,
   bounding box and binary centroid; perimeter (``cv2.arcLength``), holes (ring
   markers) and the grey-level weighted centroid are computed on the few hundred
   candidate blobs only. Noise is rejected automatically by size (robust statistics
   of the log filled-area distribution) and shape (circularity ``4 pi A / P**2``).
3. **Colour references**: each blob's mean colour is divided channel by channel by
   the colour of the membrane around it (a local von Kries white balance, so casts
   and white balance cancel); its log-chromaticity direction is compared with the
   reference colours'. Reference blobs are grouped into chains; the chain nearest
   the image centre is this face's (a view may show other faces' reference columns
   at its edges), and the reference intersection is the reference blob closest to
   both the fitted reference-row and reference-column curves.
4. **Numbering**: region growing on the lattice. From the origin and its first ring
   of neighbours (lattice vectors confirmed by a repeat, so a spurious blob next to
   the origin cannot become one), every unlabelled blob near the labelled set gets
   fractional lattice coordinates from a weighted local quadratic fit of its
   labelled neighbours (``(lattice x, row) -> (u, v)``, ridge-regularised towards
   affine) and is accepted when they are within ``tolerance`` of a free site next to
   a labelled one, with an area close to its neighbours'. The fit is local, so
   perspective, the cylinder's foreshortening and refraction are absorbed. Gaps
   (hidden strips, the drainage tube) are crossed by jumps of up to ``max_gap``
   sites, one at a time, only over sites with no blob on them. Every label is then
   checked by leave-one-out prediction from its neighbours (a blob more than 0.12
   lattice steps off its site, or with no labelled neighbour, is rejected and the
   growth resumed): spurious blobs are those that never fit a site.

Labels
------
``row`` counts from the reference row, positive *upward* in the image (decreasing
``v``, increasing world ``y``); ``col`` counts from the reference column, positive to
the right (increasing ``u``), as :mod:`stereotriax.synthetic.specimen` numbers the
faces. In a ``"staggered"`` grid ``col`` is the integer index within the row and rows
of odd index (``row % 2 == 1``, also for negative rows) sit half a column further to
the right: lattice abscissa ``col + 0.5 * (row % 2)``.

Layout
------
One private module per step, with :class:`TargetGrid` (``_grid``) the facade that runs
them: ``_threshold`` (step 1), ``_blobs`` (step 2), ``_colour`` (step 3, with the
reference chains and curves), ``_numbering`` (step 4). Each imports only the steps
before it; the public names are imported from here.
"""

from stereotriax.targets._blobs import find_blobs
from stereotriax.targets._colour import NAMED_COLOURS
from stereotriax.targets._grid import LAYOUTS, TargetGrid
from stereotriax.targets._threshold import POLARITIES, adaptive_threshold, opencv_gaussian_sigma

__all__ = [
    "LAYOUTS",
    "NAMED_COLOURS",
    "POLARITIES",
    "TargetGrid",
    "adaptive_threshold",
    "find_blobs",
    "opencv_gaussian_sigma",
]

for _f in (TargetGrid, adaptive_threshold, find_blobs, opencv_gaussian_sigma):
    _f.__module__ = __name__  # documented, pickled and shown where users import them
del _f
