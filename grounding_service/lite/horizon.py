"""The sky's lower edge in a frame, from row-median colours (cheap: a strided sample of the shrunk frame).

The lite backend reports it with its detections (``extras["horizon_y"]``), so the pipeline's
filtering need not estimate it again on the full frame.
"""

from __future__ import annotations

import numpy as np

#: Sampled rows (every other row) either side of a row-colour step.
HALF_WINDOW = 1
#: A row-colour step at least this share of the strongest counts as a sky boundary.
SHARE = 0.5
#: Every n-th column enters the row medians.
COLUMN_STEP = 4


def estimate_horizon(rgb: np.ndarray, column_step: int = COLUMN_STEP) -> int:
    """The highest row whose row-median colour step is near the strongest, pixels of ``rgb``.

    Taking the highest strong step (not the strongest) keeps the estimate conservative: with a
    shoreline or a big vessel below the sky, the boundary used is the one with the sky.

    Args:
        rgb: hxwx3 uint8 image (typically the detector's shrunk input).
        column_step: use every n-th column for the medians.

    Returns:
        Row index; 0 if the image is too short to tell.
    """
    k = HALF_WINDOW
    if rgb.shape[0] <= 4 * k + 2:
        return 0
    columns = rgb[::2, ::column_step]  # every other row: the horizon needs no finer step
    rows = np.partition(columns, columns.shape[1] // 2, axis=1)[:, columns.shape[1] // 2].astype(np.float32)
    step = rows[2 * k :] - rows[: -2 * k]
    magnitude = np.sqrt(np.einsum("hc,hc->h", step, step))
    if not magnitude.max() > 0:
        return 0
    return 2 * (int(np.flatnonzero(magnitude >= SHARE * magnitude.max())[0]) + k)
