"""Optical-gain look-up table: g(r0, band, mode) from the convolutional model and a fitting-error PSF.

Step 1 of the paper's tracking method (Magniez et al., Sec. "On-sky optical gain tracking"): the
optical gains of every controlled KL mode at the representative wavelength of every colour band,
for a grid of Fried parameters, computed with the convolutional model of the pyramid
(:mod:`polypwfs.optical_gain.convolutional`; Chambouleyron et al. 2020) and "a reconstructed PSF
taking into account the fitting error of the system"; and the ratios
``Theta(r0, lambda, i) = g(r0, lambda, i) / g(r0, lambda_0, i)`` to the reference band lambda0,
the longest wavelength (paper Eq. for Theta_og). :mod:`polypwfs.optical_gain.tracking` fits the
measured ratios to these.

Fitting error of the system. The loop controls ``dm.n_modes`` KL modes, ordered by turbulent
variance and so filling a disc of spatial frequencies: ``n = (pi^2 / 4) (f_c D)^2`` independent
modes of a pupil of diameter D below ``|f| = f_c``. The residual is von Karman outside that disc,
i.e. a circular correction band of equivalent pitch ``pi D / (4 sqrt(n))`` (0.351 m for the
paper's 500 modes on 10 m, against the 0.2 m DM pitch), unless the disc exceeds the DM's square
band ``|f_x|, |f_y| < 1 / (2 d)``, which then applies (``correction="modes"``, the default).
``correction="dm"`` uses the DM's square band whatever the number of controlled modes.

Table. :func:`build_lut` returns an :class:`xarray.Dataset` with dims ``(r0, band, mode)``:
coordinates ``r0`` [m, at 500 nm], ``band`` (names), ``wavelength`` (band) [m], ``mode``,
``radial_order`` (mode, paper Eq. radial_order), ``spatial_frequency`` (mode) [cycles/pupil];
variables ``optical_gain`` and ``ratio``; attributes with the configuration hash, the cache key
and the model settings. :func:`load_or_build_lut` keeps tables in a cache folder (NetCDF, written
atomically) keyed by everything they depend on: the telescope, pyramid and DM sections of the
configuration, the outer scale, the r0 grid and the model settings; not r0 itself (the table
spans it), nor the rest of the atmosphere (profile, winds), the source, the detector or the loop.
:func:`lut_to_fits` exports the tables as FITS.

Band edges. :func:`band_edge_rms` computes the paper's table "rms error in optical gain
estimation when measured at the minimum or maximum wavelength of each colour band": the rms over
modes of ``g(band centre) - g(band edge)``.
"""

from __future__ import annotations

import hashlib
import json
import time
import warnings
from pathlib import Path
from typing import Callable, Iterable, Literal, Sequence

import numpy as np
import xarray as xr

from ..config import SystemConfig
from ..io import atomic_path, save_dataset
from ..optics.dm import DeformableMirror
from ..optics.modes import ModalBasis, kl_basis
from ..optics.pupil import pupil_from_config
from ..spectral.bands import get_band, resolve_bands
from ..wfs.pyramid import Pyramid
from ..wfs.sensor import default_wavelengths_per_band
from .convolutional import ConvolutionalPyramid, Cutoff, FittingErrorPSF, GainFunctionals

__all__ = [
    "MODEL_VERSION",
    "Correction",
    "correction_band",
    "sensor_reference_wavelength",
    "lut_key",
    "FittingErrorGains",
    "build_lut",
    "load_lut",
    "load_or_build_lut",
    "lut_to_fits",
    "band_edge_rms",
    "PSFGains",
]

MODEL_VERSION = "2"
"""Version of the model behind the tables; part of the cache key (bump it when the physics changes)."""

Correction = Literal["modes", "dm"]
R0Grid = Sequence[float] | np.ndarray
"""A grid of Fried parameters [m, at 500 nm], shape (n_r0,): a sequence or an array."""
Progress = Callable[[str, int, int], None]


