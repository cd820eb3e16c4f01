"""Sensor model: optional Gaussian noise on the measured position, velocity and motor speed."""

import random
from typing import Tuple

__all__ = ['SensorNoise']


class SensorNoise:
    """Adds zero-mean Gaussian noise (std in m, m/s and rad/s) from seeded generators."""

    def __init__(self, std_x: float = 0.0, std_xdot: float = 0.0, seed: int = 0,
                 std_omega: float = 0.0) -> None:
        """No noise when the deviations are 0. The encoder draws from a generator of its own,
        so the position and velocity noise is the same with or without it."""
        self.std_x = std_x
        self.std_xdot = std_xdot
        self.std_omega = std_omega
        self._random = random.Random(seed)
        self._encoder_random = random.Random(f'encoder-{seed}')

    def measure_omega(self, omega: float) -> float:
        """Return the measured motor speed [rad/s] (the encoder)."""
        if self.std_omega == 0.0:
            return omega
        return omega + self._encoder_random.gauss(0.0, self.std_omega)

    def measure(self, x: float, xdot: float) -> Tuple[float, float]:
        """Return the measured (x, xdot)."""
        if self.std_x == 0.0 and self.std_xdot == 0.0:
            return x, xdot
        return (x + self._random.gauss(0.0, self.std_x),
                xdot + self._random.gauss(0.0, self.std_xdot))
