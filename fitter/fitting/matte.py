"""Matte pixels, where the fiber cannot be observed, take the axis and width of their fibrous
neighbours: block sums over windows of growing size, accumulated band by band in any order.
"""

from __future__ import annotations

import math

import numpy as np

from .. import model


_PAIRS = [(0, 0), (0, 1), (0, 2), (1, 1), (1, 2), (2, 2)]      # the symmetric u u^T


def _window_sums(table, rows, cols, radius):
    """Sums over the (2 radius + 1)^2 windows (clipped to the grid) centred on blocks
    (rows, cols), from a summed-area table (h + 1, w + 1, ...)."""
    h, w = table.shape[0] - 1, table.shape[1] - 1
    r0, r1 = np.clip(rows - radius, 0, h), np.clip(rows + radius + 1, 0, h)
    c0, c1 = np.clip(cols - radius, 0, w), np.clip(cols + radius + 1, 0, w)
    return table[r1, c1] - table[r0, c1] - table[r1, c0] + table[r0, c0]


class BlockSums:
    """Where the fiber is unobservable (matte wood: no highlight, so any axis and width
    fit), give pixels the axis and width of their observed neighbours.

    Axes are averaged as u u^T (sign-free), widths in log space, over s x s
    blocks (s chosen so that there are at most ``work_pixels`` blocks), and over
    growing windows of blocks until every block has observed pixels: memory and
    time stay those of a quarter megapixel. Bands are added with :meth:`add`,
    then :meth:`apply` fills a band in place. Rendering is unchanged (matte
    fiber colour is ~0); the maps stay smooth for artists who add a sheen.

    ``share`` (issue 17): a block is filled from the smallest window (its own block, then growing)
    in which observed pixels make at least this share of the pixels; where no window has that
    many (a material with no fibers, a few stray lobes), its pixels keep what they hold (the
    maps' "none" value), rather than an axis invented from far away. 0: any observed pixel.
    """

    def __init__(self, height, width, work_pixels=1 << 18, max_radius=256, share=0.0):
        self.height, self.width = height, width
        self.stride = max(1, math.ceil(math.sqrt(height * width / work_pixels)))
        self.max_radius = max_radius
        self.share = share
        shape = (-(-height // self.stride), -(-width // self.stride))
        self.sums = np.zeros(shape + (9,), np.float64)     # 6 of u u^T, log width, count, pixels
        self.filled = None

    def add(self, row_begin, fiber_direction, highlight_width, observed):
        """Add a band (rows, W[, 3]) of fitted axes and widths; ``observed``: (rows, W) bool."""
        u = fiber_direction.astype(np.float64)
        features = np.empty(observed.shape + (9,), np.float64)
        for k, (i, j) in enumerate(_PAIRS):
            np.multiply(u[..., i], u[..., j], out=features[..., k])
        features[..., 6] = np.log(np.maximum(highlight_width, 1e-30))
        features[..., 7] = 1.0
        features[..., :8] *= observed[..., None]
        features[..., 8] = 1.0
        columns = np.add.reduceat(features, np.arange(0, self.width, self.stride), axis=1)
        # Rows map to block rows in increasing order: sum each run of rows (ufunc.at is slow).
        blocks = (row_begin + np.arange(len(observed))) // self.stride
        starts = np.flatnonzero(np.r_[True, blocks[1:] != blocks[:-1]])
        self.sums[blocks[starts]] += np.add.reduceat(columns, starts, axis=0)
        self.filled = None

    def _enough(self, sums):
        return (sums[..., 7] > 0) & (sums[..., 7] >= self.share * sums[..., 8])

    def _fill(self):
        count = self.sums[..., 7]
        ready = self._enough(self.sums)
        filled = np.full(self.sums.shape[:2] + (7,), np.nan)
        filled[ready] = self.sums[ready, :7] / count[ready, None]
        # One summed-area table; each radius then reads only the blocks still to fill.
        table = np.zeros((self.sums.shape[0] + 1, self.sums.shape[1] + 1, 9), np.float64)
        np.cumsum(np.cumsum(self.sums, axis=0), axis=1, out=table[1:, 1:])
        rows, cols = np.nonzero(~ready)
        radius = 1
        while rows.size and radius <= self.max_radius:
            window = _window_sums(table, rows, cols, radius)
            ready = self._enough(window)
            filled[rows[ready], cols[ready]] = window[ready, :7] / window[ready, 7:8]
            rows, cols = rows[~ready], cols[~ready]
            radius *= 2
        self.filled = filled
        self.any_observed = bool((count > 0).any())

    def apply(self, row_begin, fiber_direction, highlight_width, observed):
        """Fill the unobserved pixels of a band in place."""
        if self.filled is None:
            self._fill()
        missing = ~observed
        if not missing.any() or not self.any_observed:
            return
        rows, cols = np.nonzero(missing)
        block = self.filled[(row_begin + rows) // self.stride, cols // self.stride]     # (m, 7)
        known = np.isfinite(block[:, 0])                   # no window with enough fibers: left as is
        rows, cols, block = rows[known], cols[known], block[known]
        t = np.empty((block.shape[0], 3, 3), np.float64)
        for k, (i, j) in enumerate(_PAIRS):
            t[:, i, j] = t[:, j, i] = block[:, k]
        axis = np.linalg.eigh(t)[1][..., -1]
        fiber_direction[rows, cols] = model.canonical_axis(axis).astype(fiber_direction.dtype)
        highlight_width[rows, cols] = np.exp(block[:, 6]).astype(highlight_width.dtype)


def fill_unobserved(fiber_direction, highlight_width, observed, work_pixels=1 << 18, band_rows=256, share=0.0):
    """:class:`BlockSums` over a whole image, in place. (H, W, 3), (H, W), (H, W) bool."""
    blocks = BlockSums(*observed.shape, work_pixels=work_pixels, share=share)
    for r in range(0, observed.shape[0], band_rows):
        blocks.add(r, fiber_direction[r:r + band_rows], highlight_width[r:r + band_rows], observed[r:r + band_rows])
    blocks.apply(0, fiber_direction, highlight_width, observed)