# --------------------------------------------------------------------------- configuration
def correction_band(config: SystemConfig, correction: Correction = "modes") -> tuple[float, Cutoff]:
    """Correction band of the fitting-error PSF: equivalent pitch [m] and shape (module docstring).

    Parameters
    ----------
    config : SystemConfig
    correction : {"modes", "dm"}
        ``"modes"``: the disc holding the ``dm.n_modes`` controlled modes, or the DM's square band
        if the disc exceeds it; ``"dm"``: the DM's square band.

    Returns
    -------
    pitch : float
        The band edge is at ``1 / (2 pitch)`` [m].
    cutoff : {"circular", "square"}
    """
    if correction not in ("modes", "dm"):
        raise ValueError(f"correction: must be 'modes' or 'dm', got {correction!r}")
    diameter = config.telescope.diameter
    dm_pitch = diameter / (config.dm.n_actuators - 1)
    if correction == "dm":
        return dm_pitch, "square"
    disc_pitch = np.pi * diameter / (4.0 * np.sqrt(config.dm.n_modes))
    return (disc_pitch, "circular") if disc_pitch > dm_pitch else (dm_pitch, "square")


def sensor_reference_wavelength(config: SystemConfig) -> float:
    """Wavelength [m] at which ``pyramid.modulation`` is given, as the simulated sensor uses it.

    ``pyramid.modulation_wavelength`` if set, else the shortest wavelength the sensor simulates
    (the first sub-wavelength of the shortest band; its centre with one wavelength per band).
    """
    p = config.pyramid
    if p.modulation_wavelength is not None:
        return float(p.modulation_wavelength)
    first = resolve_bands(p.bands, colour_case=p.colour_case)[0]
    n = default_wavelengths_per_band(first) if p.wavelengths_per_band is None else p.wavelengths_per_band
    return float(first.sample_wavelengths(n)[0][0])


def band_sampling(config: SystemConfig):
    """The sensor's spectral sampling and band averaging of a configuration, as the loop builds them.

    Returns
    -------
    sampling : SpectralSampling
        :func:`~polypwfs.wfs.sensor.spectral_sampling` of the bands (``pyramid.wavelengths_per_band``,
        default 3 wavelengths for merged and wide bands) weighted by the star's spectrum.
    average : ndarray, shape (n_band, n_wavelength)
        :func:`~polypwfs.wfs.sensor.band_average_matrix` with the configured detector's band
        response (ideal: 1 in the band; MKID: QE and energy-resolution leakage) and the star's
        photon rates (the magnitude does not enter).
    """
    from ..spectral.photometry import photon_rate
    from ..wfs.mkid import build_detector
    from ..wfs.sensor import band_average_matrix, spectral_sampling

    p, src = config.pyramid, config.source
    bands = resolve_bands(p.bands, colour_case=p.colour_case)
    sampling = spectral_sampling(bands, p.wavelengths_per_band, src.spectral_type)
    rates = sampling.rates(photon_rate(src.spectral_type, 10.0, src.magnitude_band, bands, collecting_area_m2=1.0, throughput=1.0))
    detector = build_detector(config.detector, bands, sampling.wavelengths, (1, 1), np.random.default_rng(0))
    return sampling, band_average_matrix(detector.response_matrix, rates)


def _settings(config: SystemConfig, correction: Correction) -> dict:
    pitch, cutoff = correction_band(config, correction)
    sampling, average = band_sampling(config)
    return {
        "sampling_wavelengths_m": [float(f"{w:.6g}") for w in sampling.wavelengths],
        "band_average": [float(f"{a:.6g}") for a in average.ravel()],
        "model_version": MODEL_VERSION,
        "correction": correction,
        "correction_pitch_m": float(pitch),
        "cutoff": cutoff,
        "L0_m": float(config.atmosphere.L0),
        "modulation_wavelength_m": sensor_reference_wavelength(config),
    }


