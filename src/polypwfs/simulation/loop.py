"""Closed-loop orchestration: build every component once, then step the loop.

``build(config)`` makes the pupil, DM and KL basis, the atmosphere, the spectral sampling and
photon rates, the polychromatic PWFS (pyramid + detector), the per-band interaction matrices and
reconstructors, and the integrator. ``run(system)`` steps the loop, records telemetry and the
long-exposure metrics. No physics lives here: each step calls the components in the order of
the data flow in ``docs/architecture.md``.
"""

from __future__ import annotations

import time as _time
from dataclasses import dataclass, field
from typing import Callable

import numpy as np
import xarray as xr
from threadpoolctl import threadpool_limits

from ..atmosphere.screens import Atmosphere
from ..config import SystemConfig
from ..control.integrator import ModalIntegrator
from ..optics.adc import AtmosphericDispersion
from ..optics.dm import DeformableMirror
from ..optics.modes import ModalBasis, kl_basis
from ..optics.psf import LongExposurePSF, radial_average, residual_psd_2d
from ..optics.pupil import pupil_from_config
from ..reconstruction.calibration import InteractionMatrix, push_pull, reconstructors
from ..reconstruction.polychromatic import combine, equal_weights
from ..spectral.bands import resolve_bands
from ..wfs.mkid import build_detector
from ..wfs.pyramid import Pyramid, pyramid_optics
from ..wfs.sensor import PolychromaticPWFS, spectral_sampling
from .telemetry import TelemetryRecorder

__all__ = ["AOSystem", "ClosedLoop", "LoopResult", "build", "run", "needs_rebuild", "NOISE_FREE_RATE", "BLAS_THREADS"]

BLAS_THREADS = 1
"""BLAS threads while building and running a loop. The parallel hot path (the pyramid) has its
own thread pool; OpenBLAS threads that spin after each call steal its cores, and on a loaded
machine a multithreaded SVD of the reconstructors was measured 60x slower than a single thread."""

NOISE_FREE_RATE = 1e6
"""Photons/s entering the pyramid used for noise-free runs (sets the scale of the expected
counts only; noise-free signals are flux-normalised)."""


def _source_rates(config: SystemConfig, bands, pupil: np.ndarray) -> np.ndarray:
    """Photons/s entering the pyramid per band (throughput applied, QE not), shape (n_band,).

    Noise-free runs (``source.magnitude = None``) keep the star's colours at a nominal total of
    :data:`NOISE_FREE_RATE`.
    """
    from ..spectral.photometry import photon_rate

    src, tel = config.source, config.telescope
    if src.magnitude is None:
        rel = photon_rate(src.spectral_type, 10.0, src.magnitude_band, bands, collecting_area_m2=1.0, throughput=1.0)
        return NOISE_FREE_RATE * rel / rel.sum()
    area = float(np.sum(pupil)) * tel.pixel_scale**2  # [m^2], the pupil transmission integrated
    return photon_rate(
        src.spectral_type, src.magnitude, src.magnitude_band, bands,
        collecting_area_m2=area, throughput=src.throughput,
    )


_RESETTABLE = ("atmosphere.", "control.gain", "control.optimise_gains", "optical_gain.", "run.", "seed", "source.", "adc.", "name")


def needs_rebuild(key: str, config: SystemConfig) -> bool:
    """Whether changing the dotted config field ``key`` needs :func:`build` again.

    Telescope, pyramid, detector, DM/modes, frame rate, delay and calibration amplitude shape
    the interaction matrices; turbulence, loop gain, optical-gain tracking, run length, seed,
    the ADC (applied after calibration) and the source (photon rates only, see
    :meth:`AOSystem.reset`) do not. The source's spectral
    type does when each band is sampled at several wavelengths weighted by its spectrum.
    """
    if key == "source.spectral_type" and _several_wavelengths_per_band(config):
        return True
    return not key.startswith(_RESETTABLE)


