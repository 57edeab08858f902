"""Moving statistics over trailing windows (the numerical core: arrays in, arrays out)."""

from __future__ import annotations

import numpy as np


def trailing_window_stats(x: np.ndarray, w: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Mean and sd of every trailing window of ``w`` rows, from cumulative sums.

    x: (m, c) rows in time order, any unit (a row holding a NaN is missing); w: rows per
    window. Returns, for the n = m - w + 1 windows ending at rows w - 1 .. m - 1: mean (n, c)
    and sd (n, c) over the window's rows (missing rows counted as the block's mean), and
    complete (n,) bool, the window holds no missing row. The sums are centred on the
    block's mean, which keeps the moving sd precise. n <= 0 gives empty arrays.
    """
    m, c = x.shape
    n = m - w + 1
    if n <= 0:
        return np.zeros((0, c)), np.zeros((0, c)), np.zeros(0, dtype=bool)
    bad = ~np.isfinite(x).all(axis=1)
    if bad.all():
        return np.zeros((n, c)), np.zeros((n, c)), np.zeros(n, dtype=bool)
    centre = x[~bad].mean(axis=0)
    xc = np.where(bad[:, None], 0.0, x - centre)
    c1 = np.vstack([np.zeros((1, c)), np.cumsum(xc, axis=0)])
    c2 = np.vstack([np.zeros((1, c)), np.cumsum(xc * xc, axis=0)])
    cb = np.r_[0, np.cumsum(bad)]
    mean_c = (c1[w:] - c1[:-w]) / w
    sd = np.sqrt(np.maximum((c2[w:] - c2[:-w]) / w - mean_c ** 2, 0.0))
    return mean_c + centre, sd, (cb[w:] - cb[:-w]) == 0
