"""Sensor model: optional Gaussian noise on the measured position and velocity."""

import random
from typing import Tuple

__all__ = ['SensorNoise']


class SensorNoise:
    """Adds zero-mean Gaussian noise (std in m and m/s) from a seeded generator."""

    def __init__(self, std_x: float = 0.0, std_xdot: float = 0.0, seed: int = 0) -> None:
        """No noise when both deviations are 0."""
        self.std_x = std_x
        self.std_xdot = std_xdot
        self._random = random.Random(seed)

    def measure(self, x: float, xdot: float) -> Tuple[float, float]:
        """Return the measured (x, xdot)."""
        if self.std_x == 0.0 and self.std_xdot == 0.0:
            return x, xdot
        return (x + self._random.gauss(0.0, self.std_x),
                xdot + self._random.gauss(0.0, self.std_xdot))
