"""The polychromatic wavefront sensor: pyramid + detector + signal processing.

OPD in, per-band signals out. The pyramid propagates every simulated wavelength at once; the
detector (ideal or MKID) turns the per-wavelength intensities into counts per *colour band*
(energy resolution, QE, dead time, noise); :class:`~polypwfs.wfs.pyramid.PyramidSignal` turns
band frames into signals. Calibration uses the noise-free expected frames of the same detector,
so band leakage and QE are part of the interaction matrices exactly as they are of the
measurements.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Sequence

import numpy as np

from ..spectral.bands import Band
from .pyramid import Pyramid, PyramidSignal

__all__ = [
    "PolychromaticPWFS",
    "SpectralSampling",
    "spectral_sampling",
    "default_wavelengths_per_band",
    "wavelengths_per_band",
    "WIDE_BAND_FRACTION",
    "WIDE_BAND_WAVELENGTHS",
    "band_average_matrix",
]

WIDE_BAND_FRACTION = 0.15
"""A band wider than this fraction of its centre wavelength is sampled at several wavelengths."""

WIDE_BAND_WAVELENGTHS = 3
"""Default number of wavelengths of a merged or wide band."""


def default_wavelengths_per_band(band: Band) -> int:
    """Wavelengths simulating a band when ``pyramid.wavelengths_per_band`` is not set.

    :data:`WIDE_BAND_WAVELENGTHS` (3) for a merged band (members separated by a gap, e.g.
    case 3's Z+Y, whose single representative wavelength would sit in the 925-970 nm absorption
    gap between Z and Y) and for a band whose outer width exceeds :data:`WIDE_BAND_FRACTION`
    (15%) of its centre (the PWFS response changes by more than that across it); 1 otherwise
    (the paper's one wavelength per band).
    """
    wide = (band.end_m - band.start_m) > WIDE_BAND_FRACTION * band.centre_m
    return WIDE_BAND_WAVELENGTHS if (len(band.members) > 1 or wide) else 1


def wavelengths_per_band(bands: Sequence[Band], per_band: int | None) -> list[int]:
    """Simulated wavelengths of each band: ``per_band`` for every band, or (None) the default
    of :func:`default_wavelengths_per_band`."""
    return [default_wavelengths_per_band(b) if per_band is None else int(per_band) for b in bands]



@dataclass(frozen=True)
class SpectralSampling:
    """Simulated wavelengths and how they map onto colour bands.

    Attributes
    ----------
    bands : tuple of Band
    wavelengths : ndarray, shape (n_wavelength,)
        Simulated wavelengths [m], sorted.
    band_index : ndarray of int, shape (n_wavelength,)
        Band each wavelength samples.
    weights : ndarray, shape (n_wavelength,)
        Fraction of its band's photons each wavelength carries (sums to 1 per band).
    """

    bands: tuple[Band, ...]
    wavelengths: np.ndarray
    band_index: np.ndarray
    weights: np.ndarray

    @property
    def band_names(self) -> tuple[str, ...]:
        return tuple(b.name for b in self.bands)

    @property
    def band_wavelengths(self) -> np.ndarray:
        """Representative wavelength of each band [m], shape (n_band,)."""
        return np.array([b.centre_m for b in self.bands])

    def rates(self, band_rates: np.ndarray) -> np.ndarray:
        """Photon rate per simulated wavelength [photons/s] from rates per band, shape (n_wavelength,)."""
        return np.asarray(band_rates, dtype=float)[self.band_index] * self.weights


def spectral_sampling(
    bands: Sequence[Band], per_band: int | None = 1, spectral_type: str | None = None
) -> SpectralSampling:
    """Wavelengths representing each band: its centre (``per_band=1``, the paper) or
    ``per_band`` sub-wavelengths weighted by the source photon spectrum (flat if no type);
    ``per_band=None``: :func:`default_wavelengths_per_band` for each band."""
    wls, idx, wts = [], [], []
    for i, band in enumerate(bands):
        n = wavelengths_per_band([band], per_band)[0]
        if n > 1 and spectral_type is not None:
            from ..spectral.photometry import band_sub_wavelengths

            w, p = band_sub_wavelengths(band, n, spectral_type)
        else:
            w, p = band.sample_wavelengths(n)
        wls.append(w)
        wts.append(p / p.sum())
        idx.append(np.full(w.size, i))
    return SpectralSampling(tuple(bands), np.concatenate(wls), np.concatenate(idx), np.concatenate(wts))


def band_average_matrix(response_matrix: np.ndarray, rates: np.ndarray) -> np.ndarray:
    """Weights of each simulated wavelength in each band's detected light, (n_band, n_wavelength).

    ``A[b, j] = M[b, j] r_j / sum_k M[b, k] r_k`` with ``M`` the detector's band response (QE x
    the probability that a photon of wavelength j is counted in band b; the ideal detector's
    is 1 inside the band) and ``r_j`` the photon rate at wavelength j (the star's spectrum).
    A band's optical gain is ``sum_j A[b, j] g(lambda_j)``, the mean over its detected photons.
    """
    m = np.asarray(response_matrix, float) * np.asarray(rates, float)[None, :]
    total = m.sum(axis=1, keepdims=True)
    out = np.zeros_like(m)
    np.divide(m, total, out=out, where=total > 0)
    return out


class PolychromaticPWFS:
    """A modulated pyramid read by an energy-resolving detector.

    Parameters
    ----------
    pyramid : Pyramid
        Built on ``sampling.wavelengths``.
    detector : object
        ``IdealDetector`` or ``MKIDArray`` (:mod:`polypwfs.wfs.mkid`): ``expected_frame`` and
        ``frame`` map intensities (n_wavelength, ny, nx) to band counts (n_band, ny, nx).
    sampling : SpectralSampling
    band_rates : ndarray, shape (n_band,)
        Photons per second entering the pyramid in each band.
    exposure : float
        Frame exposure [s] (1 / frame rate).
    signal : {"intensities", "slopes"}
    photon_noise : bool
        ``False`` for noise-free measurements (expected counts).
    """

    def __init__(
        self,
        pyramid: Pyramid,
        detector,
        sampling: SpectralSampling,
        band_rates: np.ndarray,
        exposure: float,
        *,
        signal: str = "intensities",
        photon_noise: bool = True,
    ) -> None:
        self.pyramid = pyramid
        self.detector = detector
        self.sampling = sampling
        self.band_rates = np.asarray(band_rates, dtype=float)
        self.rates = sampling.rates(self.band_rates)  # (n_wavelength,)
        self.exposure = float(exposure)
        self.photon_noise = photon_noise
        self.reference_frames = detector.expected_frame(pyramid.reference_intensities, self.rates, self.exposure)
        self.signal = PyramidSignal(pyramid, self.reference_frames, kind=signal)
        self.last_frames: np.ndarray | None = None  # (n_band, ny, nx) counts of the last measure()
        self.last_intensities: np.ndarray | None = None  # (n_wavelength, ny, nx) of the last measure()

    @property
    def n_bands(self) -> int:
        return len(self.sampling.bands)

    def expected_frames(self, opd: np.ndarray) -> np.ndarray:
        """Noise-free band frames, shape ([n_batch,] n_band, ny, nx) [counts]."""
        opd = np.asarray(opd)
        intens = self.pyramid.intensities(opd)
        if opd.ndim == 2:
            return self.detector.expected_frame(intens, self.rates, self.exposure)
        return np.stack([self.detector.expected_frame(i, self.rates, self.exposure) for i in intens])

    def expected_signals(self, opd: np.ndarray) -> np.ndarray:
        """Noise-free signals, shape ([n_batch,] n_band, n_signal)."""
        return self.signal.compute(self.expected_frames(opd))

    def measure(self, opd: np.ndarray, rng: np.random.Generator) -> np.ndarray:
        """One frame: signals of every band, shape (n_band, n_signal); the band frames and the
        per-wavelength intensities are kept in ``last_frames`` and ``last_intensities``."""
        intens = self.pyramid.intensities(opd)
        self.last_intensities = intens
        if self.photon_noise:
            frames = self.detector.frame(intens, self.rates, self.exposure, rng)
        else:
            frames = self.detector.expected_frame(intens, self.rates, self.exposure)
        self.last_frames = frames
        return self.signal.compute(frames)
