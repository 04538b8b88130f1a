"""MKID array behind the pyramid: photons -> colour-band counts, in frame mode and in event mode.

An MKID pixel records each photon it absorbs with an arrival time and a measured energy
(Magniez et al., Sec. 2.1). This module models what the array reports for a given
detector-plane intensity, with one set of physics shared by two outputs:

* **frame mode** (:meth:`MKIDArray.expected_frame`, :meth:`MKIDArray.frame`): mean counts per
  colour band and pixel, then Poisson noise; vectorised (a response-matrix contraction), for the
  closed loop;
* **event mode** (:meth:`MKIDArray.events`): a photon list, photon by photon (Poisson arrivals,
  dead time, pile-up, energy scatter), which :func:`polypwfs.wfs.photons.bin_photons` bins into
  the same frames in expectation.

The model (equations in ``docs/mkid.md``):

* energy resolution ``R = E / FWHM`` with a Gaussian energy scatter,
  ``R(lambda) = R0 (lambda0 / lambda)^alpha`` (``alpha = 1``: constant FWHM in energy, the
  Mazin-lab convention; ``alpha = 1/2``: Fano-limited);
* band response ``M[b, j] = QE(lambda_j) P(E_measured in band b | E_j)``; what falls outside
  every band is counted separately (``MKIDArray.out_of_band_probability``);
* dark counts (and hot pixels) with a measured energy uniform over the band range, dead pixels;
* non-paralysable dead time ``tau``: recorded rate ``m = n / (1 + n tau)``;
* pile-up: photons within ``tau_p`` of a trigger merge into one event of summed energy
  (probability ``1 - exp(-n tau_p)`` per event);
* count-rate cap (MEC: 5000 counts/pixel/s, Walter et al. 2019): above it the recorded rate is
  held at the cap and a :class:`CountRateWarning` asks for a neutral-density filter (Sec. 7.2).

There is no read noise: a photon deposits thousands of times the detection threshold, so the
readout adds no false counts (Sec. 2.1, Table 1).
"""

from __future__ import annotations

import math
import warnings
from dataclasses import dataclass
from typing import Any, Callable, Sequence

import numpy as np
from scipy.special import ndtr

from ..spectral.bands import DEFAULT_LAMBDA0_M
from .photons import BeamMap, PhotonList

__all__ = [
    "poisson_counts",
    "H_C",
    "CountRateWarning",
    "DetectorPreset",
    "DETECTOR_PRESETS",
    "resolving_power",
    "energy_sigma",
    "band_probabilities",
    "dead_time_rate",
    "pile_up_probability",
    "MKIDArray",
    "IdealDetector",
    "build_detector",
]

#: Planck constant times the speed of light [J m]: E = H_C / wavelength.
H_C = 6.62607015e-34 * 299792458.0
_FWHM_PER_SIGMA = 2.0 * math.sqrt(2.0 * math.log(2.0))
_EV = 1.602176634e-19  # [J]
_DARK_NODES = 256  # quadrature nodes of the dark-count energy distribution
_BLOCK = 4096  # pixels per block of the frame-mode computation (cache-sized)
_ENERGY_FLOOR = H_C / 100e-6  # measured energies below this (100 um) are clipped: out of band


class CountRateWarning(UserWarning):
    """A pixel is asked to count faster than the array's count-rate cap: use an ND filter."""


# ------------------------------------------------------------------------------- presets
@dataclass(frozen=True)
class DetectorPreset:
    """Parameters of a named MKID array (SI units); they fill the unset DetectorConfig fields."""

    name: str
    description: str
    n_pixels: int
    shape: tuple[int, int] | None  # (ny, nx) of the physical array, when rectangular
    quantum_efficiency: float
    energy_resolution: float  # R0 = E/FWHM at resolution_wavelength
    resolution_wavelength: float  # lambda0 [m]
    resolution_exponent: float  # alpha in R = R0 (lambda0/lambda)^alpha
    dark_rate: float  # [counts/pixel/s]
    dead_time: float  # [s]
    pile_up_window: float  # [s]
    max_count_rate: float  # [counts/pixel/s]
    wavelength_range: tuple[float, float]  # [m]
    sources: str


#: The paper's detector table (Table 1, ``shared/reference/detectors.csv``) plus the MKID
#: conventions of ``physics_checks.md``. MEC: 140 x 146 = 20,440 pixels, QE 0.3, R0 = 19 (the
#: paper's Case 1; "about 20 at 400 nm", Walter et al. 2020) at lambda0 = 410 nm, the reference
#: wavelength that makes the Case-1 bands one FWHM wide (``DEFAULT_LAMBDA0_M``, docs/bands.md),
#: dark 1.8e-3 counts/pixel/s, 10 us firmware dead time, 1 us pile-up, 5000 counts/pixel/s cap
#: (Walter et al. 2019). ELT-like: the paper's future array, QE 0.8 and > 126,000 pixels (the
#: minimum that samples four 200-pixel circular pupils, 4 pi 100^2 = 125,664); R0 = 50 is the
#: single-pixel value the paper quotes (de Visser et al. 2021) -- an assumption, as are its
#: MEC-like dark rate, dead time, pile-up window and cap.
DETECTOR_PRESETS: dict[str, DetectorPreset] = {
    "mec": DetectorPreset(
        "mec", "MEC (Subaru/SCExAO) MKID array", 20440, (146, 140),
        quantum_efficiency=0.3, energy_resolution=19.0, resolution_wavelength=DEFAULT_LAMBDA0_M,
        resolution_exponent=1.0, dark_rate=1.8e-3, dead_time=10e-6, pile_up_window=1e-6,
        max_count_rate=5000.0, wavelength_range=(700e-9, 1500e-9),
        sources="paper Table 1 (detectors.csv); Walter et al. 2019, 2020; physics_checks.md",
    ),
    "elt": DetectorPreset(
        "elt", "future ELT-class PWFS MKID array", 126000, None,
        quantum_efficiency=0.8, energy_resolution=50.0, resolution_wavelength=DEFAULT_LAMBDA0_M,
        resolution_exponent=1.0, dark_rate=1.8e-3, dead_time=10e-6, pile_up_window=1e-6,
        max_count_rate=5000.0, wavelength_range=(400e-9, 1800e-9),
        sources="paper Table 1 (detectors.csv); R0 from de Visser et al. 2021 (single pixel)",
    ),
}


# ------------------------------------------------------------------------ pure functions
def resolving_power(wavelength: np.ndarray | float, R0: float, lambda0: float, alpha: float) -> np.ndarray:
    """Energy resolution ``R(lambda) = R0 (lambda0 / lambda)^alpha`` (``R = E / FWHM``).

    Parameters
    ----------
    wavelength : array_like [m]
    R0 : float
        Resolution at ``lambda0``.
    lambda0 : float
        Reference wavelength [m].
    alpha : float
        1: constant FWHM in energy (R proportional to E); 0.5: Fano-limited (R ~ sqrt(E)).
    """
    return R0 * (lambda0 / np.asarray(wavelength, dtype=float)) ** alpha


