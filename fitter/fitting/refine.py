"""Beyond the thesis: batched Levenberg-Marquardt on the full model of docs/spec.md section 2, with the
six colours eliminated in closed form in every step (variable projection).
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from .. import kernels
from .colours import solve_sums
from .options import BETA_RANGE, ELEVATION_LIMIT
from .orbit import take_pixels


@dataclasses.dataclass
class BandData:
    """What a band's refinement fits to. Symbols as in docs/spec.md section 2: ``signal`` the BRDF
    samples f (P, n, 3); ``energy`` sum of f^2 per pixel and channel; ``s_in``, ``s_out`` the light
    and view directions refracted into the finish; ``t_io`` the transmittances T(wi) T(wo) (P or 1, n);
    ``diffuse_basis`` T(wi) T(wo) / pi; ``weights`` (P, n) per-sample weights of every sum (None: 1;
    ``energy`` and the diffuse moments are then weighted alike)."""
    signal: np.ndarray
    energy: np.ndarray
    s_in: np.ndarray
    s_out: np.ndarray
    t_io: np.ndarray
    diffuse_basis: np.ndarray
    coat: np.ndarray = None      # (P or 1, n): the clear coat taken off the signal (its noise stays), or None
    weights: np.ndarray = None

    def subset(self, index):
        """The data of some pixels (indices over P)."""
        pixels = self.signal.shape[0]
        pick = lambda a: None if a is None else (take_pixels(a, index) if a.shape[0] == pixels else a)  # noqa: E731
        return BandData(take_pixels(self.signal, index), self.energy[index], pick(self.s_in), pick(self.s_out),
                        pick(self.t_io), pick(self.diffuse_basis), pick(self.coat), pick(self.weights))


@dataclasses.dataclass
class LobeFit:
    """A fit of a band's pixels: ``params`` (P, 3) = (fiber azimuth, elevation, log beta), the
    colours ``k_d``, ``k_f`` (P, 3), the residual ``rss`` (P,), the fiber lobe and ``psi_h``
    (P, n) at ``params``, and ``steps`` (P,): accepted refinement steps."""
    params: np.ndarray
    k_d: np.ndarray
    k_f: np.ndarray
    rss: np.ndarray
    lobe: np.ndarray
    psi_h: np.ndarray
    steps: np.ndarray = None


def refine(data, start, iterations):
    """Batched Levenberg-Marquardt on the full model (docs/spec.md section 2), from ``start``
    (:class:`LobeFit`) on ``data`` (:class:`BandData`); returns the refined :class:`LobeFit`.

    The unknowns of one pixel are (azimuth, elevation, log beta) and the six
    colours. Each step solves the damped normal equations of all nine (so the
    strong coupling of k_f and beta is seen): the colour blocks are eliminated
    in closed form (they share one 2 x 2 matrix across channels), leaving a
    3 x 3 system per pixel. Then the colours are re-solved exactly (non-negative
    least squares) at the new axis and width: variable projection. A step is
    kept only where it lowers the residual; a pixel leaves the batch once a
    step gains less than 1e-5 of its residual or three steps in a row fail.
    The algebra below keeps the maths' symbols: y the signal, e its energy, si/so/t the refracted
    directions and transmittances, db the diffuse basis, p the parameters, r the residual.
    """
    kern = kernels.active()
    params, k_d, k_f, rss, lobe, psi_h = start.params, start.k_d, start.k_f, start.rss, start.lobe, start.psi_h
    pixels = data.signal.shape[0]
    params, k_d, k_f, rss = params.copy(), k_d.copy(), k_f.copy(), rss.copy()
    damping = np.full(pixels, 1e-3)
    failures = np.zeros(pixels, np.int32)
    steps = np.zeros(pixels, np.int32)
    lo = np.array([-np.inf, -ELEVATION_LIMIT, math.log(BETA_RANGE[0])])
    hi = np.array([np.inf, ELEVATION_LIMIT, math.log(BETA_RANGE[1])])
    # Matte pixels (no fiber colour) have no highlight to refine.
    active = np.flatnonzero(k_f.max(axis=-1) > 0)
    work, live = None, None          # the pixels of the working arrays, which of them still step
    for _ in range(iterations):
        if active.size == 0:
            break
        # Gathering the (A, n) arrays costs about a fifth of a step: the working set
        # keeps finished pixels (stepped, not stored) until a quarter has finished.
        if work is None or active.size < 0.75 * work.size:
            work = active
            sub = data if work.size == pixels else data.subset(work)
            y, si, so, t, w = sub.signal, sub.s_in, sub.s_out, sub.t_io, sub.weights
            e = sub.energy
            live = np.ones(work.size, bool)
        p, kd, kf, r0 = params[work], k_d[work], k_f[work], rss[work]
        lam = damping[work]
        # The normal equations' sums (fitter.kernels lm_system) of the basis T dh/dp for the three
        # parameters, the diffuse basis d and the lobe f; gram[3, 3] and moments[3] are d's own.
        gram, moments = kern.lm_system(si, so, t, y, p[:, 0], p[:, 1], p[:, 2], w)
        dd, dy = gram[:, 3, 3], moments[:, 3, :]
        kd64, kf64 = kd.astype(np.float64), kf.astype(np.float64)
        gg, gd, gf = gram[:, :3, :3], gram[:, :3, 3], gram[:, :3, 4]
        df, ff = gram[:, 3, 4], gram[:, 4, 4]
        # Residual r_c = y_c - k_d,c d - k_f,c f; J^T r for p and for each colour.
        gr = moments[:, :3, :] - gd[..., None] * kd64[:, None, :] - gf[..., None] * kf64[:, None, :]
        dr = dy - kd64 * dd[:, None] - kf64 * df[:, None]
        fr = moments[:, 4, :] - kd64 * df[:, None] - kf64 * ff[:, None]
        wsum = np.sum(kf64 * kf64, axis=-1)
        a_pp = gg * wsum[:, None, None]
        b_p = np.einsum("pic,pc->pi", gr, kf64)
        diag_p = np.maximum(np.diagonal(a_pp, axis1=1, axis2=2), 1e-30)
        a_pp = a_pp + (lam[:, None] * diag_p)[:, :, None] * np.eye(3)
        bdd, bff, bdf = dd * (1 + lam) + 1e-30, ff * (1 + lam) + 1e-30, df
        det = bdd * bff - bdf * bdf
        inv = np.stack([np.stack([bff, -bdf], -1), np.stack([-bdf, bdd], -1)], -2) / det[:, None, None]
        cross = np.stack([gd, gf], -1)                                     # (A, 3, 2)
        cross_inv = np.matmul(cross, inv)                                  # (A, 3, 2)
        schur = a_pp - np.matmul(cross_inv, cross.transpose(0, 2, 1)) * wsum[:, None, None]
        colour_rhs = np.stack([np.sum(kf64 * dr, -1), np.sum(kf64 * fr, -1)], -1)   # sum_c k_f,c b_c
        rhs = b_p - np.einsum("pij,pj->pi", cross_inv, colour_rhs)
        delta = np.linalg.solve(schur + np.eye(3) * 1e-30, rhs[..., None])[..., 0]
        delta = np.where(np.isfinite(delta), delta, 0.0)
        delta[:, :2] = np.clip(delta[:, :2], -0.3, 0.3)
        delta[:, 2] = np.clip(delta[:, 2], -0.7, 0.7)
        trial = np.clip(p + delta, lo, hi)
        trial_sums = kern.colour_sums(si, so, t, y, trial[:, 0], trial[:, 1], trial[:, 2], w)
        trial_kd, trial_kf, trial_rss = solve_sums(dd, dy, trial_sums, e)
        better = trial_rss < r0
        won = np.flatnonzero(better & live)
        keep = work[won]
        params[keep], k_d[keep], k_f[keep], rss[keep] = trial[won], trial_kd[won], trial_kf[won], trial_rss[won]
        stepped, better = work[live], better[live]
        damping[stepped] = np.clip(np.where(better, lam[live] / 5, lam[live] * 5), 1e-9, 1e9)
        failures[stepped] = np.where(better, 0, failures[stepped] + 1)
        steps[keep] += 1
        converged = (better & (r0[live] - trial_rss[live] < 1e-5 * r0[live])) | (failures[stepped] >= 3)
        live[np.flatnonzero(live)[converged]] = False
        active = work[live]
    # The lobe and psi_h of the pixels that moved, at their final parameters.
    moved = np.flatnonzero(steps > 0)
    lobe, psi_h = lobe.copy(), psi_h.copy()
    if moved.size:
        sub = data if moved.size == pixels else data.subset(moved)
        lobe[moved], psi_h[moved] = kern.lobe(sub.s_in, sub.s_out, params[moved, 0], params[moved, 1], params[moved, 2])
    return LobeFit(params, k_d, k_f, rss, lobe, psi_h, steps)