def _several_wavelengths_per_band(config: SystemConfig) -> bool:
    """Whether any band is simulated at more than one wavelength (weighted by the spectrum)."""
    from ..wfs.sensor import wavelengths_per_band

    bands = resolve_bands(config.pyramid.bands, colour_case=config.pyramid.colour_case)
    return max(wavelengths_per_band(bands, config.pyramid.wavelengths_per_band)) > 1


def _draw_seeds(seed: int) -> dict[str, int]:
    """The atmosphere, detector and photon-noise seeds drawn from a config seed."""
    rng = np.random.default_rng(seed)
    return {name: int(rng.integers(2**63)) for name in ("atmosphere", "detector", "noise")}


def _photon_noise(config: SystemConfig) -> bool:
    """Photon noise is on for a finite magnitude with ``detector.photon_noise``."""
    return config.source.magnitude is not None and config.detector.photon_noise


@dataclass
class AOSystem:
    """Every component of one single-conjugate AO loop, built once from a configuration."""

    config: SystemConfig
    pupil: np.ndarray
    dm: DeformableMirror
    basis: ModalBasis
    atmosphere: Atmosphere
    sensor: PolychromaticPWFS
    interaction: InteractionMatrix
    reconstructor: np.ndarray  # (n_band, n_mode, n_signal)
    weights: np.ndarray  # (n_band, n_mode)
    optical_gains: np.ndarray  # (n_band, n_mode) applied as 1/g before combination
    integrator: ModalIntegrator
    rng: np.random.Generator
    seeds: dict = field(default_factory=dict)
    timings: dict = field(default_factory=dict)
    dispersion: AtmosphericDispersion | None = None  # residual dispersion on the sensing path (config.adc)
    lut: xr.Dataset | None = None  # OG look-up table, built on first use (optical_gain_lut)
    psf_gains: object | None = None  # PSFGains on the sensing wavelengths, built on first use
    # the atmosphere as drawn by the last reset, before any frame: (what it was drawn from, a copy)
    _fresh_atmosphere: tuple | None = field(default=None, repr=False, compare=False)

    def reset(self, **changes) -> None:
        """Restart the loop from the same turbulence and noise: a fresh atmosphere from the
        recorded seed, zero DM, unit optical gains, equal weights, configured loop gains.

        ``changes`` are dotted config updates that need no rebuild (see :func:`needs_rebuild`):
        ``atmosphere.*``, ``control.gain``, ``control.optimise_gains``, ``optical_gain.*``, ``run.*``, ``seed``,
        ``source.*`` and ``adc.*``, e.g. to sweep r0, the guide-star magnitude or the zenith
        angle on one calibrated system. The ADC is reset to its configured rotation.

        * ``seed`` draws the turbulence and photon-noise seeds exactly as :func:`build` draws
          them from ``config.seed`` (the detector's bad-pixel draw, hardware, is kept), so
          ``reset(seed=s)`` then ``run`` equals ``build(config with seed s)`` then ``run``.
        * ``source.*`` (magnitude, spectral type, magnitude band, throughput) recomputes the
          photon rates per band, the reference frames and the photon-noise switch
          (``magnitude: null`` is noise-free; a number with ``detector.photon_noise`` is
          noisy) and keeps the interaction matrices. The full-frame and slope signals are
          flux-normalised per band, so with one wavelength per band and a linear detector the
          matrices do not depend on the source; with an MKID (dead time, dark counts, band
          leakage weighted by the spectrum) they stay those calibrated at build time, as on an
          instrument whose interaction matrix is measured once. ``source.spectral_type`` when a
          band is simulated at several wavelengths (weighted by the spectrum) moves them and is
          refused.
        """
        for key in changes:
            if needs_rebuild(key, self.config):
                raise ValueError(f"{key}: changing it needs a rebuild (use build(config))")
        if changes:
            self.config = self.config.updated(**changes)
        cfg = self.config
        if "seed" in changes:
            drawn = _draw_seeds(cfg.seed)
            self.seeds.update(atmosphere=drawn["atmosphere"], noise=drawn["noise"])
        if any(key.startswith("source.") for key in changes):
            old = self.sensor
            self.sensor = PolychromaticPWFS(
                old.pyramid, old.detector, old.sampling,
                _source_rates(cfg, old.sampling.bands, self.pupil), old.exposure,
                signal=cfg.pyramid.signal, photon_noise=_photon_noise(cfg),
            )
        self.atmosphere = self._initial_atmosphere()
        self.rng = np.random.default_rng(self.seeds["noise"])
        self.integrator = ModalIntegrator(self.n_modes, cfg.control.gain, cfg.control.delay)
        self.optical_gains[...] = 1.0
        self.weights[...] = equal_weights(*self.weights.shape)
        self.dispersion = AtmosphericDispersion.from_config(cfg.adc) if cfg.adc.enabled else None
        if self.dispersion is not None:
            self.dispersion.apply(self.sensor.pyramid, cfg.telescope.diameter)
        else:
            self.sensor.pyramid.set_psf_offsets(np.zeros((self.sensor.pyramid.n_wavelengths, 2)))

    def _initial_atmosphere(self) -> Atmosphere:
        """The atmosphere at t = 0 for the current configuration and turbulence seed.

        Drawing it (an FFT screen and a burn-in of ``8 m`` extruded columns per layer) is the
        costliest part of a reset. The screens are drawn for r0 = 1 m and scaled by r0 on output,
        so a reset that changes r0 (or anything but the seed, the layers, L0 and the grid) starts
        from a copy of the previous draw: bit for bit the turbulence a fresh draw gives, as in
        every sweep whose cases share their seed (``same_turbulence``).
        """
        from ..atmosphere.profiles import layers_from_config

        cfg = self.config
        key = (self.seeds["atmosphere"], layers_from_config(cfg.atmosphere), cfg.atmosphere.L0,
               cfg.telescope.resolution, cfg.telescope.pixel_scale)
        if self._fresh_atmosphere is None or self._fresh_atmosphere[0] != key:
            with threadpool_limits(limits=BLAS_THREADS, user_api="blas"):
                fresh = Atmosphere.from_config(cfg.atmosphere, cfg.telescope, np.random.default_rng(self.seeds["atmosphere"]))
            self._fresh_atmosphere = (key, fresh)
        atmosphere = self._fresh_atmosphere[1].copy()
        atmosphere.r0 = cfg.atmosphere.r0
        return atmosphere

    @property
    def band_names(self) -> tuple[str, ...]:
        return self.sensor.sampling.band_names

    def optical_gain_lut(self, cache_dir=None) -> xr.Dataset:
        """The OG look-up table of the configuration on its ``optical_gain`` r0 grid (kept).

        Built once (in ``cache_dir`` if given, see :func:`~polypwfs.optical_gain.lut.load_or_build_lut`).
        """
        from ..optical_gain.lut import build_lut, load_or_build_lut, lut_key

        og = self.config.optical_gain
        grid = np.geomspace(og.r0_min, og.r0_max, og.r0_points)
        # a reset may change the r0 grid or L0: the key says whether the kept table still applies
        if self.lut is None or self.lut.attrs.get("lut_key") != lut_key(self.config, grid):
            if cache_dir is not None:
                self.lut = load_or_build_lut(self.config, grid, cache_dir, basis=self.basis)
            else:
                self.lut = build_lut(self.config, grid, basis=self.basis)
        return self.lut

    def optical_gain_model(self):
        """:class:`~polypwfs.optical_gain.lut.PSFGains` on the sensing wavelengths (kept)."""
        from ..optical_gain.lut import PSFGains

        if self.psf_gains is None:
            self.psf_gains = PSFGains.from_system(self)
        else:  # the band weights follow the star's colour, which a reset (source.*) may change
            from ..wfs.sensor import band_average_matrix

            self.psf_gains.band_matrix = band_average_matrix(self.sensor.detector.response_matrix, self.sensor.rates)
        return self.psf_gains

    @property
    def n_modes(self) -> int:
        return self.basis.n_modes