def config_key(config: SystemConfig) -> str:
    """Hash of what a table depends on in a configuration: telescope, pyramid, DM and L0.

    ``SystemConfig.hash("telescope", "pyramid", "dm")`` with the outer scale: r0 is left out
    (the table spans it), as are the profile, winds, source, detector, control and run sections.
    """
    base = config.hash("telescope", "pyramid", "dm")
    payload = json.dumps({"sections": base, "L0": float(config.atmosphere.L0)}, sort_keys=True)
    return hashlib.sha1(payload.encode()).hexdigest()[:16]


def lut_key(config: SystemConfig, r0: R0Grid, correction: Correction = "modes") -> str:
    """Cache key of a table: :func:`config_key`, the r0 grid [m] and the model settings."""
    payload = json.dumps(
        {
            "config": config_key(config),
            "r0": [float(f"{r:.9g}") for r in np.asarray(r0, dtype=float)],
            "settings": _settings(config, correction),
        },
        sort_keys=True,
    )
    return hashlib.sha1(payload.encode()).hexdigest()[:16]


def _check_r0(r0: Iterable[float]) -> np.ndarray:
    r = np.atleast_1d(np.asarray(list(r0) if not isinstance(r0, np.ndarray) else r0, dtype=float))
    if r.ndim != 1 or r.size == 0:
        raise ValueError("r0: give at least one Fried parameter")
    if not np.all(np.isfinite(r)) or np.any(r <= 0):
        raise ValueError(f"r0: values must be finite and > 0 m (got {r.tolist()})")
    if np.any(np.diff(r) <= 0):
        raise ValueError(f"r0: values must be strictly increasing (got {r.tolist()})")
    return r


# --------------------------------------------------------------------------- the gains
class FittingErrorGains:
    """Convolutional-model optical gains of a configuration's KL modes under its fitting error.

    Holds the pieces that do not depend on r0: the model of the configuration's pyramid at the
    chosen wavelengths, the mode spectra and the fitting-error covariance; :meth:`gains` then
    evaluates any number of r0 values at once.

    Parameters
    ----------
    config : SystemConfig
        Telescope (pupil), pyramid (sampling, modulation angle, field stop), DM (pitch,
        ``n_modes``) and ``atmosphere.L0``.
    wavelengths : array_like, shape (n_wavelength,), optional
        Wavelengths [m], increasing; default the centres of the configuration's bands.
    basis : ModalBasis, optional
        KL basis of the configuration (built with :func:`~polypwfs.optics.modes.kl_basis` if not
        given; it depends on L0 and the DM, not on r0).
    correction : {"modes", "dm"}
        Correction band of the fitting error (:func:`correction_band`).
    """

    def __init__(
        self,
        config: SystemConfig,
        wavelengths: Sequence[float] | np.ndarray | None = None,
        *,
        basis: ModalBasis | None = None,
        correction: Correction = "modes",
    ) -> None:
        tel, pyr_cfg = config.telescope, config.pyramid
        self.config = config
        self.correction = correction
        if wavelengths is None:
            bands = resolve_bands(pyr_cfg.bands, colour_case=pyr_cfg.colour_case)
            wavelengths = [b.centre_m for b in bands]
        self.wavelengths = np.asarray(wavelengths, dtype=float)
        pupil = pupil_from_config(tel)
        if basis is None:
            dm = DeformableMirror.from_config(config.dm, tel, pupil)
            basis = kl_basis(dm, config.atmosphere.r0, config.atmosphere.L0, config.dm.n_modes)
        self.basis = basis
        pyramid = Pyramid(
            pupil,
            self.wavelengths,
            n_pixels=pyr_cfg.n_pixels,
            modulation=pyr_cfg.modulation,
            modulation_wavelength=sensor_reference_wavelength(config),
            modulation_points=pyr_cfg.modulation_points,
            samples_per_pixel=pyr_cfg.samples_per_pixel,
            pupil_separation=pyr_cfg.pupil_separation,
            field_stop=pyr_cfg.field_stop,
            precision="double",
        )
        try:
            self.model = ConvolutionalPyramid(pyramid)
        finally:
            pyramid.close()
        self.maps = basis.maps().astype(float)  # (n_mode, res, res), unit rms
        self.spectra = self.model.mode_spectra(self.maps)
        self.pitch, self.cutoff = correction_band(config, correction)
        self.fitting = FittingErrorPSF(pupil, tel.diameter, self.pitch, config.atmosphere.L0, self.cutoff)

    @property
    def n_modes(self) -> int:
        return self.maps.shape[0]

    def spatial_frequencies(self) -> np.ndarray:
        """Power-weighted mean spatial frequency of each mode [cycles/pupil], shape (n_mode,)."""
        return self.model.mode_frequencies(self.spectra)

    def gains(self, r0: R0Grid | float, *, batch: int = 32) -> np.ndarray:
        """Optical gains for Fried parameters ``r0`` [m, at 500 nm].

        Parameters
        ----------
        r0 : float or array_like, shape (n_r0,)
        batch : int
            r0 values per batch (each batch recomputes the calibration side, so keep it large;
            memory ~ batch x n_wavelength x 4 x n_f^2 x 16 bytes).

        Returns
        -------
        ndarray, shape (n_r0, n_wavelength, n_mode)
        """
        r0 = np.atleast_1d(np.asarray(r0, dtype=float))
        out = np.empty((r0.size, self.wavelengths.size, self.n_modes))
        for start in range(0, r0.size, batch):
            sl = slice(start, start + batch)
            psf = self.fitting.psf(r0[sl, None], self.wavelengths[None, :], **self.model.psf_sampling)
            out[sl] = self.model.optical_gains(psf, self.maps, spectra=self.spectra)
        return out


