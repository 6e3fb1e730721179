"""Image error metrics of `nmcompare bench`, each as the field defines it.

- RMSE over every pixel and channel;
- relMSE as pbrt-v4's `imgtool` computes it: mean of (v - r)^2 / (r + 0.01)^2;
- FLIP in HDR mode (PyPI `flip-evaluator`), which calls `sys.exit` on bad arguments, so
  its inputs are checked here first and a bad image gives NaN, never an exit;
- bias from independent seeds: E[MSE] = bias^2 + variance (+ the reference's own
  variance), so bias ~ sqrt(max(0, MSE - variance - reference variance)), the variance
  being each pixel's sample variance over the seeds (ddof 1), averaged over pixels.
"""

from __future__ import annotations

import numpy as np

RELMSE_EPS = 0.01


def mse(image: np.ndarray, reference: np.ndarray) -> float:
    return float(np.mean((image.astype(np.float64) - reference) ** 2))


def rmse(image: np.ndarray, reference: np.ndarray) -> float:
    return float(np.sqrt(mse(image, reference)))


def relmse(image: np.ndarray, reference: np.ndarray, eps: float = RELMSE_EPS) -> float:
    ref = reference.astype(np.float64)
    return float(np.mean((image - ref) ** 2 / (ref + eps) ** 2))


def flip_ready(image: np.ndarray) -> np.ndarray | None:
    """The image as FLIP's HDR mode takes it (HxWx3, float32, finite, >= 0), or None."""
    if image.ndim != 3 or image.shape[2] != 3 or min(image.shape[:2]) < 1:
        return None
    if not np.isfinite(image).all() or (image < 0).any():
        return None
    return np.ascontiguousarray(image, dtype=np.float32)


def flip_parameters(reference: np.ndarray) -> dict | None:
    """FLIP's HDR exposure range for a reference, computed once so that every image
    measured against it uses the same exposures (and FLIP need not recompute them)."""
    ref = flip_ready(reference)
    if ref is None:
        return None
    import flip_evaluator

    _, _, params = flip_evaluator.evaluate(ref, ref, "HDR", applyMagma=False)
    return dict(params)


def flip_hdr(image: np.ndarray, reference: np.ndarray, parameters: dict | None = None) -> float:
    """Mean HDR-FLIP error; NaN where either image is not valid FLIP input."""
    test, ref = flip_ready(image), flip_ready(reference)
    if test is None or ref is None or test.shape != ref.shape:
        return float("nan")
    import flip_evaluator

    kwargs = {"parameters": dict(parameters)} if parameters else {}
    _, mean, _ = flip_evaluator.evaluate(ref, test, "HDR", applyMagma=False, **kwargs)
    return float(mean)


def seed_variance(images: list[np.ndarray]) -> float:
    """Per-pixel sample variance over independent seeds (ddof 1), averaged over pixels:
    the variance of one image at this spp."""
    if len(images) < 2:
        return float("nan")
    return float(np.mean(np.var(np.stack(images).astype(np.float64), axis=0, ddof=1)))


def bias(mean_mse: float, variance: float, reference_variance: float = 0.0) -> float:
    """sqrt(max(0, MSE - variance - reference variance))."""
    return float(np.sqrt(max(0.0, mean_mse - variance - reference_variance)))
