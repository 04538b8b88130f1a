"""Stellar photometry against published numbers: zero points, the paper's flux claims H1 and H2."""

from __future__ import annotations

import numpy as np
import pytest

from polypwfs.spectral import photometry as ph
from polypwfs.spectral.bands import STANDARD_BANDS, Band, get_band
from polypwfs.spectral.cases import colour_case

ZYJH = ["Z", "Y", "J", "H"]
PER_NM = 1e-9  # photons s^-1 m^-2 m^-1 -> per nm


# ---------------------------------------------------------------- tables
@pytest.mark.parametrize(
    "band, photons_per_nm, wavelength_um",
    # physics_checks.md (Tokunaga & Vacca 2005)
    [("V", 9.82e7, 0.545), ("Z", 4.05e7, 0.9206), ("Y", 3.03e7, 1.036),
     ("J", 1.89e7, 1.250), ("H", 9.77e6, 1.644), ("K", 4.43e6, 2.198)],
)
def test_vega_zero_points(band, photons_per_nm, wavelength_um):
    zp = ph.vega_zero_points()[band]
    assert zp.photon_density * PER_NM == pytest.approx(photons_per_nm, rel=3e-3)
    assert zp.wavelength_m == pytest.approx(wavelength_um * 1e-6)


@pytest.mark.parametrize("band, photons_cm2_s_A", [("R", 702.0), ("I", 452.0)])
def test_bessell_zero_points(band, photons_cm2_s_A):
    # Bessell, Castelli & Plez (1998) Table A2 photon fluxes, 1 photon cm^-2 s^-1 A^-1 = 1e5 per m^2 per nm
    assert ph.vega_zero_points()[band].photon_density * PER_NM == pytest.approx(photons_cm2_s_A * 1e5, rel=3e-3)


def test_spectral_types_cover_a0_to_m5():
    types = ph.spectral_types()
    assert types[0] == "A0V" and types[-1] == "M5V"
    for t in ("A0V", "G2V", "K0V", "K5V", "M0V", "M5V"):
        assert t in types


def test_dwarf_colours_from_mamajek():
    # G2V: V-Ks = 1.564, H-Ks = 0.073, J-H = 0.293 (Mamajek 2021.03.02)
    c = ph.dwarf_colours("g2")  # case-insensitive, final V optional
    assert c["V"] == 0.0
    assert c["K"] == pytest.approx(-1.564)
    assert c["H"] == pytest.approx(-1.564 + 0.073)
    assert c["J"] == pytest.approx(-1.564 + 0.073 + 0.293)
    # Z, Y interpolated between I and J: redder stars are brighter at Z/Y than at I, fainter than at J
    m5 = ph.dwarf_colours("M5V")
    assert m5["J"] < m5["Y"] < m5["Z"] < m5["I"]


# ---------------------------------------------------------------- the spectrum
@pytest.mark.parametrize("sp", ["A0V", "G2V", "M5V"])
def test_standard_bands_get_textbook_photon_counts(sp):
    # N_b = P_b 10^(-0.4 m_b) (end - start): the interpolated spectrum preserves every band mean
    zp, colours = ph.vega_zero_points(), ph.dwarf_colours(sp)
    bands = list(STANDARD_BANDS)
    got = ph.band_photon_flux(sp, 8.0, "V", bands)
    want = [zp[b].photon_density * 10 ** (-0.4 * (8.0 + colours[b])) * STANDARD_BANDS[b].width_m for b in bands]
    np.testing.assert_allclose(got, want, rtol=1e-9)


def test_magnitude_band_is_consistent():
    c = ph.dwarf_colours("K5V")
    by_v = ph.band_photon_flux("K5V", 10.0, "V", ZYJH)
    by_h = ph.band_photon_flux("K5V", 10.0 + c["H"], "H", ZYJH)
    np.testing.assert_allclose(by_v, by_h, rtol=1e-12)
    # one magnitude fainter = 10^-0.4 the photons
    np.testing.assert_allclose(ph.band_photon_flux("K5V", 11.0, "V", ZYJH), by_v * 10**-0.4, rtol=1e-12)


@pytest.mark.parametrize("sp", ["A0V", "G2V", "K0V", "K5V", "M0V", "M5V"])
def test_case1_bands_interpolate_without_overshoot(sp):
    # the MKID bands are not photometric bands: their mean density must lie between the band
    # means of the standard bands around them (log-log interpolation, no ringing)
    spec = ph.stellar_spectrum(sp, 10.0, "V")
    std = [STANDARD_BANDS[b] for b in ("I", "Z", "Y", "J", "H", "K")]
    std_mean = np.array([spec.band_flux([b])[0] / b.width_m for b in std])
    std_centre = np.array([b.centre_m for b in std])
    for band, flux in zip(colour_case(1), spec.band_flux(colour_case(1))):
        mean = flux / band.width_m
        k = np.searchsorted(std_centre, band.centre_m)
        lo, hi = sorted(std_mean[k - 1 : k + 1])
        assert lo * 0.99 <= mean <= hi * 1.01, band.name  # 1%: where neighbours' means nearly coincide