# --------------------------------------------------------------------------- the table
def build_lut(
    config: SystemConfig,
    r0: R0Grid,
    *,
    basis: ModalBasis | None = None,
    correction: Correction = "modes",
    progress: Progress | None = None,
) -> xr.Dataset:
    """Optical-gain look-up table of a configuration (module docstring).

    Parameters
    ----------
    config : SystemConfig
    r0 : array_like, shape (n_r0,)
        Fried parameters at 500 nm [m], strictly increasing.
    basis : ModalBasis, optional
        The configuration's KL basis, if already built.
    correction : {"modes", "dm"}
        Correction band of the fitting error (:func:`correction_band`).
    progress : callable, optional
        ``progress(stage, done, total)`` after each stage.

    Returns
    -------
    xarray.Dataset
        dims (r0, band, mode): ``optical_gain``, ``ratio`` (to the longest-wavelength band).
    """
    r0 = _check_r0(r0)
    pyr_cfg = config.pyramid
    bands = resolve_bands(pyr_cfg.bands, colour_case=pyr_cfg.colour_case)
    sampling, average = band_sampling(config)
    t0 = time.perf_counter()
    model = FittingErrorGains(config, sampling.wavelengths, basis=basis, correction=correction)
    if progress:
        progress("model", 1, 1)
    # the band's gain: the mean over its detected photons of the gains at its wavelengths
    g = np.einsum("bw,rwm->rbm", average, model.gains(r0))  # (n_r0, n_band, n_mode)
    if progress:
        progress("gains", 1, 1)
    ref = len(bands) - 1  # the longest wavelength
    ratio = g / g[:, ref : ref + 1, :]
    settings = _settings(config, correction)
    ds = xr.Dataset(
        {
            "optical_gain": (("r0", "band", "mode"), g, {"long_name": "optical gain", "units": "1"}),
            "ratio": (
                ("r0", "band", "mode"),
                ratio,
                {"long_name": f"optical gain ratio to band {bands[ref].name}", "units": "1"},
            ),
        },
        coords={
            "r0": ("r0", r0, {"units": "m", "long_name": "Fried parameter at 500 nm"}),
            "band": ("band", [b.name for b in bands]),
            "wavelength": ("band", [b.centre_m for b in bands], {"units": "m"}),
            "mode": ("mode", np.arange(model.n_modes)),
            "radial_order": ("mode", np.asarray(model.basis.radial_order, dtype=np.int64)),
            "spatial_frequency": ("mode", model.spatial_frequencies(), {"units": "cycles/pupil"}),
        },
        attrs={
            "title": "polypwfs optical-gain look-up table (convolutional model, fitting-error PSF)",
            "config_name": config.name,
            "config_hash": config_key(config),
            "lut_key": lut_key(config, r0, correction),
            "reference_band": bands[ref].name,
            "signal": "full-frame intensities",
            "build_s": time.perf_counter() - t0,
            **settings,
        },
    )
    return ds


