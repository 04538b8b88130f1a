"""Configuration: presets load, units parse, bad input fails with a message naming the field."""

import pytest

from polypwfs.config import ConfigError, SystemConfig, list_presets, load_config, load_preset
from polypwfs.units import parse_range, to_si


def test_presets_load_and_match_the_paper_table():
    assert {"demo", "keck2-paper"} <= set(list_presets())
    paper = load_preset("keck2-paper")
    # the paper's simulation table, tests/data/simulation_parameters.csv (copy of the reference)
    assert paper.telescope.diameter == 10.0
    assert paper.telescope.resolution == 200
    assert paper.pyramid.n_pixels == 50
    assert paper.pyramid.modulation == 3.0
    assert paper.dm.n_modes == 500
    assert paper.control.frame_rate == 500.0
    assert paper.control.delay == 2
    assert paper.atmosphere.mean_wind_speed == 11.0
    assert paper.pyramid.bands == ("Z", "Y", "J", "H")
    assert paper.n_frames == 2000  # 4 s at 500 Hz


@pytest.mark.parametrize(
    "text,unit,value",
    [("8 cm", "m", 0.08), ("1.65 um", "m", 1.65e-6), ("500 Hz", "Hz", 500.0), ("2 ms", "s", 2e-3),
     ("11 m/s", "m/s", 11.0), (0.08, "m", 0.08), ("3 arcsec", "deg", 3 / 3600)],
)
def test_quantities(text, unit, value):
    assert to_si(text, unit) == pytest.approx(value)


def test_range_parsing():
    r = parse_range("5:30:26cm", "m")
    assert len(r) == 26 and r[0] == pytest.approx(0.05) and r[-1] == pytest.approx(0.30)


@pytest.mark.parametrize(
    "change,fragment",
    [
        ({"atmosphere.r0": -0.08}, "atmosphere.r0"),
        ({"atmosphere.r0": "8 kg"}, "atmosphere.r0: '8 kg' is a mass; expected a length [m]"),
        ({"pyramid.modulation": -1}, "pyramid.modulation: Input should be greater than or equal to 0"),
        ({"telescope.resolution": 90}, "telescope.resolution: 90 pixels must be a multiple of pyramid.n_pixels"),
        ({"pyramid.bands": ["Z", "Q"]}, "pyramid.bands: unknown band 'Q'"),
        ({"pyramid.bands": ["H", "Z"]}, "pyramid.bands: wavelengths must be sorted"),
        ({"control.delay": 0}, "control.delay"),
        ({"run.settle_time": 5}, "run.settle_time"),
        ({"pyramid.colour_case": 7}, "pyramid.colour_case"),
        ({"atmosphere.profile": "custom"}, "atmosphere.layers"),
        ({"nope.x": 1}, "unknown configuration section"),
        ({"pyramid.samples_per_pixel": 8}, "pyramid.samples_per_pixel: 8 must be <= telescope.resolution"),
        ({"pyramid.pupil_separation": 3}, "pyramid.pupil_separation: 3 must be even"),
    ],
)
def test_bad_values_name_the_field(change, fragment):
    with pytest.raises(ConfigError, match=None) as info:
        load_preset("demo").updated(**change)
    assert fragment in str(info.value)
    assert "\n" not in str(info.value)


def test_wind_out_of_range_in_a_layer(tmp_path):
    path = tmp_path / "c.yaml"
    path.write_text(
        "preset: none\natmosphere:\n  profile: custom\n  layers:\n    - {fraction: 1.0, wind_speed: 150 m/s}\n"
    )
    with pytest.raises(ConfigError, match=r"atmosphere\.layers\.0\.wind_speed: .*100"):
        load_config(path)


def test_yaml_preset_override(tmp_path):
    path = tmp_path / "c.yaml"
    # a single band cannot track OG ratios: the override turns the demo's tracking off too
    path.write_text("preset: demo\natmosphere:\n  r0: 16 cm\npyramid:\n  bands: H\noptical_gain: {tracking: false, compensation: false}\n")
    cfg = load_config(path)
    assert cfg.atmosphere.r0 == pytest.approx(0.16)
    assert cfg.pyramid.bands == ("H",)
    assert cfg.dm.n_modes == load_preset("demo").dm.n_modes


def test_missing_file_and_bad_yaml(tmp_path):
    with pytest.raises(ConfigError, match="not found"):
        load_config(tmp_path / "missing.yaml")
    bad = tmp_path / "bad.yaml"
    bad.write_text("a: [1, 2\n")
    with pytest.raises(ConfigError, match="not valid YAML"):
        load_config(bad)


def test_hash_is_stable_and_sensitive():
    a = SystemConfig()
    assert a.hash() == SystemConfig().hash()
    assert a.hash() != a.updated(**{"atmosphere.r0": 0.1}).hash()
    assert a.hash("pyramid") == a.updated(**{"atmosphere.r0": 0.1}).hash("pyramid")


def test_limiting_magnitude_preset_is_the_papers_section_5_6():
    """Paper Sec. 5.6: modulation 3 lambda/D at Z for every sensor, 500 Hz, G2V with the
    magnitude in H, photon noise, steps i-iv (compensation, weights, modal gains) on each update."""
    from polypwfs.optical_gain.lut import sensor_reference_wavelength

    cfg = load_preset("keck2-limiting-magnitude")
    assert cfg.pyramid.modulation == 3.0 and cfg.control.frame_rate == 500.0
    assert cfg.source.spectral_type == "G2V" and cfg.source.magnitude_band == "H" and cfg.source.magnitude is not None
    assert cfg.detector.photon_noise and cfg.optical_gain.compensation and cfg.optical_gain.optimise_weights
    assert cfg.control.optimise_gains and cfg.optical_gain.truth_frames == 200
    # the single-band H sensor modulates by the same angle: 3 lambda_Z / D (Z centre 881.7 nm)
    for bands in (["Z", "Y", "J", "H"], ["H"], ["Z"]):
        assert sensor_reference_wavelength(cfg.updated(**{"pyramid.bands": bands})) == pytest.approx(0.8817e-6)
    # a single-band sensor cannot track ratios: the configuration says so in one line
    with pytest.raises(ConfigError, match="optical_gain.tracking: needs at least 2 colour bands"):
        cfg.updated(**{"pyramid.bands": ["H"], "optical_gain.tracking": True, "optical_gain.source": "tracker"})


