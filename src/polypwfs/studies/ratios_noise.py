"""Optical-gain ratios with photon noise: least squares vs total least squares, 1 s vs 30 s (H10).

Paper Sec. 5.5, Figs. LSQNoNoise, LSQNoisy, TLSQ and TLSQ_30sec: the OG ratios of Z, Y and J
to H measured by the polychromatic tracker (case 2, G2V star, H = 12.5, r0 = 8 cm, 500 Hz) with

- ``lsq`` without photon noise (paper Eq. least_square_ratio),
- ``lsq`` with photon noise (biased: ``c_poly`` holds the noise of the bands it is regressed on),
- ``tls`` with photon noise (the Deming slope with delta = sigma^2_lambda / sigma^2_lambda0 from
  the propagated photon-noise variance, ``shared/reference/physics_checks.md``),

each compared with the true ratios from the closed-loop PSF (convolutional model) of the same
run, after 1 s and after 30 s of data.

Design. One run per method: the tracker's window (``optical_gain.window``) is longer than the
run, so it never drops a frame (a ring of 8 blocks whose oldest block is zeroed only when a
frame arrives after all 8 are full, ``OpticalGainTracker.update``), and the ratios recorded at
every ``update_period`` are cumulative: the update after 1 s of data is the 1 s estimate, the
last one the 30 s estimate (``save: [og]``). The loop starts open (zero command), so its first
frames hold the whole turbulence at far lower optical gains; the step factory
:func:`settled_compensator` keeps the ``run.settle_time`` frames out of the tracker, and the data
length of an update is ``og_time - settle_time``. Compensation is off: the tracker does not act
on the loop, so the two noisy runs (same seed) are the same loop, with the same truth, and differ
only by the estimator; the polychromatic combination is the equal-weight, uncompensated one (with
noise-optimal weights of correctly compensated bands the LSQ bias would largely vanish, see
``optical_gain/tracking.py``).

Headline per method (``lsq_noise_free``, ``lsq_noisy``, ``tls_noisy``) and data length
(``short``: the first update with at least 1/30 of the long data, the paper's 1 s : 30 s;
``long``: the last update), over the non-reference bands and the radial orders, with the truth
averaged over the modes of each radial order (the tracker pools the modes of an order):

- ``rms_deviation``: rms of (tracked - true) ratio;
- ``bias``: mean of (tracked - true);
- ``roughness``: rms of the order-to-order differences of (tracked - true) over sqrt 2, the
  scatter of the curve about a smooth one ("30 s is much smoother than 1 s").
"""

from __future__ import annotations

import math

import numpy as np
import xarray as xr
import yaml

from ..optics.modes import radial_order_of_mode
from .claims import Verdict, claim

__all__ = ["analyse", "plot", "settled_compensator", "ratio_deviation", "judge_h10", "METHODS"]

METHODS = ("lsq_noise_free", "lsq_noisy", "tls_noisy")
"""The three estimators of the paper's LSQ/TLSQ figures, in the spec's zip order."""

LONG_OVER_SHORT = 30.0
"""The paper's data lengths, 30 s against 1 s."""
BIAS_FACTOR = 2.0
"""H10: LSQ with noise counts as biased when its long-data rms deviation is at least this many
times that of LSQ without noise, TLS as removing the bias when its deviation is at most
1/BIAS_FACTOR of LSQ's (both with noise)."""
SMOOTHER_FACTOR = 0.5
"""H10: long data counts as "much smoother" when the roughness falls to this fraction or less."""


def settled_compensator(system, coords):
    """``hooks.step`` factory: the run's OG compensator, with the tracker fed from the end of
    ``run.settle_time`` on (``track_from``), so that the open-loop start stays out of a window
    that holds the whole run. Everything else as the one :func:`~polypwfs.simulation.loop.run`
    attaches from the configuration."""
    from ..optical_gain.compensation import OpticalGainCompensator

    cfg = system.config
    og = cfg.optical_gain
    truth = system.optical_gain_model() if og.truth_frames > 0 or og.source == "psf" else None
    settle = int(round(cfg.run.settle_time * cfg.control.frame_rate))
    return OpticalGainCompensator(system, system.optical_gain_lut(), truth, n_frames=cfg.n_frames, track_from=settle)