def test_density_is_continuous_and_integrates_to_band_flux():
    spec = ph.stellar_spectrum("K5V", 10.0, "V")
    nodes = spec.wavelengths_m
    eps = 1e-6
    np.testing.assert_allclose(spec(nodes[1:-1] * (1 - eps)), spec(nodes[1:-1] * (1 + eps)), rtol=1e-4)
    lam = np.linspace(1.49e-6, 1.78e-6, 20001)
    trapezoid = np.sum(0.5 * (spec(lam[1:]) + spec(lam[:-1])) * np.diff(lam))
    assert trapezoid == pytest.approx(spec.band_flux(["H"])[0], rel=1e-6)


def test_case1_total_equals_integral_over_its_span():
    spec = ph.stellar_spectrum("G2V", 10.0, "V")
    bands = colour_case(1)
    total = spec.band_flux(bands).sum()
    assert total == pytest.approx(float(spec.integrate(bands[0].start_m, bands[-1].end_m)), rel=1e-12)


# ---------------------------------------------------------------- headline H1 (flux figure)
@pytest.mark.parametrize(
    "sp, expected",
    # physics_checks.md: (Z+Y+J+H)/H photon ratio at fixed V
    [("A0V", 4.54), ("G2V", 3.19), ("K0V", 2.91), ("K5V", 2.46), ("M0V", 2.31), ("M5V", 2.12)],
)
def test_H1_zyjh_over_h_ratio(sp, expected):
    flux = ph.photons_per_subaperture(sp, 10.0, "V", ZYJH, subaperture_m=0.2, throughput=0.25)
    # the claim (CHANGELOG): within 0.25%; measured 0.02% (A0V) to 0.247% (M0V), of which up to
    # 0.22% is the rounding of the reference to three digits
    assert flux.sum() / flux[3] == pytest.approx(expected, rel=0.0025)


def test_H1_range_2_to_4p5():
    ratios = []
    for sp in ("A0V", "G2V", "K0V", "M0V", "M5V"):
        f = ph.band_photon_flux(sp, 10.0, "V", ZYJH)
        ratios.append(f.sum() / f[3])
    assert 4.4 < ratios[0] < 4.6 and 2.0 < ratios[-1] < 2.2
    assert ratios == sorted(ratios, reverse=True)  # the redder the star, the smaller the gain


def test_flux_figure_order_of_magnitude():
    # paper flux figure: photons/subaperture/ms, V = 10, 20 cm, throughput 0.25; A0V H band ~3
    per_ms = ph.photons_per_subaperture("A0V", 10.0, "V", ["H"], subaperture_m=0.2, throughput=0.25)[0] / 1e3
    expected = 9.77e6 * 290 * 10**-4 * 10 ** (-0.4 * (0.028 - 0.041)) * 0.04 * 0.25 / 1e3
    assert per_ms == pytest.approx(expected, rel=2e-3)
    assert 2.5 < per_ms < 3.5


# ---------------------------------------------------------------- headline H2 and the count-rate cap
def test_H2_twenty_thousand_photons_per_pixel():
    # 10th magnitude (V, as the flux figure) K star, 20 cm subapertures, 4 pixels each, throughput 0.4
    rate = ph.photons_per_pixel("K0V", 10.0, "V", ZYJH, subaperture_m=0.2, pixels_per_subaperture=4, throughput=0.4)
    # derived by hand from the reference tables: H = V - (V-Ks) - (H-Ks) = 10 - 1.953 + 0.091 for
    # K0V (Mamajek), H-band photons = 9.77e6 ph/s/m^2/nm (Vega, Tokunaga & Vacca) x 290 nm x
    # 10^(-0.4 H) x (0.2 m)^2 / 4 pixels x 0.4, times (Z+Y+J+H)/H = 2.91 for K0V (physics_checks):
    # 18.3k photons/pixel/s; 1% covers the flat-spectrum approximation inside H
    by_hand = 2.91 * 9.77e6 * 290 * 10 ** (-0.4 * (10 - 1.953 + 0.091)) * 0.2**2 / 4 * 0.4
    assert rate.sum() == pytest.approx(by_hand, rel=0.01)
    # the paper says "about 20k photons/pixel/s" for a K or M star: 18.3k is 20k to one digit
    assert round(rate.sum(), -4) == 20e3
    # a QE of 0.3 (MEC) scales the detected rate
    rate_qe = ph.photons_per_pixel(
        "K0V", 10.0, "V", ZYJH, subaperture_m=0.2, pixels_per_subaperture=4, throughput=0.4, quantum_efficiency=0.3
    )
    np.testing.assert_allclose(rate_qe, 0.3 * rate, rtol=1e-12)


@pytest.mark.parametrize("sp", ["K0V", "K5V"])
def test_nd_filter_needed_brighter_than_about_12th_magnitude(sp):
    kw = dict(subaperture_m=0.2, pixels_per_subaperture=4, throughput=0.4)
    m_cap = ph.magnitude_at_count_rate(5000.0, sp, "V", ZYJH, **kw)
    assert 11.0 < m_cap < 12.5
    # at that magnitude the pixel counts exactly the cap
    assert ph.photons_per_pixel(sp, m_cap, "V", ZYJH, **kw).sum() == pytest.approx(5000.0, rel=1e-10)


