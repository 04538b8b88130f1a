"""Star-colour bias of a single-band PWFS, and its removal by per-band calibration (issue #10.4).

A pyramid read by a detector without energy resolution measures the photon-weighted sum of the
responses of every wavelength it receives. Its interaction matrix therefore depends on the
spectrum of the calibration source, and a reconstructor calibrated on one spectral type
misreads the wavefront of a star of another colour: the modal gain

    g_i = <IM_obs,i, IM_cal,i> / ||IM_cal,i||^2                        (optical-gain convention)

differs from 1 even with a diffraction-limited PSF. With the photon-weighted mixture of the
monochromatic responses ``IM = sum_lambda q_lambda IM_lambda`` (``q`` the photon fractions) and
a per-mode sensitivity ``S_i(lambda) ~ lambda^beta_i`` along a fixed signal direction,

    g_i = sum_lambda q_obs,lambda lambda^beta_i / sum_lambda q_cal,lambda lambda^beta_i
        ~= 1 + beta_i (lambda_obs - lambda_cal) / lambda_cal,          lambda_x = sum q_x,lambda lambda

so the bias is the shift of the effective wavelength times the logarithmic slope of the
sensitivity: ``beta ~= -1`` above the modulation radius (a phase sensor: signal per radian
achromatic, per metre ~ 1/lambda), ``beta ~= 0`` well inside it (a slope sensor, achromatic in
OPD). A redder star (longer effective wavelength) is under-read at high order.

The polychromatic sensor calibrates each colour band separately; the residual bias is then the
shift of the effective wavelength *inside* each band, an order of magnitude smaller. With an
MKID (MEC energy resolution) a band also collects the neighbouring bands' leaked photons, in a
proportion that depends on the star's colour; that is computed too (``gain_poly_mkid``).

Everything here is computed from the per-wavelength intensities of one pyramid (the engine's
batched propagation), mixed into band frames with the photon weights of each spectral type
(:func:`~polypwfs.spectral.photometry.subwavelength_weights`), through an ideal photon counter.
"""

from __future__ import annotations

from pathlib import Path
from typing import Sequence

import numpy as np
import xarray as xr

from ..config import DetectorConfig, SystemConfig, load_preset
from ..optical_gain.convolutional import optical_gain
from ..optical_gain.lut import sensor_reference_wavelength
from ..reconstruction.calibration import reconstructors
from ..spectral.bands import resolve_bands
from ..spectral.photometry import photon_rate, subwavelength_weights
from ..wfs.mkid import MKIDArray
from ..wfs.pyramid import Pyramid, PyramidSignal
from . import register
from .claims import Verdict
from .goals import beyond, goal
from .products import run_study

__all__ = [
    "SPECTRAL_TYPES",
    "spectral_mixing",
    "mixed_interaction_matrices",
    "colour_gains",
    "sensitivity_slope",
    "analyse_star_colour",
    "star_colour",
]

SPECTRAL_TYPES = ("A0V", "F0V", "G2V", "K0V", "K5V", "M0V", "M5V")
"""Dwarf types of the study, blue to red."""


