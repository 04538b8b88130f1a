"""Configuration of the pyramid glass, registration, flattening and the ADC."""

import numpy as np
import pytest

from polypwfs.config import ConfigError, load_preset
from polypwfs.optics.adc import MAS, AtmosphericDispersion
from polypwfs.wfs.pyramid import pyramid_optics


def test_glass_fields_parse_units_and_reach_the_pyramid():
    cfg = load_preset("demo").updated(**{"pyramid.glass": "N-BK7", "pyramid.apex_angle": "30 arcmin", "pyramid.pupil_shift": 0.25})
    kw = pyramid_optics(cfg.pyramid)
    assert kw["apex_angle"] == pytest.approx(np.radians(0.5))
    assert kw["glass"] == "N-BK7" and kw["pupil_shift"] == 0.25


@pytest.mark.parametrize(
    "change,message",
    [
        ({"pyramid.glass": "BK8"}, "pyramid.glass: unknown glass 'BK8'"),
        ({"pyramid.flattening": 0.0}, "flattening"),
        ({"adc.glasses": ["N-BK7"]}, "adc.glasses: need at least two glasses"),
        ({"adc.glasses": ["N-BK7", "SF57"]}, "adc.glasses: unknown glass 'SF57'"),
        ({"adc.band": ["1.8 um", "0.8 um"]}, "adc.band"),
        ({"adc.zenith_angle": 80}, "zenith_angle"),
    ],
)
def test_bad_chromatic_fields_give_one_line_errors(change, message):
    with pytest.raises((ConfigError, ValueError), match=message):
        load_preset("demo").updated(**change)


def test_adc_config_builds_the_observation():
    cfg = load_preset("demo").updated(**{"adc.enabled": True, "adc.zenith_angle": 45, "adc.set_zenith_angle": 30, "adc.parallactic_angle": 0})
    d = AtmosphericDispersion.from_config(cfg.adc)
    r = d.residual(np.array([0.8e-6, 1.8e-6]))
    # (1 - tan 30 / tan 45) of the 251.3 mas 800-1800 nm dispersion at 45 deg, along +x
    assert np.ptp(r[:, 0]) / MAS == pytest.approx(106.2, abs=1.0)
    assert np.allclose(r[:, 1], 0.0, atol=1e-12)
