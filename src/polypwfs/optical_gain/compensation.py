"""Closed-loop optical-gain tracking and compensation (paper Secs. 4.2 and 5.6, steps i-iv).

Every frame the per-band modal reconstructions feed an :class:`OpticalGainTracker`, and the
residual OPD feeds the long-exposure PSF at every sensing wavelength (:class:`~.lut.PSFGains`).
Every ``update_period`` the compensator takes an estimate of the optical gains g(band, mode)
from the configured source (``optical_gain.source``):

- ``tracker``: the polychromatic method, the tracker's ratios fitted to the OG look-up table
  (r0 and the gains);
- ``psf``: the convolutional model applied to the closed-loop PSF of the last
  ``optical_gain.truth_frames`` frames before the update (the paper's OG compensation of its
  single-band sensors);
- ``lut``: the look-up table at the configured ``atmosphere.r0`` (a fixed, open-loop guess);

makes it safe (below) and then, if compensation is on:

i.   the bands are compensated by 1/g before the polychromatic combination;
ii.  the photon-noise variance of every band is recomputed with the new gains,
     sigma^2 = [R C_n R^T] / g^2 (exact propagation through the reconstructors);
iii. the band weights become w = sigma^-2 / sum sigma^-2 (noise-optimal; photon-noise runs only,
     ``optical_gain.optimise_weights``);
iv.  the modal loop gains are re-optimised (Gendron & Lena 1994) from the pseudo-open-loop
     temporal PSD (Welch, segments of ``min(256, N/2)`` frames of the N-frame buffer),
     one gain per radial order (``control.optimise_gains``). The measured pseudo-open-loop
     PSD already holds the measurement noise, so the noise is counted through it once and not
     added again (:func:`~polypwfs.control.gains.optimise_gains_per_radial_order` with no
     noise term; derivation and measurements in ``docs/modal-gains.md``).

A compensator that cannot run away. Each update has a status (recorded as ``og_status``):

- ``ok``: the estimate is used as it is;
- ``clamped``: some gains fell outside ``[optical_gain.gain_min, gain_max]`` and were clipped;
- ``held``: the r0 fit reached the edge of the LUT's r0 range, its rms ratio residual exceeded
  ``optical_gain.max_fit_residual``, or the estimate was not finite: the last good gains stay;
- ``no-data``: a band received no photons in the update period, or there are not enough frames
  (tracker) or PSF frames (psf) yet: the last good gains stay.

Loss of lock (source ``psf``). The PSF-derived gains fall as the residual grows, and their 1/g
boost multiplies the noise the loop integrates: at faint magnitudes this feeds back (more
boost, more residual, lower gains) until the sensor saturates and the integrator random-walks
on noise. The tracker's gains cannot do this (they are the LUT's, bounded by its r0 range), the
LUT's are fixed. When a band's mean PSF-derived gain falls by more than
``optical_gain.max_gain_drop`` (relative) from one update to the next -- the seeing does not
change that fast; the loop is losing lock -- the compensator returns to the calibration state
(gains 1, modal gains ``control.gain``: the uncompensated loop) and stays there for the rest
of the run (status ``held``; the time is recorded as ``lost_lock_time`` on ``og_status``).

The initial "last good" gains are 1 (the calibration state). The compensator only holds state
and calls the pure functions of :mod:`.tracking`, :mod:`..reconstruction.noise` and
:mod:`..control.gains`; it works the same on real telemetry.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import xarray as xr
from scipy.interpolate import PchipInterpolator

from ..control.gains import optimise_gains_per_radial_order, temporal_psd
from ..optics.modes import radial_order_of_mode
from ..reconstruction.noise import optimal_weights, propagated_noise_variance
from .tracking import OpticalGainTracker

__all__ = ["OpticalGainCompensator", "TrackingRecord", "STATUSES", "lut_gains_at"]

STATUSES = ("ok", "clamped", "held", "no-data")
"""Values of ``og_status`` (module docstring)."""


@dataclass
class TrackingRecord:
    """History of the OG updates of a run (one entry per update)."""

    time: list[float] = field(default_factory=list)
    r0: list[float] = field(default_factory=list)
    cost: list[float] = field(default_factory=list)
    status: list[str] = field(default_factory=list)
    ratios_tracked: list[np.ndarray] = field(default_factory=list)  # (n_band, n_mode) each
    optical_gains: list[np.ndarray] = field(default_factory=list)  # (n_band, n_mode)
    weights: list[np.ndarray] = field(default_factory=list)  # (n_band, n_mode)
    loop_gains: list[np.ndarray] = field(default_factory=list)  # (n_mode,)
    ratios: np.ndarray | None = None  # last measured ratios (n_band, n_order)
    lut_ratios: np.ndarray | None = None  # LUT ratios at the last fitted r0 (n_band, n_order)


def lut_gains_at(lut: xr.DataArray, r0: float) -> np.ndarray:
    """LUT optical gains at one r0 [m] (PCHIP in log r0, as the r0 fit), shape (n_band, n_mode).

    Raises ValueError naming ``atmosphere.r0`` when r0 lies outside the table.
    """
    grid = np.asarray(lut["r0"].values, float)
    if not grid[0] <= r0 <= grid[-1]:
        raise ValueError(
            f"atmosphere.r0: {r0} m is outside the OG look-up table's range "
            f"[{grid[0]}, {grid[-1]}] m (optical_gain.r0_min, r0_max)"
        )
    g = lut.transpose("r0", "band", "mode").values
    return PchipInterpolator(np.log(grid), g, axis=0)(np.log(r0))


class OpticalGainCompensator:
    """Per-frame step of the closed loop doing OG tracking/compensation.

    Parameters
    ----------
    system : AOSystem
        The loop being run (its optical gains, weights and integrator gains are updated).
    lut : xarray.Dataset, optional
        OG look-up table with variable ``optical_gain`` (r0, band, mode) for the system's bands;
        required for tracking and for ``source: lut``.
    truth : PSFGains, optional
        Convolutional model on the sensing wavelengths; required for ``source: psf`` and for
        the run's ``og_true``.
    n_frames : int, optional
        Length of the run: ``og_true`` is computed from its last ``truth_frames`` frames.
    track_from : int, optional
        First frame fed to the tracker (default 0). The loop starts open (zero command), so its
        first frames hold the whole turbulence, read at far lower optical gains; with a window
        longer than the run (``ratios_noise``) they would stay in the estimate.
        ``track_from = settle`` keeps them out.
    """

    def __init__(self, system, lut=None, truth=None, n_frames: int | None = None, track_from: int = 0) -> None:
        cfg = system.config
        og = cfg.optical_gain
        self.system = system
        self.config = og
        self.source = og.source
        self.lut = None if lut is None else lut["optical_gain"]
        self.truth = truth
        fr = cfg.control.frame_rate
        self.update_frames = max(1, int(round(og.update_period * fr)))
        self.truth_frames = int(og.truth_frames)
        self.n_frames = n_frames
        self.track_from = int(track_from)
        n_band, n_mode = len(system.band_names), system.n_modes
        self.reference_band = n_band - 1 if og.reference_band is None else list(system.band_names).index(og.reference_band)
        if (og.tracking or self.source in ("tracker", "lut")) and self.lut is None:
            raise ValueError("optical_gain: tracking and source 'tracker'/'lut' need an OG look-up table (lut=...)")
        if self.source == "psf" and truth is None:
            raise ValueError("optical_gain.source: 'psf' needs the closed-loop PSF model (truth=...)")
        if og.tracking and n_band < 2:
            raise ValueError(
                f"optical_gain.tracking: needs at least 2 bands (got {n_band}); a single-band sensor "
                "uses optical_gain.source: psf or lut"
            )
        self.tracker = None
        if og.tracking:
            window = max(8, int(round(og.window * fr)))
            self.tracker = OpticalGainTracker(
                n_band, n_mode, reference_band=self.reference_band, method=og.method, window=window, n_blocks=8
            )
        self._lut_gains = lut_gains_at(self.lut, cfg.atmosphere.r0) if self.source == "lut" else None
        self.record = TrackingRecord()
        sensor = system.sensor
        valid = sensor.signal.valid
        self._i0 = sensor.reference_frames[:, valid]  # (n_band, n_signal) counts
        self._noisy = sensor.photon_noise
        self._photons = np.zeros(n_band)
        self._n_photon_frames = 0
        self._good = np.ones((n_band, n_mode))  # last good estimate: the calibration state
        self._orders = radial_order_of_mode(np.arange(n_mode))
        self._last_psf_mean: np.ndarray | None = None  # band means of the previous PSF estimate
        self.lost_lock_time: float | None = None  # time [s] of a detected loss of lock (source psf)
        # pseudo-open-loop history for the temporal PSDs of step iv
        self._pol = np.zeros((min(1024, max(64, 4 * self.update_frames)), n_mode))
        self._pol_n = 0
        # closed-loop PSFs: the window before each update (source psf) and the run's last frames
        self._update_psf = truth.accumulator() if truth is not None and self.source == "psf" else None
        self._final_psf = truth.accumulator() if truth is not None and self.truth_frames > 0 else None

    # ------------------------------------------------------------------ per frame
    def __call__(
        self, t: int, system, c_band: np.ndarray, c_poly: np.ndarray, photons: np.ndarray | None,
        command: np.ndarray, residual: np.ndarray | None = None,
    ) -> None:
        if self.tracker is not None and t >= self.track_from:
            self.tracker.update(c_band, c_poly, photons if self._noisy else None)
        if self._noisy and photons is not None:
            self._photons += photons
            self._n_photon_frames += 1
        self._pol[self._pol_n % self._pol.shape[0]] = c_poly + command
        self._pol_n += 1
        if residual is not None:
            u = self.update_frames
            if self._update_psf is not None and t % u >= u - self.truth_frames:
                self._update_psf.add(residual)
            if self._final_psf is not None and self.n_frames is not None and t >= self.n_frames - self.truth_frames:
                self._final_psf.add(residual)
        if (t + 1) % self.update_frames == 0:
            self.update(t)

    def _noise_variance(self, gains: np.ndarray | None) -> np.ndarray | None:
        """Noise variance [m^2] of each band's (compensated) modal coefficients, or None."""
        if not self._noisy or self._n_photon_frames == 0:
            return None
        photons = self._photons / self._n_photon_frames
        return propagated_noise_variance(self.system.reconstructor, self._i0, photons, gains)

    def _pseudo_open_loop(self) -> np.ndarray:
        """The pseudo-open-loop ring in chronological order, (n_frame, n_mode)."""
        start = self._pol_n % self._pol.shape[0]
        return np.roll(self._pol, -start, axis=0)

    # ------------------------------------------------------------------ per update
    def _estimate(self) -> tuple[np.ndarray | None, str, float, float]:
        """(gains or None, status, r0, cost) from the configured source (module docstring)."""
        og = self.config
        no_photons = self._noisy and (self._n_photon_frames == 0 or np.any(self._photons <= 0))
        r0, cost, fit = np.nan, np.nan, None
        if self.tracker is not None and self.tracker.frames_used >= self.update_frames // 2:
            raw_noise = self._noise_variance(None)
            if raw_noise is not None:
                self.tracker.set_noise_model(noise_variance=np.where(np.isfinite(raw_noise), raw_noise, 0.0))
            try:
                fit = self.tracker.fit_r0(self.lut)
            except ValueError:  # no finite ratio yet
                fit = None
            if fit is not None:
                r0, cost = float(fit.r0), float(fit.cost)
            self.record.ratios = self.tracker.ratios()
        if self.source == "tracker":
            if fit is None or no_photons:
                return None, "no-data", r0, cost
            if fit.at_edge or not np.isfinite(cost) or np.sqrt(cost) > og.max_fit_residual:
                return None, "held", r0, cost
            return fit.optical_gains, "ok", r0, cost
        if self.source == "psf":
            acc = self._update_psf
            if acc.n_frames == 0:
                return None, "no-data", r0, cost
            gains = self.truth.gains(acc.mean())
            acc.reset()
            return gains, "ok", r0, cost
        return self._lut_gains, "ok", r0, cost

    def update(self, t: int) -> None:
        """Estimate the optical gains, make them safe, apply steps i-iv and record the update."""
        system, og = self.system, self.config
        est, status, r0, cost = self._estimate()
        if est is not None and not np.all(np.isfinite(est)):
            est, status = None, "held"
        if og.compensation and self.source == "psf" and est is not None and self.lost_lock_time is None:
            mean = est.mean(axis=1)
            if self._last_psf_mean is not None and np.any(mean < (1.0 - og.max_gain_drop) * self._last_psf_mean):
                self.lost_lock_time = (t + 1) / system.config.control.frame_rate
            self._last_psf_mean = mean
        if self.lost_lock_time is not None:  # the uncompensated loop from now on
            est, status = None, "held"
            self._good = np.ones_like(self._good)
        if est is not None:
            safe = np.clip(est, og.gain_min, og.gain_max)
            if not np.array_equal(safe, est):
                status = "clamped"
            self._good = safe
        gains = self._good
        if og.compensation:
            system.optical_gains[...] = gains  # step i
            noise = self._noise_variance(gains)  # step ii
            if noise is not None and og.optimise_weights:
                system.weights[...] = optimal_weights(noise)  # step iii
            if self.lost_lock_time is not None:
                system.integrator.gains[...] = system.config.control.gain
            elif system.config.control.optimise_gains and self._pol_n >= self._pol.shape[0]:
                fr = system.config.control.frame_rate
                # Welch, segments of at most half the buffer (>= 3 with 50% overlap): docs/modal-gains.md "Estimating the PSD"
                freq, psd = temporal_psd(self._pseudo_open_loop(), fr, nperseg=min(256, self._pol.shape[0] // 2))
                # one gain per radial order, the noise counted once through the measured PSD
                g, _ = optimise_gains_per_radial_order(freq, psd, self._orders, 0.0, system.config.control.delay, fr)
                system.integrator.gains[...] = g  # step iv
        rec = self.record
        rec.time.append((t + 1) / system.config.control.frame_rate)
        rec.r0.append(r0)
        rec.cost.append(cost)
        rec.status.append(status)
        per_order = rec.ratios if rec.ratios is not None else np.full((len(system.band_names), 1), np.nan)
        orders = np.minimum(self._orders, per_order.shape[-1] - 1)
        rec.ratios_tracked.append(per_order[:, orders])
        rec.optical_gains.append(gains.copy())
        rec.weights.append(system.weights.copy())
        rec.loop_gains.append(np.array(system.integrator.gains, dtype=float))
        if self._noisy:
            self._photons[:] = 0
            self._n_photon_frames = 0

    # ------------------------------------------------------------------ results
    def og_true(self) -> np.ndarray | None:
        """Optical gains from the PSF of the run's last ``truth_frames`` frames, (n_band, n_mode)."""
        if self._final_psf is None or self._final_psf.n_frames == 0:
            return None
        return self.truth.gains(self._final_psf.mean())

    def telemetry_variables(self) -> dict[str, xr.DataArray]:
        """The updates (and ``og_true``, ``ratio_true``) as telemetry variables (``og_time`` axis)."""
        rec = self.record
        out: dict[str, xr.DataArray] = {}
        if rec.time:
            og_time = {"og_time": ("og_time", np.array(rec.time), {"units": "s", "long_name": "time of the optical-gain update"})}

            def var(name, dims, values, units, long_name, **attrs):
                out[name] = xr.DataArray(np.asarray(values, float), dims=dims, coords={k: v for k, v in og_time.items()},
                                         attrs={"units": units, "long_name": long_name, **attrs})

            var("r0_fit", ("og_time",), rec.r0, "m", "Fried parameter at 500 nm fitted by the OG tracker (NaN: no fit)")
            var("ratio_tracked", ("og_time", "band", "mode"), rec.ratios_tracked, "1",
                f"optical-gain ratio to band {self.system.band_names[self.reference_band]} measured by the tracker (per radial order)")
            var("optical_gains", ("og_time", "band", "mode"), rec.optical_gains, "1",
                f"optical gains from source {self.source!r} after clamp/hold", applied=int(self.config.compensation),
                source=self.source, gain_min=self.config.gain_min, gain_max=self.config.gain_max)
            var("weights", ("og_time", "band", "mode"), rec.weights, "1", "band weights of the polychromatic combination")
            var("loop_gains", ("og_time", "mode"), rec.loop_gains, "1", "modal integrator gains")
            out["og_status"] = xr.DataArray(
                np.array(rec.status, dtype=str), dims=("og_time",), coords=og_time,
                attrs={"long_name": "status of the optical-gain update", "flag_values": " ".join(STATUSES),
                       **({} if self.lost_lock_time is None else {"lost_lock_time": self.lost_lock_time})},
            )
        g = self.og_true()
        if g is not None:
            ref = g[self.reference_band : self.reference_band + 1]
            ratio = np.full(g.shape, np.nan)
            np.divide(g, ref, out=ratio, where=ref != 0)
            frames = self._final_psf.n_frames
            out["og_true"] = xr.DataArray(g, dims=("band", "mode"), attrs={
                "units": "1", "long_name": f"optical gains from the closed-loop PSF of the last {frames} frames (convolutional model)",
                "frames": frames})
            out["ratio_true"] = xr.DataArray(ratio, dims=("band", "mode"), attrs={
                "units": "1", "long_name": f"true optical-gain ratio to band {self.system.band_names[self.reference_band]}"})
        return out