def load_lut(path: str | Path) -> xr.Dataset:
    """Read a table written by :func:`load_or_build_lut` or ``save_dataset`` (into memory)."""
    return xr.load_dataset(path, engine="h5netcdf")


def load_or_build_lut(
    config: SystemConfig,
    r0: R0Grid,
    cache_dir: str | Path,
    *,
    basis: ModalBasis | None = None,
    correction: Correction = "modes",
    progress: Progress | None = None,
) -> xr.Dataset:
    """The table of :func:`build_lut`, from ``cache_dir`` when one with the same key is there.

    The file is ``cache_dir / f"og-lut-{key}.nc"`` with ``key = lut_key(config, r0, correction)``;
    a new table is written atomically (:func:`polypwfs.io.save_dataset`). A cached file whose
    ``lut_key`` attribute does not match (or that cannot be read) is rebuilt, with a warning.
    """
    r0 = _check_r0(r0)
    key = lut_key(config, r0, correction)
    path = Path(cache_dir) / f"og-lut-{key}.nc"
    if path.exists():
        try:
            ds = load_lut(path)
        except (OSError, ValueError) as exc:
            warnings.warn(f"{path}: unreadable OG look-up table in the cache ({exc.__class__.__name__}); rebuilding it", stacklevel=2)
            ds = None
        if ds is not None and ds.attrs.get("lut_key") == key:
            return ds
        if ds is not None:
            warnings.warn(f"{path}: cached OG look-up table has key {ds.attrs.get('lut_key')!r}, expected {key!r}; rebuilding it", stacklevel=2)
    ds = build_lut(config, r0, basis=basis, correction=correction, progress=progress)
    save_dataset(ds, path)
    return ds


def lut_to_fits(ds: xr.Dataset, path: str | Path) -> None:
    """Write a table as FITS, atomically.

    Primary HDU: ``optical_gain`` as a cube (NAXIS1 = mode, NAXIS2 = band, NAXIS3 = r0); image
    HDU ``RATIO`` the same for ``ratio``; table HDUs ``R0`` (``r0_m``) and ``BANDS`` (``name``,
    ``wavelength_m``); header keys ``CFGHASH``, ``LUTKEY``, ``REFBAND``, ``CORRECT``.
    """
    from astropy.io import fits

    g = ds["optical_gain"].transpose("r0", "band", "mode").values.astype(np.float32)
    ratio = ds["ratio"].transpose("r0", "band", "mode").values.astype(np.float32)
    primary = fits.PrimaryHDU(g)
    h = primary.header
    h["BUNIT"] = ("", "optical gain (dimensionless)")
    h["CFGHASH"] = (str(ds.attrs.get("config_hash", "")), "configuration hash")
    h["LUTKEY"] = (str(ds.attrs.get("lut_key", "")), "look-up table cache key")
    h["REFBAND"] = (str(ds.attrs.get("reference_band", "")), "reference band of the ratios")
    h["CORRECT"] = (str(ds.attrs.get("correction", "")), "correction band of the fitting error")
    h["COMMENT"] = "axes: NAXIS1 = mode, NAXIS2 = band, NAXIS3 = r0 (see the R0 and BANDS tables)"
    r0_table = fits.BinTableHDU.from_columns([fits.Column("r0_m", "D", array=ds["r0"].values)], name="R0")
    names = [str(n) for n in ds["band"].values]
    width = max(len(n) for n in names)
    bands = fits.BinTableHDU.from_columns(
        [
            fits.Column("name", f"{width}A", array=np.array(names)),
            fits.Column("wavelength_m", "D", array=ds["wavelength"].values),
        ],
        name="BANDS",
    )
    hdus = fits.HDUList([primary, fits.ImageHDU(ratio, name="RATIO"), r0_table, bands])
    with atomic_path(path) as tmp:
        hdus.writeto(tmp)


