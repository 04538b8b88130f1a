"""Validated, declarative configuration of a polychromatic PWFS AO system.

One :class:`SystemConfig` describes everything a run needs: telescope, atmosphere, source,
colour bands, pyramid, detector, DM and modal basis, control law, optical-gain tracking and run
length. It is built from YAML (:func:`load_config`) or from the presets shipped in
``polypwfs/presets`` (:func:`load_preset`), and is validated before any computation: a bad value
fails with a one-line message naming the field, the value and the allowed range.

Numbers are SI (metres, seconds, hertz, radians). Any length, time or frequency may instead be a
string with units, parsed once with astropy (``"8 cm"``, ``"1.65 um"``, ``"500 Hz"``). The Fried
parameter ``r0`` is always quoted at 500 nm.
"""

from __future__ import annotations

import hashlib
import json
from importlib import resources
from pathlib import Path
from typing import Annotated, Any, Literal

import yaml
from pydantic import (
    BaseModel,
    BeforeValidator,
    ConfigDict,
    Field,
    ValidationError,
    ValidationInfo,
    field_validator,
    model_validator,
)

from .units import to_si

__all__ = [
    "ConfigError",
    "TelescopeConfig",
    "LayerConfig",
    "AtmosphereConfig",
    "SourceConfig",
    "PyramidConfig",
    "DetectorConfig",
    "DMConfig",
    "ControlConfig",
    "OpticalGainConfig",
    "ADCConfig",
    "RunConfig",
    "SystemConfig",
    "load_config",
    "load_preset",
    "list_presets",
]


class ConfigError(ValueError):
    """Invalid configuration; the message names the field, the value and the allowed range."""


def _quantity(unit: str):
    def parse(value: Any, info: ValidationInfo) -> Any:
        if value is None:
            return None
        return to_si(value, unit, field=info.field_name or "value")

    return BeforeValidator(parse)


Length = Annotated[float, _quantity("m")]
Time = Annotated[float, _quantity("s")]
Frequency = Annotated[float, _quantity("Hz")]
Speed = Annotated[float, _quantity("m/s")]
Angle = Annotated[float, _quantity("deg")]


class _Section(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True, validate_default=True)


class TelescopeConfig(_Section):
    """Telescope pupil.

    ``pupil="circular"``: a disc of ``diameter`` with a central obstruction and ``n_spiders``
    spider arms. ``pupil="keck"``: 36 hexagonal segments (1.8 m corner to corner, 10.95 m
    circumscribed), 2.6 m central obstruction and 6 spiders; ``diameter`` is then the diameter of
    the simulated grid and of the DM/modal basis (10 m in the paper).
    """

    diameter: Length = Field(10.0, gt=0, le=100, description="pupil diameter [m]")
    resolution: int = Field(200, ge=16, le=2048, description="pixels across the pupil")
    pupil: Literal["circular", "keck"] = "circular"
    obstruction_diameter: Length = Field(0.0, ge=0, description="central obstruction diameter [m]")
    n_spiders: int = Field(0, ge=0, le=12)
    spider_width: Length = Field(0.0, ge=0, description="spider arm width [m]")
    spider_angle: Angle = Field(0.0, description="angle of the first spider arm [deg]")

    @model_validator(mode="after")
    def _check(self) -> "TelescopeConfig":
        if self.obstruction_diameter >= self.diameter:
            raise ValueError(
                f"telescope.obstruction_diameter: {self.obstruction_diameter} m must be smaller "
                f"than telescope.diameter ({self.diameter} m)"
            )
        if self.spider_width >= self.diameter / 4:
            raise ValueError(
                f"telescope.spider_width: {self.spider_width} m must be < diameter/4 "
                f"({self.diameter / 4} m)"
            )
        return self

    @property
    def pixel_scale(self) -> float:
        """Pupil-plane pixel size [m]."""
        return self.diameter / self.resolution


class LayerConfig(_Section):
    """One turbulent layer (frozen flow)."""

    altitude: Length = Field(0.0, ge=0, le=30e3, description="layer altitude [m]")
    fraction: float = Field(..., gt=0, le=1, description="fraction of the integrated Cn2")
    wind_speed: Speed = Field(..., ge=0, le=100, description="wind speed [m/s]")
    wind_direction: Angle = Field(0.0, ge=-360, le=360, description="wind direction [deg]")


