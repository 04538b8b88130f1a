"""ADC feedback from the chromatic tilt of the per-band reconstructions (issue #10, item 2).

The ADC of the sensing path is set for the wrong zenith angle (30 deg while observing at 45 deg,
Smith refractivity, Maunakea). The closed loop runs with photon noise on an H = 10 G2V star;
every ``period`` the slow loop of :mod:`polypwfs.control.adc_feedback` updates the ADC rotation
from the mean chromatic tilt of the frames since the last update (response ``K`` calibrated
once by a push-pull of the rotation on a diffraction-limited source). Reported:

* the true residual chromatic tilt (the ADC model's residual at the sensing wavelengths, its
  weighted mean removed: what the fast loop leaves), peak-to-valley, in lambda_Z/D = 17 mas,
  before and after, the time at which it first falls below 0.1 lambda_Z/D, and how it behaves
  after that (fraction of updates below, median and maximum: the per-band optical gains of the
  turbulent residual tilt leak into the estimate);
* the K-band Strehl (Marechal, telemetry) in the first and last 20% of the run;
* the Z-band sensing gain: the projection of the Z-band noise-free interaction matrix of the
  first modes with the PSFs where the residual dispersion puts them onto the one calibrated
  without dispersion (1 = no loss), at the start and at the end;
* the same loop with the sign of the gain flipped (it must diverge: its maximum chromatic tilt).

Sizes: ``full`` is the demo sampling on a 10 m telescope (80 px, 20 px per pupil image, 100 KL
modes, r0 = 16 cm), 10 s at 500 Hz; ``ci`` a 40 px, 40-mode system for 2 s (long enough for the
loop to converge, about 1 s), the sign-flipped loop 0.5 s (it has diverged by then).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import xarray as xr

from ..config import load_preset
from ..control.adc_feedback import ADCFeedback, calibrate_rotation_response, chromatic_tilt, mode_tilts
from ..optics.adc import LAMBDA_Z_OVER_D_MAS, MAS
from ..simulation.loop import BLAS_THREADS, ClosedLoop, build
from . import register
from .claims import Verdict
from .goals import beyond, goal
from .products import write_products

__all__ = ["adc_feedback", "feedback_run", "study_config", "GOAL_LAMBDA_Z_OVER_D"]

GOAL_LAMBDA_Z_OVER_D = 0.1
"""Issue #10: residual chromatic tilt below 0.1 lambda_Z/D within 10 s."""


def study_config(size: str = "full", **changes):
    """The study's system (module docstring) with dotted ``changes``."""
    base = {
        "telescope.diameter": 10.0, "atmosphere.r0": 0.16, "source.magnitude": 10.0, "source.spectral_type": "G2V",
        "optical_gain.tracking": False, "optical_gain.compensation": False,
        "detector.kind": "ideal", "pyramid.wavelengths_per_band": 1,  # as the committed results
        "adc.enabled": True, "adc.zenith_angle": 45.0, "adc.set_zenith_angle": 30.0, "run.settle_time": 0.0,
        "run.duration": 10.0 if size == "full" else 2.0,
    }
    if size == "ci":
        base.update({"telescope.resolution": 40, "pyramid.n_pixels": 10, "dm.n_actuators": 11, "dm.n_modes": 40})
    base.update(changes)
    return load_preset("demo").updated(**base)


def _spread(dispersion, wavelengths: np.ndarray, weights: np.ndarray) -> float:
    """Peak-to-valley [rad] of the chromatic residual (its weighted mean removed)."""
    r = dispersion.chromatic_residual(wavelengths, weights)
    return float(np.max(np.linalg.norm(r[:, None, :] - r[None, :, :], axis=-1)))