# --------------------------------------------------------------------------- band edges
def band_edge_rms(
    config: SystemConfig,
    r0: R0Grid = (0.08, 0.16),
    bands: Sequence[str] = ("Z", "Y", "J", "H"),
    *,
    basis: ModalBasis | None = None,
    correction: Correction = "modes",
) -> xr.DataArray:
    """Rms over modes of ``g(band centre) - g(band edge)``: the paper's band-edge table.

    The gains are computed at the centre and at both edges of each standard band with the
    configuration's sensor (modulation angle fixed by ``pyramid.modulation`` at the sensor's
    reference wavelength) and fitting error.

    Parameters
    ----------
    config : SystemConfig
    r0 : array_like
        Fried parameters at 500 nm [m].
    bands : sequence of str
        Standard band names (:data:`~polypwfs.spectral.bands.STANDARD_BANDS`).
    basis : ModalBasis, optional
    correction : {"modes", "dm"}

    Returns
    -------
    xarray.DataArray, dims (band, r0, edge)
        ``edge`` is ``["min", "max"]``: the band's shortest and longest wavelength.
    """
    r0 = _check_r0(sorted(r0))
    objs = [get_band(b) for b in bands]
    triples = np.array([[b.start_m, b.centre_m, b.end_m] for b in objs])  # (n_band, 3)
    wavelengths = triples.ravel()
    order = np.argsort(wavelengths)
    model = FittingErrorGains(config, wavelengths[order], basis=basis, correction=correction)
    g: np.ndarray = np.empty((r0.size, wavelengths.size, model.n_modes))
    g[:, order] = model.gains(r0)
    g = g.reshape(r0.size, len(objs), 3, model.n_modes)
    centre = g[:, :, 1:2]
    rms = np.sqrt(np.mean((centre - g[:, :, [0, 2]]) ** 2, axis=-1))  # (n_r0, n_band, 2)
    return xr.DataArray(
        np.transpose(rms, (1, 0, 2)),
        dims=("band", "r0", "edge"),
        coords={"band": [b.name for b in objs], "r0": r0, "edge": ["min", "max"]},
        attrs={"long_name": "rms over modes of g(centre) - g(edge)", "correction": correction},
        name="rms_og_error",
    )


# --------------------------------------------------------------------------- closed-loop PSF
PSF_GAINS_CACHE_BYTES = 2 * 1024**3
"""Cap on the calibration side that :class:`PSFGains` keeps between PSFs [bytes]
(``ConvolutionalPyramid.gain_functionals``: 186 MB per simulated wavelength for the 500 modes
and 215-sample focal grid of the paper's system)."""