def spectral_mixing(
    spectral_types: Sequence[str], bands, per_band: int
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Photon fractions of each spectral type on the sub-wavelength grid of the bands.

    Parameters
    ----------
    spectral_types : sequence of str, length n_type
    bands : sequence of Band, length n_band
    per_band : int
        Sub-wavelengths per band (equal-width sub-intervals, their midpoints).

    Returns
    -------
    wavelengths : ndarray, shape (n_wavelength,) [m], n_wavelength = n_band * per_band, sorted
    band_index : ndarray of int, shape (n_wavelength,)
    fractions : ndarray, shape (n_type, n_wavelength)
        Fraction of the star's photons (over all bands) at each sub-wavelength; rows sum to 1.
    """
    rows = []
    for st in spectral_types:
        wl, w = subwavelength_weights(st, bands, per_band)  # (n_band, per_band) each
        rate = photon_rate(st, 10.0, "H", bands, collecting_area_m2=1.0, throughput=1.0)  # (n_band,)
        q = (w * rate[:, None]).ravel()
        rows.append(q / q.sum())
    band_index = np.repeat(np.arange(len(bands)), per_band)
    return wl.ravel(), band_index, np.array(rows)


def mixed_interaction_matrices(
    pyramid: Pyramid,
    maps: np.ndarray,
    amplitude: float,
    mixing: np.ndarray,
    *,
    signal: str = "intensities",
    batch: int = 8,
) -> np.ndarray:
    """Push-pull interaction matrices of frames that mix the pyramid's wavelengths.

    Frame ``m`` is ``F_m = sum_lambda mixing[m, lambda] I_lambda`` (an ideal photon counter
    receiving the photon fractions ``mixing[m]``); its signal is the pyramid signal of that
    frame (:class:`~polypwfs.wfs.pyramid.PyramidSignal`, reference = the mixed flat-wavefront
    frame). One propagation per mode and sign serves every mixture.

    Parameters
    ----------
    pyramid : Pyramid
    maps : ndarray, shape (n_mode, n_res, n_res)
        Unit-rms modal maps.
    amplitude : float
        Push-pull amplitude [m rms].
    mixing : ndarray, shape (n_mix, n_wavelength)
        Non-negative photon weights of each frame.
    signal : {"intensities", "slopes"}
    batch : int
        Modes per propagation call.

    Returns
    -------
    ndarray, shape (n_mix, n_signal, n_mode)
        Signal per metre rms.
    """
    mixing = np.asarray(mixing, dtype=float)
    ref = np.einsum("ml,lyx->myx", mixing, pyramid.reference_intensities)
    sig = PyramidSignal(pyramid, ref, kind=signal)
    cols = []
    for start in range(0, maps.shape[0], batch):
        block = maps[start : start + batch]
        nb = block.shape[0]
        inten = pyramid.intensities(np.concatenate([block, -block]) * amplitude)  # (2nb, n_wl, ny, nx)
        s = sig.compute(np.einsum("ml,blyx->bmyx", mixing, inten))  # (2nb, n_mix, n_signal)
        cols.append((s[:nb] - s[nb:]) / (2 * amplitude))
    return np.ascontiguousarray(np.moveaxis(np.concatenate(cols), 0, -1))


def colour_gains(im: np.ndarray) -> np.ndarray:
    """Modal gains of every (calibration, observation) pair of interaction matrices.

    Parameters
    ----------
    im : ndarray, shape (n_type, ..., n_signal, n_mode)
        Interaction matrices measured with each source spectrum.

    Returns
    -------
    ndarray, shape (n_type_cal, n_type_obs, ..., n_mode)
        ``g[c, o] = <IM_o, IM_c> / ||IM_c||^2`` per mode (1 on the diagonal).
    """
    return optical_gain(im[None, :], im[:, None])


def sensitivity_slope(im_mono: np.ndarray, wavelengths: np.ndarray) -> np.ndarray:
    """Logarithmic slope ``beta = d ln S / d ln lambda`` of each mode's sensitivity.

    ``S_i(lambda) = ||IM_lambda,i||`` of monochromatic interaction matrices; least-squares slope
    of ln S against ln lambda.

    Parameters
    ----------
    im_mono : ndarray, shape (n_wavelength, n_signal, n_mode)
    wavelengths : ndarray, shape (n_wavelength,) [m]

    Returns
    -------
    ndarray, shape (n_mode,)
    """
    ln_s = np.log(np.linalg.norm(im_mono, axis=-2))  # (n_wl, n_mode)
    x = np.log(wavelengths) - np.log(wavelengths).mean()
    return (x @ (ln_s - ln_s.mean(axis=0))) / (x @ x)


def _system(size: str) -> SystemConfig:
    from . import IDEAL_NOISE_FREE

    if size == "ci":
        # half the demo's pupil sampling: 40 px, 10 px per pupil image, 45 modes (radial orders <= 8)
        return load_preset("demo").updated(**{
            **IDEAL_NOISE_FREE, "telescope.resolution": 40, "pyramid.n_pixels": 10, "dm.n_actuators": 11, "dm.n_modes": 45,
        })
    return load_preset("demo").updated(**IDEAL_NOISE_FREE)


def analyse_star_colour(
    config: SystemConfig,
    spectral_types: Sequence[str] = SPECTRAL_TYPES,
    *,
    per_band: int = 4,
    calibration_type: str = "A0V",
) -> tuple[xr.Dataset, dict]:
    """Modal gain errors of a broadband single-band sensor and of the per-band sensor.

    The broadband sensor receives the configuration's bands (e.g. Z+Y+J+H through the same
    dichroic) on a detector without energy resolution; the polychromatic sensor counts each
    band separately and combines the per-band reconstructions with equal weights.

    Returns
    -------
    dataset : xr.Dataset
        ``gain_broadband (calibration, observation, mode)``, ``gain_band (calibration,
        observation, band, mode)``, ``gain_poly (calibration, observation, mode)``, ``gain_poly_mkid`` (the same through the
        MEC MKID's band assignment),
        ``gain_predicted (calibration, observation, mode)`` (power-law expectation),
        ``beta (mode)``, ``effective_wavelength (spectral_type)`` [m], ``radial_order (mode)``.
    headline : dict
    """
    from ..optics.dm import DeformableMirror
    from ..optics.modes import kl_basis
    from ..optics.pupil import pupil_from_config

    tel, pyr = config.telescope, config.pyramid
    bands = resolve_bands(pyr.bands, colour_case=pyr.colour_case)
    spectral_types = tuple(spectral_types)
    if calibration_type not in spectral_types:
        raise ValueError(f"calibration_type: {calibration_type!r} must be one of the spectral types {spectral_types}")
    wl, band_index, q = spectral_mixing(spectral_types, bands, per_band)  # q (n_type, n_wl)
    pupil = pupil_from_config(tel)
    basis = kl_basis(DeformableMirror.from_config(config.dm, tel, pupil), config.atmosphere.r0, config.atmosphere.L0, config.dm.n_modes)
    pyramid = Pyramid(
        pupil, wl, n_pixels=pyr.n_pixels, modulation=pyr.modulation,
        modulation_wavelength=sensor_reference_wavelength(config),
        samples_per_pixel=pyr.samples_per_pixel, pupil_separation=pyr.pupil_separation,
        field_stop=pyr.field_stop, precision="double",
    )
    n_type, n_band, n_wl = len(spectral_types), len(bands), wl.size
    in_band = (band_index[None, :] == np.arange(n_band)[:, None]).astype(float)  # (n_band, n_wl)
    # an MKID's band assignment (QE and the leakage of its energy resolution, MEC parameters):
    # a photon of wavelength lambda counts in band b with probability M[b, lambda]
    mkid = MKIDArray.from_config(
        DetectorConfig(kind="mkid", preset="mec", photon_noise=False), bands, wl, pyramid.detector_shape, np.random.default_rng(0)
    ).response_matrix  # (n_band, n_wl)
    mixing = np.concatenate([
        q,                                                           # broadband, per type
        (q[:, None, :] * in_band[None]).reshape(-1, n_wl),           # ideal counter, per type and band
        (q[:, None, :] * mkid[None]).reshape(-1, n_wl),              # MKID, per type and band
        np.eye(n_wl),                                                # monochromatic
    ])
    try:
        im = mixed_interaction_matrices(pyramid, basis.maps(), config.control.calibration_amplitude, mixing, signal=pyr.signal)
    finally:
        pyramid.close()
    im_broad = im[:n_type]  # (n_type, n_sig, n_mode)
    im_band = im[n_type : n_type + n_type * n_band].reshape((n_type, n_band) + im.shape[1:])
    im_mkid = im[n_type + n_type * n_band : n_type + 2 * n_type * n_band].reshape((n_type, n_band) + im.shape[1:])
    im_mono = im[n_type + 2 * n_type * n_band :]

    g_broad = colour_gains(im_broad)  # (cal, obs, mode)
    g_band = colour_gains(im_band)  # (cal, obs, band, mode)
    g_poly = g_band.mean(axis=2)  # equal weights, no OG compensation: c_poly = mean_b c_b
    g_mkid = colour_gains(im_mkid).mean(axis=2)
    # least-squares reconstructors too: the gain the loop sees is diag(R_cal IM_obs)
    r_broad = reconstructors(im_broad)
    g_broad_lsq = np.einsum("cms,osm->com", r_broad, im_broad)
    beta = sensitivity_slope(im_mono, wl)
    lam_eff = q @ wl  # photon-weighted mean wavelength (n_type,)
    # power-law sensitivity S_i ~ lambda^beta_i mixed with each spectrum's photon fractions
    mean_s = q @ (wl[:, None] / wl.mean()) ** beta[None, :]  # (n_type, n_mode)
    g_pred = mean_s[None, :, :] / mean_s[:, None, :]

    radial = np.asarray(basis.radial_order)
    high = radial >= 2 * int(np.ceil(pyr.modulation)) + 2  # well above the modulation radius at Z
    ic, io = spectral_types.index(calibration_type), n_type - 1
    err = lambda g: g[ic, io] - 1.0  # noqa: E731
    headline = {
        "calibration_type": calibration_type,
        "observed_type": spectral_types[io],
        "effective_wavelength_nm": {t: float(lam_eff[i] * 1e9) for i, t in enumerate(spectral_types)},
        "broadband_gain_error_high_order": float(err(g_broad)[high].mean()),
        "broadband_gain_error_low_order": float(err(g_broad)[radial <= 2].mean()),
        "broadband_gain_error_max_abs": float(np.abs(err(g_broad)).max()),
        "broadband_gain_error_predicted_high_order": float(err(g_pred)[high].mean()),
        "broadband_lsq_gain_error_high_order": float(err(g_broad_lsq)[high].mean()),
        "beta_high_order": float(beta[high].mean()),
        "beta_low_order": float(beta[radial <= 2].mean()),
        "polychromatic_gain_error_high_order": float(err(g_poly)[high].mean()),
        "polychromatic_gain_error_max_abs": float(np.abs(err(g_poly)).max()),
        "mkid_polychromatic_gain_error_high_order": float(err(g_mkid)[high].mean()),
        "mkid_polychromatic_gain_error_max_abs": float(np.abs(err(g_mkid)).max()),
        "per_band_gain_error_max_abs": {b.name: float(np.abs(err(g_band)[k]).max()) for k, b in enumerate(bands)},
        "n_modes": int(basis.n_modes),
        "high_order_modes": int(high.sum()),
        "wavelengths_per_band": int(per_band),
    }
    coords = {
        "calibration": list(spectral_types), "observation": list(spectral_types),
        "band": [b.name for b in bands], "mode": np.arange(basis.n_modes),
    }
    ds = xr.Dataset(
        {
            "gain_broadband": (("calibration", "observation", "mode"), g_broad),
            "gain_broadband_lsq": (("calibration", "observation", "mode"), g_broad_lsq),
            "gain_band": (("calibration", "observation", "band", "mode"), g_band),
            "gain_poly": (("calibration", "observation", "mode"), g_poly),
            "gain_poly_mkid": (("calibration", "observation", "mode"), g_mkid),
            "gain_predicted": (("calibration", "observation", "mode"), g_pred),
            "beta": (("mode",), beta),
            "radial_order": (("mode",), radial),
            "effective_wavelength": (("spectral_type",), lam_eff, {"units": "m"}),
            "wavelength": (("wavelength",), wl, {"units": "m"}),
            "photon_fraction": (("spectral_type", "wavelength"), q),
        },
        coords={**coords, "spectral_type": list(spectral_types)},
        attrs={"study": "star_colour", "config": config.to_yaml(), "calibration_type": calibration_type},
    )
    return ds, headline


def plot_star_colour(ds: xr.Dataset):
    """Gain error vs mode for each observed type (calibrated on the study's calibration type)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    cal = ds.attrs["calibration_type"]
    fig, axes = plt.subplots(1, 2, figsize=(10, 3.8), sharey=True)
    cmap = plt.get_cmap("coolwarm")
    types = list(ds["observation"].values)
    for k, t in enumerate(types):
        c = cmap(k / max(len(types) - 1, 1))
        axes[0].plot(ds["mode"], ds["gain_broadband"].sel(calibration=cal, observation=t) - 1, color=c, label=t)
        axes[1].plot(ds["mode"], ds["gain_poly"].sel(calibration=cal, observation=t) - 1, color=c, label=t)
    axes[1].plot(ds["mode"], ds["gain_poly_mkid"].sel(calibration=cal, observation=types[-1]) - 1, "k--", lw=1, label=f"{types[-1]}: MKID (MEC)")
    axes[1].legend(fontsize=7)
    axes[0].plot(ds["mode"], ds["gain_predicted"].sel(calibration=cal, observation=types[-1]) - 1, "k--", lw=1, label=f"{types[-1]}: power law")
    axes[0].set_title(f"single broadband band, calibrated on {cal}")
    axes[1].set_title(f"per-band calibration ({', '.join(ds['band'].values)})")
    for ax in axes:
        ax.axhline(0, color="0.6", lw=0.8)
        ax.set_xlabel("KL mode")
    axes[0].set_ylabel("modal gain error g - 1")
    axes[0].legend(fontsize=7, ncol=2)
    fig.tight_layout()
    return fig


@register("star_colour")
def star_colour(out: str | Path, *, size: str = "full", progress=None) -> dict:
    """Star-colour bias study: writes results.nc, figure.png and headline.json into ``out``."""
    return run_study(out, "star_colour", lambda: analyse_star_colour(_system(size), per_band=2 if size == "ci" else 4), plot_star_colour, progress)


# --------------------------------------------------------------------------- in the reproduction report
@beyond("star_colour", title="Star-colour bias of a single-band PWFS, removed by per-band calibration",
        issue="Item 4 (paper Sec. 2): a broadband single-band sensor calibrated on one spectral type observing "
              "another (A0V to M5V): the modal gain error; then show that the polychromatic sensor's per-band "
              "calibration removes it.")
def report_rows(h: dict) -> list[tuple[str, object, str]]:
    """The headline as the report's table."""
    lam = h["effective_wavelength_nm"]
    cal, obs = h["calibration_type"], h["observed_type"]
    return [
        ("calibrated on / observing", f"{cal} / {obs}", ""),
        ("photon-weighted wavelength", f"{lam[cal]:.0f} / {lam[obs]:.0f}", "nm"),
        ("broadband sensor: modal gain error, high order", 100 * h["broadband_gain_error_high_order"], "%"),
        ("broadband sensor: power-law expectation, high order", 100 * h["broadband_gain_error_predicted_high_order"], "%"),
        ("broadband sensor: modal gain error, low order", 100 * h["broadband_gain_error_low_order"], "%"),
        ("broadband sensor: largest |error| over the modes", 100 * h["broadband_gain_error_max_abs"], "%"),
        ("per-band calibration: error, high order", 100 * h["polychromatic_gain_error_high_order"], "%"),
        ("per-band calibration: largest |error| over the modes", 100 * h["polychromatic_gain_error_max_abs"], "%"),
        ("per-band, through the MEC MKID's band assignment: largest |error|",
         100 * h["mkid_polychromatic_gain_error_max_abs"], "%"),
        ("modes (high order) / wavelengths per band", f"{h['n_modes']} ({h['high_order_modes']}) / {h['wavelengths_per_band']}", ""),
    ]


@goal("star_colour/per_band_removes", study="star_colour",
      source="issue #10, item 4 ('removes it'; reading it as a tenfold reduction is our decision, docs/star-colour.md)",
      text="Show that the polychromatic sensor's per-band calibration removes the star-colour gain error.",
      rule="met: the per-band calibration's largest modal gain error (over every mode) is below a tenth of the "
           "broadband sensor's; otherwise not met")
def _removes(headlines: dict[str, dict]) -> Verdict:
    h = headlines["star_colour"]
    poly, broad = h["polychromatic_gain_error_max_abs"], h["broadband_gain_error_max_abs"]
    return Verdict("met" if poly < 0.1 * broad else "not met",
                   numbers={"per_band_max_abs_error": poly, "broadband_max_abs_error": broad, "reduction": broad / poly if poly else None})
