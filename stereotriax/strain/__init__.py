"""Surface strains from the 3D target points: quad elements, Fig. 11 strains, regression.

A :class:`StrainMesh` groups four neighbouring targets of the dot grid into a quad
element (the paper's Fig. 11) from their grid labels ``(row, col)``; the same mesh is
evaluated on every face. :meth:`StrainMesh.strains` gives, per element and time,

* the paper's Fig. 11 strains (nominal, compression positive): axial strain from the
  two vertical node pairs, circumferential strain from the two horizontal chords in
  the X-Z plane, radial strain from the four node radii;
* strains from the surface deformation gradient of the bilinear quad, in the
  axial/circumferential tangent basis of the reference element: axial,
  circumferential and engineering shear strain, as nominal (Biot), logarithmic
  (Hencky) or Green-Lagrange strain.

Sign convention
---------------
Strain is a fraction, **compression positive** (soil mechanics): a shortening fibre
has a positive strain, a specimen that bulges has a *negative* radial and
circumferential strain. For a stretch ``lambda`` (current length / reference length)
the three measures are ``1 - lambda`` (nominal), ``-ln(lambda)`` (log) and
``-(lambda**2 - 1)/2`` (Green-Lagrange).

Node order (paper Fig. 11)
--------------------------
Nodes 1-2 and 3-4 are the vertical pairs, 1-3 and 2-4 the horizontal pairs::

    2 ---- 4        row r + dr
    |      |
    1 ---- 3        row r
   col c   col c + dc

For the ``"square"`` layout ``dr = 1`` and ``dc = 1``. Global column labels that wrap
round the perimeter (``0 .. n - 1``, as the synthetic ``Specimen``) need
``from_grid(..., n_columns=n)`` to close the ring. For the ``"staggered"`` layout
(alternate rows shifted by half a pitch) the quad joins rows ``r`` and ``r + 2``,
which share their columns, and the next column ``c + dc`` of the same row, where
``dc`` is the smallest column step found within one row (1 when each row numbers its
own columns, 2 when columns are counted in half pitches). Staggered quads of rows
``(r, r + 2)`` and ``(r + 1, r + 3)`` overlap by half their height: every element still
has exact vertical pairs and horizontal chords, which is what Fig. 11 needs. Elements
never bridge a gap in the grid (a hidden strip): a quad needs all four labels.
"""

from stereotriax.strain._kernels import to_log_strain
from stereotriax.strain._mesh import StrainMesh, fit_axis
from stereotriax.strain._profiles import (
    face_average,
    moving_average,
    regression_axial_strain,
    row_profile,
    vertical_displacement,
)

__all__ = [
    "StrainMesh",
    "face_average",
    "fit_axis",
    "moving_average",
    "regression_axial_strain",
    "row_profile",
    "to_log_strain",
    "vertical_displacement",
]

for _name in __all__:  # documented and shown where users import them
    globals()[_name].__module__ = __name__
del _name
