"""Pyramid glass and pupil dispersion, registration and oversampling, chromatic super-resolution
(issue #10, items 3 and 3b; paper Sec. 2 "Reduced pupil constraints", Sec. 7.4 "Pupil
registration").

Three parts, all noise-free responses and exact photon-noise propagation
(:mod:`polypwfs.studies.pwfs_response`), sensitivity = ``1 / sqrt(var N)``:

``glass``
    The pupil-image separation follows the faces' deviation (``image_offsets``), so the pupils
    of different wavelengths land at different places. A single-band detector sums them all
    (one band 800-1800 nm, smeared pupils); an MKID separates them into Z, Y, J, H (each band
    smeared only over its own width). Sensitivity of each mode relative to an achromatic
    pyramid with the same detector, for N-BK7, fused silica and a CaF2/N-F2 double pyramid
    whose second apex minimises the image-position spread over 800-1800 nm.
``registration``
    Pupil images shifted by 0-0.5 detector pixel (``pupil_shift``, outwards on both axes, the
    worst case for slopes), one wavelength (H), slopes and full-frame intensities, with the
    nominal pixels and with 2x oversampling (twice the pixels across the pupil, same photons).
``superresolution``
    Fourier modes ``cos``/``sin(2 pi k x / D)`` from 0.5 to 1.5 times the pixel Nyquist
    frequency ``k_N = n_pixels / 2``, reconstructed jointly from Z, Y, J, H; with an achromatic
    pyramid every band samples the pupil at the same points and a mode above ``k_N`` is the
    alias of one below; a dispersive pyramid (N-SF11, separation chosen for ~0.5 px between Z
    and H) samples each band at its own sub-pixel offset.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import xarray as xr
from scipy.optimize import minimize_scalar

from ..config import load_preset
from ..optics.dm import DeformableMirror
from ..optics.glass import get_glass, prism_stack_deviation
from ..optics.modes import kl_basis
from ..optics.pupil import pupil_from_config
from ..spectral.bands import get_band
from ..wfs.pyramid import Pyramid, PyramidSignal
from . import register
from ..io import save_dataset
from .goals import beyond
from .products import write_products
from .pwfs_response import BandedPyramid, modal_noise, signal_jacobian

__all__ = ["pupil_dispersion", "sensitivities", "double_pyramid_apex", "glass_part", "registration_part", "headline",
           "superresolution_part", "SIZES"]

SIZES = {
    # resolution, pixels per pupil image, DM actuators, KL modes, sub-wavelengths per band
    "ci": dict(resolution=40, n_pixels=10, n_actuators=11, n_modes=40, per_band=2),
    "full": dict(resolution=80, n_pixels=20, n_actuators=21, n_modes=100, per_band=3),
}
BANDS = ("Z", "Y", "J", "H")
APEX = np.radians(5.0)
AMPLITUDE = 5e-9  # push-pull [m rms]


def double_pyramid_apex(glass_1: str, glass_2: str, apex_1: float, band: tuple[float, float] = (800e-9, 1800e-9),
                        reference_wavelength: float = 1.3e-6) -> float:
    """Second apex [rad] of a double pyramid that minimises the peak-to-valley of the relative
    deviation ``delta(lambda) / delta(lambda_ref)`` over ``band`` (so of the pupil-image
    position), searched between 0 and the apex that would cancel the deviation."""
    wl = np.linspace(band[0], band[1], 41)
    g1, g2 = get_glass(glass_1), get_glass(glass_2)

    def spread(ratio: float) -> float:
        d = prism_stack_deviation([g1, g2], [apex_1, -ratio * apex_1], np.append(wl, reference_wavelength))
        return float(np.ptp(d[:-1] / d[-1]))

    limit = 0.95 * (g1.index(reference_wavelength) - 1) / (g2.index(reference_wavelength) - 1)
    best = minimize_scalar(spread, bounds=(0.0, limit), method="bounded", options={"xatol": 1e-8})
    return float(best.x * apex_1)


def sensitivities(bp: BandedPyramid, maps: np.ndarray, kind: str, photon_fractions: np.ndarray | None = None,
                  valid: np.ndarray | None = None) -> np.ndarray:
    """Sensitivity ``1 / sqrt(var N)`` [m^-1] of each mode for the joint reconstruction of the
    bands of ``bp`` (module docstring of :mod:`pwfs_response`), shape (n_mode,).

    ``valid`` (ny, nx) overrides the full-frame footprint, so that sensors are compared on the
    same detector pixels (a footprint grows with the images' spread by its partly lit edge
    pixels, which carry signal: +0.4% of sensitivity for the double pyramid's 0.001 px of spread)."""
    ref = bp.frames(np.zeros((1,) + maps.shape[1:]))[0]  # (n_band, ny, nx)
    sig = PyramidSignal(bp.pyramid, ref, kind=kind)
    if valid is not None and kind == "intensities":
        sig.valid = valid
        sig.reference = np.zeros(ref.shape[:-2] + (sig.n_signals,))
        sig.reference = sig.compute(ref)
    im = bp.interaction(maps, AMPLITUDE, sig)  # (n_band, n_signal, n_mode)
    n_band = ref.shape[0]
    fr = np.full(n_band, 1.0 / n_band) if photon_fractions is None else photon_fractions
    jac = [signal_jacobian(sig, ref[b]) for b in range(n_band)]
    var = modal_noise([im[b] for b in range(n_band)], jac, [ref[b].ravel() for b in range(n_band)], fr)
    return 1.0 / np.sqrt(var)


def _setup(size: str):
    s = SIZES[size]
    from . import IDEAL_NOISE_FREE

    cfg = load_preset("demo").updated(**{
        **IDEAL_NOISE_FREE, "telescope.resolution": s["resolution"], "pyramid.n_pixels": s["n_pixels"],
        "dm.n_actuators": s["n_actuators"], "dm.n_modes": s["n_modes"],
    })
    pupil = pupil_from_config(cfg.telescope)
    basis = kl_basis(DeformableMirror.from_config(cfg.dm, cfg.telescope, pupil), cfg.atmosphere.r0, cfg.atmosphere.L0, cfg.dm.n_modes)
    return s, cfg, pupil, basis


def _pyramid(pupil, wavelengths, n_pixels, **kw) -> Pyramid:
    return Pyramid(pupil, wavelengths, n_pixels=n_pixels, modulation=3.0, modulation_wavelength=get_band("Z").centre_m,
                   samples_per_pixel=2, precision="double", n_threads=1, **kw)


def glass_part(size: str = "ci") -> xr.Dataset:
    """Sensitivity of every KL mode, glass x detector, relative to the achromatic pyramid."""
    s, cfg, pupil, basis = _setup(size)
    maps = basis.maps()
    wls, idx = [], []
    for i, name in enumerate(BANDS):
        w, _ = get_band(name).sample_wavelengths(s["per_band"])
        wls.append(w)
        idx.append(np.full(w.size, i))
    wl, band_of = np.concatenate(wls), np.concatenate(idx)
    flat = np.full(wl.size, 1.0)
    detectors = {
        "single": (np.zeros(wl.size, int), flat / wl.size),
        "mkid": (band_of, flat / s["per_band"]),
    }
    apex_2 = double_pyramid_apex("CaF2", "N-F2", APEX)
    glasses = {
        "achromatic": {},
        "N-BK7": {"glass": "N-BK7", "apex_angle": APEX},
        "fused_silica": {"glass": "fused_silica", "apex_angle": APEX},
        "double_CaF2_NF2": {"glass": "CaF2", "apex_angle": APEX, "second_glass": "N-F2", "second_apex_angle": apex_2},
    }
    sens = np.zeros((len(glasses), len(detectors), basis.n_modes))
    spread = np.zeros(len(glasses))
    relative = np.zeros(len(glasses))
    pyramids = [_pyramid(pupil, wl, s["n_pixels"], glass_reference_wavelength=1.3e-6, **kw) for kw in glasses.values()]
    common = np.logical_or.reduce([p.pupil_footprint() for p in pyramids])  # the same pixels for every glass
    for i, pyr in enumerate(pyramids):
        spread[i] = np.ptp(pyr.image_offsets) * s["n_pixels"]
        relative[i] = np.ptp(pyr.image_offsets) / pyr.geometry.image_offset
        for j, (bi, w) in enumerate(detectors.values()):
            sens[i, j] = sensitivities(BandedPyramid(pyr, bi, w), maps, "intensities", valid=common)
    return xr.Dataset(
        {
            "sensitivity": (("glass", "detector", "mode"), sens, {"units": "m^-1", "long_name": "1/sqrt(var N)"}),
            "relative_sensitivity": (("glass", "detector", "mode"), sens / sens[:1], {"long_name": "vs achromatic pyramid"}),
            "pupil_spread_px": (("glass",), spread, {"long_name": "ptp of the pupil-image position over the simulated wavelengths [px]"}),
            "pupil_spread_relative": (("glass",), relative, {"long_name": "ptp of c(lambda) / c_ref"}),
            "radial_order": (("mode",), basis.radial_order),
        },
        coords={"glass": list(glasses), "detector": list(detectors), "mode": np.arange(basis.n_modes)},
        attrs={"apex_angle_deg": float(np.degrees(APEX)), "double_second_apex_deg": float(np.degrees(apex_2)),
               "n_pixels": s["n_pixels"], "wavelengths_per_band": s["per_band"]},
    )


def registration_part(size: str = "ci", shifts: tuple[float, ...] = (0.0, 0.1, 0.2, 0.3, 0.4, 0.5)) -> xr.Dataset:
    """Sensitivity vs pupil mis-registration [nominal pixels], slopes/intensities, oversampling 1/2."""
    s, cfg, pupil, basis = _setup(size)
    maps = basis.maps()
    wl = np.array([get_band("H").centre_m])
    one = (np.zeros(1, int), np.ones(1))
    sens = np.zeros((2, 2, len(shifts), basis.n_modes))
    for o, over in enumerate((1, 2)):
        for k, kind in enumerate(("slopes", "intensities")):
            for i, shift in enumerate(shifts):
                pyr = _pyramid(pupil, wl, s["n_pixels"] * over, pupil_separation=4 * over, pupil_shift=shift * over)
                sens[o, k, i] = sensitivities(BandedPyramid(pyr, *one), maps, kind)
    return xr.Dataset(
        {
            "sensitivity": (("oversampling", "signal", "shift", "mode"), sens, {"units": "m^-1"}),
            "relative_sensitivity": (("oversampling", "signal", "shift", "mode"), sens / sens[:, :, :1],
                                     {"long_name": "vs the registered pupils (same sampling and signal)"}),
            "radial_order": (("mode",), basis.radial_order),
        },
        coords={"oversampling": [1, 2], "signal": ["slopes", "intensities"], "shift": list(shifts), "mode": np.arange(basis.n_modes)},
        attrs={"shift_units": "nominal detector pixels", "wavelength_m": float(wl[0])},
    )


def fourier_maps(pupil: np.ndarray, frequencies: np.ndarray) -> np.ndarray:
    """Unit-rms, piston-free ``cos``/``sin(2 pi k x / D)`` maps, shape (2 n_freq, N, N)."""
    n = pupil.shape[0]
    x = (np.arange(n) + 0.5) / n - 0.5
    lit = pupil > 0
    out = []
    for k in frequencies:
        for fn in (np.cos, np.sin):
            m = np.broadcast_to(fn(2 * np.pi * k * x)[None, :], pupil.shape) * lit
            m = m - m[lit].mean() * lit
            out.append(m / np.sqrt(np.mean(m[lit] ** 2)))
    return np.array(out)


def superresolution_part(size: str = "ci") -> xr.Dataset:
    """Joint Z+Y+J+H reconstruction of Fourier modes below and above the pixel Nyquist frequency."""
    s, cfg, pupil, _ = _setup(size)
    n_px = s["n_pixels"]
    k_nyq = n_px / 2
    freqs = np.round(k_nyq * np.array([0.5, 0.7, 0.9, 1.1, 1.3, 1.5]), 3)
    maps = fourier_maps(pupil, freqs)
    wl = np.array([get_band(b).centre_m for b in BANDS])
    # separation such that the N-SF11 dispersion moves the images by ~0.5 px between Z and H
    d = prism_stack_deviation(["N-SF11"], [APEX], np.append(wl, 1.3e-6))
    half_sep = 0.5 / ((d[0] - d[-2]) / d[-1])  # image-centre distance from the axis [px] giving 0.5 px
    gap = int(2 * np.ceil(max(2 * half_sep - n_px, 4) / 2))  # even gap: images at (n_px + gap) / 2 px
    cases = {
        "achromatic": {},
        "N-SF11": {"glass": "N-SF11", "apex_angle": APEX, "glass_reference_wavelength": 1.3e-6},
    }
    joint = np.zeros((len(cases), maps.shape[0]))
    single = np.zeros((len(cases), len(BANDS), maps.shape[0]))
    shifts = np.zeros((len(cases), len(BANDS)))
    for i, kw in enumerate(cases.values()):
        pyr = _pyramid(pupil, wl, n_px, pupil_separation=gap, **kw)
        shifts[i] = (pyr.image_offsets - pyr.image_offsets[0]) * n_px
        bp = BandedPyramid(pyr, np.arange(len(BANDS)), np.ones(len(BANDS)))
        joint[i] = sensitivities(bp, maps, "intensities")
        for b in range(len(BANDS)):  # the same band alone (same image position: same reference)
            one = BandedPyramid(_pyramid(pupil, wl[b : b + 1], n_px, pupil_separation=gap, **kw), np.zeros(1, int), np.ones(1))
            single[i, b] = sensitivities(one, maps, "intensities")
    mode_k = np.repeat(freqs, 2)
    return xr.Dataset(
        {
            "joint_sensitivity": (("pyramid", "mode"), joint, {"units": "m^-1", "long_name": "Z+Y+J+H joint, 1/4 of the photons each"}),
            "band_sensitivity": (("pyramid", "band", "mode"), single, {"units": "m^-1", "long_name": "one band alone, all photons"}),
            "image_shift_px": (("pyramid", "band"), shifts, {"long_name": "pupil-image position relative to Z [px]"}),
            "frequency": (("mode",), mode_k, {"units": "cycles per pupil"}),
        },
        coords={"pyramid": list(cases), "band": list(BANDS), "mode": np.arange(maps.shape[0])},
        attrs={"nyquist_cycles_per_pupil": k_nyq, "pupil_separation_px": gap, "n_pixels": n_px},
    )


def _high(ds: xr.Dataset) -> np.ndarray:
    order = ds["radial_order"].values
    return order >= np.quantile(order, 2 / 3)


def _figure(g: xr.Dataset, r: xr.Dataset, sr: xr.Dataset):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(1, 3, figsize=(15, 4.2))
    for glass in g.glass.values[1:]:
        for det, ls in (("single", "-"), ("mkid", "--")):
            ax[0].plot(g.mode, g.relative_sensitivity.sel(glass=glass, detector=det), ls, label=f"{glass}, {det}")
    ax[0].set(xlabel="KL mode", ylabel="sensitivity / achromatic", title="pyramid glass: dispersed pupils")
    ax[0].legend(fontsize=7)
    hi = _high(r)
    for over in r.oversampling.values:
        for sig, ls in (("slopes", "-"), ("intensities", "--")):
            ax[1].plot(r["shift"], r.relative_sensitivity.sel(oversampling=over, signal=sig)[:, hi].mean("mode"), ls + "o",
                       label=f"{sig}, oversampling {over}")
    ax[1].set(xlabel="mis-registration [pixel]", ylabel="high-order sensitivity (rel.)", title="pupil registration")
    ax[1].legend(fontsize=7)
    k = sr.frequency.values / sr.attrs["nyquist_cycles_per_pupil"]
    for p in sr.pyramid.values:
        ax[2].semilogy(k, sr.joint_sensitivity.sel(pyramid=p), "o-", label=f"joint Z+Y+J+H, {p}")
    ax[2].semilogy(k, sr.band_sensitivity.sel(pyramid="achromatic", band="H"), "k:", label="H alone")
    ax[2].axvline(1.0, color="grey", lw=0.5)
    ax[2].set(xlabel="k / k_Nyquist(pixel)", ylabel="sensitivity [1/m]", title="chromatic super-resolution")
    ax[2].legend(fontsize=7)
    fig.tight_layout()
    return fig


def headline(g: xr.Dataset, r: xr.Dataset, sr: xr.Dataset) -> dict:
    """Headline numbers of the three parts."""
    hi_g, hi_r = _high(g), _high(r)
    rel = g.relative_sensitivity[:, :, hi_g].mean("mode")
    k = sr.frequency.values / sr.attrs["nyquist_cycles_per_pupil"]
    above, below = k > 1, (k < 1) & (k > 0.8)
    out = {
        "glass_high_order_relative_sensitivity": {
            str(gl): {str(d): float(rel.sel(glass=gl, detector=d)) for d in g.detector.values} for gl in g.glass.values
        },
        "pupil_spread_px": {str(gl): float(v) for gl, v in zip(g.glass.values, g.pupil_spread_px.values)},
        "pupil_spread_relative": {str(gl): float(v) for gl, v in zip(g.glass.values, g.pupil_spread_relative.values)},
        "pupil_spread_px_paper_geometry_27px": {str(gl): 27.0 * float(v) for gl, v in zip(g.glass.values, g.pupil_spread_relative.values)},
        "registration_high_order_relative_sensitivity_at_0.5px": {
            f"{sig}_oversampling{o}": float(r.relative_sensitivity.sel(oversampling=o, signal=sig, shift=float(r["shift"][-1]))[hi_r].mean())
            for o in r.oversampling.values for sig in r.signal.values
        },
        "superresolution_joint_sensitivity_above_nyquist_glass_over_achromatic": float(
            np.median(sr.joint_sensitivity.sel(pyramid="N-SF11")[above] / sr.joint_sensitivity.sel(pyramid="achromatic")[above])),
        "superresolution_joint_sensitivity_0.9_nyquist_glass_over_achromatic": float(
            np.median(sr.joint_sensitivity.sel(pyramid="N-SF11")[below] / sr.joint_sensitivity.sel(pyramid="achromatic")[below])),
        "superresolution_image_shift_Z_to_H_px": float(sr.image_shift_px.sel(pyramid="N-SF11").values[-1]),
    }
    return out


@register("pupil_dispersion")
def pupil_dispersion(out: str | Path, *, size: str = "full", progress=None) -> dict:
    """Run the three parts; write results.nc (groups merged by prefix), figure.png, headline.json."""
    out = Path(out)
    parts = {}
    for i, (name, fn) in enumerate((("glass", glass_part), ("registration", registration_part), ("superresolution", superresolution_part))):
        part = out / "parts" / f"{name}.nc"  # resumable: a finished part is not recomputed
        if part.exists():
            parts[name] = xr.load_dataset(part, engine="h5netcdf")
        else:
            parts[name] = fn(size)
            save_dataset(parts[name], part)
        if progress:
            progress(name, i + 1, 3)
    merged = xr.merge([ds.rename({v: f"{name}_{v}" for v in ds.data_vars}).rename(
        {d: f"{name}_{d}" for d in ds.dims}) for name, ds in parts.items()], combine_attrs="drop")
    head = headline(parts["glass"], parts["registration"], parts["superresolution"])
    return write_products(out, merged, head, _figure(parts["glass"], parts["registration"], parts["superresolution"]))


# --------------------------------------------------------------------------- in the reproduction report
@beyond("pupil_dispersion", title="Pyramid glass, dispersed pupils, registration and chromatic super-resolution",
        issue="Items 3 and 3b (paper Sec. 2 'reduced pupil constraints', Sec. 7.4): the high-order sensitivity loss of "
              "a single-band detector smearing the dispersed pupils and of an MKID separating them per band; "
              "sensitivity vs mis-registration 0–0.5 px with and without oversampling; joint reconstruction of all "
              "bands on a finer grid (super-resolution). No goal: measurements (a negative result is acceptable).")
def report_rows(h: dict) -> list[tuple[str, object, str]]:
    """The headline as the report's table (high order = the top third of the radial orders)."""
    g, spread = h["glass_high_order_relative_sensitivity"], h["pupil_spread_px"]
    reg = h["registration_high_order_relative_sensitivity_at_0.5px"]
    rows: list[tuple[str, object, str]] = [(f"{name}: pupil-image spread over Z–H", spread[name], "px") for name in g if name != "achromatic"]
    rows += [(f"{name}: high-order sensitivity, single-band detector / MKID",
              f"{v['single']:.4f} / {v['mkid']:.4f}", "× achromatic") for name, v in g.items() if name != "achromatic"]
    rows += [
        ("0.5 px mis-registration, slopes: nominal pixels / 2× oversampled",
         f"{reg['slopes_oversampling1']:.3f} / {reg['slopes_oversampling2']:.3f}", "× registered"),
        ("0.5 px mis-registration, intensities: nominal pixels / 2× oversampled",
         f"{reg['intensities_oversampling1']:.3f} / {reg['intensities_oversampling2']:.3f}", "× registered"),
        ("super-resolution (N-SF11): pupil-image shift Z to H", h["superresolution_image_shift_Z_to_H_px"], "px"),
        ("super-resolution: joint Z+Y+J+H sensitivity above the pixel Nyquist",
         h["superresolution_joint_sensitivity_above_nyquist_glass_over_achromatic"], "× achromatic"),
        ("super-resolution: the same at 0.9 of the pixel Nyquist",
         h["superresolution_joint_sensitivity_0.9_nyquist_glass_over_achromatic"], "× achromatic"),
    ]
    return rows