class PSFGains:
    """Optical gains from the closed-loop long-exposure PSF (the paper's "true" optical gains).

    Paper Sec. 5.6: the optical gains of the single-band sensors are computed "with the
    convolutional model from the PSF averaged over the last 200 frames of the loop". The
    residual OPD of each frame is propagated to the pyramid tip at every *simulated*
    wavelength (:meth:`accumulator`, a :class:`~polypwfs.optics.psf.LongExposurePSF` on the
    convolutional model's focal grid); the gains of every sub-wavelength follow from the model
    (:meth:`~polypwfs.optical_gain.convolutional.ConvolutionalPyramid.optical_gains`), and the
    gain of a colour band is their mean over the band's detected photons (star spectrum x
    detector band response, :func:`~polypwfs.wfs.sensor.band_average_matrix`)::

        g(band, i) = sum_j A[band, j] g(lambda_j, i),   sum_j A[band, j] = 1,

    the same average as the look-up table's (:func:`band_sampling`).

    Parameters
    ----------
    config : SystemConfig
    wavelengths : ndarray, shape (n_wavelength,)
        Simulated wavelengths [m], increasing.
    average : ndarray, shape (n_band, n_wavelength)
        Weight of each wavelength in each band's detected light (rows sum to 1).
    basis : ModalBasis
        The loop's KL basis.
    pupil : ndarray, shape (N, N)
        Pupil transmission of the loop.
    """

    def __init__(self, config: SystemConfig, wavelengths, average, *, basis: ModalBasis, pupil: np.ndarray) -> None:
        self.config = config
        self.pupil = np.asarray(pupil, float)
        self.model = FittingErrorGains(config, np.asarray(wavelengths, float), basis=basis)
        self.band_matrix = np.asarray(average, float)  # (n_band, n_wavelength)
        self._functionals: GainFunctionals | None = None

    @classmethod
    def from_system(cls, system) -> "PSFGains":
        """The model of an :class:`~polypwfs.simulation.loop.AOSystem`: its simulated wavelengths,
        its detector's band response and its star's photon rates."""
        from ..wfs.sensor import band_average_matrix

        sensor = system.sensor
        average = band_average_matrix(sensor.detector.response_matrix, sensor.rates)
        return cls(system.config, sensor.sampling.wavelengths, average, basis=system.basis, pupil=system.pupil)

    def accumulator(self):
        """A new long-exposure PSF accumulator at the simulated wavelengths on the model's grid."""
        from ..optics.psf import LongExposurePSF

        sampling = self.model.model.psf_sampling
        return LongExposurePSF(
            self.pupil, self.model.wavelengths, self.config.telescope.diameter,
            oversampling=sampling["oversampling"], n_lambda_over_d=sampling["n_lambda_over_d"],
        )

    def wavelength_gains(self, psf: np.ndarray) -> np.ndarray:
        """Gains at every simulated wavelength, shape (n_wavelength, n_mode).

        ``psf``: mean PSF of an :meth:`accumulator`, shape (n_wavelength, n_f, n_f).
        """
        m = self.model
        functionals = getattr(self, "_functionals", None)
        if functionals is None:  # the calibration side (ConvolutionalPyramid.gain_functionals)
            functionals = m.model.gain_functionals(m.maps, spectra=m.spectra)
            if m.model.gain_functionals_bytes(m.maps.shape[0]) <= self.cache_limit():
                self._functionals = functionals  # kept for the next PSF
        return m.model.optical_gains(psf, m.maps, functionals=functionals)

    @staticmethod
    def cache_limit() -> float:
        """Largest calibration side kept between calls [bytes]: ``PSF_GAINS_CACHE_BYTES``
        (2 GiB) or a quarter of the memory available now, whichever is smaller. A larger one
        is recomputed for each PSF (the same gains, more time)."""
        from ..memory import available_memory

        return min(PSF_GAINS_CACHE_BYTES, available_memory() / 4)

    def __getstate__(self) -> dict:
        return {**self.__dict__, "_functionals": None}  # recomputed where needed, not shipped

    def gains(self, psf: np.ndarray) -> np.ndarray:
        """Band optical gains, shape (n_band, n_mode) (photon-weighted mean over each band)."""
        return self.band_matrix @ self.wavelength_gains(psf)
