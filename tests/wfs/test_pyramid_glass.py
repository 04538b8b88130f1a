"""Pyramid glass (per-wavelength pupil separation), registration, flattening, PSF offsets."""

import numpy as np
import pytest

from polypwfs.optics.glass import get_glass
from polypwfs.optics.pupil import circular_pupil
from polypwfs.wfs.pyramid import Pyramid, PyramidSignal

PUPIL = circular_pupil(40, 1.0)


def make(wavelengths, **kw):
    kw.setdefault("n_pixels", 10)
    return Pyramid(PUPIL, np.asarray(wavelengths), modulation=3.0, precision="double", n_threads=1, **kw)


def centroid_x(frame, cols):
    """Centroid along x of the light in detector columns ``cols`` [pixels, pixel centres at i + 0.5]."""
    f = frame[:, cols].sum(axis=0)
    return float(np.sum(f * (cols + 0.5)) / f.sum())


def test_pupil_separation_follows_the_prism_formula():
    # N-SF11 faces of 30 deg, images 20 px from the axis at 1.3 um: the separation scales as the
    # exact face deviation delta = arcsin(n sin a) - a (Snell at the exit face, normal incidence)
    wl = np.array([0.9e-6, 1.3e-6, 1.7e-6])
    alpha = np.radians(30.0)
    achromatic = make(wl, pupil_separation=30)
    glass = make(wl, pupil_separation=30, glass="N-SF11", apex_angle=alpha, glass_reference_wavelength=1.3e-6)
    n = get_glass("N-SF11").index(wl)
    delta = np.arcsin(n * np.sin(alpha)) - alpha
    expected = 20.0 * (delta / delta[1] - 1)  # image displacement from the achromatic position [px]
    # measured: centroid of the image at +c from the optical axis (pixel 0 of the periodic frame),
    # relative to the achromatic pyramid's (the diffraction bias of a centroid cancels)
    cols = np.arange(3, 38)
    measured = [centroid_x(glass.reference_intensities[k], cols) - centroid_x(achromatic.reference_intensities[k], cols)
                for k in range(3)]
    assert measured == pytest.approx(expected, abs=0.02)
    assert expected[0] == pytest.approx(0.441, abs=0.005)  # 0.44 px of dispersion from 0.9 to 1.3 um


def test_double_pyramid_reduces_the_separation_spread():
    wl = np.linspace(0.8e-6, 1.8e-6, 5)
    single = make(wl, glass="CaF2", apex_angle=0.01)
    double = make(wl, glass="CaF2", apex_angle=0.01, second_glass="N-F2", second_apex_angle=0.01 * 0.31)
    # thin prisms: relative spread of (n_1 - 1) a_1 - (n_2 - 1) a_2 over the band, computed here
    n1, n2 = get_glass("CaF2").index(wl), get_glass("N-F2").index(wl)
    d = (n1 - 1) - 0.31 * (n2 - 1)
    assert np.ptp(double.image_offsets) / double.image_offsets.mean() == pytest.approx(np.ptp(d) / d.mean(), rel=0.05)
    assert np.ptp(double.image_offsets) < 0.1 * np.ptp(single.image_offsets)


def test_psf_offsets_equal_a_wavefront_tilt():
    # moving each wavelength's PSF by o lambda/D == an OPD tilt of o lambda / D (D = 1 here)
    wl = np.array([1.0e-6, 1.6e-6])
    pyr = make(wl)
    off = np.array([[0.3, 0.0], [0.15, 0.2]])
    x = (np.arange(40) + 0.5) / 40 - 0.5
    tilted = np.stack([pyr.intensities(o[0] * lam * x[None, :] + o[1] * lam * x[:, None])[k]
                       for k, (lam, o) in enumerate(zip(wl, off))])
    pyr.set_psf_offsets(off)
    shifted = pyr.intensities(np.zeros((40, 40)))
    pyr.set_psf_offsets(np.zeros((2, 2)))
    # 2%: the field stop stays centred on the shifted PSF, not on the tilted one
    assert np.abs(shifted - tilted).max() / tilted.max() < 0.03
    # and the opposite tilt is far off (the sign convention of the offsets)
    opposite = np.stack([pyr.intensities(-(o[0] * lam * x[None, :] + o[1] * lam * x[:, None]))[k]
                         for k, (lam, o) in enumerate(zip(wl, off))])
    assert np.abs(shifted - opposite).max() / tilted.max() > 0.1
    with pytest.raises(ValueError, match="psf_offsets: shape"):
        pyr.set_psf_offsets(np.zeros(2))


def test_flattened_pyramid_overlaps_and_footprint_keeps_the_light():
    wl = np.array([1.65e-6])
    nominal, flat = make(wl), make(wl, flattening=0.4)
    assert not nominal.images_overlap and flat.images_overlap
    for pyr in (nominal, flat):
        ref = pyr.reference_intensities[0]
        assert ref[pyr.pupil_footprint()].sum() > 0.85 * ref.sum()
    # four overlapping images: fewer lit pixels than four separate ones
    assert flat.pupil_footprint().sum() < 0.8 * nominal.pupil_footprint().sum()
    with pytest.raises(ValueError, match="'slopes' needs separated pupil images"):
        PyramidSignal(flat, flat.reference_intensities, kind="slopes")


def test_registration_shift_moves_images_and_slots_follow_whole_pixels():
    wl = np.array([1.65e-6])
    base = make(wl)
    half = make(wl, pupil_shift=0.5)
    one = make(wl, pupil_shift=1.0)
    cols = np.arange(0, 14)
    c0, c_half = centroid_x(base.reference_intensities[0], cols), centroid_x(half.reference_intensities[0], cols)
    assert c_half - c0 == pytest.approx(0.5, abs=0.05)
    assert one.registered_slots == (base.registered_slots[0] + 1, base.registered_slots[1] - 1)
    with pytest.raises(ValueError, match="pupil_shift"):
        make(wl, pupil_shift=4.0, pupil_separation=2)


def test_bad_glass_arguments_name_the_field():
    with pytest.raises(ValueError, match="apex_angle"):
        make([1e-6], glass="N-BK7")
    with pytest.raises(ValueError, match="flattening"):
        make([1e-6], flattening=1.5)
