"""Chromatic NCPA, PWFS offsets and optical gains (issue #10.5, paper Sec. 7.5).

Protocol (the Keck procedure, then the sky):

1. Build the system; run the closed loop with optical-gain tracking and compensation (the
   engine's :class:`~polypwfs.optical_gain.compensation.OpticalGainCompensator`, LUT r0 fit);
   keep its tracked gains ``g_hat`` and a set of residual OPD screens from the converged loop.
2. The *true* optical gains of that residual: push-pull interaction matrices about every screen
   (and its opposite), ``g = <IM_sky, IM_cal> / ||IM_cal||^2`` per band and mode.
3. A static chromatic NCPA ``Delta(lambda)`` in the sensor path (:mod:`polypwfs.optics.ncpa`);
   offsets measured on the diffraction-limited fibre, ``c_off,b = R_b s_b(Delta)``.
4. The static loop null (the loop's time-averaged operating point) with the residual screens
   (antithetic pairs +-phi, so the turbulence itself has zero mean) for: no NCPA, NCPA without
   offsets, raw offsets, offsets scaled by the tracked gains, offsets scaled by the true gains.
   The science-path static error is the DM departure from the no-NCPA null.
5. The chromatic NCPA estimated from the per-band reconstructions at the null
   (:func:`~polypwfs.optics.ncpa.chromatic_ncpa_estimate`) with g_hat = 1, tracked, true.

The NCPA is small against the turbulence residual, so the optical gains are those of the
turbulence (the NCPA does not enter the loop of step 1).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import xarray as xr

from ..config import SystemConfig, load_preset
from ..optical_gain.compensation import OpticalGainCompensator
from ..optical_gain.convolutional import optical_gain
from ..optical_gain.lut import load_or_build_lut
from ..optics.ncpa import ChromaticNCPA, chromatic_ncpa_estimate, sensor_path_signals, static_loop_null
from ..reconstruction.calibration import push_pull
from ..simulation.loop import BLAS_THREADS, AOSystem, ClosedLoop, build
from . import register
from .claims import Verdict
from .goals import beyond, goal
from .products import run_study

__all__ = ["residual_screens", "sky_optical_gains", "analyse_ncpa", "ncpa"]

CASES = ("no_ncpa", "no_offsets", "raw_offsets", "og_offsets_tracked", "og_offsets_true")


def residual_screens(system: AOSystem, lut, n_frames: int, n_screens: int) -> tuple[np.ndarray, OpticalGainCompensator, float]:
    """Run the loop with OG tracking/compensation; residual OPDs from its second half.

    Returns
    -------
    screens : ndarray, shape (n_screens, N, N) [m]
    compensator : OpticalGainCompensator (its system holds the tracked gains)
    residual_rms : float
        Mean residual rms over the recorded frames [m].
    """
    from threadpoolctl import threadpool_limits

    comp = OpticalGainCompensator(system, lut)
    loop = ClosedLoop(system, n_frames, comp)
    keep = set(np.linspace(n_frames // 2, n_frames - 1, n_screens).round().astype(int).tolist())
    screens = []
    with threadpool_limits(limits=BLAS_THREADS, user_api="blas"):
        for t in range(n_frames):
            loop.step()
            if t in keep:
                screens.append(loop.residual.copy())
    rms = loop.recorder.residual_rms_nm[n_frames // 2 : n_frames] * 1e-9
    return np.array(screens), comp, float(np.sqrt(np.mean(rms**2)))


def sky_optical_gains(system: AOSystem, screens: np.ndarray) -> np.ndarray:
    """End-to-end optical gains about residual screens, shape (n_band, n_mode).

    The interaction matrix about each screen (push-pull of every mode on top of it) averaged
    over the screens, against the diffraction-limited one of the system.
    """
    maps = system.basis.maps().astype(np.float32)
    amp = system.config.control.calibration_amplitude
    im_sky = np.zeros_like(system.interaction.matrix)
    for phi in screens:
        im_sky += push_pull(lambda o: system.sensor.expected_signals(o + phi), maps, amp)
    return optical_gain(im_sky / len(screens), system.interaction.matrix)


def _system(size: str) -> tuple[SystemConfig, int, int]:
    """Configuration, loop frames and number of screens."""
    from . import IDEAL_NOISE_FREE

    cfg = load_preset("demo").updated(**IDEAL_NOISE_FREE)
    if size == "ci":
        # the demo optics with 40 modes, 0.4 s of loop (two r0 fits), 2 screens (4 with signs)
        cfg = cfg.updated(**{"dm.n_modes": 40, "optical_gain.r0_points": 10})
        return cfg, 200, 2
    return cfg, 500, 6


def analyse_ncpa(
    config: SystemConfig,
    *,
    n_frames: int,
    n_screens: int,
    cache_dir: str | Path,
    achromatic_rms: float = 30e-9,
    chromatic_rms: float = 15e-9,
    seed: int = 11,
) -> tuple[xr.Dataset, dict]:
    """The NCPA study on one configuration (module docstring); returns the dataset and headline."""
    og = config.optical_gain
    system = build(config)
    lut = load_or_build_lut(config, np.geomspace(og.r0_min, og.r0_max, og.r0_points), cache_dir, basis=system.basis)
    screens, comp, turb_rms = residual_screens(system, lut, n_frames, n_screens)
    g_tracked = np.array(system.optical_gains)  # (n_band, n_mode), from the r0 fit on the LUT
    screens = np.concatenate([screens, -screens])  # antithetic pairs: zero-mean turbulence
    g_true = sky_optical_gains(system, screens)

    sensor, basis = system.sensor, system.basis
    n_band, n_mode = g_true.shape
    maps = basis.maps()
    wl = sensor.sampling.wavelengths
    band_wl = sensor.sampling.band_wavelengths
    ref = float(band_wl[len(band_wl) // 2])
    ncpa_model = ChromaticNCPA.random(
        n_mode, achromatic_rms, chromatic_rms, ref, np.random.default_rng(seed), radial_order=basis.radial_order
    )
    static = ncpa_model.opd(maps, wl).astype(np.float32)  # (n_wl, N, N)
    recon = system.reconstructor.astype(float)
    weights = np.array(system.weights)
    maps32 = maps.astype(np.float32)

    def reconstruct(signals: np.ndarray) -> np.ndarray:
        return np.einsum("bms,...bs->...bm", recon, signals)

    def averaged(static_opd):
        def c_of(x: np.ndarray) -> np.ndarray:
            dm = np.tensordot(x.astype(np.float32), maps32, axes=(0, 0))
            return reconstruct(sensor_path_signals(sensor, screens + dm, static_opd)).mean(axis=0)
        return c_of

    offsets_raw = reconstruct(sensor_path_signals(sensor, np.zeros_like(maps32[0]), static))  # fibre: OG = 1
    setups = {
        "no_ncpa": (None, np.zeros((n_band, n_mode))),
        "no_offsets": (static, np.zeros((n_band, n_mode))),
        "raw_offsets": (static, offsets_raw),
        "og_offsets_tracked": (static, g_tracked * offsets_raw),
        "og_offsets_true": (static, g_true * offsets_raw),
    }
    x = {}
    c_null = {}
    iterations = {}
    for name, (st, off) in setups.items():
        x[name], c_null[name], iterations[name] = static_loop_null(averaged(st), off, weights, g_tracked, n_mode=n_mode, tolerance=1e-13)
    science = {k: x[k] - x["no_ncpa"] for k in CASES}  # static science-path error, modal [m]

    # over-application of the NCPA correction: DM move caused by the offsets / the move needed
    applied = x["raw_offsets"] - x["no_offsets"]
    needed = x["no_ncpa"] - x["no_offsets"]
    w_eff = weights / g_tracked
    over_pred = np.sum(w_eff * offsets_raw, 0) / np.sum(w_eff * g_true * offsets_raw, 0)  # diagonal OG theory
    over_all = float(applied @ needed / (needed @ needed))  # projection of the applied on the needed move
    over_all_pred = float(np.sum(w_eff * offsets_raw * needed) / np.sum(w_eff * g_true * offsets_raw * needed))
    big = np.abs(needed) > 0.2 * np.abs(needed).max()

    # chromatic NCPA from the per-band reconstructions at the operating point (tracked offsets)
    true_delta = ncpa_model.coefficients(band_wl)  # (n_band, n_mode): one wavelength per band
    true_chrom = true_delta - np.sum(weights * true_delta, axis=0, keepdims=True)
    c_op = c_null["og_offsets_tracked"]
    estimates = {
        "no_og": chromatic_ncpa_estimate(c_op, weights, np.ones_like(g_true)),
        "tracked_og": chromatic_ncpa_estimate(c_op, weights, g_tracked),
        "true_og": chromatic_ncpa_estimate(c_op, weights, g_true),
        # the same with the per-band reconstructions of the turbulence alone subtracted: what
        # is left when the pyramid's even-order (chromatic) response to the residual is known
        "true_og_turbulence_bias_removed": chromatic_ncpa_estimate(c_op - c_null["no_ncpa"], weights, g_true),
    }

    lam_k = config.run.metric_wavelength
    rms = lambda v: float(np.sqrt(np.sum(np.square(v))))  # noqa: E731  (unit-rms modes)
    strehl = {k: float(np.exp(-((2 * np.pi / lam_k) ** 2) * (turb_rms**2 + rms(science[k]) ** 2))) for k in CASES}
    r0_fit = comp.record.r0
    headline = {
        "ncpa_achromatic_rms_nm": achromatic_rms * 1e9,
        "ncpa_chromatic_rms_nm": float(rms(true_chrom) * 1e9 / np.sqrt(n_band)),
        "turbulence_residual_rms_nm": turb_rms * 1e9,
        "r0_m": float(config.atmosphere.r0),
        "r0_tracked_m": float(np.mean(r0_fit[len(r0_fit) // 2 :])) if r0_fit else float("nan"),
        "optical_gain_true_mean": {str(b): float(g_true[i].mean()) for i, b in enumerate(system.band_names)},
        "optical_gain_tracked_mean": {str(b): float(g_tracked[i].mean()) for i, b in enumerate(system.band_names)},
        "science_static_error_nm": {k: rms(science[k]) * 1e9 for k in CASES},
        "strehl_k": strehl,
        "over_application_measured": over_all,
        "over_application_predicted_1_over_og": over_all_pred,
        "over_application_measured_median": float(np.median(applied[big] / needed[big])),
        "over_application_predicted_median": float(np.median(over_pred[big])),
        "over_application_rel_error_max": float(np.max(np.abs(applied[big] / needed[big] / over_pred[big] - 1))),
        "chromatic_ncpa_estimate_error_nm": {k: rms(v - true_chrom) * 1e9 / np.sqrt(n_band) for k, v in estimates.items()},
        "loop_iterations": iterations,
        "n_screens": int(screens.shape[0]),
    }
    bands = list(system.band_names)
    modes = np.arange(n_mode)
    ds = xr.Dataset(
        {
            "science_error": (("case", "mode"), np.array([science[k] for k in CASES]), {"units": "m"}),
            "dm_null": (("case", "mode"), np.array([x[k] for k in CASES]), {"units": "m"}),
            "ncpa": (("band", "mode"), true_delta, {"units": "m"}),
            "offsets_raw": (("band", "mode"), offsets_raw, {"units": "m"}),
            "optical_gain_true": (("band", "mode"), g_true),
            "optical_gain_tracked": (("band", "mode"), g_tracked),
            "over_application": (("mode",), np.where(big, applied / np.where(needed == 0, 1, needed), np.nan)),
            "over_application_predicted": (("mode",), over_pred),
            "chromatic_ncpa_true": (("band", "mode"), true_chrom, {"units": "m"}),
            "chromatic_ncpa_estimate": (("og", "band", "mode"), np.array([estimates[k] for k in estimates]), {"units": "m"}),
        },
        coords={"case": list(CASES), "band": bands, "mode": modes, "og": list(estimates)},
        attrs={"study": "ncpa", "config": config.to_yaml(), "seed": seed},
    )
    return ds, headline


def plot_ncpa(ds: xr.Dataset):
    """Science-path static error per case, over-application vs 1/OG, chromatic NCPA estimate."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 3, figsize=(13, 3.8))
    ax = axes[0]
    err = np.sqrt((ds["science_error"] ** 2).sum("mode")) * 1e9
    ax.bar(range(len(ds["case"])), err.values, color="C0")
    ax.set_xticks(range(len(ds["case"])), [c.replace("_", "\n") for c in ds["case"].values], fontsize=7)
    ax.set_ylabel("science-path static error [nm rms]")
    ax = axes[1]
    ax.plot(ds["mode"], ds["over_application"], "o", ms=3, label="measured (loop null)")
    has_ncpa = np.abs(ds["ncpa"]).max("band") > 0.05 * float(np.abs(ds["ncpa"]).max())
    ax.plot(ds["mode"], ds["over_application_predicted"].where(has_ncpa), "-", lw=1, label="1 / OG (true OG)")
    ax.set_xlabel("KL mode")
    ax.set_ylabel("NCPA correction applied / needed")
    ax.legend(fontsize=7)
    ax = axes[2]
    truth = ds["chromatic_ncpa_true"].values.ravel() * 1e9
    for og in ds["og"].values:
        ax.plot(truth, ds["chromatic_ncpa_estimate"].sel(og=og).values.ravel() * 1e9, ".", ms=3, label=f"g_hat: {og}")
    lim = np.abs(truth).max() * 1.2
    ax.plot([-lim, lim], [-lim, lim], "k-", lw=0.6)
    ax.set_xlabel("true chromatic NCPA [nm]")
    ax.set_ylabel("estimated from per-band reconstructions [nm]")
    ax.legend(fontsize=7)
    fig.tight_layout()
    return fig