def build(
    config: SystemConfig,
    *,
    progress: Callable[[str, int, int], None] | None = None,
    n_threads: int | None = None,
    fft_backend: str | None = None,
    kernel: str | None = None,
) -> AOSystem:
    """Build an :class:`AOSystem` from a validated configuration.

    ``progress(stage, done, total)`` is called during the slow steps (KL basis, calibration).
    ``n_threads`` sizes the pyramid's thread pool (default: the cores, at most 8); the
    pyramid's partial sums are added per thread, so results are bit-identical only between
    runs with the same ``n_threads``; likewise ``fft_backend`` (default: the first installed, see
    :func:`polypwfs.optics.fourier.resolve_fft_backend`) and the pyramid's elementwise ``kernel``
    (default: Numba when installed, :func:`polypwfs.wfs.kernels.resolve_kernel`); they agree to
    round-off. BLAS runs single-threaded throughout (see :data:`BLAS_THREADS`).
    """
    with threadpool_limits(limits=BLAS_THREADS, user_api="blas"):
        return _build(config, progress, n_threads, fft_backend, kernel)


def _build(
    config: SystemConfig,
    progress: Callable[[str, int, int], None] | None,
    n_threads: int | None = None,
    fft_backend: str | None = None,
    kernel: str | None = None,
) -> AOSystem:
    t_start = _time.perf_counter()
    timings: dict[str, float] = {}
    tel, pyr_cfg = config.telescope, config.pyramid
    real = np.float32 if pyr_cfg.precision == "single" else np.float64

    pupil = pupil_from_config(tel)
    dm = DeformableMirror.from_config(config.dm, tel, pupil)
    t0 = _time.perf_counter()
    if progress:
        progress("KL basis", 0, 1)
    basis = kl_basis(dm, config.atmosphere.r0, config.atmosphere.L0, config.dm.n_modes)
    timings["kl_basis_s"] = _time.perf_counter() - t0
    if progress:
        progress("KL basis", 1, 1)

    seeds = _draw_seeds(config.seed)
    atmosphere = Atmosphere.from_config(config.atmosphere, tel, np.random.default_rng(seeds["atmosphere"]))

    bands = resolve_bands(pyr_cfg.bands, colour_case=pyr_cfg.colour_case)
    sampling = spectral_sampling(bands, pyr_cfg.wavelengths_per_band, config.source.spectral_type)
    pyramid = Pyramid(
        pupil,
        sampling.wavelengths,
        n_pixels=pyr_cfg.n_pixels,
        modulation=pyr_cfg.modulation,
        modulation_wavelength=pyr_cfg.modulation_wavelength,
        modulation_points=pyr_cfg.modulation_points,
        samples_per_pixel=pyr_cfg.samples_per_pixel,
        pupil_separation=pyr_cfg.pupil_separation,
        field_stop=pyr_cfg.field_stop,
        precision=pyr_cfg.precision,
        n_threads=n_threads,
        fft_backend=fft_backend,
        kernel=kernel,
        **pyramid_optics(pyr_cfg),
    )
    detector = build_detector(
        config.detector, bands, sampling.wavelengths, pyramid.detector_shape,
        np.random.default_rng(seeds["detector"]),
    )
    exposure = 1.0 / config.control.frame_rate
    sensor = PolychromaticPWFS(
        pyramid, detector, sampling, _source_rates(config, bands, pupil), exposure,
        signal=pyr_cfg.signal, photon_noise=_photon_noise(config),
    )

    # --- calibration: diffraction-limited push-pull through the same detector, all bands at once
    t0 = _time.perf_counter()
    maps = basis.maps().astype(real)  # (n_mode, res, res)
    done = progress and (lambda n: progress("calibration", n, basis.n_modes))
    matrix = push_pull(sensor.expected_signals, maps, config.control.calibration_amplitude, progress=done or None)
    del maps
    interaction = InteractionMatrix(matrix, sampling.band_names, sampling.band_wavelengths, config.control.calibration_amplitude)
    recon = reconstructors(matrix).astype(real)
    timings["calibration_s"] = _time.perf_counter() - t0
    # on sky: each sensing wavelength's PSF moves by the ADC's residual dispersion (calibrated without)
    dispersion = AtmosphericDispersion.from_config(config.adc) if config.adc.enabled else None
    if dispersion is not None:
        dispersion.apply(pyramid, tel.diameter)

    n_band, n_mode = len(bands), basis.n_modes
    integrator = ModalIntegrator(n_mode, config.control.gain, config.control.delay)
    timings["build_s"] = _time.perf_counter() - t_start
    return AOSystem(
        config=config,
        pupil=pupil,
        dm=dm,
        basis=basis,
        atmosphere=atmosphere,
        sensor=sensor,
        interaction=interaction,
        reconstructor=recon,
        weights=equal_weights(n_band, n_mode),
        optical_gains=np.ones((n_band, n_mode)),
        integrator=integrator,
        rng=np.random.default_rng(seeds["noise"]),
        seeds=seeds,
        timings=timings,
        dispersion=dispersion,
    )