def ratio_deviation(tracked: np.ndarray, truth: np.ndarray, reference: int = -1) -> dict[str, float]:
    """Deviation of tracked OG ratios from the truth, per radial order.

    Parameters
    ----------
    tracked : ndarray, shape (n_band, n_mode)
        Tracked ratios (one value per radial order, repeated over its modes).
    truth : ndarray, shape (n_band, n_mode)
        True ratios g_band / g_reference per mode.
    reference : int
        Reference band (left out).

    Returns
    -------
    dict with ``rms_deviation``, ``bias`` and ``roughness`` (module docstring), dimensionless.
    """
    n_band, n_mode = truth.shape
    orders = radial_order_of_mode(np.arange(n_mode))
    keep = np.ones(n_band, bool)
    keep[reference] = False
    n_order = int(orders.max()) + 1
    valid = np.isfinite(truth)
    total = np.stack([np.bincount(orders, weights=np.where(v, b, 0.0), minlength=n_order) for b, v in zip(truth, valid)])
    count = np.stack([np.bincount(orders, weights=v.astype(float), minlength=n_order) for v in valid])
    t_order = np.full(total.shape, np.nan)
    np.divide(total, count, out=t_order, where=count > 0)
    first = np.searchsorted(orders, np.arange(n_order))
    d = (tracked[:, first] - t_order)[keep]  # (n_band - 1, n_order)
    diff = np.diff(d, axis=1) / math.sqrt(2.0)
    with np.errstate(invalid="ignore"):
        return {
            "rms_deviation": float(np.sqrt(np.nanmean(d**2))),
            "bias": float(np.nanmean(d)),
            "roughness": float(np.sqrt(np.nanmean(diff**2))),
        }


def _settle_time(results: xr.Dataset) -> float:
    from ..sweep.spec import load_spec, reference_config

    spec, root = load_spec(yaml.safe_load(results.attrs["spec"]))
    return float(reference_config(spec, root).run.settle_time)


def _readings(t: np.ndarray, settle: float) -> tuple[int, int]:
    """Indices of the short and long readings of the cumulative estimates at update times t."""
    data = t - settle
    long = int(np.flatnonzero(np.isfinite(data))[-1])
    short = int(np.flatnonzero(data >= data[long] / LONG_OVER_SHORT - 1e-9)[0])
    return short, long


def analyse(results: xr.Dataset) -> dict:
    """The headline: per method the deviations at the short and long readings, and the data
    lengths ``short_s``, ``long_s`` [s]."""
    settle = _settle_time(results)
    t = results["og_time"].values
    out: dict = {}
    for z, name in enumerate(METHODS):
        c = results.isel(zip=z, repeat=0)
        if int(c["status"]) != 0:
            out[name] = {"status": int(c["status"]), "error": str(c["error"].values)}
            continue
        tracked = c["og_ratio_tracked"].values  # (og_time, band, mode)
        valid = np.isfinite(tracked).any(axis=(1, 2))
        short, long = _readings(np.where(valid, t, np.nan), settle)
        truth = c["og_ratio_true"].values
        row = {"status": 0, "method": str(c["optical_gain_method"].item()),
               "photon_noise": bool(c["detector_photon_noise"].item()),
               "magnitude_h": None if not np.isfinite(float(c["source_magnitude"])) else float(c["source_magnitude"]),
               "strehl_k": float(c["strehl_k"]), "ratio_rms_error": float(c["ratio_rms_error"])}
        for label, i in (("short", short), ("long", long)):
            row[f"{label}_s"] = round(float(t[i] - settle), 6)
            row.update({f"{k}_{label}": v for k, v in ratio_deviation(tracked[i], truth).items()})
        out[name] = row
    return out