class AtmosphereConfig(_Section):
    """Von Karman turbulence: r0 at 500 nm, outer scale L0, and a layer profile.

    ``profile="maunakea"`` uses the 7-layer Maunakea median profile (MAOS mk13n50p);
    ``profile="custom"`` uses ``layers``. ``mean_wind_speed``, if set, rescales all layer speeds
    so that the Cn2-weighted mean speed sum(f_i v_i) equals it (the paper quotes 11 m/s).
    """

    r0: Length = Field(0.16, gt=0.005, le=2.0, description="Fried parameter at 500 nm [m]")
    L0: Length = Field(25.0, gt=0.5, le=1e4, description="outer scale [m]")
    profile: Literal["maunakea", "single", "custom"] = "maunakea"
    layers: tuple[LayerConfig, ...] = ()
    mean_wind_speed: Speed | None = Field(None, ge=0, le=100)
    single_layer_wind_speed: Speed = Field(10.0, ge=0, le=100)
    single_layer_wind_direction: Angle = 0.0

    @model_validator(mode="after")
    def _check(self) -> "AtmosphereConfig":
        if self.profile == "custom":
            if not self.layers:
                raise ValueError("atmosphere.layers: profile='custom' needs at least one layer")
            total = sum(layer.fraction for layer in self.layers)
            if abs(total - 1.0) > 1e-3:
                raise ValueError(
                    f"atmosphere.layers: Cn2 fractions must sum to 1 (got {total:.4f})"
                )
        elif self.layers:
            raise ValueError(
                f"atmosphere.layers: only allowed with profile='custom' (profile={self.profile!r})"
            )
        return self


class SourceConfig(_Section):
    """Guide star. ``magnitude=None`` means a noise-free (infinitely bright) source."""

    spectral_type: str = Field("G2V", description="dwarf spectral type, e.g. A0V, G2V, K5V, M0V")
    magnitude: float | None = Field(None, ge=-2, le=25)
    magnitude_band: str = Field("H", description="band in which the magnitude is given")
    throughput: float = Field(0.4, gt=0, le=1, description="telescope + AO + WFS throughput (QE excluded)")


class PyramidConfig(_Section):
    """Modulated pyramid wavefront sensor with a wavelength axis.

    ``bands`` lists standard band names (``["Z", "Y", "J", "H"]``) or ``colour_case`` selects one
    of the paper's cases 1-5. The modulation radius is an *angle*: ``modulation`` lambda/D at
    ``modulation_wavelength`` (default: the shortest band), scaled as lambda_ref/lambda elsewhere.
    """

    bands: tuple[str, ...] = ("Z", "Y", "J", "H")
    colour_case: int | None = Field(None, ge=1, le=5)
    wavelengths_per_band: int = Field(1, ge=1, le=32, description="sub-wavelengths per band")
    n_pixels: int = Field(50, ge=4, le=512, description="detector pixels across each pupil image")
    modulation: float = Field(3.0, ge=0, le=50, description="modulation radius [lambda/D at the reference]")
    modulation_wavelength: Length | None = Field(None, gt=100e-9, lt=20e-6)
    modulation_points: int | None = Field(None, ge=1, le=1024, description="points at the reference wavelength (default: automatic)")
    samples_per_pixel: int = Field(2, ge=1, le=8, description="field samples per detector pixel (sets the field stop)")
    pupil_separation: int = Field(4, ge=0, le=256, description="gap between pupil images [detector pixels]")
    field_stop: float | None = Field(None, gt=0, description="field stop half-width [lambda/D at the reference]")
    signal: Literal["intensities", "slopes"] = "intensities"
    precision: Literal["single", "double"] = "single"
    glass: str | None = Field(None, description="glass of the pyramid faces (N-BK7, fused_silica, ...); None: achromatic")
    apex_angle: Angle = Field(0.0, ge=0, lt=60, description="apex (base) angle of the faces [deg]")
    second_glass: str | None = Field(None, description="second glass of a double pyramid (opposed apex)")
    second_apex_angle: Angle = Field(0.0, ge=0, lt=60, description="apex angle of the second glass [deg]")
    glass_reference_wavelength: Length | None = Field(None, gt=100e-9, lt=20e-6, description="wavelength of nominal pupil registration")
    pupil_shift: float = Field(0.0, ge=-4, le=4, description="pupil registration error, outwards [detector pixels]")
    flattening: float = Field(1.0, gt=0, le=1, description="face slope relative to the nominal pyramid (< 1: flattened)")

    @field_validator("glass", "second_glass")
    @classmethod
    def _known_glass(cls, value: Any, info: ValidationInfo) -> Any:
        if value is not None:
            from .optics.glass import get_glass

            try:
                get_glass(value)
            except ValueError as err:
                raise ValueError(f"pyramid.{info.field_name}: {str(err).removeprefix('glass: ')}") from None
        return value

    @field_validator("bands", mode="before")
    @classmethod
    def _split(cls, value: Any) -> Any:
        if isinstance(value, str):
            # commas separate bands; "Z+Y" inside a list is a merged band group (case 3)
            return tuple(b.strip() for b in value.split(",") if b.strip())
        return value


