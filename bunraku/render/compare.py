"""Image-fidelity figures (PSNR, SSIM) shared by the benchmarks and the importer's and exporter's checks."""

from __future__ import annotations

import numpy as np


def psnr(a: np.ndarray, b: np.ndarray, peak: float) -> float:
    """PSNR in dB of two same-shaped images whose values run from 0 to ``peak``
    (1.0 for float images, 255.0 for uint8); inf when they are identical."""
    if a.shape != b.shape:
        raise ValueError(f"psnr: shapes {a.shape} and {b.shape} differ")
    mse = float(np.mean((np.asarray(a, np.float64) - np.asarray(b, np.float64)) ** 2))
    return float("inf") if mse == 0 else 10.0 * float(np.log10(peak**2 / mse))


def ssim(a: np.ndarray, b: np.ndarray) -> float:
    """SSIM of two (H, W, 3) uint8 images: scikit-image with a 7-px window over all three
    channels (the settings every Stage 1 / end-to-end figure uses)."""
    from skimage.metrics import structural_similarity

    return float(structural_similarity(a, b, win_size=7, channel_axis=2, data_range=255))