def _z_gain(system, n_modes: int = 10) -> float:
    """Z-band sensing gain: projection of the current Z IM onto the calibrated one (first modes)."""
    maps = system.basis.maps(slice(0, n_modes)).astype(np.float32)
    amp = system.config.control.calibration_amplitude
    s = system.sensor.expected_signals(np.concatenate([amp * maps, -amp * maps]))  # (2n, n_band, n_sig)
    z = list(system.band_names).index("Z") if "Z" in system.band_names else 0
    im = (s[:n_modes, z] - s[n_modes:, z]) / (2 * amp)  # (n_mode, n_sig)
    ref = system.interaction.matrix[z][:, :n_modes].T
    return float(np.mean(np.sum(im * ref, axis=1) / np.sum(ref * ref, axis=1)))


def feedback_run(cfg, *, gain: float = 0.5, period_s: float = 0.1, n_frames: int | None = None) -> tuple[xr.Dataset, dict]:
    """One closed loop with the ADC feedback; returns its history and summary numbers."""
    from threadpoolctl import threadpool_limits

    system = build(cfg)
    disp = system.dispersion
    sampling = system.sensor.sampling
    weights = sampling.rates(system.sensor.band_rates)
    pyr, diameter = system.sensor.pyramid, cfg.telescope.diameter
    basis = system.basis
    tilts = mode_tilts(basis.modes, basis.pupil_indices, basis.resolution, cfg.telescope.pixel_scale, basis.weights)
    flat = np.zeros(system.pupil.shape, np.float32)

    def band_tilts() -> np.ndarray:
        s = system.sensor.expected_signals(flat)
        c = np.einsum("bms,bs->bm", system.reconstructor, s)
        return chromatic_tilt(c, tilts)

    def apply() -> None:
        disp.apply(pyr, diameter)

    response = calibrate_rotation_response(band_tilts, disp, apply)
    rotation0 = disp.rotation
    spread0 = _spread(disp, sampling.wavelengths, weights)
    z_gain0 = _z_gain(system)
    period = max(1, int(round(period_s * cfg.control.frame_rate)))
    fb = ADCFeedback(disp, tilts, response, gain=gain, period=period, apply=apply)
    n = cfg.n_frames if n_frames is None else int(n_frames)
    loop = ClosedLoop(system, n, step_hook=fb)
    spreads = [spread0]
    with threadpool_limits(limits=BLAS_THREADS, user_api="blas"):
        for t in range(n):
            loop.step()
            if fb.history and fb.history[-1][0] == t:
                spreads.append(_spread(disp, sampling.wavelengths, weights))
    z_gain1 = _z_gain(system)
    frames = np.array([0] + [h[0] + 1 for h in fb.history])
    rotation = np.degrees(np.array([rotation0] + [h[1] for h in fb.history]))
    estimate = np.degrees(np.array([np.nan] + [h[2] for h in fb.history]))
    spread = np.array(spreads) / MAS / LAMBDA_Z_OVER_D_MAS
    strehl = loop.recorder.strehl_k[: loop.recorder.n]
    k = max(1, strehl.size // 5)
    times = frames / cfg.control.frame_rate
    below = spread < GOAL_LAMBDA_Z_OVER_D
    first = int(np.argmax(below)) if below.any() else None
    after = spread[first:] if first is not None else spread[:0]
    correct = disp.adc.rotation_for(disp.zenith_angle, disp.air, tuple(cfg.adc.band))
    ds = xr.Dataset(
        {
            "rotation_deg": (("update",), rotation),
            "rotation_error_estimate_deg": (("update",), estimate),
            "chromatic_tilt_pv": (("update",), spread, {"units": "lambda_Z/D (17 mas)"}),
            "strehl_k": (("frame",), strehl),
        },
        coords={"update": np.arange(rotation.size), "time_s": (("update",), times),
                "frame": np.arange(strehl.size)},
        attrs={"gain": gain, "period_frames": period, "correct_rotation_deg": float(np.degrees(correct)),
               "response_norm": float(np.sqrt(np.sum(response**2)))},
    )
    summary = {
        "gain": gain,
        "chromatic_tilt_before_lambda_z_over_d": float(spread[0]),
        "chromatic_tilt_after_lambda_z_over_d": float(spread[-1]),
        "time_first_below_goal_s": float(times[first]) if first is not None else float("nan"),
        "fraction_of_updates_below_goal_after_that": float(np.mean(after < GOAL_LAMBDA_Z_OVER_D)) if after.size else 0.0,
        "median_after_first_below_goal_lambda_z_over_d": float(np.median(after)) if after.size else float("nan"),
        "max_after_first_below_goal_lambda_z_over_d": float(np.max(after)) if after.size else float("nan"),
        "max_chromatic_tilt_lambda_z_over_d": float(np.nanmax(spread)),
        "rotation_start_deg": float(rotation[0]),
        "rotation_end_deg": float(rotation[-1]),
        "rotation_correct_deg": float(np.degrees(correct)),
        "strehl_k_first_20pc": float(np.nanmean(strehl[:k])),
        "strehl_k_last_20pc": float(np.nanmean(strehl[-k:])),
        "z_sensing_gain_start": z_gain0,
        "z_sensing_gain_end": z_gain1,
        "frames": int(n),
    }
    return ds, summary


def _figure(runs: dict[str, xr.Dataset]):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(1, 2, figsize=(11, 4.2))
    for name, ds in runs.items():
        ax[0].semilogy(ds.time_s, ds.chromatic_tilt_pv, "o-", ms=3, label=name)
        ax[1].plot(ds.time_s, ds.rotation_deg, "o-", ms=3, label=name)
    ax[0].axhline(GOAL_LAMBDA_Z_OVER_D, color="k", ls=":", label="goal 0.1 lambda_Z/D")
    ax[1].axhline(next(iter(runs.values())).attrs["correct_rotation_deg"], color="k", ls=":", label="correct")
    ax[0].set(xlabel="time [s]", ylabel="residual chromatic tilt p-v [lambda_Z/D]", title="ADC feedback")
    ax[1].set(xlabel="time [s]", ylabel="ADC rotation [deg]")
    ax[0].legend(fontsize=7)
    ax[1].legend(fontsize=7)
    fig.tight_layout()
    return fig


@register("adc_feedback")
def adc_feedback(out: str | Path, *, size: str = "full", progress=None) -> dict:
    """Feedback loop and the sign-flipped one (2 s at full size, 0.5 s at ci); write results.nc, figure.png, headline.json."""
    cfg = study_config(size)
    runs, head = {}, {}
    flipped_frames = min(cfg.n_frames, int((2.0 if size == "full" else 0.5) * cfg.control.frame_rate))
    for i, (name, gain, frames) in enumerate((("feedback", 0.5, None), ("sign_flipped", -0.5, flipped_frames))):
        ds, summary = feedback_run(cfg, gain=gain, n_frames=frames)
        runs[name], head[name] = ds, summary
        if progress:
            progress(name, i + 1, 2)
    head["goal_lambda_z_over_d"] = GOAL_LAMBDA_Z_OVER_D
    head["telescope_diameter_m"] = cfg.telescope.diameter
    head["source"] = f"{cfg.source.spectral_type} H = {cfg.source.magnitude:g}, photon noise"
    merged = xr.concat([ds.expand_dims(run=[k]) for k, ds in runs.items()], dim="run", join="outer", combine_attrs="drop_conflicts")
    return write_products(out, merged, head, _figure(runs))


# --------------------------------------------------------------------------- in the reproduction report
@beyond("adc_feedback", title="ADC feedback from the chromatic tilt of the per-band reconstructions",
        issue="Item 2 (paper Sec. 7.3): start with the ADC set for the wrong zenith angle (30° at 45°); close a "
              "slow loop on the ADC rotation from the per-band tip/tilt; show the residual chromatic tilt before and "
              "after, how long the loop takes to converge, the K-band Strehl and the Z-band sensing gain recovered.")
def report_rows(h: dict) -> list[tuple[str, object, str]]:
    """The headline as the report's table: the feedback loop, then the sign-flipped one."""
    f, b = h["feedback"], h["sign_flipped"]
    return [
        ("source", h["source"], ""),
        ("residual chromatic tilt p-v, start", f["chromatic_tilt_before_lambda_z_over_d"], "λ_Z/D"),
        ("first below the goal", f["time_first_below_goal_s"], "s"),
        ("residual chromatic tilt p-v, end", f["chromatic_tilt_after_lambda_z_over_d"], "λ_Z/D"),
        ("after the first: updates below the goal", f["fraction_of_updates_below_goal_after_that"], "fraction"),
        ("after the first: median / max", f"{f['median_after_first_below_goal_lambda_z_over_d']:.3g} / "
                                          f"{f['max_after_first_below_goal_lambda_z_over_d']:.3g}", "λ_Z/D"),
        ("ADC rotation start / end / correct", f"{f['rotation_start_deg']:.2f} / {f['rotation_end_deg']:.2f} / "
                                               f"{f['rotation_correct_deg']:.2f}", "°"),
        ("Z-band sensing gain start / end", f"{f['z_sensing_gain_start']:.3f} / {f['z_sensing_gain_end']:.3f}", ""),
        ("K-band Strehl, first / last 20%", f"{f['strehl_k_first_20pc']:.3f} / {f['strehl_k_last_20pc']:.3f}", ""),
        ("run length", f["frames"], "frames"),
        ("sign flipped: maximum chromatic tilt", b["max_chromatic_tilt_lambda_z_over_d"], "λ_Z/D"),
    ]


def _magnitude(source: str) -> float | None:
    import re

    m = re.search(r"\bH = ([-+\d.]+)", source)
    return float(m.group(1)) if m else None


@goal("adc_feedback/converges", study="adc_feedback", source="issue #10, item 2 (goal)",
      text="Residual chromatic tilt below 0.1 λ_Z/D within 10 s, with photon noise at H = 10.",
      rule="met: the residual chromatic tilt (p-v over the sensing wavelengths) first falls below 0.1 λ_Z/D "
           "at ≤ 10 s and is below it at the end of the run, on a run with photon noise at H ≥ 10; otherwise not met")
def _converges(headlines: dict[str, dict]) -> Verdict:
    h = headlines["adc_feedback"]
    f, goal_ = h["feedback"], h.get("goal_lambda_z_over_d", GOAL_LAMBDA_Z_OVER_D)
    t, end = f["time_first_below_goal_s"], f["chromatic_tilt_after_lambda_z_over_d"]
    mag, noisy = _magnitude(h.get("source", "")), "photon noise" in h.get("source", "")
    reached = t is not None and np.isfinite(t) and t <= 10.0
    ok = reached and end < goal_ and noisy and mag is not None and mag >= 10.0
    notes = [] if noisy and mag is not None and mag >= 10.0 else [f"run not at the goal's conditions: {h.get('source')!r}"]
    return Verdict("met" if ok else "not met", numbers={"time_first_below_goal_s": t, "tilt_end_lambda_z_over_d": end,
                                                        "goal_lambda_z_over_d": goal_, "source_h_mag": mag}, notes=notes)


@goal("adc_feedback/sign_flipped_diverges", study="adc_feedback", source="issue #10, Tests",
      text="The feedback loop converges, and it diverges with the sign flipped.",
      rule="met: with the gain's sign flipped the chromatic tilt grows beyond its start and never falls below "
           "0.1 λ_Z/D; otherwise not met")
def _sign_flipped(headlines: dict[str, dict]) -> Verdict:
    b = headlines["adc_feedback"]["sign_flipped"]
    start, peak, t = b["chromatic_tilt_before_lambda_z_over_d"], b["max_chromatic_tilt_lambda_z_over_d"], b["time_first_below_goal_s"]
    never = t is None or not np.isfinite(t)
    return Verdict("met" if peak > start and never else "not met",
                   numbers={"tilt_start_lambda_z_over_d": start, "tilt_max_lambda_z_over_d": peak, "time_first_below_goal_s": t})
