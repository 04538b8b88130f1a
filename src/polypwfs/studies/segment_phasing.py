"""Segment phasing beyond +-lambda/2 on the Keck pupil (issue #10.6, paper Sec. 2).

One segment of the 36-segment Keck pupil (ring 2) is pistoned from -3 to +3 um with the others
phased; the PWFS (modulation 3 lambda/D at Z, one wavelength per band, ideal photon counter,
no turbulence: a day-time or long-exposure phasing measurement) gives the band frames; the
likelihood estimator of :mod:`polypwfs.phasing.estimator` returns the piston from H alone and
from Z+Y+J+H. Noise-free curves show the wrap; photon-noise trials at small pistons give the
error of each band set; noise-free trials with four segments pistoned together (two of them
neighbours) check the separable fit and its refinement on the exact sensor model.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import xarray as xr

from ..config import SystemConfig, load_preset
from ..optical_gain.lut import sensor_reference_wavelength
from ..optics.pupil import keck_pupil, keck_segment_labels
from ..phasing.estimator import PistonEstimator, SegmentPistonModel, segment_piston_opd
from ..spectral.bands import resolve_bands
from ..spectral.photometry import photon_rate
from ..wfs.mkid import IdealDetector
from ..wfs.pyramid import Pyramid
from ..wfs.sensor import PolychromaticPWFS, spectral_sampling
from . import register
from .claims import Verdict
from .goals import beyond, goal
from .products import run_study

__all__ = ["keck_phasing_sensor", "analyse_segment_phasing", "segment_phasing"]

BAND_SETS = {"H": ("H",), "ZYJH": ("Z", "Y", "J", "H")}
SEGMENT = 8
"""Scanned segment: the third of ring 2 (numbering of keck_segment_centres)."""


def keck_phasing_sensor(config: SystemConfig, magnitude: float = 10.0) -> tuple[PolychromaticPWFS, np.ndarray]:
    """The configuration's PWFS on the Keck pupil (grid ``telescope.diameter`` wide), an ideal
    photon counter, photon rates of a ``magnitude`` (in ``source.magnitude_band``) star of
    ``source.spectral_type``; returns the sensor and the segment labels (N, N)."""
    tel, pyr, src = config.telescope, config.pyramid, config.source
    pupil = keck_pupil(tel.resolution, tel.diameter)
    labels = keck_segment_labels(tel.resolution, tel.diameter, pupil=pupil)
    bands = resolve_bands(pyr.bands, colour_case=pyr.colour_case)
    sampling = spectral_sampling(bands, pyr.wavelengths_per_band, src.spectral_type)
    pyramid = Pyramid(
        pupil, sampling.wavelengths, n_pixels=pyr.n_pixels, modulation=pyr.modulation,
        modulation_wavelength=sensor_reference_wavelength(config), samples_per_pixel=pyr.samples_per_pixel,
        pupil_separation=pyr.pupil_separation, field_stop=pyr.field_stop, precision="double",
    )
    detector = IdealDetector(bands, sampling.wavelengths, pyramid.detector_shape, photon_noise=True)
    area = float(np.sum(pupil)) * tel.pixel_scale**2
    rates = photon_rate(src.spectral_type, magnitude, src.magnitude_band, bands, collecting_area_m2=area, throughput=src.throughput)
    return PolychromaticPWFS(pyramid, detector, sampling, rates, 1.0 / config.control.frame_rate), labels


MULTI_SEGMENTS = (8, 3, 20, 30)
"""Segments pistoned together in the several-segment trials: 8 and 3 are neighbours."""


def _system(size: str) -> tuple[SystemConfig, int, int, int]:
    """Configuration, scanned pistons, noise trials per small piston, several-segment trials."""
    from . import IDEAL_NOISE_FREE

    base = load_preset("demo").updated(**{**IDEAL_NOISE_FREE, "telescope.diameter": 11.0, "telescope.pupil": "keck"})
    if size == "ci":
        return base.updated(**{"telescope.resolution": 88, "pyramid.n_pixels": 22}), 61, 20, 2
    return base.updated(**{"telescope.resolution": 176, "pyramid.n_pixels": 44}), 241, 100, 10


def analyse_segment_phasing(
    config: SystemConfig, *, n_pistons: int, n_trials: int, n_multi: int = 0, magnitude: float = 10.0, seed: int = 3,
    segment: int = SEGMENT, span: float = 3e-6, small: float = 0.3e-6,
) -> tuple[xr.Dataset, dict]:
    """Estimated vs true piston for each band set, noise-free and with photon noise; then
    ``n_multi`` noise-free trials with :data:`MULTI_SEGMENTS` pistoned together uniformly in
    +-2 um (four bands: separable fit, then :meth:`PistonEstimator.refine`)."""
    sensor, labels = keck_phasing_sensor(config, magnitude)
    multi = np.array(sorted(set(MULTI_SEGMENTS) | {segment})) if n_multi else np.array([segment])
    model = SegmentPistonModel.calibrate(sensor, labels, multi)
    estimators = {k: PistonEstimator(model, bands, reference_segment=segment) for k, bands in BAND_SETS.items()}
    valid = sensor.signal.valid
    n_seg = model.n_segments
    true = np.linspace(-span, span, n_pistons)
    pist = np.zeros((n_pistons, n_seg))
    pist[:, segment] = true
    frames = sensor.expected_frames(segment_piston_opd(labels, pist).astype(np.float32))[..., valid]  # (n_p, n_band, n_pix)
    est = {k: np.array([e.estimate(f, [segment])[0] for f in frames]) for k, e in estimators.items()}

    rng = np.random.default_rng(seed)
    p_small = np.linspace(-small, small, 7)
    pist = np.zeros((p_small.size, n_seg))
    pist[:, segment] = p_small
    mean_small = sensor.expected_frames(segment_piston_opd(labels, pist).astype(np.float32))[..., valid]
    noisy = rng.poisson(np.broadcast_to(mean_small, (n_trials,) + mean_small.shape)).astype(float)
    err_small = {
        k: np.array([[e.estimate(noisy[t, i], [segment])[0] - p_small[i] for i in range(p_small.size)] for t in range(n_trials)])
        for k, e in estimators.items()
    }
    multi_err = np.zeros((2, n_multi, multi.size))  # (separable, refined)
    four = estimators["ZYJH"]
    for t in range(n_multi):
        p = np.zeros(n_seg)
        p[multi] = rng.uniform(-2e-6, 2e-6, multi.size)
        f = sensor.expected_frames(segment_piston_opd(labels, p).astype(np.float32))[:, valid]
        coarse = four.estimate(f, multi)
        multi_err[0, t] = coarse - p[multi]
        multi_err[1, t] = four.refine(sensor, labels, f, coarse, multi) - p[multi]
    tol = 0.05e-6
    capture = {}
    for k, e in est.items():
        ok = np.abs(e - true) < tol
        # the largest symmetric range around 0 where every scanned piston is recovered
        radius = np.abs(true)
        bad = radius[~ok]
        capture[k] = float(bad.min() - (true[1] - true[0])) if bad.size else float(span)
    headline = {
        "segment": int(segment),
        "magnitude": magnitude,
        "band": config.source.magnitude_band,
        "spectral_type": config.source.spectral_type,
        "frame_rate_hz": float(config.control.frame_rate),
        "window_um": {k: e.window * 1e6 for k, e in estimators.items()},
        "alias_distance_um": {k: e.alias_distance * 1e6 for k, e in estimators.items()},
        "capture_half_range_um": {k: v * 1e6 for k, v in capture.items()},
        "noise_free_max_error_in_window_um": {
            k: float(np.max(np.abs(est[k] - true)[np.abs(true) <= estimators[k].window]) * 1e6) for k in est
        },
        "small_piston_rms_error_nm": {k: float(np.sqrt(np.mean(v**2)) * 1e9) for k, v in err_small.items()},
        "capture_tolerance_nm": tol * 1e9,
        "several_segments": [int(j) for j in multi] if n_multi else [],
        "several_segments_max_error_nm": {
            "separable": float(np.abs(multi_err[0]).max() * 1e9) if n_multi else float("nan"),
            "refined": float(np.abs(multi_err[1]).max() * 1e9) if n_multi else float("nan"),
        },
        "n_trials": int(n_trials),
    }
    ds = xr.Dataset(
        {
            "estimate": (("band_set", "piston"), np.array([est[k] for k in BAND_SETS]), {"units": "m"}),
            "small_piston_error": (("band_set", "trial", "small_piston"), np.array([err_small[k] for k in BAND_SETS]), {"units": "m"}),
            "window": (("band_set",), np.array([estimators[k].window for k in BAND_SETS]), {"units": "m"}),
            "several_segments_error": (("fit", "multi_trial", "multi_segment"), multi_err, {"units": "m"}),
        },
        coords={
            "band_set": list(BAND_SETS), "piston": true, "small_piston": p_small, "trial": np.arange(n_trials),
            "fit": ["separable", "refined"], "multi_trial": np.arange(n_multi), "multi_segment": multi,
        },
        attrs={"study": "segment_phasing", "config": config.to_yaml(), "seed": seed, "segment": segment},
    )
    return ds, headline


def plot_segment_phasing(ds: xr.Dataset):
    """Estimated vs true piston for each band set."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 2, figsize=(10, 4))
    p = ds["piston"].values * 1e6
    axes[0].plot(p, p, "k-", lw=0.6, label="truth")
    for k in ds["band_set"].values:
        axes[0].plot(p, ds["estimate"].sel(band_set=k) * 1e6, ".-", ms=3, lw=0.8, label=k)
    axes[0].set_xlabel("true piston [um]")
    axes[0].set_ylabel("estimated piston [um]")
    axes[0].legend()
    for k in ds["band_set"].values:
        e = ds["small_piston_error"].sel(band_set=k)
        axes[1].plot(ds["small_piston"] * 1e9, np.sqrt((e**2).mean("trial")) * 1e9, "o-", label=k)
    axes[1].set_xlabel("true piston [nm]")
    axes[1].set_ylabel("rms error, photon noise [nm]")
    axes[1].legend()
    fig.tight_layout()
    return fig