def plot(results: xr.Dataset):
    """Ratio vs mode for Z/H, Y/H, J/H (columns), short and long data (rows): the truth from the
    PSF (noisy runs: black, noise-free run: grey) and the three estimators."""
    import matplotlib.pyplot as plt

    settle = _settle_time(results)
    t = results["og_time"].values
    bands = [str(b) for b in results["band"].values] if "band" in results.coords else None
    n_band = results.sizes["band"]
    fig, axes = plt.subplots(2, n_band - 1, figsize=(4.2 * (n_band - 1), 6.5), sharex=True, squeeze=False)
    style = {"lsq_noise_free": ("C2", "LSQ, no noise"), "lsq_noisy": ("C3", "LSQ, photon noise"),
             "tls_noisy": ("C0", "TLS, photon noise")}
    span: dict[int, tuple[float, float]] = {}  # truth range per band
    for z, name in enumerate(METHODS):
        c = results.isel(zip=z, repeat=0)
        if int(c["status"]) != 0:
            continue
        tracked, truth = c["og_ratio_tracked"].values, c["og_ratio_true"].values
        valid = np.isfinite(tracked).any(axis=(1, 2))
        readings = _readings(np.where(valid, t, np.nan), settle)
        modes = np.arange(truth.shape[1])
        for row, i in enumerate(readings):
            for b in range(n_band - 1):
                ax = axes[row, b]
                if name == "lsq_noisy":
                    ax.plot(modes, truth[b], "k-", lw=1.2, label="true (PSF), photon noise")
                if name == "lsq_noise_free":
                    ax.plot(modes, truth[b], "-", color="0.6", lw=1.0, label="true (PSF), no noise")
                colour, label = style[name]
                ax.plot(modes, tracked[i, b], ".", ms=2.5, color=colour, label=label)
                ax.set_title(f"{bands[b] if bands else b} / {bands[-1] if bands else 'ref'}, "
                             f"{t[i] - settle:.3g} s of data", fontsize=9)
                if row == 1:
                    ax.set_xlabel("KL mode")
                if b == 0:
                    ax.set_ylabel("optical-gain ratio")
                span[b] = (min(span.get(b, (np.inf,))[0], np.nanmin(truth[b])), max(span.get(b, (0, -np.inf))[1], np.nanmax(truth[b])))
    for ax, b in ((ax, b) for row in axes for b, ax in enumerate(row)):
        # short data can throw TLS far off (a slope from few frames): keep the truth readable
        if b in span:
            ax.set_ylim(max(ax.get_ylim()[0], span[b][0] - 0.6), min(ax.get_ylim()[1], span[b][1] + 0.6))
    axes[0, 0].legend(fontsize=7)
    fig.tight_layout()
    return fig


@claim(
    "H10", studies=("ratios_noise",),
    paper="With photon noise (G star, H = 12.5, r0 = 8 cm) least-squares OG ratios are biased; total least squares "
          "with epsilon = sigma^2_lambda / sigma^2_lambda0 removes the bias; 30 s of data is much smoother than 1 s "
          "(Figs. LSQNoNoise, LSQNoisy, TLSQ, TLSQ_30sec)",
    thresholds=f"on the long (30 s) data: A = LSQ noisy rms deviation >= {BIAS_FACTOR:g} x LSQ noise-free; "
               f"B = TLS noisy rms deviation <= LSQ noisy / {BIAS_FACTOR:g}; C = roughness(long) <= "
               f"{SMOOTHER_FACTOR:g} x roughness(short) for LSQ and TLS with noise. reproduced: A, B and C; partly: "
               "two of A, B, C, or TLS closer to the truth than LSQ with noise and the TLS curve smoother on long "
               "data; otherwise not reproduced",
)
def judge_h10(headlines: dict) -> Verdict:
    h = headlines["ratios_noise"]
    missing = [m for m in METHODS if h.get(m, {}).get("status", 1) != 0]
    if missing:
        return Verdict("not reproduced", notes=[f"failed runs: {', '.join(missing)}"])
    free, lsq, tls = (h[m] for m in METHODS)
    numbers = {
        "lsq_noise_free_rms_long": free["rms_deviation_long"], "lsq_noisy_rms_long": lsq["rms_deviation_long"],
        "tls_noisy_rms_long": tls["rms_deviation_long"], "lsq_noisy_rms_short": lsq["rms_deviation_short"],
        "tls_noisy_rms_short": tls["rms_deviation_short"],
        "tls_roughness_long_over_short": tls["roughness_long"] / tls["roughness_short"],
        "lsq_roughness_long_over_short": lsq["roughness_long"] / lsq["roughness_short"],
        "short_s": tls["short_s"], "long_s": tls["long_s"],
    }
    a = lsq["rms_deviation_long"] >= BIAS_FACTOR * free["rms_deviation_long"]
    b = tls["rms_deviation_long"] * BIAS_FACTOR <= lsq["rms_deviation_long"]
    c = max(numbers["tls_roughness_long_over_short"], numbers["lsq_roughness_long_over_short"]) <= SMOOTHER_FACTOR
    loose = tls["rms_deviation_long"] < lsq["rms_deviation_long"] and numbers["tls_roughness_long_over_short"] < 1
    status = "reproduced" if a and b and c else "partly" if a + b + c >= 2 or loose else "not reproduced"
    notes = [f"A (LSQ biased by noise): {a}; B (TLS removes the bias): {b}; C (long data much smoother): {c}"]
    return Verdict(status, numbers, notes)
