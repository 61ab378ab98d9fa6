"""The method's parameters (docs/spec.md section 5): :class:`FitOptions`, the thesis method alone
(:func:`thesis_options`), and the fit-case labels. How a fit is run (bands, threads, processes)
is :class:`fitter.pipeline.RunOptions`.
"""

from __future__ import annotations

import dataclasses
import math

from .. import model


FIT_DIFFUSE, FIT_ONE_LOBE, FIT_TWO_LOBES = 0, 1, 2


FIT_CASE_NAMES = {FIT_DIFFUSE: "diffuse", FIT_ONE_LOBE: "one_lobe", FIT_TWO_LOBES: "two_lobes"}


BETA_RANGE = (0.01, 0.6)


ELEVATION_LIMIT = math.radians(80.0)


# The maps' "none" value of a pixel with no fiber (docs/spec.md section 4): the normal itself as the
# axis (never a fitted axis: fits stay within ELEVATION_LIMIT of the plane) and a placeholder width.
NO_FIBER_AXIS = (0.0, 0.0, 1.0)
NO_FIBER_WIDTH = 0.2


@dataclasses.dataclass
class FitOptions:
    refine_iterations: int = 8        # 0 = the thesis method alone (--fast)
    irls_iterations: int = 10         # thesis: at most 10 IRLS steps
    irls_tolerance: float = 0.01      # thesis: stop within 1% of the signal
    baseline_percentile: float = 6.0  # thesis: subtract the 6th percentile
    azimuth_samples: int = 0          # fold axes over 180 degrees (0: as many as the ring's lights)
    axis_penalty: float = 0.5         # weight of the high-intensity penalty on fold axes
    axis_candidates: int = 2          # 2: also try the axis 90 degrees away, keep the better fit
    elevation_starts_deg: tuple = (-45.0, -30.0, -15.0, 15.0, 30.0, 45.0)  # compete with the IRLS elevation
    # Steep fibers (issue 14): pixels fitted beyond tail_from_deg are searched again over these
    # elevations (their fit's side) times widths, and the refined best is kept where it fits better.
    tail_from_deg: float = 12.0
    tail_elevations_deg: tuple = (10.0, 15.0, 20.0, 25.0, 30.0, 35.0, 40.0, 45.0, 50.0)
    tail_widths: tuple = (0.04, 0.07, 0.12, 0.2, 0.34)
    pool_axes: bool = True            # steep pixels: the mean axis of their 3 x 3 neighbours (tail.pool_axes)
    pool_gate_deg: float = 6.0        # ... of the neighbours within this angle of the pixel's axis
    pool_tolerance: float = 2.0       # ... kept where the residual grows by under this many noise spreads
    fill_matte: bool = True           # give matte pixels the axis and width of their fibrous neighbours
    fill_share: float = 0.2           # ... where they make at least this share of the nearest window (matte.py)
    # Model selection (issue 17, fitting/select.py): a lobe is kept only where the BIC says it is
    # significant; selection_penalty scales the BIC's charge for the lobe's six extra unknowns.
    select_lobe: bool = True
    selection_penalty: float = 1.0
    # Independent samples per light for the BIC: 3 (channels with their own noise: raw, EXR, PNG);
    # 1 where JPEG's YCbCr coding ties the channels' errors; None: 1 for JPEG photographs, else 3.
    selection_channels: int | None = None
    # Per-light intensity from the data (pipeline/gains.py): estimate_gains fits a sample of pixels
    # first; light_gains (one per light, or None) divide each light's samples.
    estimate_gains: bool = False
    light_gains: tuple | None = None
    # Robust weights (issue 17, fitting/weights.py, fitting/robust.py): this many reweighted refits;
    # noise_weights: each sample also by its expected noise (estimated from the band's residuals).
    robust_iterations: int = 3
    noise_weights: bool = True
    # A normal per pixel (issue 17, fitting/normals.py), radiance captures only: photometric stereo,
    # then this many Gauss-Newton steps on the normal with the lobe held, kept where the BIC says so.
    fit_normals: bool = True
    normal_iterations: int = 4
    normal_rounds: int = 2            # fits in the shading frame, each after the normal's refinement
    shadow_ratio: float = 0.5         # samples under this share of the pixel's diffuse level: cast shadows
    subtract_coat: bool = True        # remove the (tiny) GGX coat before fitting
    coat_roughness: float = model.DEFAULT_COAT_ROUGHNESS
    coat_weight: float = model.DEFAULT_COAT_WEIGHT


def thesis_options(**overrides):
    """The thesis method alone (Algorithm 1, ``fit --fast``): one fold axis, the IRLS
    elevation and width, linear colours; no extra starts, no tail search, no model refinement, no
    per-pixel normal (its Gauss-Newton needs the refined lobe: on the thesis's lobe it takes up the
    lobe's error) and no robust refits (they made the fast fit 5x slower: 256 x 256 x 100, 6.0 s
    against 1.3 s). The model selection stays (a fiberless pixel still gets k_f = 0)."""
    return FitOptions(**{"refine_iterations": 0, "axis_candidates": 1, "elevation_starts_deg": (),
                        "tail_elevations_deg": (), "pool_axes": False, "fit_normals": False,
                        "robust_iterations": 0, **overrides})