@register("segment_phasing")
def segment_phasing(out: str | Path, *, size: str = "full", progress=None) -> dict:
    """Segment phasing study: writes results.nc, figure.png and headline.json into ``out``."""
    cfg, n_p, n_t, n_m = _system(size)

    def analyse():
        return analyse_segment_phasing(cfg, n_pistons=n_p, n_trials=n_t, n_multi=n_m)

    return run_study(out, "segment_phasing", analyse, plot_segment_phasing, progress)


# --------------------------------------------------------------------------- in the reproduction report
@beyond("segment_phasing", title="Segment phasing beyond ±lambda/2 on the Keck pupil",
        issue="Item 6 (paper Sec. 2): the single-band PWFS's piston ambiguity, and a multi-wavelength (likelihood) "
              "estimator on the per-band signals that extends the capture range; estimated vs true piston from 0 to "
              "±3 µm for H alone and for Z+Y+J+H.")
def report_rows(h: dict) -> list[tuple[str, object, str]]:
    """The headline as the report's table."""
    cap, win, err = h["capture_half_range_um"], h["window_um"], h["small_piston_rms_error_nm"]
    multi = h["several_segments_max_error_nm"]
    return [
        ("star", f"{h['spectral_type']} {h['band']} = {h['magnitude']:g}, one frame at {h['frame_rate_hz']:g} Hz", ""),
        ("capture half-range, H alone", cap["H"], "µm"),
        ("capture half-range, Z+Y+J+H", cap["ZYJH"], "µm"),
        ("estimator window (half the first alias), H / Z+Y+J+H", f"{win['H']:.3f} / {win['ZYJH']:.3f}", "µm"),
        ("rms error at |p| ≤ 0.3 µm with photon noise, H alone", err["H"], "nm"),
        ("rms error at |p| ≤ 0.3 µm with photon noise, Z+Y+J+H", err["ZYJH"], "nm"),
        ("photon-noise trials per piston", h["n_trials"], ""),
        (f"segments {', '.join(map(str, h['several_segments']))} together: max error, separable / refined",
         f"{multi['separable']:.3g} / {multi['refined']:.3g}", "nm"),
    ]


