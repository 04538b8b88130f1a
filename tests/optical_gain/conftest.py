"""Shared fixture: fitting-error OPD screens (von Karman with the DM's square correction band removed)."""

from __future__ import annotations

import numpy as np
import pytest

from polypwfs.atmosphere.screens import fourier_phase_screen


def _fitting_error_screens(
    n_screens: int, resolution: int, diameter: float, pitch: float, r0: float, rng: np.random.Generator
) -> np.ndarray:
    """Screens [m], shape (n_screens, resolution, resolution): the square band |f_x|, |f_y| < 1/(2d)
    of a von Karman screen (L0 = 25 m, twice the pupil grid) removed."""
    size, dx = 2 * resolution, diameter / resolution
    f = np.fft.fftfreq(size, dx)
    inside = (np.abs(f)[None, :] < 0.5 / pitch) & (np.abs(f)[:, None] < 0.5 / pitch)
    out = []
    for _ in range(n_screens):
        spec = np.fft.fft2(fourier_phase_screen(size, dx, r0, 25.0, rng))
        spec[inside] = 0.0
        out.append(np.fft.ifft2(spec).real[:resolution, :resolution] * 500e-9 / (2 * np.pi))
    return np.array(out)


@pytest.fixture(scope="session")
def fitting_error_screens():
    """The screen generator ``fitting_error_screens(n_screens, resolution, diameter, pitch, r0, rng)``."""
    return _fitting_error_screens