def test_rules_apply_to_any_new_section_field():
    """The unit, Requires and Rescales rules come from the section base class: a section written
    now (as another module would add one) gets them without code of its own."""
    from typing import Annotated, Literal

    from pydantic import ValidationError

    from polypwfs.config import Length, Requires, Rescales, _Section, merge_config

    class Glass(_Section):
        kind: Literal["fixed", "tuned"] = "fixed"
        thickness: Length = 1e-3
        index: float = 1.5
        tuning: Annotated[float | None, Requires(kind="tuned")] = None
        stretch: Annotated[float | None, Rescales("thickness")] = None

    assert Glass(thickness="2 mm").thickness == pytest.approx(2e-3)
    for bad, fragment in [({"thickness": "2 Hz"}, "frequency"), ({"index": "1.5 m"}, "dimensionless"),
                          ({"index": float("nan")}, "finite"), ({"tuning": 0.1}, "kind is 'tuned'"),
                          ({"stretch": 2.0, "thickness": 1e-3}, "would rescale thickness")]:
        with pytest.raises(ValidationError, match=fragment):
            Glass(**bad)
    # merging explicit fields onto a base: what the overlay contradicts is dropped from the base
    assert merge_config({"stretch": 2.0}, {"thickness": 3e-3}, Glass) == {"thickness": 3e-3}
    assert merge_config({"kind": "tuned", "tuning": 0.1}, {"kind": "fixed"}, Glass) == {"kind": "fixed"}
    assert merge_config({"kind": "tuned"}, {"index": 1.6}, Glass) == {"kind": "tuned", "index": 1.6}


def test_updated_lets_a_change_win_over_what_it_contradicts():
    demo = load_preset("demo")
    case = demo.updated(**{"pyramid.colour_case": 2})
    assert case.pyramid.colour_case == 2 and "bands" not in case.pyramid.model_fields_set
    back = case.updated(**{"pyramid.bands": ["J", "H"]})
    assert back.pyramid.colour_case is None and back.pyramid.bands == ("J", "H")
    single = demo.updated(**{"atmosphere.profile": "single", "atmosphere.single_layer_wind_speed": 7.0})
    assert single.atmosphere.mean_wind_speed is None and single.atmosphere.single_layer_wind_speed == 7.0


def test_a_full_dump_validates_back_to_the_same_configuration():
    """Telemetry attributes and sweep payloads hold every field: validated as a dump, the rules
    on explicitly set fields do not refuse it (as a user's file, the same dict is refused)."""
    from polypwfs.config import ConfigError, validate_config

    for name in ("demo", "keck2-paper", "keck2-limiting-magnitude"):
        cfg = load_preset(name)
        assert validate_config(cfg.to_dict(), dump=True) == cfg
    with pytest.raises(ConfigError, match="layers: used only when profile is 'custom'"):
        validate_config(load_preset("demo").to_dict())


def test_a_stored_configuration_file_loads_without_a_preset_key(tmp_path):
    """A case's or telemetry's ``config`` attribute saved as YAML (every field written) reruns as
    it is; remove one field and it is a user's partial file again, which must name a preset."""
    import yaml

    cfg = load_preset("keck2-limiting-magnitude").updated(**{"atmosphere.r0": 0.16, "source.magnitude": 12.5})
    path = tmp_path / "case.yaml"
    path.write_text(cfg.to_yaml())
    assert load_config(path) == cfg
    data = yaml.safe_load(cfg.to_yaml())
    del data["run"]["psf_every"]
    path.write_text(yaml.safe_dump(data))
    with pytest.raises(ConfigError, match="has no 'preset:' key"):
        load_config(path)


def test_a_stored_configuration_from_before_a_later_field_reruns_as_it_ran(tmp_path):
    """Dumps written before a LATER_FIELDS field existed (every committed og_tracking case lacks
    optical_gain.max_gain_drop) load, with the field at its legacy value (the old behaviour);
    every later field has one, and it is a valid value of the field."""
    import yaml

    from polypwfs.config import LATER_FIELDS, LEGACY_VALUES

    assert set(LEGACY_VALUES) == set(LATER_FIELDS)
    cfg = load_preset("keck2-limiting-magnitude")
    for field in LATER_FIELDS:
        section, name = field.split(".", 1)
        data = yaml.safe_load(cfg.to_yaml())
        del data[section][name]
        path = tmp_path / "old.yaml"
        path.write_text(yaml.safe_dump(data))
        loaded = load_config(path)
        assert getattr(getattr(loaded, section), name) == LEGACY_VALUES[field]
        back = loaded.to_dict()
        back[section][name] = getattr(getattr(cfg, section), name)
        assert back == cfg.to_dict()  # nothing else changed
    data = yaml.safe_load(cfg.to_yaml())
    data["optical_gain"]["frobnicate"] = 1  # an unknown field is not a dump: the preset rule applies
    path.write_text(yaml.safe_dump(data))
    with pytest.raises(ConfigError, match="has no 'preset:' key"):
        load_config(path)