def energy_sigma(energy: np.ndarray | float, R0: float, lambda0: float, alpha: float) -> np.ndarray:
    """Gaussian standard deviation of the measured energy [J]: ``E / (2 sqrt(2 ln 2) R(E))``."""
    energy = np.asarray(energy, dtype=float)
    R = R0 * (energy * lambda0 / H_C) ** alpha
    return energy / (_FWHM_PER_SIGMA * R)


def band_probabilities(energy: np.ndarray, sigma: np.ndarray, e_lo: np.ndarray, e_hi: np.ndarray) -> np.ndarray:
    """Probability that a pulse of true energy ``energy`` is measured inside each band.

    ``P_b = Phi((E_hi,b - E) / sigma) - Phi((E_lo,b - E) / sigma)`` for a Gaussian scatter.

    Parameters
    ----------
    energy, sigma : ndarray, shape S [J]
    e_lo, e_hi : ndarray, shape (n_band,) [J]
        Band limits in energy, ``E_lo = hc / end``, ``E_hi = hc / start``.

    Returns
    -------
    ndarray, shape (n_band,) + S
    """
    energy, sigma = np.asarray(energy, float), np.asarray(sigma, float)
    shape = (-1,) + (1,) * energy.ndim
    hi = (np.reshape(e_hi, shape) - energy) / sigma
    lo = (np.reshape(e_lo, shape) - energy) / sigma
    return ndtr(hi) - ndtr(lo)


def dead_time_rate(rate: np.ndarray | float, dead_time: float) -> np.ndarray:
    """Recorded rate of a non-paralysable counter: ``m = n / (1 + n tau)`` [counts/s]."""
    rate = np.asarray(rate, dtype=float)
    return rate / (1.0 + rate * dead_time)


def pile_up_probability(rate: np.ndarray | float, window: float) -> np.ndarray:
    """Probability that a recorded event has at least one more photon merged into it.

    ``1 - exp(-n tau_p)`` for Poisson arrivals at ``n`` [photons/s] and a window ``tau_p`` [s].
    """
    return -np.expm1(-np.asarray(rate, dtype=float) * window)


# ------------------------------------------------------------------------- common base
class _Detector:
    """Bands, wavelengths, pixel grid and beam map shared by the detector models."""

    def __init__(self, bands: Sequence[Any], wavelengths: np.ndarray, shape: tuple[int, int]) -> None:
        self.bands = tuple(bands)
        if not self.bands:
            raise ValueError("detector: at least one colour band is required")
        for a, b in zip(self.bands[:-1], self.bands[1:]):
            if a.end_m > b.start_m + 1e-15:
                raise ValueError(f"detector: bands {a.name} and {b.name} overlap or are not sorted")
        self.wavelengths = np.asarray(wavelengths, dtype=float).ravel()
        if self.wavelengths.size == 0 or np.any(self.wavelengths <= 0) or np.any(np.diff(self.wavelengths) <= 0):
            raise ValueError("detector: wavelengths must be positive and strictly increasing [m]")
        ny, nx = (int(s) for s in shape)
        if ny < 1 or nx < 1:
            raise ValueError(f"detector: shape must be (ny, nx) >= 1, got {shape}")
        self.shape = (ny, nx)
        self.n_pixels = ny * nx
        self.band_start = np.array([b.start_m for b in self.bands])
        self.band_end = np.array([b.end_m for b in self.bands])
        self.e_lo = H_C / self.band_end  # (n_band,) [J]
        self.e_hi = H_C / self.band_start
        self.energies = H_C / self.wavelengths  # (n_wavelength,) [J]

    @property
    def n_band(self) -> int:
        return len(self.bands)

    @property
    def n_wavelength(self) -> int:
        return self.wavelengths.size

    @property
    def band_names(self) -> tuple[str, ...]:
        return tuple(b.name for b in self.bands)

    def _check_inputs(self, intensity: np.ndarray, rates: np.ndarray, exposure: float | None) -> np.ndarray:
        """Validate shapes, rates and exposure; the intensity as (n_wavelength, n_pixels)."""
        intensity = np.asarray(intensity)
        rates = np.asarray(rates, dtype=float)
        expected = (self.n_wavelength,) + self.shape
        if intensity.shape != expected:
            raise ValueError(f"intensity: shape {intensity.shape}, expected (n_wavelength, ny, nx) = {expected}")
        if rates.shape != (self.n_wavelength,):
            raise ValueError(f"rates: shape {rates.shape}, expected (n_wavelength,) = ({self.n_wavelength},)")
        if not np.all(np.isfinite(rates)) or np.any(rates < 0):
            raise ValueError("rates: photon rates must be finite and >= 0 [photons/s]")
        if exposure is not None and not (exposure > 0 and math.isfinite(exposure)):
            raise ValueError(f"exposure: must be a positive time [s], got {exposure!r}")
        return intensity.reshape(self.n_wavelength, self.n_pixels)

    def _photon_rates(self, intensity: np.ndarray, rates: np.ndarray, exposure: float | None = None) -> np.ndarray:
        """Photons/s reaching each pixel per wavelength, shape (n_wavelength, n_pixels)."""
        phi = self._check_inputs(intensity, rates, exposure) * np.asarray(rates, float)[:, None]
        if not (phi >= 0).all():
            raise ValueError("intensity: must be finite and >= 0")
        return phi

    def _poisson_events(self, src_rates: np.ndarray, span: float, rng: np.random.Generator):
        """Poisson arrivals of every source at every pixel over ``[0, span)``.

        Returns source index, pixel index and arrival time [s] of each arrival.
        """
        counts = rng.poisson(src_rates * span)
        flat = np.repeat(np.arange(counts.size), counts.ravel())
        src, pix = np.divmod(flat, self.n_pixels)
        return src, pix, rng.random(flat.size) * span

    def _time_us(self, t: np.ndarray, t0: float, exposure: float) -> tuple[np.ndarray, float]:
        base_us = int(round(t0 * 1e6))
        if base_us < 0 or base_us + exposure * 1e6 >= 2**32:
            raise ValueError(
                f"events: t0 + exposure = {t0 + exposure:g} s is outside the uint32 microsecond clock"
            )
        return np.floor(t * 1e6).astype(np.uint32), base_us * 1e-6

    def header(self) -> dict[str, Any]:
        """Header keys describing this detector, for a photon file."""
        return {
            "min_wavelength": float(self.band_start.min() * 1e9),
            "max_wavelength": float(self.band_end.max() * 1e9),
            "polypwfs_bands": ",".join(self.band_names),
        }