@register("ncpa")
def ncpa(out: str | Path, *, size: str = "full", progress=None) -> dict:
    """NCPA study: writes results.nc, figure.png and headline.json into ``out``."""
    cfg, n_frames, n_screens = _system(size)

    def analyse():
        return analyse_ncpa(cfg, n_frames=n_frames, n_screens=n_screens, cache_dir=Path(out) / "cache")

    return run_study(out, "ncpa", analyse, plot_ncpa, progress)


# --------------------------------------------------------------------------- in the reproduction report
@beyond("ncpa", title="Chromatic NCPA, PWFS offsets and optical gains",
        issue="Item 5 (paper Sec. 7.5): static chromatic NCPA in the sensor path, PWFS offsets calibrated on a "
              "diffraction-limited source as at Keck; show the over-application of the offsets under OG < 1 and its "
              "correction with the tracked optical gains, and the chromatic NCPA estimated from the per-band "
              "reconstructions; science-path residual with raw offsets, OG-corrected offsets, the true NCPA removed.")
def report_rows(h: dict) -> list[tuple[str, object, str]]:
    """The headline as the report's table."""
    err, sr, est = h["science_static_error_nm"], h["strehl_k"], h["chromatic_ncpa_estimate_error_nm"]
    og, tr = h["optical_gain_true_mean"], h["optical_gain_tracked_mean"]
    return [
        ("NCPA: achromatic / chromatic part", f"{h['ncpa_achromatic_rms_nm']:.1f} / {h['ncpa_chromatic_rms_nm']:.1f}", "nm rms"),
        ("r0 true / tracked", f"{100 * h['r0_m']:.2f} / {100 * h['r0_tracked_m']:.2f}", "cm"),
        ("optical gains true, " + " / ".join(og), " / ".join(f"{v:.3f}" for v in og.values()), ""),
        ("optical gains tracked, " + " / ".join(tr), " / ".join(f"{v:.3f}" for v in tr.values()), ""),
        ("raw offsets over-applied by (measured / 1/OG)",
         f"{h['over_application_measured']:.3f} / {h['over_application_predicted_1_over_og']:.3f}", "×"),
        ("science-path static error, no offsets", err["no_offsets"], "nm rms"),
        ("science-path static error, raw offsets", err["raw_offsets"], "nm rms"),
        ("science-path static error, offsets / tracked OG", err["og_offsets_tracked"], "nm rms"),
        ("science-path static error, offsets / true OG", err["og_offsets_true"], "nm rms"),
        ("K-band Strehl: no NCPA / raw / tracked-OG offsets",
         f"{sr['no_ncpa']:.4f} / {sr['raw_offsets']:.4f} / {sr['og_offsets_tracked']:.4f}", ""),
        ("chromatic NCPA estimate error: no OG / tracked OG / true OG",
         f"{est['no_og']:.2f} / {est['tracked_og']:.2f} / {est['true_og']:.2f}", "nm rms"),
        ("residual screens", h["n_screens"], ""),
    ]