class DetectorConfig(_Section):
    """Detector behind the pyramid. ``kind="ideal"``: each wavelength counts in its own band,
    QE = 1, no dead time. ``kind="mkid"``: the MKID model of :mod:`polypwfs.wfs.mkid`.

    ``preset`` (``"mec"`` or ``"elt"``) fills the MKID parameters from the paper's detector table;
    fields given explicitly override it.
    """

    kind: Literal["ideal", "mkid"] = "ideal"
    preset: Literal["mec", "elt"] | None = None
    energy_resolution: float | None = Field(None, gt=0, le=1000, description="R = E/FWHM at resolution_wavelength")
    resolution_wavelength: Length | None = Field(None, gt=100e-9, lt=20e-6)
    resolution_exponent: float | None = Field(None, ge=0, le=2, description="R(lambda) = R0 (lambda0/lambda)^alpha")
    quantum_efficiency: float | None = Field(None, gt=0, le=1)
    dark_rate: float | None = Field(None, ge=0, le=1e5, description="dark counts [counts/pixel/s]")
    dead_time: Time | None = Field(None, ge=0, le=1e-2)
    pile_up_window: Time | None = Field(None, ge=0, le=1e-3)
    max_count_rate: float | None = Field(None, gt=0, le=1e8, description="count-rate cap [photons/pixel/s]")
    dead_pixel_fraction: float = Field(0.0, ge=0, lt=1)
    hot_pixel_fraction: float = Field(0.0, ge=0, lt=1)
    hot_pixel_rate: float = Field(100.0, ge=0, description="count rate of a hot pixel [counts/s]")
    photon_noise: bool = True


class DMConfig(_Section):
    """Gaussian-influence deformable mirror on a square (Fried) grid."""

    n_actuators: int = Field(51, ge=3, le=256, description="actuators across the pupil diameter")
    coupling: float = Field(0.35, gt=0.01, lt=0.9, description="influence at the nearest actuator")
    n_modes: int = Field(500, ge=1, le=20000, description="controlled KL modes")

    @model_validator(mode="after")
    def _check(self) -> "DMConfig":
        max_modes = int(3.1416 / 4 * self.n_actuators**2)
        if self.n_modes > max_modes:
            raise ValueError(
                f"dm.n_modes: {self.n_modes} exceeds the ~{max_modes} actuators inside the pupil "
                f"(dm.n_actuators = {self.n_actuators})"
            )
        return self


class ControlConfig(_Section):
    """Modal integrator with a pure loop delay."""

    frame_rate: Frequency = Field(500.0, gt=1, le=1e5, description="WFS frame rate [Hz]")
    delay: int = Field(2, ge=1, le=10, description="loop delay [frames]: a measurement of frame t reaches the DM at t+delay")
    gain: float = Field(0.5, gt=0, lt=2, description="integrator gain (all modes)")
    calibration_amplitude: Length = Field(10e-9, gt=0, le=1e-6, description="push-pull amplitude [m rms OPD]")
    optimise_gains: bool = False


class OpticalGainConfig(_Section):
    """Polychromatic optical-gain tracking and compensation (paper Sec. 4)."""

    tracking: bool = False
    compensation: bool = False
    method: Literal["lsq", "tls"] = "lsq"
    reference_band: str | None = None
    window: Time = Field(0.5, gt=0, description="averaging window of the ratio estimator [s]")
    update_period: Time = Field(0.5, gt=0, description="period of the r0 fit and compensation [s]")
    r0_min: Length = Field(0.04, gt=0.005)
    r0_max: Length = Field(0.40, le=2.0)
    r0_points: int = Field(19, ge=2, le=200)
    optimise_weights: bool = True

    @model_validator(mode="after")
    def _check(self) -> "OpticalGainConfig":
        if self.r0_min >= self.r0_max:
            raise ValueError(
                f"optical_gain.r0_min: {self.r0_min} m must be smaller than r0_max ({self.r0_max} m)"
            )
        if self.compensation and not self.tracking:
            raise ValueError("optical_gain.compensation: needs optical_gain.tracking = true")
        return self