@goal("segment_phasing/capture_2um", study="segment_phasing", source="issue #10, item 6 (goal)",
      text="Unambiguous capture over at least ±2 µm with the four bands.",
      rule="met: every scanned piston within ±2 µm recovered by the Z+Y+J+H estimator (within the study's 50 nm "
           "tolerance): capture half-range ≥ 2 µm; otherwise not met")
def _capture(headlines: dict[str, dict]) -> Verdict:
    cap = headlines["segment_phasing"]["capture_half_range_um"]["ZYJH"]
    return Verdict("met" if cap >= 2.0 else "not met", numbers={"capture_half_range_ZYJH_um": cap})


@goal("segment_phasing/small_pistons", study="segment_phasing", source="issue #10, item 6 (goal)",
      text="The error at small pistons no worse than H alone.",
      rule="met: rms error with photon noise at |p| ≤ 0.3 µm, Z+Y+J+H ≤ H alone; otherwise not met")
def _small(headlines: dict[str, dict]) -> Verdict:
    err = headlines["segment_phasing"]["small_piston_rms_error_nm"]
    return Verdict("met" if err["ZYJH"] <= err["H"] else "not met",
                   numbers={"rms_error_ZYJH_nm": err["ZYJH"], "rms_error_H_nm": err["H"]})


@goal("segment_phasing/single_band_wraps", study="segment_phasing", source="issue #10, Tests",
      text="One band's piston estimate wraps at ±lambda/2, and the multi-band estimate does not within its stated range.",
      rule="met: H alone captures ±lambda_H/2 = 0.822 µm (H-band centre 1644 nm) to within 0.1 µm (the ci scan "
           "step), and Z+Y+J+H capture its whole stated window (half-range ≥ window − 0.1 µm); otherwise not met")
def _wraps(headlines: dict[str, dict]) -> Verdict:
    from ..spectral.bands import get_band

    h = headlines["segment_phasing"]
    half = get_band("H").centre_m / 2 * 1e6
    cap, win = h["capture_half_range_um"], h["window_um"]
    ok = abs(cap["H"] - half) <= 0.1 and cap["ZYJH"] >= win["ZYJH"] - 0.1
    return Verdict("met" if ok else "not met", numbers={"capture_half_range_H_um": cap["H"], "lambda_H_over_2_um": half,
                                                        "capture_half_range_ZYJH_um": cap["ZYJH"], "window_ZYJH_um": win["ZYJH"]})