# ---------------------------------------------------------------------------- MKID array
class MKIDArray(_Detector):
    """Energy-resolving, photon-counting MKID array behind the pyramid.

    Parameters
    ----------
    bands : sequence of Band
        Colour bands the measured energies are sorted into (sorted, non-overlapping).
    wavelengths : ndarray, shape (n_wavelength,)
        Simulated wavelengths [m], strictly increasing (several per band when sub-sampled).
    shape : (ny, nx)
        Detector area in pixels.
    quantum_efficiency : float, ndarray (n_wavelength,) or callable
        QE per simulated wavelength (a callable is evaluated on ``wavelengths`` [m]).
    energy_resolution, resolution_wavelength, resolution_exponent : float
        ``R0``, ``lambda0`` [m] and ``alpha`` of ``R(lambda) = R0 (lambda0/lambda)^alpha``.
    dark_rate : float
        Dark counts [counts/pixel/s].
    dead_time : float
        Non-paralysable dead time after each recorded event [s].
    pile_up_window : float
        Photons within this time after a trigger merge into it [s]; ``<= dead_time``.
    max_count_rate : float or None
        Recorded-count cap [counts/pixel/s]; None for no cap.
    dead_pixels, hot_pixels : ndarray of bool, shape (ny, nx), optional
        Dead pixels count nothing; hot pixels add ``hot_pixel_rate`` dark counts.
    hot_pixel_rate : float
        [counts/s] of a hot pixel.
    resolution_scale : ndarray, shape (ny, nx), optional
        Per-pixel factor on ``R0`` (pixel-to-pixel spread); pixels are grouped into
        ``n_resolution_groups`` quantile groups, each with its group's mean factor.
    photon_noise : bool
        If False, :meth:`frame` returns the expected counts.
    """

    def __init__(
        self,
        bands: Sequence[Any],
        wavelengths: np.ndarray,
        shape: tuple[int, int],
        *,
        quantum_efficiency: float | np.ndarray | Callable[[np.ndarray], np.ndarray] = 0.3,
        energy_resolution: float = 19.0,
        resolution_wavelength: float = DEFAULT_LAMBDA0_M,
        resolution_exponent: float = 1.0,
        dark_rate: float = 1.8e-3,
        dead_time: float = 10e-6,
        pile_up_window: float = 1e-6,
        max_count_rate: float | None = 5000.0,
        dead_pixels: np.ndarray | None = None,
        hot_pixels: np.ndarray | None = None,
        hot_pixel_rate: float = 100.0,
        resolution_scale: np.ndarray | None = None,
        n_resolution_groups: int = 8,
        photon_noise: bool = True,
    ) -> None:
        super().__init__(bands, wavelengths, shape)
        qe = quantum_efficiency(self.wavelengths) if callable(quantum_efficiency) else quantum_efficiency
        self.qe = np.broadcast_to(np.asarray(qe, dtype=float), self.wavelengths.shape).copy()
        if np.any(self.qe < 0) or np.any(self.qe > 1):
            raise ValueError("detector.quantum_efficiency: must be within [0, 1]")
        checks = {
            "energy_resolution": energy_resolution > 0,
            "resolution_wavelength": resolution_wavelength > 0,
            "resolution_exponent": resolution_exponent >= 0,
            "dark_rate": dark_rate >= 0,
            "dead_time": dead_time == 0 or dead_time >= 1e-9,
            "pile_up_window": 0 <= pile_up_window <= dead_time,
            "hot_pixel_rate": hot_pixel_rate >= 0,
        }
        for name, ok in checks.items():
            if not ok:
                value = locals()[name]
                detail = " (must be >= 0 and <= detector.dead_time)" if name == "pile_up_window" else ""
                raise ValueError(f"detector.{name}: invalid value {value!r}{detail}")
        if max_count_rate is not None and not max_count_rate > 0:
            raise ValueError(f"detector.max_count_rate: must be > 0 or None, got {max_count_rate!r}")
        self.R0 = float(energy_resolution)
        self.lambda0 = float(resolution_wavelength)
        self.alpha = float(resolution_exponent)
        self.dark_rate = float(dark_rate)
        self.dead_time = float(dead_time)
        self.pile_up_window = float(pile_up_window)
        self.max_count_rate = None if max_count_rate is None else float(max_count_rate)
        self.hot_pixel_rate = float(hot_pixel_rate)
        self.photon_noise = bool(photon_noise)
        self.n_saturated = 0  # calls in which some pixel exceeded the count-rate cap
        self.dead_pixels = self._mask(dead_pixels, "dead_pixels")
        self.hot_pixels = self._mask(hot_pixels, "hot_pixels") & ~self.dead_pixels
        self.beammap = BeamMap.regular(self.shape, dead=self.dead_pixels, hot=self.hot_pixels)
        dead = self.dead_pixels.ravel()
        self._live = None if not dead.any() else (~dead).astype(float)  # (n_pixels,) or None
        self._dark = np.where(dead, 0.0, self.dark_rate + self.hot_pixel_rate * self.hot_pixels.ravel())
        # dark counts: true energy uniform over the range spanned by the bands
        self.dark_energy_range = (float(self.e_lo.min()), float(self.e_hi.max()))
        self._setup_resolution_groups(resolution_scale, n_resolution_groups)

    def _mask(self, mask: np.ndarray | None, name: str) -> np.ndarray:
        if mask is None:
            return np.zeros(self.shape, bool)
        mask = np.asarray(mask, bool)
        if mask.shape != self.shape:
            raise ValueError(f"detector.{name}: shape {mask.shape} does not match the detector {self.shape}")
        return mask

    # ----------------------------------------------------------------- construction
    @classmethod
    def from_config(
        cls,
        cfg: Any,
        bands: Sequence[Any],
        wavelengths: np.ndarray,
        shape: tuple[int, int],
        rng: np.random.Generator,
    ) -> "MKIDArray":
        """Build from a :class:`polypwfs.config.DetectorConfig`.

        The preset (``"mec"`` when unset) fills every MKID field left at None; dead and hot
        pixels (``round(fraction * n_pixels)`` of each) are drawn with ``rng``.
        """
        preset = DETECTOR_PRESETS[cfg.preset or "mec"]

        def pick(name: str) -> Any:
            value = getattr(cfg, name)
            return getattr(preset, name) if value is None else value

        dead, hot = _draw_bad_pixels(shape, cfg.dead_pixel_fraction, cfg.hot_pixel_fraction, rng)
        return cls(
            bands, wavelengths, shape,
            quantum_efficiency=pick("quantum_efficiency"),
            energy_resolution=pick("energy_resolution"),
            resolution_wavelength=pick("resolution_wavelength"),
            resolution_exponent=pick("resolution_exponent"),
            dark_rate=pick("dark_rate"),
            dead_time=pick("dead_time"),
            pile_up_window=pick("pile_up_window"),
            max_count_rate=pick("max_count_rate"),
            dead_pixels=dead, hot_pixels=hot, hot_pixel_rate=cfg.hot_pixel_rate,
            photon_noise=cfg.photon_noise,
        )

    def _setup_resolution_groups(self, scale: np.ndarray | None, n_groups: int) -> None:
        if scale is None:
            pixel_group = np.zeros(self.n_pixels, np.int64)
            group_scale = np.ones(1)
        else:
            scale = np.asarray(scale, float)
            if scale.shape != self.shape or np.any(scale <= 0):
                raise ValueError(f"resolution_scale: must be > 0 with shape {self.shape}")
            flat = scale.ravel()
            edges = np.quantile(flat, np.linspace(0, 1, max(1, int(n_groups)) + 1)[1:-1])
            pixel_group = np.searchsorted(edges, flat, side="right")
            used = np.unique(pixel_group)
            pixel_group = np.searchsorted(used, pixel_group)
            group_scale = np.array([flat[pixel_group == g].mean() for g in range(used.size)])
        self._group_pixels = [np.flatnonzero(pixel_group == g) for g in range(group_scale.size)]
        self._pixel_group = pixel_group
        self.pixel_scale = group_scale[pixel_group]  # (n_pixels,) factor on R0 actually used
        self._groups = [self._group_tables(s) for s in group_scale]
        weights = np.array([idx.size for idx in self._group_pixels], float) / self.n_pixels
        self.response_matrix = self.qe * sum(w * g["single"] for w, g in zip(weights, self._groups))
        """ndarray, shape (n_band, n_wavelength): probability that a photon of ``lambda_j`` is
        detected (QE) and measured inside band ``b`` (array average over pixel groups)."""
        self.out_of_band_probability = self.qe - self.response_matrix.sum(0)
        """ndarray, shape (n_wavelength,): detected but measured outside every band."""

    def _sigma(self, energy: np.ndarray, scale: float | np.ndarray) -> np.ndarray:
        return energy_sigma(energy, self.R0, self.lambda0, self.alpha) / scale

    def _dark_nodes(self) -> np.ndarray:
        lo, hi = self.dark_energy_range
        return lo + (np.arange(_DARK_NODES) + 0.5) * (hi - lo) / _DARK_NODES

    def _group_tables(self, scale: float) -> dict[str, np.ndarray]:
        """Band probabilities of one resolution group: single pulses and pairs of photons."""
        E, u = self.energies, self._dark_nodes()

        def probs(energy: np.ndarray) -> np.ndarray:
            return band_probabilities(energy, self._sigma(energy, scale), self.e_lo, self.e_hi)

        pair_pp = E[:, None] + E[None, :]
        pair_pd = E[:, None] + u[None, :]
        uu = u[:, None] + u[None, :]
        tables = {
            "scale": np.float64(scale),
            "single": probs(E),  # (n_band, n_wavelength)
            "dark": probs(u).mean(-1),  # (n_band,)
            "pp": probs(pair_pp),  # (n_band, n_wavelength, n_wavelength)
            "pd": probs(pair_pd).mean(-1),  # (n_band, n_wavelength)
            "dd": probs(uu).mean((-1, -2)),  # (n_band,)
        }
        # the same with the dark counts as one more source (n_src = n_wavelength + 1): single
        # (n_band, n_src) and symmetric pair probabilities over s <= t (n_band, n_pairs)
        nb, nl = self.n_band, self.n_wavelength
        pair = np.empty((nb, nl + 1, nl + 1))
        pair[:, :nl, :nl] = tables["pp"]
        pair[:, :nl, nl] = pair[:, nl, :nl] = tables["pd"]
        pair[:, nl, nl] = tables["dd"]
        s_idx, t_idx = np.triu_indices(nl + 1)
        tables["single_all"] = np.concatenate([tables["single"], tables["dark"][:, None]], axis=1)
        tables["pair_index"] = (s_idx, t_idx)
        tables["pair_sym"] = pair[:, s_idx, t_idx] * np.where(s_idx == t_idx, 1.0, 2.0)
        # can three merged photons be measured inside a band? (if not, the pile-up tail is 0)
        e_top = self.e_hi.max() + 8 * float(self._sigma(self.e_hi.max(), scale))
        tables["tail"] = bool(3 * min(self.energies.min(), self.dark_energy_range[0]) <= e_top)
        return tables

    # ------------------------------------------------------------------- rates
    def _detected_rates(self, phi: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Detected photon rates (n_wavelength, n_pixels) and dark+hot rates (n_pixels,) [1/s]."""
        rho = phi * self.qe[:, None]
        if self._live is not None:
            rho *= self._live
        return rho, self._dark

    def _cap_fraction(self, n_tot: np.ndarray, m: np.ndarray) -> np.ndarray | None:
        """Fraction of recorded events kept under the count-rate cap (None: no pixel over it)."""
        cap = self.max_count_rate
        if cap is None or not np.any(m > cap):
            return None
        over = m > cap
        self._saturation(float(n_tot.max()), float(m.max()), int(over.sum()))
        return np.where(over, cap / np.where(over, m, 1.0), 1.0)

    def _saturation(self, n_max: float, m_max: float, n_over: int) -> None:
        """Count a saturated call; warn (:class:`CountRateWarning`) on the detector's first one.

        The ND filter's optical density brings the brightest pixel's detected rate ``n`` down to
        the cap: ``m = n / (1 + n tau) <= cap`` needs ``n <= cap / (1 - cap tau)``.
        """
        cap = self.max_count_rate
        if self.n_saturated == 0:
            od = math.log10(n_max * max(1.0 - cap * self.dead_time, 1e-12) / cap)
            warnings.warn(
                CountRateWarning(
                    f"MKID count rate up to {m_max:.3g} counts/pixel/s on {n_over} pixel(s) exceeds "
                    f"the {cap:.4g} counts/pixel/s cap; counts are held at the cap: attenuate the "
                    f"source with a neutral-density filter of optical density >= {od:.2f}"
                ),
                stacklevel=4,
            )
        self.n_saturated += 1

    def _mean_counts(self, intensity: np.ndarray, rates: np.ndarray, exposure: float) -> np.ndarray:
        """Expected counts per band plus out-of-band, shape (n_band + 1, n_pixels)."""
        lit, lit_mean, unlit, unlit_mean = self._mean_counts_split(intensity, rates, exposure)
        out = np.empty((self.n_band + 1, self.n_pixels))
        for plane, on, off in zip(out, lit_mean, unlit_mean):
            plane[lit] = on
            plane[unlit] = off
        return out

    def _mean_counts_split(self, intensity: np.ndarray, rates: np.ndarray, exposure: float):
        """Expected counts (n_band + 1 planes) of the lit and of the unlit pixels, separately.

        Lit pixels (some intensity) are gathered once into a contiguous array and computed in
        cache-sized blocks (every pixel is independent). An unlit pixel's counts depend only on
        its dark rate and its resolution group, so they are computed once per distinct (group,
        dark rate) and copied: a PWFS frame is largely dark between and around its pupils.

        Returns
        -------
        lit : ndarray of bool, shape (n_pixels,)
        lit_mean : ndarray, shape (n_band + 1, n_lit), in pixel order
        unlit : ndarray of int, shape (n_unlit,) -- pixel indices
        unlit_mean : ndarray, shape (n_band + 1, n_unlit)
        """
        flat = self._check_inputs(intensity, rates, exposure)
        if not (flat >= 0).all():
            raise ValueError("intensity: must be finite and >= 0")
        lit = flat.any(axis=0)
        scale = (np.asarray(rates, float) * self.qe)[:, None]  # detected photons/s per unit intensity
        saturated: list[tuple[float, float, int]] = []
        single = len(self._groups) == 1
        # lit pixels, gathered once (group by group when the resolution varies over the array)
        lit_mean = np.empty((self.n_band + 1, int(lit.sum())))
        if single:
            parts = [(self._groups[0], lit, slice(None))]
        else:
            rank = np.cumsum(lit) - 1  # position of a lit pixel in lit_mean
            parts = []
            for g, idx in zip(self._groups, self._group_pixels):
                on = np.zeros(self.n_pixels, bool)
                on[idx[lit[idx]]] = True
                parts.append((g, on, rank[on]))
        for g, on, where in parts:
            if not on.any():
                continue
            rho = flat.compress(on, axis=1) * scale  # (n_wavelength, n_on), contiguous
            if self._live is not None:
                rho *= self._live[on]
            dark = self._dark[on]
            res = lit_mean if single else np.empty((self.n_band + 1, rho.shape[1]))
            for i in range(0, rho.shape[1], _BLOCK):
                sl = slice(i, i + _BLOCK)
                res[:, sl] = self._block_means(g, rho[:, sl], dark[sl], exposure, saturated)
            if not single:
                lit_mean[:, where] = res
        # unlit pixels: one computation per distinct (group, dark rate)
        unlit = np.flatnonzero(~lit)
        unlit_mean = np.empty((self.n_band + 1, unlit.size))
        group_of = self._pixel_group[unlit]
        for k, g in enumerate(self._groups):
            sel = np.flatnonzero(group_of == k) if not single else slice(None)
            rates_d, which = np.unique(self._dark[unlit[sel]], return_inverse=True)
            if rates_d.size:
                rho0 = np.zeros((self.n_wavelength, rates_d.size))
                unlit_mean[:, sel] = self._block_means(g, rho0, rates_d, exposure, saturated)[:, which.ravel()]
        if saturated:
            self._saturation(max(s[0] for s in saturated), max(s[1] for s in saturated), sum(s[2] for s in saturated))
        return lit, lit_mean, unlit, unlit_mean

    def _block_means(self, g: dict, rho: np.ndarray, rho_d: np.ndarray, exposure: float,
                     saturated: list) -> np.ndarray:
        """Expected counts (n_band + 1, n) of pixels with detected rates ``rho`` (n_wavelength, n)
        and dark rates ``rho_d`` (n,): dead time, count-rate cap, band fractions."""
        n_tot = rho.sum(0)
        n_tot += rho_d
        m = dead_time_rate(n_tot, self.dead_time)
        events = m * exposure
        if self.max_count_rate is not None and m.size and m.max() > self.max_count_rate:
            saturated.append((float(n_tot.max()), float(m.max()), int((m > self.max_count_rate).sum())))
            events = np.minimum(events, self.max_count_rate * exposure)
        out = np.empty((self.n_band + 1, rho_d.size))
        np.multiply(self._band_fractions(g, rho, rho_d, n_tot), events, out=out[: self.n_band])
        np.subtract(events, out[: self.n_band].sum(0), out=out[self.n_band])
        np.maximum(out[self.n_band], 0.0, out=out[self.n_band])
        return out

    def _band_fractions(self, g: dict, rho: np.ndarray, rho_d: np.ndarray, n_tot: np.ndarray) -> np.ndarray:
        """Fraction of the recorded events measured in each band, shape (n_band, n_block).

        ``P(b) = e^-mu S_b + mu e^-mu Q_b + sum_{k>=2} Pois(k; mu) P(b | k+1 photons)`` with the
        single-pulse probabilities ``S_b = sum_j w_j P(b|E_j) + w_d D_b`` and the pair
        probabilities ``Q_b = sum_ij w_i w_j P(b|E_i+E_j) + 2 w_d sum_i w_i P(b|E_i+U) +
        w_d^2 P(b|U+U')``, where ``w`` are the fractions of the trigger rate per source (each
        wavelength, dark) and ``mu = n tau_p``.
        """
        n, nl = n_tot.size, self.n_wavelength
        inv = np.divide(1.0, n_tot, out=np.zeros_like(n_tot), where=n_tot > 0)
        w_all = np.empty((nl + 1, n))  # trigger-rate fractions per source: wavelengths, dark
        np.multiply(rho, inv, out=w_all[:nl])
        np.multiply(rho_d, inv, out=w_all[nl])
        mu = n_tot * self.pile_up_window
        clean = np.exp(-mu)
        frac = g["single_all"] @ w_all  # S_b
        frac *= clean
        if self.pile_up_window > 0 and mu.size and mu.max() > 1e-12:
            # Q_b = sum_st P(b | E_s + E_t) w_s w_t over the source pairs s <= t (the pair
            # probabilities are symmetric: off-diagonal terms doubled), one matrix product
            s_idx, t_idx = g["pair_index"]
            q = g["pair_sym"] @ (w_all[s_idx] * w_all[t_idx])
            q *= mu * clean
            frac += q
            if g["tail"] and mu.max() > 1e-3:
                frac += self._pile_up_tail(w_all[:nl], w_all[nl], mu, g["scale"])
        return frac

    def _pile_up_tail(self, w: np.ndarray, wd: np.ndarray, mu: np.ndarray, scale: float) -> np.ndarray:
        """Band fractions of events with >= 3 merged photons: sum_{k>=2} Pois(k; mu) P(b | k+1).

        The summed-energy distribution of ``k + 1`` photons is built by repeated convolution on
        an energy grid (spacing sigma/16, photon energies snapped to it) truncated just above the
        highest band energy: every photon energy is positive, so sums beyond the grid never come
        back into a band.
        """
        out = np.zeros((self.n_band, mu.size))
        e_top = self.e_hi.max() + 8 * float(self._sigma(self.e_hi.max(), scale))
        e_min = min(self.energies.min(), self.dark_energy_range[0])
        if 3 * e_min > e_top:
            return out  # three photons always sum above every band (bands within a factor 3)
        active = np.flatnonzero(mu > 1e-4)
        if active.size == 0:
            return out
        probe = np.linspace(min(self.energies.min(), self.dark_energy_range[0]), e_top, 64)
        delta = float(self._sigma(probe, scale).min()) / 16
        n_grid = int(min(math.ceil(e_top / delta) + 1, 16384))
        delta = e_top / (n_grid - 1)
        grid = np.arange(n_grid) * delta
        p_grid = band_probabilities(grid[1:], self._sigma(grid[1:], scale), self.e_lo, self.e_hi)
        p_grid = np.concatenate([np.zeros((self.n_band, 1)), p_grid], axis=1)  # (n_band, n_grid)
        g_src = np.rint(self.energies / delta).astype(int)
        d_lo = int(np.rint(self.dark_energy_range[0] / delta))
        d_hi = max(int(np.rint(self.dark_energy_range[1] / delta)), d_lo + 1)
        chunk = max(1, int(4e6 // n_grid))
        for start in range(0, active.size, chunk):
            px = active[start : start + chunk]
            wj, wdj, mj = w[:, px], wd[px], mu[px]

            def convolve(f: np.ndarray) -> np.ndarray:
                nxt = np.zeros_like(f)
                for j, g in enumerate(g_src):
                    if g < n_grid:
                        nxt[:, g:] += wj[j][:, None] * f[:, : n_grid - g]
                if np.any(wdj > 0):
                    # uniform dark energy on grid cells [d_lo, d_hi): a moving sum of f
                    c = np.concatenate([np.zeros((f.shape[0], 1)), np.cumsum(f, axis=1)], axis=1)
                    window = np.zeros_like(f)
                    for d, sign in ((d_lo, 1.0), (d_hi, -1.0)):
                        if d - 1 < n_grid:
                            window[:, max(d - 1, 0):] += sign * c[:, max(1 - d, 0) : n_grid - d + 1]
                    nxt += (wdj / (d_hi - d_lo))[:, None] * window
                return nxt

            f = np.zeros((px.size, n_grid))
            for j, g in enumerate(g_src):
                if g < n_grid:
                    f[:, g] += wj[j]
            f[:, d_lo:d_hi] += (wdj / (d_hi - d_lo))[:, None]
            f = convolve(f)  # two photons
            acc = np.zeros_like(f)
            log_mu = np.log(mj)
            k = 1
            while True:
                k += 1
                f = convolve(f)  # k + 1 photons
                if not f.any():
                    break
                pk = np.exp(k * log_mu - mj - math.lgamma(k + 1))
                acc += pk[:, None] * f
                if pk.max() < 1e-15 or k > 200:
                    break
            out[:, px] = p_grid @ acc.T
        return out

    # ------------------------------------------------------------------- frame mode
    def expected_frame(
        self, intensity: np.ndarray, rates: np.ndarray, exposure: float, *, out_of_band: bool = False
    ) -> np.ndarray:
        """Noise-free mean counts per colour band and pixel.

        Includes QE, the band leakage of the energy resolution, dark counts, hot and dead
        pixels, non-paralysable dead time, pile-up (merged photons counted once at their summed
        energy) and the count-rate cap.

        Parameters
        ----------
        intensity : ndarray, shape (n_wavelength, ny, nx)
            Fraction of the photons entering the pyramid that reach each pixel.
        rates : ndarray, shape (n_wavelength,)
            Photon rate entering the pyramid per wavelength sample [photons/s].
        exposure : float
            Frame time [s].
        out_of_band : bool
            Append the counts measured outside every band as a last plane.

        Returns
        -------
        ndarray, shape (n_band, ny, nx) (``n_band + 1`` with ``out_of_band``) [counts]
        """
        mean = self._mean_counts(intensity, rates, exposure)
        n = self.n_band + 1 if out_of_band else self.n_band
        return mean[:n].reshape((n,) + self.shape)

    def frame(
        self,
        intensity: np.ndarray,
        rates: np.ndarray,
        exposure: float,
        rng: np.random.Generator,
        *,
        out_of_band: bool = False,
    ) -> np.ndarray:
        """One noisy frame: Poisson counts about :meth:`expected_frame`, shape (n_band, ny, nx).

        The mean is exact; the noise is Poisson in each (band, pixel). Dead time makes the true
        per-pixel total sub-Poisson (variance ``/ (1 + n tau)^2``); per band the variance is
        ``mean * (1 - pi_b (1 - (1 + n tau)^-2))`` for a fraction ``pi_b`` of the events in band
        ``b``, within 2.5% of Poisson at the MEC cap -- use :meth:`events` when that matters.
        """
        if not self.photon_noise:
            return self.expected_frame(intensity, rates, exposure, out_of_band=out_of_band)
        lit, lit_mean, unlit, unlit_mean = self._mean_counts_split(intensity, rates, exposure)
        n = self.n_band + 1 if out_of_band else self.n_band
        counts = np.zeros((n, self.n_pixels), np.int64)
        counts[:, np.flatnonzero(lit)] = poisson_counts(lit_mean[:n], rng)
        cells = _sparse_poisson_cells(unlit_mean[:n], rng)  # almost always none
        if cells.size:
            np.add.at(counts, (cells // unlit.size, unlit[cells % unlit.size]), 1)
        return counts.reshape((n,) + self.shape)

    # -------------------------------------------------------------------- event mode
    def events(
        self,
        intensity: np.ndarray,
        rates: np.ndarray,
        exposure: float,
        rng: np.random.Generator,
        t0: float = 0.0,
    ) -> PhotonList:
        """Photon list of one exposure, simulated photon by photon.

        Poisson arrivals per pixel and source (each wavelength, dark and hot counts) over
        ``[t0, t0 + exposure)``; each pixel starts in its stationary state (busy with a previous
        event with probability ``m tau``); non-paralysable dead time; photons within the pile-up
        window of a trigger merge into it (summed energy); Gaussian energy scatter of the
        (summed) pulse; count-rate cap by random thinning to the cap. Binning the list
        (:func:`~polypwfs.wfs.photons.bin_photons`) gives :meth:`expected_frame` on average.

        Parameters
        ----------
        intensity, rates, exposure
            As :meth:`expected_frame`.
        rng : numpy.random.Generator
        t0 : float
            Start time [s]; the list's ``unix_start`` is ``t0`` rounded to the microsecond and
            its ``time_us`` count from there.

        Returns
        -------
        PhotonList
            Sorted by pixel (resID) then time; wavelengths are ``hc / E_measured`` [nm].
        """
        phi = self._photon_rates(intensity, rates, exposure)
        rho, rho_d = self._detected_rates(phi)
        n_tot = rho.sum(0) + rho_d
        m = dead_time_rate(n_tot, self.dead_time)
        keep_fraction = self._cap_fraction(n_tot, m)
        tau, tau_p = self.dead_time, self.pile_up_window
        span = exposure + tau_p  # pile-up partners of the last triggers arrive after the exposure
        src, pix, t = self._poisson_events(np.vstack([rho, rho_d[None]]), span, rng)
        energy = np.empty(t.size)
        is_photon = src < self.n_wavelength
        energy[is_photon] = self.energies[src[is_photon]]
        energy[~is_photon] = rng.uniform(*self.dark_energy_range, size=int((~is_photon).sum()))
        # stationary start: busy since a time 'age' < tau with probability m tau
        busy = np.flatnonzero(rng.random(self.n_pixels) < m * tau)
        n_real = t.size
        pix = np.concatenate([pix, busy])
        t = np.concatenate([t, -rng.random(busy.size) * tau])
        energy = np.concatenate([energy, np.zeros(busy.size)])
        width = span + 2 * tau + 1e-6  # pixels never share a dead period
        key = pix * width + (t + tau)
        order = np.argsort(key, kind="stable")
        key, pix, t, energy = key[order], pix[order], t[order], energy[order]
        virtual = order >= n_real
        trig = np.flatnonzero(_triggers(key, tau))
        if tau_p > 0:
            end = np.searchsorted(key, key[trig] + tau_p, side="left")
            cumulative = np.concatenate([[0.0], np.cumsum(energy)])
            e_sum = cumulative[end] - cumulative[trig]
        else:
            e_sum = energy[trig]
        keep = ~virtual[trig] & (t[trig] < exposure)
        if keep_fraction is not None:
            keep &= rng.random(trig.size) < keep_fraction[pix[trig]]
        trig, e_sum = trig[keep], e_sum[keep]
        scale = self.pixel_scale[pix[trig]]
        measured = e_sum + self._sigma(e_sum, scale) * rng.standard_normal(trig.size)
        np.maximum(measured, _ENERGY_FLOOR, out=measured)
        time_us, unix_start = self._time_us(t[trig], t0, exposure)
        return PhotonList(
            self.beammap.pixel_resid[pix[trig]], time_us, H_C / measured * 1e9,
            np.ones(trig.size, np.float32), self.beammap, unix_start, exposure,
        )

    def header(self) -> dict[str, Any]:
        """Header keys for a photon file: the pipeline's ``dead_time`` [us] and
        ``energy_resolution`` [eV], plus this model's parameters.

        The pipeline uses ``energy_resolution`` as the energy step of its nominal wavelength
        grid (``Photontable.nyquist_wavelengths`` without a wavecal solution; 0.1 eV for MEC);
        written here as the Nyquist step of this detector, half the smallest FWHM in energy
        over ``[min_wavelength, max_wavelength]``: ``min_E E / (2 R(E))``.
        """
        head = super().header()
        e_band = H_C / np.array([self.band_start.min(), self.band_end.max()])
        fwhm_ev = e_band / resolving_power(H_C / e_band, self.R0, self.lambda0, self.alpha) / _EV
        head.update({
            "dead_time": self.dead_time * 1e6,
            "energy_resolution": float(fwhm_ev.min() / 2),
            "polypwfs_detector": "mkid",
            "polypwfs_R0": self.R0,
            "polypwfs_lambda0_nm": self.lambda0 * 1e9,
            "polypwfs_alpha": self.alpha,
            "polypwfs_qe": self.qe,
            "polypwfs_dark_rate": self.dark_rate,
            "polypwfs_pile_up_window_us": self.pile_up_window * 1e6,
            "polypwfs_max_count_rate": -1.0 if self.max_count_rate is None else self.max_count_rate,
        })
        return head


SMALL_MEAN_MAX = 2.0
"""Means up to which :func:`poisson_counts` draws by inversion (numpy's sampler above)."""

_POISSON_BLOCK = 8192  # cells per block of the inversion sampler (its passes stay in cache)


def poisson_counts(mean: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """Independent Poisson counts about ``mean`` (any shape, >= 0), exact at every mean.

    Means up to :data:`SMALL_MEAN_MAX` (an MKID frame: about one count per band and pixel) are
    drawn by inversion of the cumulative distribution, ``X = #{k >= 0: F(k) < U}`` with one
    uniform ``U`` per cell and ``F(k) = sum_{j<=k} e^-mu mu^j / j!`` built term by term over
    the whole array (the few cells still above ``F`` after five terms continue alone). It is
    exact up to the float64 rounding of ``F`` (~1e-16) and about twice as fast as numpy's
    multiplication sampler at these means; larger means use ``rng.poisson`` (transformed
    rejection, exact). The draws differ from ``rng.poisson``'s for the same seed (the same
    distribution). Guarded by ``tests/wfs/test_mkid.py`` against ``scipy.stats.poisson``.

    Returns
    -------
    ndarray of int64, shape of ``mean``
    """
    mean = np.asarray(mean, dtype=float)
    small = mean <= SMALL_MEAN_MAX
    if not small.any():
        return rng.poisson(mean)
    flat, out = np.ascontiguousarray(mean).reshape(-1), np.empty(mean.size, np.int64)
    if small.all():
        for i in range(0, flat.size, _POISSON_BLOCK):  # cache-sized blocks: several passes each
            out[i : i + _POISSON_BLOCK] = _poisson_inversion(flat[i : i + _POISSON_BLOCK], rng)
        return out.reshape(mean.shape)
    low, high = np.flatnonzero(small.ravel()), np.flatnonzero(~small.ravel())
    out[low] = poisson_counts(flat[low], rng)
    out[high] = rng.poisson(flat[high])
    return out.reshape(mean.shape)


def _poisson_inversion(mean: np.ndarray, rng: np.random.Generator, full_terms: int = 5) -> np.ndarray:
    """Poisson counts by inversion for small means (:func:`poisson_counts`)."""
    u = rng.random(mean.shape)
    p = np.exp(-mean)  # Pois(0)
    cdf = p.copy()
    k = (u > cdf).astype(np.int64)
    for j in range(1, full_terms):  # whole-array terms: almost every cell is done after them
        p *= mean
        p *= 1.0 / j
        cdf += p
        k += u > cdf
    idx = np.flatnonzero(u > cdf)
    if idx.size:
        kf = k.reshape(-1)
        lu, lm, lp, lc = u.reshape(-1)[idx], mean.reshape(-1)[idx], p.reshape(-1)[idx], cdf.reshape(-1)[idx]
        j = full_terms
        while idx.size and j < 200:  # Pois(200; 2) ~ 1e-300: beyond, F is 1 to round-off
            lp *= lm / j
            lc += lp
            more = lu > lc
            idx, lu, lm, lp, lc = idx[more], lu[more], lm[more], lp[more], lc[more]
            kf[idx] += 1
            j += 1
    return k


def _sparse_poisson_cells(mean: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """Flat indices into ``mean`` of the events of independent Poisson counts about ``mean``
    (one index per event, repeated for a cell with several), for almost-all-zero counts.

    The total ``K ~ Poisson(sum mean)`` is drawn once and its ``K`` events are put into cells
    with probabilities ``mean / sum mean``. This is the same distribution as one Poisson draw
    per cell (independent Poisson variables, conditioned on their sum, are multinomial with
    probabilities proportional to their means), at the cost of one draw: for the unlit pixels of
    a frame (dark counts, ~1e-5 per pixel and frame) K is almost always 0.
    """
    total = float(mean.sum())
    if total > 0:
        k = int(rng.poisson(total))
        if k:
            return rng.choice(mean.size, size=k, p=(mean / total).ravel())
    return np.zeros(0, np.int64)


def _sparse_poisson(mean: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """Independent Poisson counts about ``mean`` (any shape) when almost all of them are 0
    (:func:`_sparse_poisson_cells`, counted per cell)."""
    cells = _sparse_poisson_cells(mean, rng)
    return np.bincount(cells, minlength=mean.size).reshape(mean.shape).astype(np.int64)


def _triggers(key: np.ndarray, tau: float) -> np.ndarray:
    """Recorded events of a non-paralysable counter (boolean per sorted arrival key [s]).

    An arrival at least ``tau`` after the previous arrival always triggers (the counter is
    live); within a run of closer arrivals, the next trigger is the first arrival at or after the
    last trigger plus ``tau``, found for all runs at once with ``searchsorted``.
    """
    n = key.size
    trig = np.zeros(n, bool)
    if n == 0:
        return trig
    if tau <= 0:
        trig[:] = True
        return trig
    start = np.empty(n, bool)
    start[0] = True
    np.greater_equal(np.diff(key), tau, out=start[1:])
    run = np.cumsum(start)
    trig |= start
    frontier = np.flatnonzero(start[:-1] & ~start[1:])  # runs with more than one arrival
    while frontier.size:
        nxt = np.searchsorted(key, key[frontier] + tau, side="left")
        inside = nxt < n
        nxt, frontier = nxt[inside], frontier[inside]
        frontier = nxt[run[nxt] == run[frontier]]
        trig[frontier] = True
    return trig


def _draw_bad_pixels(
    shape: tuple[int, int], dead_fraction: float, hot_fraction: float, rng: np.random.Generator
) -> tuple[np.ndarray, np.ndarray]:
    n = int(shape[0]) * int(shape[1])
    n_dead = int(round(dead_fraction * n))
    n_hot = min(int(round(hot_fraction * n)), n - n_dead)
    perm = rng.permutation(n)
    dead = np.zeros(n, bool)
    hot = np.zeros(n, bool)
    dead[perm[:n_dead]] = True
    hot[perm[n_dead : n_dead + n_hot]] = True
    return dead.reshape(shape), hot.reshape(shape)


# -------------------------------------------------------------------------- ideal detector
class IdealDetector(_Detector):
    """Perfect photon counter: each wavelength counts in the band containing it, QE = 1.

    No dead time, no dark counts, no energy scatter; a wavelength outside every band is counted
    out of band. Poisson noise only if ``photon_noise``.
    """

    def __init__(self, bands: Sequence[Any], wavelengths: np.ndarray, shape: tuple[int, int], *,
                 photon_noise: bool = True) -> None:
        super().__init__(bands, wavelengths, shape)
        self.photon_noise = bool(photon_noise)
        self.qe = np.ones(self.n_wavelength)
        inside = (self.wavelengths[None, :] >= self.band_start[:, None]) & (
            self.wavelengths[None, :] < self.band_end[:, None]
        )
        self.response_matrix = inside.astype(float)  # (n_band, n_wavelength)
        self.out_of_band_probability = 1.0 - self.response_matrix.sum(0)
        self.beammap = BeamMap.regular(self.shape)

    @classmethod
    def from_config(cls, cfg: Any, bands: Sequence[Any], wavelengths: np.ndarray,
                    shape: tuple[int, int], rng: np.random.Generator) -> "IdealDetector":
        """Build from a DetectorConfig (only ``photon_noise`` applies)."""
        return cls(bands, wavelengths, shape, photon_noise=cfg.photon_noise)

    def expected_frame(self, intensity: np.ndarray, rates: np.ndarray, exposure: float, *,
                       out_of_band: bool = False) -> np.ndarray:
        """Mean counts ``exposure * M @ (intensity * rates)``, shape (n_band, ny, nx)."""
        phi = self._photon_rates(intensity, rates, exposure)
        mean = self.response_matrix @ phi * exposure
        if out_of_band:
            mean = np.vstack([mean, (self.out_of_band_probability @ phi * exposure)[None]])
        return mean.reshape((-1,) + self.shape)

    def frame(self, intensity: np.ndarray, rates: np.ndarray, exposure: float,
              rng: np.random.Generator, *, out_of_band: bool = False) -> np.ndarray:
        """Poisson counts (or the mean when ``photon_noise`` is False), shape (n_band, ny, nx)."""
        mean = self.expected_frame(intensity, rates, exposure, out_of_band=out_of_band)
        return rng.poisson(mean) if self.photon_noise else mean

    def events(self, intensity: np.ndarray, rates: np.ndarray, exposure: float,
               rng: np.random.Generator, t0: float = 0.0) -> PhotonList:
        """Poisson arrivals with their exact wavelengths, sorted by pixel then time."""
        phi = self._photon_rates(intensity, rates, exposure)
        src, pix, t = self._poisson_events(phi, exposure, rng)
        order = np.lexsort((t, pix))
        src, pix, t = src[order], pix[order], t[order]
        time_us, unix_start = self._time_us(t, t0, exposure)
        return PhotonList(
            self.beammap.pixel_resid[pix], time_us, self.wavelengths[src] * 1e9,
            np.ones(t.size, np.float32), self.beammap, unix_start, exposure,
        )

    def header(self) -> dict[str, Any]:
        head = super().header()
        # no energy scatter: the pipeline's nominal MEC bin width (PIPELINE_HEADER_DEFAULTS)
        head.update({"dead_time": 0.0, "energy_resolution": 0.1, "polypwfs_detector": "ideal"})
        return head


def build_detector(
    cfg: Any, bands: Sequence[Any], wavelengths: np.ndarray, shape: tuple[int, int], rng: np.random.Generator
) -> MKIDArray | IdealDetector:
    """The detector a DetectorConfig asks for (``kind = "ideal"`` or ``"mkid"``)."""
    if cfg.kind == "mkid":
        return MKIDArray.from_config(cfg, bands, wavelengths, shape, rng)
    if cfg.kind == "ideal":
        return IdealDetector.from_config(cfg, bands, wavelengths, shape, rng)
    raise ValueError(f"detector.kind: unknown kind {cfg.kind!r} (allowed: ideal, mkid)")