class ADCConfig(_Section):
    """Atmospheric dispersion at the observation and the sensing path's ADC (two counter-rotating
    prism stacks, :mod:`polypwfs.optics.adc`). ``enabled=False``: no dispersion (zenith)."""

    enabled: bool = False
    zenith_angle: Angle = Field(45.0, ge=0, le=70, description="true zenith angle [deg]")
    set_zenith_angle: Angle | None = Field(None, ge=0, le=70, description="zenith angle the ADC is set for [deg] (None: the true one)")
    rotation_error: Angle = Field(0.0, ge=-90, le=90, description="error of each prism's rotation [deg]")
    orientation_error: Angle = Field(0.0, ge=-180, le=180, description="dispersion axis error from the elevation axis [deg]")
    parallactic_angle: Angle = Field(90.0, ge=-360, le=360, description="elevation axis on the detector, from +x [deg]")
    glasses: tuple[str, ...] = Field(("N-BK7", "fused_silica", "CaF2"), description="glasses of each prism stack")
    design_zenith: Angle = Field(60.0, gt=0, le=75, description="zenith angle corrected at rotation 0 [deg]")
    band: tuple[Length, Length] = Field((800e-9, 1800e-9), description="ADC design band [m]")
    pressure: float = Field(60.5e3, gt=1e3, le=1.2e5, description="(dry-air) pressure [Pa]")
    temperature: float = Field(275.5, gt=150, le=350, description="air temperature [K]")
    relative_humidity: float = Field(0.0, ge=0, le=1, description="relative humidity (ciddor only)")
    model: Literal["smith", "ciddor", "owens", "edlen"] = Field("smith", description="refractivity model the ADC is set from")
    sky_model: Literal["smith", "ciddor", "owens", "edlen"] | None = Field(None, description="refractivity of the sky (None: = model)")

    @field_validator("glasses")
    @classmethod
    def _known_glasses(cls, value: Any) -> Any:
        from .optics.glass import get_glass

        if len(value) < 2:
            raise ValueError(f"adc.glasses: need at least two glasses, got {list(value)}")
        for g in value:
            try:
                get_glass(g)
            except ValueError as err:
                raise ValueError(f"adc.glasses: {str(err).removeprefix('glass: ')}") from None
        return value

    @model_validator(mode="after")
    def _check(self) -> "ADCConfig":
        if not self.band[0] < self.band[1]:
            raise ValueError(f"adc.band: start {self.band[0]} m must be below end {self.band[1]} m")
        return self


class RunConfig(_Section):
    """Run length and metrics."""

    duration: Time = Field(0.2, gt=0, le=3600, description="simulated time [s]")
    settle_time: Time = Field(0.05, ge=0, description="time excluded from long-exposure metrics [s]")
    metric_wavelength: Length = Field(2.2e-6, gt=100e-9, lt=20e-6, description="Strehl wavelength [m] (K band)")
    psf_oversampling: int = Field(2, ge=1, le=8)
    psf_every: int = Field(1, ge=1, description="accumulate the PSF every N frames")


