"""2D seam segments from a seam-line image, with OpenCV (the classical seam detector).

A seam-line image holds, per pixel, 0 for no seam or category + 1 for a seam of that
category (a real cell's seam detector, or the simulator's renderer, produce it). Each
category is run through OpenCV's probabilistic Hough transform (``cv2.HoughLinesP``),
which returns straight pieces along the thin lines; curved seams come out as chords.
The output is the format a cell's own detector must supply: per segment two
endpoints (u, v) in pixels and a category, padded to a fixed count with a mask.
"""

from __future__ import annotations

import dataclasses

import cv2
import numpy as np


@dataclasses.dataclass(frozen=True)
class HoughConfig:
    """Settings of the line extractor (pixels). The defaults were chosen on rendered
    cell views (experiments/observation_paths.py): 99 % of the points along the
    extracted segments lie within 5 mm of their seam and 86 % of the visible seam
    length is found (noise off, wrapped and dressed shirts).

    Attributes:
        threshold: accumulator votes a line needs.
        min_length: shortest segment kept.
        max_gap: largest gap bridged along a line.
        theta_step: angular resolution (rad).
    """

    threshold: int = 4
    min_length: float = 3.0
    max_gap: float = 2.0
    theta_step: float = np.pi / 180


def extract_seam_segments(
    seam_image: np.ndarray,
    num_categories: int,
    max_segments: int,
    config: HoughConfig = HoughConfig(),
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Straight 2D seam segments per category, longest first.

    Args:
        seam_image: (H, W) int, 0 or category + 1 per pixel.
        num_categories: how many seam categories exist (values must be <= this).
        max_segments: output size J; the longest segments are kept.
        config: extractor settings.

    Returns:
        segments_uv: (J, 2, 2) float32 endpoints (u = column, v = row); 0 in padding.
        categories: (J,) int32; mask: (J,) bool.

    Raises:
        ValueError: the image is not 2D, holds non-integer, negative or too large
        values, or max_segments < 1.

    Example:
        >>> seg, cat, ok = extract_seam_segments(views_seams[0], 3, 32)
    """
    img = np.asarray(seam_image)
    if img.ndim != 2:
        raise ValueError(f"seam image must be 2D (H, W), got shape {img.shape}")
    if not np.issubdtype(img.dtype, np.integer):
        raise ValueError(f"seam image must hold integers (0 or category + 1), got {img.dtype}")
    if img.size and (img.min() < 0 or img.max() > num_categories):
        raise ValueError(
            f"seam image values must be in [0, {num_categories}], got [{img.min()}, {img.max()}]"
        )
    if max_segments < 1:
        raise ValueError(f"max_segments must be >= 1, got {max_segments}")
    found, cats = [], []
    for c in range(num_categories):
        binary = np.where(img == c + 1, 255, 0).astype(np.uint8)
        if not binary.any():
            continue
        lines = cv2.HoughLinesP(
            binary,
            rho=1,
            theta=config.theta_step,
            threshold=config.threshold,
            minLineLength=config.min_length,
            maxLineGap=config.max_gap,
        )
        if lines is None:
            continue
        lines = lines.reshape(-1, 4).astype(np.float32)
        found.append(lines)
        cats.append(np.full(len(lines), c, np.int32))
    seg = np.zeros((max_segments, 2, 2), np.float32)
    cat = np.zeros(max_segments, np.int32)
    mask = np.zeros(max_segments, bool)
    if found:
        lines, lc = np.concatenate(found), np.concatenate(cats)
        length = np.hypot(lines[:, 2] - lines[:, 0], lines[:, 3] - lines[:, 1])
        keep = np.argsort(-length, kind="stable")[:max_segments]
        n = len(keep)
        seg[:n] = lines[keep].reshape(n, 2, 2)
        cat[:n] = lc[keep]
        mask[:n] = True
    return seg, cat, mask
