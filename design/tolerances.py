"""Numerical tolerances shared by the geometry modules, each with the reason for its value.

(trimesh keeps its tolerances the same way, in ``trimesh.constants``.)  Thresholds that belong to one
algorithm live beside it as named module constants (``design.hollow``, ``design.tube``,
``design.skeleton``); the ones here are used in more than one module and must agree.
"""

#: A face whose doubled area is at most this times the square of the mesh's longest extent is degenerate
#: (a sliver or a repeated vertex): about fifty float64 ulps of the squared extent, so only faces that
#: are zero up to rounding count.  Used by the mesh loader's checks and by the hollowed mesh's checks.
DEGENERATE_AREA_REL = 1e-14

#: Floor of a norm or squared length before dividing by it: the smallest value well inside float64's
#: normal range, so a degenerate (zero-length) face normal or segment gives 0 rather than NaN and any real
#: one is untouched.
NORM_FLOOR = 1e-300

#: An exact zero of a level set at a sample (a mesh vertex on a cutting plane, a grid node on the inner
#: surface) is moved to the positive side by this fraction of the local scale: far below any distance that
#: matters, and it keeps the zero crossing off the sample (no zero-length edges or zero-area triangles).
ZERO_NUDGE_REL = 1e-12