class SystemConfig(_Section):
    """The whole system; see the section classes for the fields."""

    name: str = "custom"
    seed: int = Field(1, ge=0)
    telescope: TelescopeConfig = TelescopeConfig()
    atmosphere: AtmosphereConfig = AtmosphereConfig()
    source: SourceConfig = SourceConfig()
    pyramid: PyramidConfig = PyramidConfig()
    detector: DetectorConfig = DetectorConfig()
    dm: DMConfig = DMConfig()
    control: ControlConfig = ControlConfig()
    optical_gain: OpticalGainConfig = OpticalGainConfig()
    adc: ADCConfig = ADCConfig()
    run: RunConfig = RunConfig()

    @model_validator(mode="after")
    def _cross_check(self) -> "SystemConfig":
        t, p = self.telescope, self.pyramid
        if t.resolution % p.n_pixels:
            raise ValueError(
                f"telescope.resolution: {t.resolution} pixels must be a multiple of "
                f"pyramid.n_pixels ({p.n_pixels})"
            )
        if p.samples_per_pixel > t.resolution // p.n_pixels:
            raise ValueError(
                f"pyramid.samples_per_pixel: {p.samples_per_pixel} must be <= telescope.resolution / "
                f"pyramid.n_pixels = {t.resolution // p.n_pixels}"
            )
        if p.pupil_separation % 2:
            raise ValueError(f"pyramid.pupil_separation: {p.pupil_separation} must be even (pupils on whole pixels)")
        if self.run.settle_time >= self.run.duration:
            raise ValueError(
                f"run.settle_time: {self.run.settle_time} s must be shorter than run.duration "
                f"({self.run.duration} s)"
            )
        # band names are checked against the band tables (unknown band, unsorted wavelengths)
        from .spectral.bands import resolve_bands

        field = "pyramid.colour_case" if p.colour_case is not None else "pyramid.bands"
        try:
            resolve_bands(p.bands, colour_case=p.colour_case)
        except ValueError as exc:
            msg = str(exc)
            if not msg.startswith("pyramid."):
                head, _, rest = msg.partition(": ")
                msg = f"{field}: {rest if rest and ' ' not in head else msg}"
            raise ValueError(msg) from None
        return self

    # ------------------------------------------------------------------ helpers
    @property
    def n_frames(self) -> int:
        """Number of loop frames: duration x frame rate."""
        return max(1, int(round(self.run.duration * self.control.frame_rate)))

    def to_dict(self) -> dict[str, Any]:
        return self.model_dump(mode="json")

    def to_yaml(self) -> str:
        return yaml.safe_dump(self.to_dict(), sort_keys=False)

    def hash(self, *sections: str) -> str:
        """Stable SHA-1 of the given sections (all when none), to key caches of derived data."""
        data = self.to_dict()
        if sections:
            data = {k: data[k] for k in sections}
        return hashlib.sha1(json.dumps(data, sort_keys=True).encode()).hexdigest()[:16]

    def updated(self, **changes: Any) -> "SystemConfig":
        """A validated copy with dotted-path changes, e.g. ``updated(**{"atmosphere.r0": 0.08})``."""
        data = self.to_dict()
        for path, value in changes.items():
            node = data
            keys = path.split(".")
            for key in keys[:-1]:
                if key not in node or not isinstance(node[key], dict):
                    raise ConfigError(f"{path}: unknown configuration section {key!r}")
                node = node[key]
            if keys[-1] not in node:
                raise ConfigError(f"{path}: unknown configuration field {keys[-1]!r}")
            node[keys[-1]] = value
        return validate_config(data)


def _format_error(exc: ValidationError) -> str:
    lines = []
    for err in exc.errors():
        loc = ".".join(str(x) for x in err["loc"]) or "config"
        msg = err["msg"].removeprefix("Value error, ")
        value = err.get("input")
        last = loc.split(".")[-1]
        if msg.startswith(last + ":"):
            lines.append(loc + msg[len(last):])
        elif ":" in msg.split(" ")[0]:
            lines.append(msg)
        elif isinstance(value, (int, float, str)) and not isinstance(value, bool):
            lines.append(f"{loc}: {msg} (got {value!r})")
        else:
            lines.append(f"{loc}: {msg}")
    return "; ".join(lines)


def validate_config(data: dict[str, Any]) -> SystemConfig:
    """Validate a mapping into a :class:`SystemConfig`, raising :class:`ConfigError`."""
    if not isinstance(data, dict):
        raise ConfigError(f"config: expected a mapping, got {type(data).__name__}")
    try:
        return SystemConfig.model_validate(data)
    except ValidationError as exc:
        raise ConfigError(_format_error(exc)) from None


def load_config(path: str | Path) -> SystemConfig:
    """Load a YAML configuration file, or a preset name (``"demo"``, ``"keck2-paper"``)."""
    p = Path(path)
    if not p.exists():
        if str(path) in list_presets():
            return load_preset(str(path))
        raise ConfigError(f"config: file {str(path)!r} not found (presets: {', '.join(list_presets())})")
    try:
        data = yaml.safe_load(p.read_text())
    except yaml.YAMLError as exc:
        raise ConfigError(f"config: {p}: not valid YAML ({exc})") from None
    data = data or {}
    base = data.pop("preset", None) if isinstance(data, dict) else None
    if base is not None:
        merged = _deep_merge(load_preset(base).to_dict(), data)
        return validate_config(merged)
    return validate_config(data)


def _deep_merge(base: dict[str, Any], over: dict[str, Any]) -> dict[str, Any]:
    out = dict(base)
    for key, value in over.items():
        if isinstance(value, dict) and isinstance(out.get(key), dict):
            out[key] = _deep_merge(out[key], value)
        else:
            out[key] = value
    return out


def list_presets() -> list[str]:
    """Names of the presets shipped with the package."""
    folder = resources.files("polypwfs") / "presets"
    return sorted(f.name.removesuffix(".yaml") for f in folder.iterdir() if f.name.endswith(".yaml"))


def load_preset(name: str) -> SystemConfig:
    """Load a shipped preset by name."""
    names = list_presets()
    if name not in names:
        raise ConfigError(f"preset: unknown preset {name!r} (available: {', '.join(names)})")
    text = (resources.files("polypwfs") / "presets" / f"{name}.yaml").read_text()
    return validate_config(yaml.safe_load(text))
