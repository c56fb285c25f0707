"""A tiny numpy rasteriser for top-down frames of the 2-D navigation envs (no display, no extra dependency)."""

from __future__ import annotations

import numpy as np

__all__ = ["Canvas"]


class Canvas:
    """A white ``(size, size, 3)`` uint8 image showing the square ``centre +- half_width`` (world units)."""

    def __init__(self, centre: tuple[float, float], half_width: float, size: int = 256) -> None:
        self.image = np.full((size, size, 3), 255, dtype=np.uint8)
        self._scale = size / (2.0 * half_width)  # pixels per world unit
        pixels = (np.arange(size) + 0.5) / self._scale
        self._x = centre[0] - half_width + pixels[None, :]
        self._y = centre[1] + half_width - pixels[:, None]  # row 0 is the top edge

    def _distance(self, centre) -> np.ndarray:
        return np.hypot(self._x - centre[0], self._y - centre[1])

    def disc(self, centre, radius: float, colour) -> None:
        """Fill the disc of ``radius`` (world units) around ``centre``."""
        self.image[self._distance(centre) <= radius] = colour

    def ring(self, centre, radius: float, colour, width_px: float = 1.5) -> None:
        """Draw the circle of ``radius`` (world units) around ``centre``, ``width_px`` pixels wide."""
        self.image[np.abs(self._distance(centre) - radius) * self._scale <= width_px / 2] = colour
