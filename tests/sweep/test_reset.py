"""AOSystem.reset: the source and the seed change without a rebuild, exactly as a rebuild would."""

import numpy as np
import pytest

from polypwfs.config import load_preset
from polypwfs.simulation.loop import build, run

SMALL = {
    "source.magnitude": None, "detector.kind": "ideal",  # flux-normalised, linear: the IM is source-free
    "dm.n_modes": 10, "run.duration": "0.03 s", "run.settle_time": "0.01 s", "pyramid.bands": ["J", "H"],
    "optical_gain.tracking": False, "optical_gain.compensation": False,
    "pyramid.wavelengths_per_band": 1,  # one wavelength per band: the spectral type sets rates only
}


@pytest.fixture(scope="module")
def noise_free():
    return build(load_preset("demo").updated(**SMALL), n_threads=1)


def test_source_reset_equals_rebuild(noise_free):
    system = noise_free
    bright = system.config.updated(**{"source.magnitude": 9.0, "source.spectral_type": "M0V"})
    rebuilt = build(bright, n_threads=1)
    system.reset(**{"source.magnitude": 9.0, "source.spectral_type": "M0V"})
    # photon rates and the noise switch follow the source exactly
    assert system.sensor.photon_noise and rebuilt.sensor.photon_noise
    np.testing.assert_array_equal(system.sensor.rates, rebuilt.sensor.rates)
    np.testing.assert_array_equal(system.sensor.reference_frames, rebuilt.sensor.reference_frames)
    # flux-normalised signals: the interaction matrix calibrated noise-free is the one of the
    # faint M0V star to float32 rounding, which is why reset keeps it
    np.testing.assert_allclose(system.interaction.matrix, rebuilt.interaction.matrix, rtol=1e-4, atol=1e-6 * np.abs(rebuilt.interaction.matrix).max())
    a = run(system).summary
    b = run(rebuilt).summary
    assert a["residual_rms_nm"] == pytest.approx(b["residual_rms_nm"], rel=1e-4)
    # and back to noise-free
    system.reset(**{"source.magnitude": None})
    assert not system.sensor.photon_noise


def test_seed_reset_replays_build_at_that_seed(noise_free):
    system = noise_free
    system.reset(**{"source.magnitude": None, "source.spectral_type": "G2V", "seed": 123})
    fresh = build(system.config, n_threads=1)
    a, b = run(system), run(fresh)
    np.testing.assert_array_equal(a.telemetry["residual_rms_nm"].values, b.telemetry["residual_rms_nm"].values)
    system.reset(seed=124)
    c = run(system)
    assert not np.array_equal(c.telemetry["residual_rms_nm"].values, a.telemetry["residual_rms_nm"].values)


def test_reset_refuses_fields_that_need_a_rebuild(noise_free):
    with pytest.raises(ValueError, match=r"^pyramid.modulation: changing it needs a rebuild"):
        noise_free.reset(**{"pyramid.modulation": 2.0})
    wide = noise_free.config.updated(**{"pyramid.wavelengths_per_band": 2})
    from polypwfs.simulation.loop import needs_rebuild

    assert needs_rebuild("source.spectral_type", wide) and not needs_rebuild("source.spectral_type", noise_free.config)
    assert not needs_rebuild("source.magnitude", wide)
    # the default sampling puts 3 wavelengths in H (wider than 15% of its centre): a rebuild
    default = noise_free.config.updated(**{"pyramid.wavelengths_per_band": None})
    assert needs_rebuild("source.spectral_type", default)


def test_reset_reuses_the_drawn_turbulence_bit_for_bit(noise_free):
    """A reset that keeps the turbulence seed starts from a copy of the kept draw (r0 scales the
    screens on output): the loop equals one on a system built at that seed and r0, and a run in
    between does not alter the kept draw."""
    system = noise_free
    r0 = system.config.atmosphere.r0
    system.reset(**{"source.magnitude": None, "source.spectral_type": "G2V", "seed": 5, "atmosphere.r0": 0.16})
    a = run(system).telemetry["residual_rms_nm"].values
    system.reset(**{"atmosphere.r0": r0})  # same seed: the copy
    b = run(system).telemetry["residual_rms_nm"].values
    fresh = run(build(system.config, n_threads=1)).telemetry["residual_rms_nm"].values  # drawn anew
    np.testing.assert_array_equal(b, fresh)
    system.reset(**{"atmosphere.r0": 0.16})
    np.testing.assert_array_equal(run(system).telemetry["residual_rms_nm"].values, a)
    assert a.mean() < b.mean()  # and r0 did change: better seeing, smaller residual


def test_atmosphere_copy_evolves_identically_and_independently():
    from polypwfs.atmosphere.profiles import maunakea_profile
    from polypwfs.atmosphere.screens import Atmosphere

    atm = Atmosphere(maunakea_profile(), 0.1, 25.0, 24, 0.1, np.random.default_rng(3))
    twin = atm.copy()
    assert twin.screens[0]._op is atm.screens[0]._op  # the read-only operator is shared
    for _ in range(5):
        atm.advance(0.02)
    first = atm.opd()
    for _ in range(5):
        twin.advance(0.02)
    np.testing.assert_array_equal(twin.opd(), first)  # same draws, unaffected by atm's moves
    atm.advance(0.02)
    assert not np.array_equal(atm.opd(), twin.opd())
