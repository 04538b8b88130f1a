"""Glass indices against catalogue values, prism deviation against Snell's law."""

import numpy as np
import pytest

from polypwfs.optics.glass import get_glass, glass_names, prism_deviation, prism_stack_deviation

# Catalogue d-line indices and Abbe numbers (SCHOTT data sheets; Malitson 1965 / 1963 for fused
# silica / CaF2), nd at 587.56 nm, vd = (nd - 1) / (nF - nC) with F 486.13 nm and C 656.27 nm.
CATALOGUE = {
    "N-BK7": (1.51680, 64.17),
    "N-F2": (1.62005, 36.43),
    "N-SF11": (1.78472, 25.68),
    "fused_silica": (1.45846, 67.82),
    "CaF2": (1.43385, 94.99),
}

# Tabulated near-infrared indices: SCHOTT N-BK7 data sheet (lines t 1013.98 nm, 1529.6 nm,
# 1970.1 nm); Malitson (1965) Table 1 for fused silica (1.01398 um, 1.52958 um).
TABULATED = [
    ("N-BK7", 1013.98e-9, 1.50731),
    ("N-BK7", 1529.6e-9, 1.50091),
    ("N-BK7", 1970.1e-9, 1.49495),
    ("fused_silica", 1013.98e-9, 1.45024),
    ("fused_silica", 1529.58e-9, 1.44427),
]


@pytest.mark.parametrize("name", sorted(CATALOGUE))
def test_d_line_index_and_abbe_number(name):
    nd, vd = CATALOGUE[name]
    n_d, n_f, n_c = get_glass(name).index([587.56e-9, 486.13e-9, 656.27e-9])
    assert n_d == pytest.approx(nd, abs=3e-5)
    assert (n_d - 1) / (n_f - n_c) == pytest.approx(vd, abs=0.05)


@pytest.mark.parametrize("name,wavelength,n", TABULATED)
def test_tabulated_infrared_index(name, wavelength, n):
    assert float(get_glass(name).index(wavelength)) == pytest.approx(n, abs=2e-5)


def test_every_shipped_glass_is_in_the_catalogue_checks():
    assert set(glass_names()) == set(CATALOGUE)


def test_unknown_glass_and_out_of_range_wavelength_name_the_problem():
    with pytest.raises(ValueError, match="unknown glass 'BK8'"):
        get_glass("BK8")
    with pytest.raises(ValueError, match="outside the Sellmeier range"):
        get_glass("N-BK7").index(3e-6)


def test_prism_deviation_snell_and_thin_limit():
    # exact: normal incidence on face 1, Snell at face 2: sin(alpha + delta) = n sin(alpha)
    n = float(get_glass("N-BK7").index(1.2e-6))
    alpha = np.radians(20.0)
    delta = float(prism_deviation("N-BK7", alpha, 1.2e-6))
    assert np.sin(alpha + delta) == pytest.approx(n * np.sin(alpha), rel=1e-12)
    # thin prism: (n - 1) alpha to second order in alpha
    small = 1e-3
    assert float(prism_deviation("N-BK7", small, 1.2e-6)) == pytest.approx((n - 1) * small, rel=1e-5)


def test_stack_of_opposed_identical_prisms_is_a_plate_and_thin_limit_adds():
    lam = np.linspace(0.8e-6, 1.8e-6, 5)
    assert np.allclose(prism_stack_deviation(["N-BK7", "N-BK7"], [0.2, -0.2], lam), 0.0, atol=1e-15)
    exact = prism_stack_deviation(["CaF2", "N-F2"], [1e-3, -0.4e-3], lam)
    n1, n2 = get_glass("CaF2").index(lam), get_glass("N-F2").index(lam)
    assert np.allclose(exact, (n1 - 1) * 1e-3 - (n2 - 1) * 0.4e-3, rtol=1e-4)
    # one-glass stack == single prism
    assert np.allclose(prism_stack_deviation(["N-SF11"], [0.3], lam), prism_deviation("N-SF11", 0.3, lam))
