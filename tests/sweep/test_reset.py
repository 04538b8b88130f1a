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