@dataclass
class LoopResult:
    """What a run produces."""

    telemetry: xr.Dataset
    summary: dict
    psf: np.ndarray  # long-exposure PSF at the metric wavelength (Strehl units)
    psf_sampling: float  # [lambda/D per pixel]
    psd_frequency: np.ndarray  # [cycles/m]
    psd: np.ndarray  # residual OPD PSD [m^2 m^2], radially averaged
    frames: np.ndarray  # last detector frame per band (n_band, ny, nx)
    optical_gain: object | None = None  # the run's OpticalGainCompensator (its record), if any


class ClosedLoop:
    """One run of the loop, stepped frame by frame (``run`` drives it; so can a streaming user).

    Parameters
    ----------
    system : AOSystem
    n_frames : int
        Frames to record (telemetry is preallocated for them).
    step_hook : callable, optional
        ``step_hook(t, system, c_band, c_poly, photons, command)`` after each frame's
        reconstruction (``photons`` is None in noise-free runs).
    optical_gain : OpticalGainCompensator, optional
        OG tracking/compensation (:func:`run` attaches one when the configuration asks for it):
        called like ``step_hook`` with the frame's residual OPD, it updates the optical gains,
        weights and loop gains between frames; its updates go into the telemetry.
    """

    def __init__(
        self, system: AOSystem, n_frames: int, step_hook: Callable[..., None] | None = None, optical_gain=None
    ) -> None:
        cfg = system.config
        self.system = system
        self.n_frames = int(n_frames)
        self.step_hook = step_hook
        self.optical_gain = optical_gain
        self.t = 0
        self.dt = 1.0 / cfg.control.frame_rate
        self.settle = min(int(round(cfg.run.settle_time * cfg.control.frame_rate)), self.n_frames - 1)
        basis = system.basis
        self._real = system.reconstructor.dtype
        # the modes are DM shapes, modes = F @ to_commands with F the sparse influence matrix:
        # the DM OPD as two small products moves 15x fewer bytes than the dense (n_pupil_px,
        # n_mode) one (0.6 ms instead of 9 ms per frame at the paper configuration)
        self._to_commands = basis.to_commands.astype(self._real)  # (n_act, n_mode)
        self._influence = system.dm.influence.astype(self._real)  # (n_pupil_px, n_act), sparse
        self._idx = basis.pupil_indices
        self._w_pupil = basis.weights / basis.weights.sum()
        self._lam_k = cfg.run.metric_wavelength
        self.recorder = TelemetryRecorder(
            self.n_frames, system.band_names, system.sensor.sampling.band_wavelengths, basis.radial_order, cfg.control.frame_rate
        )
        self.psf = LongExposurePSF(system.pupil, self._lam_k, cfg.telescope.diameter, oversampling=cfg.run.psf_oversampling)
        self._psd_sum: np.ndarray | None = None
        self._psd_freq: np.ndarray | None = None
        self._psd_count = 0
        self.residual = np.empty(system.pupil.shape)  # (N, N) [m]
        self.command = np.zeros(basis.n_modes)
        self.wall_s = 0.0
        self.cpu_s = 0.0  # process CPU time of the frames (all threads)

    def step(self) -> None:
        """Simulate one frame (see the module docstring for the order of operations)."""
        system, cfg, t = self.system, self.system.config, self.t
        t0, c0 = _time.perf_counter(), _time.process_time()
        if t:
            system.atmosphere.advance(self.dt)
        system.atmosphere.opd(out=self.residual)
        flat = self.residual.reshape(-1)
        flat[self._idx] -= self._influence @ (self._to_commands @ self.command.astype(self._real))
        r = flat[self._idx]
        mean = float(self._w_pupil @ r)
        rms = float(np.sqrt(max(self._w_pupil @ (r * r) - mean * mean, 0.0)))
        signals = system.sensor.measure(self.residual, system.rng)  # (n_band, n_signal)
        c_band = np.matmul(system.reconstructor, signals.astype(self._real)[:, :, None])[:, :, 0]
        c_poly = combine(c_band, system.weights, system.optical_gains)
        # detected counts only exist with photon noise: noise-free frames are expected counts at a
        # nominal rate, which the telemetry must not present as detections
        photons = system.sensor.last_frames.sum(axis=(-2, -1)) if system.sensor.photon_noise else None
        if self.optical_gain is not None:
            self.optical_gain(t, system, c_band, c_poly, photons, self.command, residual=self.residual)
        if self.step_hook is not None:
            self.step_hook(t, system, c_band, c_poly, photons, self.command)
        strehl = float(np.exp(-((2 * np.pi * rms / self._lam_k) ** 2)))
        self.recorder.record(c_band, c_poly, self.command, rms, strehl, photons)
        if t >= self.settle and (t - self.settle) % cfg.run.psf_every == 0:
            self.psf.add(self.residual)
            # 2-D periodograms summed, radially averaged once in result() (the average is linear)
            self._psd_freq, p = residual_psd_2d(self.residual, system.pupil, cfg.telescope.pixel_scale)
            self._psd_sum = p if self._psd_sum is None else np.add(self._psd_sum, p, out=self._psd_sum)
            self._psd_count += 1
        self.command = system.integrator.step(c_poly).copy()
        self.t += 1
        self.wall_s += _time.perf_counter() - t0
        self.cpu_s += _time.process_time() - c0

    def _noise_variance(self) -> xr.DataArray:
        """Propagated photon-noise variance of the raw ``c_band`` [m^2], (band, mode).

        ``[R C_n R^T]_ii`` with ``C_n = diag(I0) / N`` at the mean detected counts of the run
        (:func:`~polypwfs.reconstruction.noise.propagated_noise_variance`); zero in noise-free
        runs. The TLS delta of ``polypwfs track`` reads it.
        """
        from ..reconstruction.noise import propagated_noise_variance

        system, rec = self.system, self.recorder
        sensor = system.sensor
        shape = (len(system.band_names), system.n_modes)
        if sensor.photon_noise and rec.n:
            photons = np.nanmean(rec.photons[: rec.n], axis=0)
            i0 = sensor.reference_frames[:, sensor.signal.valid]
            var = propagated_noise_variance(system.reconstructor, i0, photons)
            model = "photon noise propagated through the reconstructors at the mean detected counts"
        else:
            var, model = np.zeros(shape), "noise-free run"
        return xr.DataArray(var, dims=("band", "mode"), attrs={
            "units": "m2", "long_name": "noise variance of the per-band modal coefficients c_band", "noise_model": model})

    def result(self) -> LoopResult:
        """Telemetry and long-exposure metrics of the frames run so far."""
        system, cfg, rec = self.system, self.system.config, self.recorder
        settle = min(self.settle, max(rec.n - 1, 0))
        summary = {
            "name": cfg.name,
            "strehl_k": float(self.psf.strehl()) if self.psf.n_frames else float("nan"),
            "strehl_k_marechal": float(np.nanmean(rec.strehl_k[settle:rec.n])),
            "residual_rms_nm": float(np.sqrt(np.nanmean(rec.residual_rms_nm[settle:rec.n] ** 2))),
            "frames": int(rec.n),
            "settle_frames": int(settle),
            "seed": int(cfg.seed),
            "wall_s": float(self.wall_s),
            "frames_cpu_s": float(self.cpu_s),
            "frames_per_s": float(rec.n / self.wall_s) if self.wall_s > 0 else float("nan"),
            "bands": list(system.band_names),
            "r0_m": float(cfg.atmosphere.r0),
            "frame_rate_hz": float(cfg.control.frame_rate),
            **{k: float(v) for k, v in system.timings.items()},
        }
        extra = {"noise_variance": self._noise_variance()}
        og = self.optical_gain
        if og is not None:
            extra.update(og.telemetry_variables())
            r0 = np.asarray(og.record.r0, float)
            late = r0[len(r0) // 2 :]
            summary["r0_tracked_m"] = float(np.nanmean(late)) if np.isfinite(late).any() else float("nan")
            summary["og_status"] = {k: og.record.status.count(k) for k in set(og.record.status)}
            if "og_true" in extra:
                for name in ("og_true", "ratio_true"):
                    summary[f"{name}_mean"] = dict(zip(system.band_names, map(float, np.nanmean(extra[name].values, axis=1))))
        telemetry = rec.to_dataset(
            attrs={"config": cfg.to_yaml(), "seed": int(cfg.seed), "name": cfg.name, "photon_noise": int(system.sensor.photon_noise)},
            extra=extra,
        )
        psd_frequency = psd = None
        if self._psd_sum is not None:
            psd_frequency, psd = radial_average(self._psd_freq, self._psd_sum / self._psd_count)
        return LoopResult(
            telemetry=telemetry,
            summary=summary,
            psf=self.psf.mean(),
            psf_sampling=1.0 / cfg.run.psf_oversampling,
            psd_frequency=psd_frequency,
            psd=psd,
            frames=np.array(system.sensor.last_frames),
            optical_gain=self.optical_gain,
        )


def run(
    system: AOSystem,
    *,
    n_frames: int | None = None,
    progress: Callable[[int, int], None] | None = None,
    step_hook: Callable[..., None] | None = None,
    lut: xr.Dataset | None = None,
    lut_cache=None,
) -> LoopResult:
    """Run the closed loop and return telemetry and long-exposure metrics.

    Parameters
    ----------
    system : AOSystem
    n_frames : int, optional
        Default: ``config.run.duration * config.control.frame_rate``.
    progress : callable, optional
        ``progress(done, total)`` after each frame.
    step_hook : callable, optional
        See :class:`ClosedLoop`. An :class:`~polypwfs.optical_gain.compensation.OpticalGainCompensator`
        passed here is used as the run's OG compensator.
    lut : xarray.Dataset, optional
        OG look-up table for tracking (default: :meth:`AOSystem.optical_gain_lut`).
    lut_cache : path, optional
        Cache folder of the look-up table when it has to be built.

    Notes
    -----
    With ``optical_gain.tracking`` or ``optical_gain.compensation`` in the configuration, an
    OG compensator is attached (source ``optical_gain.source``) and its updates, ``og_true``
    and ``ratio_true`` are written to the telemetry.
    """
    from ..optical_gain.compensation import OpticalGainCompensator

    n_frames = system.config.n_frames if n_frames is None else int(n_frames)
    og_cfg = system.config.optical_gain
    og = None
    if isinstance(step_hook, OpticalGainCompensator):
        og, step_hook = step_hook, None
        og.n_frames = og.n_frames or n_frames
    elif og_cfg.tracking or og_cfg.compensation:
        needs_lut = og_cfg.tracking or og_cfg.source in ("tracker", "lut")
        table = (lut if lut is not None else system.optical_gain_lut(lut_cache)) if needs_lut else None
        truth = system.optical_gain_model() if og_cfg.truth_frames > 0 or og_cfg.source == "psf" else None
        og = OpticalGainCompensator(system, table, truth, n_frames=n_frames)
    loop = ClosedLoop(system, n_frames, step_hook, optical_gain=og)
    with threadpool_limits(limits=BLAS_THREADS, user_api="blas"):
        for t in range(n_frames):
            loop.step()
            if progress is not None:
                progress(t + 1, n_frames)
    return loop.result()