def test_photon_rate_whole_pupil():
    area = np.pi * 5.0**2
    rate = ph.photon_rate("G2V", 12.5, "H", ZYJH, collecting_area_m2=area, throughput=0.4)
    per_subap = ph.photons_per_subaperture("G2V", 12.5, "H", ZYJH, subaperture_m=0.2, throughput=0.4)
    np.testing.assert_allclose(rate, per_subap * area / 0.04, rtol=1e-12)
    assert rate.shape == (4,)
    # H = 12.5 G star on a 10 m pupil: ~ 9.77e6 ph/s/m^2/nm * 290 nm * 10^-5 * 78.5 m^2 * 0.4
    assert rate[3] == pytest.approx(9.77e6 * 290 * 10**-5 * area * 0.4, rel=0.01)


# ---------------------------------------------------------------- sub-wavelength weights
def test_subwavelength_weights():
    wl, w = ph.subwavelength_weights("A0V", ["J", "H"], 3)
    assert wl.shape == w.shape == (2, 3)
    np.testing.assert_allclose(w.sum(axis=1), 1.0, rtol=1e-12)
    assert np.all(np.diff(w[0]) < 0)  # A0V: photon density falls with wavelength in J
    # weights are the photon share of each third of the band
    spec = ph.stellar_spectrum("A0V", 10.0, "V")
    edges = np.linspace(1.17e-6, 1.33e-6, 4)
    thirds = spec.integrate(edges[:-1], edges[1:])
    np.testing.assert_allclose(w[0], thirds / thirds.sum(), rtol=1e-12)
    _, flat = ph.subwavelength_weights(None, ["J"], 4)
    np.testing.assert_allclose(flat, 0.25)


def test_band_sub_wavelengths_for_groups_and_mkid_bands():
    # the Z+Y group: slices stay in Z and Y, weights are the star's photons in each slice
    zy = colour_case(3)[0]
    wl, w = ph.band_sub_wavelengths(zy, 2, "M0V")
    spec = ph.stellar_spectrum("M0V", 10.0, "V")
    z_part, y_part = spec.band_flux(["Z", "Y"])
    # the first half of the 195 nm of Z+Y is Z plus 2.5 nm of Y
    first = z_part + float(spec.integrate(0.97e-6, 0.9725e-6))
    np.testing.assert_allclose(w, np.array([first, z_part + y_part - first]) / (z_part + y_part), rtol=1e-12)
    assert wl[0] < 0.925e-6 < 0.97e-6 < wl[1]
    # an M star is redder than flat: more photons in the red half of the longest case-1 band
    _, w6 = ph.band_sub_wavelengths(colour_case(1)[-1], 2, "M5V")
    _, w6_a0 = ph.band_sub_wavelengths(colour_case(1)[-1], 2, "A0V")
    assert w6[1] > w6_a0[1]
    with pytest.raises(ValueError, match="spectral_type"):
        ph.band_sub_wavelengths("H", 2, "Q5V")


# ---------------------------------------------------------------- errors
@pytest.mark.parametrize(
    "call, match",
    [
        (lambda: ph.stellar_spectrum("X9V", 10.0), r"source\.spectral_type: unknown spectral type 'X9V' \(known dwarfs: A0V, .*M5V\)"),
        (lambda: ph.stellar_spectrum("G2V", 10.0, "Q"), r"source\.magnitude_band: unknown band 'Q'"),
        (lambda: ph.stellar_spectrum("G2V", 40.0), r"source\.magnitude: must be a number between -2 and 25, got 40"),
        (lambda: ph.photon_rate("G2V", 10, "V", ZYJH, collecting_area_m2=1.0, throughput=-0.1),
         r"source\.throughput: must be in \(0, 1\], got -0\.1"),
        (lambda: ph.photon_rate("G2V", 10, "V", ZYJH, collecting_area_m2=0.0, throughput=0.4),
         r"collecting_area_m2: must be > 0"),
        (lambda: ph.photons_per_subaperture("G2V", 10, "V", ZYJH, throughput=0.4, quantum_efficiency=1.5),
         r"detector\.quantum_efficiency: must be in \(0, 1\], got 1\.5"),
        (lambda: ph.photons_per_pixel("G2V", 10, "V", ZYJH, throughput=0.4, pixels_per_subaperture=0),
         r"pixels_per_subaperture: must be an integer >= 1"),
        (lambda: ph.band_photon_flux("G2V", 10, "V", [get_band("V"), Band("UV", 300e-9, 400e-9, 350e-9)]),
         r"bands: band 'UV' \(300\.0-400\.0 nm\) lies outside the photometry tables' range 502\.5-2370\.0 nm"),
        (lambda: ph.magnitude_at_count_rate(0.0, "G2V", "V", ZYJH, throughput=0.4), r"detector\.max_count_rate"),
    ],
)
def test_errors_name_field_value_and_range(call, match):
    with pytest.raises(ValueError, match=match):
        call()