@goal("ncpa/over_applied", study="ncpa", source="issue #10, item 5 ('show the over-application'; a sign, no number)",
      text="Show the over-application of the offsets under OG < 1 ('NCPA correction is over-applied').",
      rule="met: every band's true optical gain < 1 and the raw offsets' correction is over-applied (measured "
           "factor > 1); otherwise not met")
def _over_applied(headlines: dict[str, dict]) -> Verdict:
    h = headlines["ncpa"]
    og = max(h["optical_gain_true_mean"].values())
    factor = h["over_application_measured"]
    return Verdict("met" if og < 1.0 and factor > 1.0 else "not met",
                   numbers={"largest_true_og": og, "over_application_measured": factor,
                            "predicted_1_over_og": h["over_application_predicted_1_over_og"]})


@goal("ncpa/og_corrected", study="ncpa", source="issue #10, item 5 ('its correction with the tracked optical gains')",
      text="... and its correction with the tracked optical gains.",
      rule="met: offsets scaled by the tracked optical gains leave a smaller science-path static error than the raw "
           "offsets; otherwise not met")
def _og_corrected(headlines: dict[str, dict]) -> Verdict:
    err = headlines["ncpa"]["science_static_error_nm"]
    return Verdict("met" if err["og_offsets_tracked"] < err["raw_offsets"] else "not met",
                   numbers={"raw_offsets_nm": err["raw_offsets"], "og_offsets_tracked_nm": err["og_offsets_tracked"]})
