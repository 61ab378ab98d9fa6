"""The fitting method, pixel by pixel over a band (no files, no threads): thesis Algorithm 1
(Savva 2017, Appendix A) as array code, then a batched Levenberg-Marquardt refinement on the full
model of docs/spec.md section 2.

Modules in the order of a band's fit: ``options`` (the method's parameters), ``orbit`` (light and view
geometry, the coat), ``rings`` (rings and their DFTs), ``symmetry`` (fiber azimuth), ``irls`` (elevation
and width), ``colours`` (k_d, k_f), ``lobe`` (the fiber lobe and its gradient), ``refine`` (LM),
``tail`` (steep fibers: the elevation x width search and pooled axes), ``select`` (is a lobe there: BIC), ``weights`` and ``robust`` (noise and outlier weights),
``normals`` (a normal per pixel), ``band`` (one band, all of the
above), ``matte`` (the fill of matte pixels). Shapes in docstrings: ``P`` pixels, ``n`` lights.
Everything public is re-exported here; the modules import each other directly, never this package.
"""
from __future__ import annotations

from .options import (
    FIT_DIFFUSE, FIT_ONE_LOBE, FIT_TWO_LOBES, FIT_CASE_NAMES, BETA_RANGE, ELEVATION_LIMIT, NO_FIBER_AXIS,
    NO_FIBER_WIDTH, FitOptions, thesis_options
)
from .orbit import (
    OrbitGeometry, take_pixels, band_geometry, geometry_at, SMOOTH_TOLERANCE, smooth_stride, ColumnGrid,
    coat_reflection, smooth_band_inputs
)
from .rings import (
    AZIMUTH_TOLERANCE, ring_groups, resample_ring, RingTransform, distinct_azimuths, prepare_rings
)
from .symmetry import (
    symmetry_axis
)
from .irls import (
    sorted_indices, top_indices, irls_gaussian
)
from .colours import (
    signal_energy, grey_signal, diffuse_moments, solve_colours
)
from .lobe import (
    lobe_and_gradient
)
from .refine import (
    BandData, LobeFit, refine
)
from .tail import (
    tail_search, pool_axes
)
from .select import (
    diffuse_fit, delta_bic, select_lobe
)
from .normals import (
    lambertian_normals, local_geometry, refine_normals, significant_normals, to_sample_frame, to_shading_frame
)
from .band import (
    BandResult, fit_band, classify, band_maps
)
from .matte import (
    BlockSums, fill_unobserved
)
