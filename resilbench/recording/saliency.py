"""Perturbation-based saliency maps (Greydanus et al., 2018), as in the CIQ paper's Fig. 4.

The CIQ paper (Sec. "Neural saliency map" and appendix E) visualises where
DQN, CIQ and the other agents look on pixel CartPole with the perturbation
saliency of Greydanus et al., *Visualizing and Understanding Atari Agents*
(ICML 2018). A Gaussian patch of the input centred at pixel ``(i, j)`` is
blurred,

    Phi(x, i, j) = x * (1 - M(i, j)) + A(x, sigma_A) * M(i, j)          (Greydanus Eq. 1)

where ``M(i, j)`` is a Gaussian mask of standard deviation ``sigma`` with peak 1
and ``A(x, sigma_A)`` is the input blurred by a Gaussian filter, and the
saliency of that location is how much the Q-values move,

    S(i, j) = 1/2 * || Q(s) - Q(Phi(s, i, j)) ||^2                      (Greydanus Eq. 2, with Q for pi)

computed on a grid of locations ``stride`` pixels apart and upsampled
(bilinearly) to the frame. Pure numpy/scipy; the Q function is any callable.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from resilbench.errors import ConfigError

#: Greydanus et al.'s blur of the perturbed patch, sigma_A = 3
BLUR_SIGMA = 3.0


def saliency_map(
    q_fn: Callable[[np.ndarray], np.ndarray],
    state: np.ndarray,
    *,
    stride: int = 5,
    sigma: float = 5.0,
    blur_sigma: float = BLUR_SIGMA,
    last_frame_only: bool = False,
    batch_size: int = 64,
) -> np.ndarray:
    """Saliency ``S`` of every pixel of ``state``'s frames, an ``(H, W)`` float64 array (Greydanus Eq. 1-2).

    ``state`` is one stacked state ``(M, *frame)`` whose last two axes are the
    image (``(M, C, H, W)`` or ``(M, H, W)``). ``q_fn`` maps a batch of states
    ``(B, M, *frame)`` (float32) to Q-values ``(B, A)``. The same patch is
    blurred in every frame of the stack, since a stacked state is the agent's
    input the way a single frame is an A3C agent's; ``last_frame_only`` blurs the
    newest frame alone. Perturbed states go to ``q_fn`` ``batch_size`` at a time.
    """
    state = np.asarray(state)
    if state.ndim < 3:
        raise ConfigError(f"saliency needs a stacked pixel state (M, ..., H, W), got shape {state.shape}")
    if stride < 1 or sigma <= 0 or blur_sigma <= 0 or batch_size < 1:
        raise ConfigError(
            f"saliency needs stride >= 1, sigma > 0, blur_sigma > 0 and batch_size >= 1 "
            f"(got {stride}, {sigma:g}, {blur_sigma:g}, {batch_size})"
        )
    from scipy.ndimage import gaussian_filter

    x = state.astype(np.float32)
    height, width = x.shape[-2:]
    blurred = gaussian_filter(x, sigma=[0.0] * (x.ndim - 2) + [blur_sigma, blur_sigma])
    # Phi = x + (A(x) - x) * M: only the difference is scaled by each mask.
    diff = blurred - x
    if last_frame_only:
        diff[:-1] = 0.0

    rows = np.arange(0, height, stride)
    cols = np.arange(0, width, stride)
    # M(i, j) is separable: exp(-(y-i)^2 / 2s^2) * exp(-(x-j)^2 / 2s^2), peak 1 at the centre.
    row_masks = np.exp(-((np.arange(height)[None, :] - rows[:, None]) ** 2) / (2 * sigma**2)).astype(np.float32)
    col_masks = np.exp(-((np.arange(width)[None, :] - cols[:, None]) ** 2) / (2 * sigma**2)).astype(np.float32)
    centres = [(r, c) for r in range(len(rows)) for c in range(len(cols))]

    q_clean = np.asarray(q_fn(x[None]), dtype=np.float64).reshape(-1)
    grid = np.empty(len(centres))
    lead = (1,) * (x.ndim - 2)  # broadcast each (H, W) mask over the stack and channel axes
    for start in range(0, len(centres), batch_size):
        chunk = centres[start : start + batch_size]
        masks = np.stack([np.outer(row_masks[r], col_masks[c]) for r, c in chunk])
        perturbed = x[None] + diff[None] * masks.reshape(len(chunk), *lead, height, width)
        q = np.asarray(q_fn(perturbed), dtype=np.float64).reshape(len(chunk), -1)
        grid[start : start + len(chunk)] = 0.5 * np.sum((q - q_clean) ** 2, axis=1)
    return _upsample(grid.reshape(len(rows), len(cols)), rows, cols, height, width)


def _upsample(grid: np.ndarray, rows: np.ndarray, cols: np.ndarray, height: int, width: int) -> np.ndarray:
    """Bilinear interpolation of grid values at pixel ``(rows[i], cols[j])`` to every pixel.

    It passes through the grid values exactly; past the last grid row or
    column the edge value is held.
    """
    along_rows = np.stack([np.interp(np.arange(height), rows, grid[:, j]) for j in range(grid.shape[1])], axis=1)
    return np.stack([np.interp(np.arange(width), cols, along_rows[i]) for i in range(height)])


def saliency_overlay(saliency: np.ndarray, *, color: tuple[int, int, int] = (255, 40, 40), max_alpha: float = 0.75) -> np.ndarray:
    """An RGBA ``(H, W, 4)`` uint8 layer to draw over the frame: ``color``, opaque where salient.

    Alpha is the saliency divided by its maximum (so each frame uses the full
    range, as Greydanus et al.'s figures do), times ``max_alpha``; a map that is
    zero everywhere gives a fully transparent layer.
    """
    peak = float(np.max(saliency)) if saliency.size else 0.0
    alpha = np.zeros(saliency.shape, dtype=np.float64) if peak <= 0 else np.clip(saliency / peak, 0.0, 1.0)
    layer = np.empty((*saliency.shape, 4), dtype=np.uint8)
    layer[..., :3] = color
    layer[..., 3] = np.round(alpha * max_alpha * 255).astype(np.uint8)
    return layer
