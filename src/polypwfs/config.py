"""Validated, declarative configuration of a polychromatic PWFS AO system.

One :class:`SystemConfig` describes everything a run needs: telescope, atmosphere, source,
colour bands, pyramid, detector, DM and modal basis, control law, optical-gain tracking and run
length. It is built from YAML (:func:`load_config`) or from the presets shipped in
``polypwfs/presets`` (:func:`load_preset`), and is validated before any computation: a bad value
fails with a one-line message naming the field, the value and the allowed range.

Numbers are SI (metres, seconds, hertz, radians). Any length, time or frequency may instead be a
string with units, parsed once with astropy (``"8 cm"``, ``"1.65 um"``, ``"500 Hz"``); a quantity
of another physical type is refused, never converted (``frame_rate: 5 km``), and a dimensionless
field refuses units with a dimension. The Fried parameter ``r0`` is always quoted at 500 nm.

Validation rules that every section gets from :class:`_Section` (so a new field gets them by
declaring its type and, where needed, one marker in ``Annotated``):

* **Units.** A field typed :data:`Length`, :data:`Time`, :data:`Frequency`, :data:`Speed` or
  :data:`Angle` (a :class:`Unit` marker) takes a number in SI or a string of that physical type;
  any other ``float`` field takes a number or a dimensionless string (``"50 %"``). NaN and
  infinities are refused everywhere.
* **Fields that apply only sometimes** (:class:`Requires`): ``pyramid.bands`` is used only
  without ``colour_case``, ``single_layer_*`` only with ``profile: single``, the MKID parameters
  only with ``kind: mkid``. Setting such a field where it would be ignored is a contradiction and
  is refused.
* **Fields that transform other fields** (:class:`Rescales`): ``atmosphere.mean_wind_speed``
  rescales the layer speeds. It must never silently transform a field the user set: set both
  explicitly and the configuration is refused; inherit it from a preset while setting the speeds
  yourself and the preset's value is dropped (:func:`merge_config`).

"Set explicitly" is pydantic's ``model_fields_set``. A file that starts from a preset is merged
onto the preset *as written in the preset file* (not onto its defaults-filled dump), so the
merged configuration's explicit fields are exactly those written in the preset or the file.
"""

from __future__ import annotations

import hashlib
import json
import types
import typing
from collections.abc import Callable
from dataclasses import dataclass
from functools import lru_cache
from importlib import resources
from pathlib import Path
from typing import Annotated, Any, Literal, Mapping

import yaml
from pydantic import (
    BaseModel,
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
    "Unit",
    "Requires",
    "Rescales",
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
    "merge_config",
    "validate_config",
    "list_presets",
    "LATER_FIELDS",
    "LEGACY_VALUES",
]


class ConfigError(ValueError):
    """Invalid configuration; the message names the field, the value and the allowed range."""


@dataclass(frozen=True)
class Unit:
    """``Annotated`` marker: the field is a quantity in the SI unit ``unit`` (:func:`~polypwfs.units.to_si`)."""

    unit: str


@dataclass(frozen=True, init=False)
class Requires:
    """``Annotated`` marker: the field is used only when other fields of its section have given values.

    ``Requires(profile="single")``, ``Requires(colour_case=None)``, ``Requires(kind=("mkid",))``.
    Setting the field explicitly (to anything but ``None``) where the condition fails is refused.
    """

    conditions: tuple[tuple[str, tuple[Any, ...]], ...]

    def __init__(self, **conditions: Any) -> None:
        object.__setattr__(
            self, "conditions", tuple((k, v if isinstance(v, tuple) else (v,)) for k, v in conditions.items())
        )

    def failing(self, values: Mapping[str, Any]) -> tuple[str, Any] | None:
        """The first condition ``(field, value)`` that ``values`` does not meet, or None."""
        for name, allowed in self.conditions:
            if values[name] not in allowed:
                return name, values[name]
        return None

    def describe(self) -> str:
        def one(name: str, allowed: tuple[Any, ...]) -> str:
            words = ["null (unset)" if a is None else repr(a) for a in allowed]
            return f"{name} is {' or '.join(words)}"

        return " and ".join(one(n, a) for n, a in self.conditions)


@dataclass(frozen=True, init=False)
class Rescales:
    """``Annotated`` marker: the field, when not None, transforms the values of ``targets``."""

    targets: tuple[str, ...]

    def __init__(self, *targets: str) -> None:
        object.__setattr__(self, "targets", tuple(targets))


Length = Annotated[float, Unit("m")]
Time = Annotated[float, Unit("s")]
Frequency = Annotated[float, Unit("Hz")]
Speed = Annotated[float, Unit("m/s")]
Angle = Annotated[float, Unit("deg")]
Pressure = Annotated[float, Unit("Pa")]
Temperature = Annotated[float, Unit("K")]


def _markers(annotation: Any, metadata: list[Any]) -> list[Any]:
    """Every ``Annotated`` metadata object of a field, also inside ``X | None``."""
    found = list(metadata)
    stack = [annotation]
    while stack:
        tp = stack.pop()
        if typing.get_origin(tp) is Annotated:
            found.extend(tp.__metadata__)
            stack.append(typing.get_args(tp)[0])
        else:
            stack.extend(a for a in typing.get_args(tp) if a is not type(None))
    return found


def _types(annotation: Any) -> set[Any]:
    """The plain types a field accepts (``float | None`` -> {float})."""
    out, stack = set(), [annotation]
    while stack:
        tp = stack.pop()
        args = typing.get_args(tp)
        if typing.get_origin(tp) is Annotated:
            stack.append(args[0])
        elif args and typing.get_origin(tp) in (typing.Union, types.UnionType):
            stack.extend(a for a in args if a is not type(None))
        else:
            out.add(tp)
    return out


@lru_cache(maxsize=None)
def _field_rules(cls: type) -> dict[str, dict[str, Any]]:
    """Per field of a section: its unit ("1" for a plain float), Requires and Rescales markers."""
    rules = {}
    for name, info in cls.model_fields.items():
        marks = _markers(info.annotation, info.metadata)
        unit = next((m.unit for m in marks if isinstance(m, Unit)), None)
        if unit is None and _types(info.annotation) == {float}:
            unit = "1"
        rules[name] = {
            "unit": unit,
            "requires": next((m for m in marks if isinstance(m, Requires)), None),
            "rescales": next((m for m in marks if isinstance(m, Rescales)), None),
        }
    return rules


class _Section(BaseModel):
    """Base of every section: frozen, no unknown keys, finite numbers, the rules of the module docstring."""

    model_config = ConfigDict(extra="forbid", frozen=True, validate_default=True, allow_inf_nan=False)

    @field_validator("*", mode="before")
    @classmethod
    def _parse_units(cls, value: Any, info: ValidationInfo) -> Any:
        unit = _field_rules(cls)[info.field_name]["unit"]
        if unit is None or value is None or (unit == "1" and not isinstance(value, str)):
            return value
        if isinstance(value, (list, tuple)):  # a tuple of quantities (``tuple[Length, Length]``)
            return tuple(
                v if v is None or (unit == "1" and not isinstance(v, str)) else to_si(v, unit, field=f"{info.field_name}[{i}]")
                for i, v in enumerate(value)
            )
        return to_si(value, unit, field=info.field_name)

    @model_validator(mode="after")
    def _explicit_fields(self, info: ValidationInfo) -> "_Section":
        if info.context and info.context.get("dump"):
            return self  # a full dump of a valid configuration (validate_config(..., dump=True))
        rules = _field_rules(type(self))
        given = self.model_fields_set
        for name in [n for n in rules if n in given]:  # declaration order: a stable first error
            requires, rescales = rules[name]["requires"], rules[name]["rescales"]
            value = getattr(self, name)
            if value is None:
                continue
            if requires is not None and (bad := requires.failing(self.__dict__)) is not None:
                raise ValueError(
                    f"{name}: used only when {requires.describe()}, but {bad[0]} is {bad[1]!r}: "
                    f"remove {name} or change {bad[0]}"
                )
            if rescales is not None:
                clash = [t for t in rescales.targets if t in given]
                if clash:
                    raise ValueError(
                        f"{name}: {value!r} would rescale {clash[0]}, which is also set; give one of "
                        f"them (a field you set is never transformed by another)"
                    )
        return self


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
    ``profile="custom"`` uses ``layers``; ``profile="single"`` one ground layer with
    ``single_layer_wind_speed``. ``mean_wind_speed``, if set, rescales all layer speeds so that
    the Cn2-weighted mean speed sum(f_i v_i) equals it (the paper quotes 11 m/s); it cannot be
    combined with speeds you set yourself (``layers``, ``single_layer_wind_speed``).
    """

    r0: Length = Field(0.16, gt=0.005, le=2.0, description="Fried parameter at 500 nm [m]")
    L0: Length = Field(25.0, gt=0.5, le=1e4, description="outer scale [m]")
    profile: Literal["maunakea", "single", "custom"] = "maunakea"
    layers: Annotated[tuple[LayerConfig, ...], Requires(profile="custom")] = ()
    mean_wind_speed: Annotated[Speed | None, Rescales("single_layer_wind_speed", "layers")] = Field(None, ge=0, le=100)
    single_layer_wind_speed: Annotated[Speed, Requires(profile="single")] = Field(10.0, ge=0, le=100)
    single_layer_wind_direction: Annotated[Angle, Requires(profile="single")] = 0.0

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

    bands: Annotated[tuple[str, ...], Requires(colour_case=None)] = ("Z", "Y", "J", "H")
    colour_case: int | None = Field(None, ge=1, le=5)
    wavelengths_per_band: int | None = Field(
        None, ge=1, le=32, description="sub-wavelengths per band (default: 3 for merged bands and bands wider than 15% of their centre, else 1)"
    )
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


_MKID = Requires(kind="mkid")


class DetectorConfig(_Section):
    """Detector behind the pyramid. ``kind="ideal"``: each wavelength counts in its own band,
    QE = 1, no dead time. ``kind="mkid"``: the MKID model of :mod:`polypwfs.wfs.mkid`.

    ``preset`` (``"mec"`` or ``"elt"``) fills the MKID parameters from the paper's detector table;
    fields given explicitly override it. The MKID parameters apply only with ``kind="mkid"``.
    """

    kind: Literal["ideal", "mkid"] = "ideal"
    preset: Annotated[Literal["mec", "elt"] | None, _MKID] = None
    energy_resolution: Annotated[float | None, _MKID] = Field(None, gt=0, le=1000, description="R = E/FWHM at resolution_wavelength")
    resolution_wavelength: Annotated[Length | None, _MKID] = Field(None, gt=100e-9, lt=20e-6)
    resolution_exponent: Annotated[float | None, _MKID] = Field(None, ge=0, le=2, description="R(lambda) = R0 (lambda0/lambda)^alpha")
    quantum_efficiency: Annotated[float | None, _MKID] = Field(None, gt=0, le=1)
    dark_rate: Annotated[float | None, _MKID] = Field(None, ge=0, le=1e5, description="dark counts [counts/pixel/s]")
    dead_time: Annotated[Time | None, _MKID] = Field(None, ge=0, le=1e-2)
    pile_up_window: Annotated[Time | None, _MKID] = Field(None, ge=0, le=1e-3)
    max_count_rate: Annotated[float | None, _MKID] = Field(None, gt=0, le=1e8, description="count-rate cap [photons/pixel/s]")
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
    source: Literal["tracker", "psf", "lut"] = Field("tracker", description="estimate of the compensated gains")
    truth_frames: int = Field(200, ge=0, le=1_000_000, description="frames of the closed-loop PSF behind og_true (0: off)")
    gain_min: float = Field(0.1, gt=0, le=1, description="lower clamp of the compensated optical gains")
    gain_max: float = Field(1.5, ge=1, le=10, description="upper clamp of the compensated optical gains")
    max_fit_residual: float = Field(0.3, gt=0, description="rms ratio residual above which an r0 fit is held")
    max_gain_drop: float = Field(0.2, gt=0, le=1, description=(
        "source psf: largest relative fall of a band's mean PSF-derived gain between two updates; a larger fall "
        "is a loss of lock and returns the loop to its uncompensated state for the rest of the run"))

    @model_validator(mode="after")
    def _check(self) -> "OpticalGainConfig":
        if self.r0_min >= self.r0_max:
            raise ValueError(
                f"optical_gain.r0_min: {self.r0_min} m must be smaller than r0_max ({self.r0_max} m)"
            )
        if self.compensation and self.source == "tracker" and not self.tracking:
            raise ValueError("optical_gain.compensation: source 'tracker' needs optical_gain.tracking = true")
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
    pressure: Pressure = Field(60.5e3, gt=1e3, le=1.2e5, description="(dry-air) pressure [Pa]")
    temperature: Temperature = Field(275.5, gt=150, le=350, description="air temperature [K]")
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
        from .spectral.photometry import dwarf_colours

        field = "pyramid.colour_case" if p.colour_case is not None else "pyramid.bands"
        try:
            bands = resolve_bands(p.bands, colour_case=p.colour_case)
        except ValueError as exc:
            msg = str(exc)
            if not msg.startswith("pyramid."):
                head, _, rest = msg.partition(": ")
                msg = f"{field}: {rest if rest and ' ' not in head else msg}"
            raise ValueError(msg) from None
        # the source against the photometric tables, here rather than after the KL basis is built
        colours = dwarf_colours(self.source.spectral_type)  # "source.spectral_type: unknown ..."
        if self.source.magnitude_band.strip().upper() not in colours:
            raise ValueError(
                f"source.magnitude_band: unknown band {self.source.magnitude_band!r} "
                f"(known: {', '.join(colours)})"
            )
        og = self.optical_gain
        names = [b.name for b in bands]
        if og.reference_band is not None and og.reference_band not in names:
            raise ValueError(
                f"optical_gain.reference_band: {og.reference_band!r} is not one of the bands ({', '.join(names)})"
            )
        if og.tracking:
            if len(bands) < 2:
                raise ValueError(
                    f"optical_gain.tracking: needs at least 2 colour bands for ratios (bands: {', '.join(names)}); "
                    "a single-band sensor compensates with optical_gain.source: psf or lut and tracking: false"
                )
            for key in ("window", "update_period"):
                value = getattr(og, key)
                if value > self.run.duration:
                    raise ValueError(
                        f"optical_gain.{key}: {value:g} s is longer than the run (run.duration = "
                        f"{self.run.duration:g} s); allowed up to run.duration"
                    )
        if og.source == "lut" and (og.compensation or og.tracking) and not og.r0_min <= self.atmosphere.r0 <= og.r0_max:
            raise ValueError(
                f"optical_gain.source: 'lut' needs atmosphere.r0 ({self.atmosphere.r0} m) inside "
                f"[optical_gain.r0_min, r0_max] = [{og.r0_min}, {og.r0_max}] m"
            )
        return self

    # ------------------------------------------------------------------ helpers
    @property
    def n_frames(self) -> int:
        """Number of loop frames: duration x frame rate."""
        return max(1, int(round(self.run.duration * self.control.frame_rate)))

    def to_dict(self, *, explicit: bool = False) -> dict[str, Any]:
        """Every field (JSON types); ``explicit=True``: only the fields set in the preset, the
        file or :meth:`updated` -- the form that validates back to an identical configuration,
        explicit fields included (to send a configuration to another process)."""
        return self.model_dump(mode="json", exclude_unset=explicit)

    def to_yaml(self) -> str:
        return yaml.safe_dump(self.to_dict(), sort_keys=False)

    def hash(self, *sections: str) -> str:
        """Stable SHA-1 of the given sections (all when none), to key caches of derived data."""
        data = self.to_dict()
        if sections:
            data = {k: data[k] for k in sections}
        return hashlib.sha1(json.dumps(data, sort_keys=True).encode()).hexdigest()[:16]

    def updated(self, **changes: Any) -> "SystemConfig":
        """A validated copy with dotted-path changes, e.g. ``updated(**{"atmosphere.r0": 0.08})``.

        The changes are merged onto the fields set in this configuration as
        :func:`merge_config` merges a file onto its preset: a change wins over every field it
        contradicts (``pyramid.colour_case`` drops inherited ``bands``).
        """
        full = self.to_dict()
        over: dict[str, Any] = {}
        for path, value in changes.items():
            node, target = full, over
            keys = path.split(".")
            for key in keys[:-1]:
                if key not in node or not isinstance(node[key], dict):
                    raise ConfigError(f"{path}: unknown configuration section {key!r}")
                node = node[key]
                target = target.setdefault(key, {})
            if keys[-1] not in node:
                raise ConfigError(f"{path}: unknown configuration field {keys[-1]!r}")
            target[keys[-1]] = value
        return validate_config(merge_config(self.model_dump(mode="json", exclude_unset=True), over))


def _model_at(loc: tuple[Any, ...]) -> type[BaseModel] | None:
    """The section class that holds the field at ``loc`` (a pydantic error location)."""
    model: Any = SystemConfig
    for key in loc[:-1]:
        if isinstance(key, int):
            continue
        info = model.model_fields.get(key) if isinstance(model, type) and issubclass(model, BaseModel) else None
        if info is None:
            return None
        model = next((t for t in _section_types(info.annotation)), None)
        if model is None:
            return None
    return model


def _section_types(annotation: Any) -> list[type[BaseModel]]:
    """Section classes inside an annotation (``LayerConfig`` in ``tuple[LayerConfig, ...]``)."""
    out, stack = [], [annotation]
    while stack:
        tp = stack.pop()
        if isinstance(tp, type) and issubclass(tp, BaseModel):
            out.append(tp)
        else:
            stack.extend(typing.get_args(tp))
    return out


def _format_error(exc: ValidationError) -> str:
    """One line for all the errors: ``section.field: what is wrong (allowed range or type)``."""
    lines = []
    for err in exc.errors():
        loc = ".".join(str(x) for x in err["loc"]) or "config"
        msg = err["msg"].removeprefix("Value error, ")
        value = err.get("input")
        last = loc.split(".")[-1]
        head, sep, rest = msg.partition(": ")
        if err["type"] == "extra_forbidden":
            model = _model_at(err["loc"])
            allowed = f" (allowed: {', '.join(model.model_fields)})" if model is not None else ""
            lines.append(f"{loc}: unknown field{allowed}")
        elif sep and head == last:
            lines.append(f"{loc}: {rest}")
        elif sep and head.isidentifier() and loc != "config":
            lines.append(f"{loc}.{msg}")  # a section's rule names its field: "mean_wind_speed: ..."
        elif sep and " " not in head:
            lines.append(msg)  # already a full path: "pyramid.bands: ..."
        elif isinstance(value, (int, float, str)) and not isinstance(value, bool):
            lines.append(f"{loc}: {msg} (got {value!r})")
        else:
            lines.append(f"{loc}: {msg}")
    return "; ".join(" ".join(line.split()) for line in lines)


def validate_config(data: dict[str, Any], *, dump: bool = False) -> SystemConfig:
    """Validate a mapping into a :class:`SystemConfig`, raising :class:`ConfigError`.

    ``dump=True``: ``data`` is a full dump of a configuration (:meth:`SystemConfig.to_dict`, the
    ``config`` attribute of telemetry, a sweep case): every field is written, so the rules on
    explicitly set fields (``Requires``, ``Rescales``) are not applied; every other check is.
    """
    if not isinstance(data, dict):
        raise ConfigError(f"config: expected a mapping, got {type(data).__name__}")
    try:
        return SystemConfig.model_validate(data, context={"dump": True} if dump else None)
    except ValidationError as exc:
        raise ConfigError(_format_error(exc)) from None


LATER_FIELDS: dict[str, Callable[[dict[str, Any]], bool]] = {
    # the PSF-source compensator's loss-of-lock guard (0.1.0 after the og_tracking full run)
    "optical_gain.max_gain_drop": lambda d: bool(d["optical_gain"]["compensation"]) and d["optical_gain"]["source"] == "psf",
}
"""Configuration fields added after studies were computed, each with the condition under which
it acts on a case (given the case's ``to_dict()``).

A sweep case's identity (:func:`polypwfs.sweep.spec.identity_config`) leaves such a field out
while it cannot act, so that adding a field to the configuration keeps the ids of the finished
cases it does not touch: ``polypwfs reproduce`` skips them instead of recomputing hours of
studies. Where the field acts, it is part of the identity and the case is recomputed. A new
field that can change existing cases' results is registered here with the exact condition and
its :data:`LEGACY_VALUES` entry (docs/sweeps.md, "Case identity");
``tests/sweep/test_case_identity.py`` checks that the committed full-size cases keep their ids.
"""

LEGACY_VALUES: dict[str, Any] = {
    "optical_gain.max_gain_drop": 1.0,  # a fall of 100%: never (the gains are >= gain_min > 0), no guard
}
"""The value of each :data:`LATER_FIELDS` field that reproduces the behaviour from before it
existed. A stored configuration written before the field (a telemetry file's or a sweep case's
``config`` attribute) is read back with it (:func:`load_config`), so it reruns as it ran."""


NO_PRESET = "none"
"""``preset: none`` in a file: every field not written takes the default documented in this module."""


def load_config(path: str | Path) -> SystemConfig:
    """Load a YAML configuration file, or a preset name (``"demo"``, ``"keck2-paper"``).

    A file must say what it starts from: ``preset: <name>`` (merged with :func:`merge_config`)
    or ``preset: none`` (the documented defaults of the section classes), unless it writes every
    field of every section (a stored configuration: the ``config`` attribute of telemetry or of
    a sweep case, saved as YAML), which is read back as it is. Any other file without a
    ``preset`` key, an empty file, a directory, a binary file and invalid YAML are refused with
    a one-line :class:`ConfigError`; nothing is ever filled in silently.
    """
    p = Path(path)
    presets = ", ".join(list_presets())
    if not p.exists():
        if str(path) in list_presets():
            return load_preset(str(path))
        raise ConfigError(f"config: file {str(path)!r} not found (presets: {presets})")
    if p.is_dir():
        raise ConfigError(f"config: {str(p)!r} is a directory; give a YAML file or a preset name ({presets})")
    try:
        raw = p.read_bytes()
    except OSError as exc:
        raise ConfigError(f"config: cannot read {str(p)!r} ({exc.strerror})") from None
    try:
        text = raw.decode("utf-8")
        if "\x00" in text:
            raise UnicodeDecodeError("utf-8", raw, 0, 1, "NUL byte")
    except UnicodeDecodeError:
        raise ConfigError(f"config: {str(p)!r} is not a text YAML file (binary or not UTF-8)") from None
    try:
        data = yaml.safe_load(text)
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None)
        where = f"line {mark.line + 1}, column {mark.column + 1}: " if mark is not None else ""
        problem = getattr(exc, "problem", None) or str(exc)
        raise ConfigError(f"config: {str(p)!r} is not valid YAML ({where}{' '.join(problem.split())})") from None
    if data is None:
        data = {}
    if not isinstance(data, dict):
        raise ConfigError(f"config: {str(p)!r} must be a YAML mapping (section: values), got {type(data).__name__}")
    if "preset" not in data and _is_full_dump(data):
        return validate_config(_with_legacy_fields(data), dump=True)  # a stored configuration
    if "preset" not in data:
        raise ConfigError(
            f"config: {str(p)!r} has no 'preset:' key; start it with 'preset: <name>' ({presets}) or "
            f"'preset: {NO_PRESET}' to take every field you do not write from the documented defaults"
        )
    base = data.pop("preset")
    if base is None or base == NO_PRESET:
        return validate_config(data)
    if not isinstance(base, str) or base not in list_presets():
        raise ConfigError(f"preset: unknown preset {base!r} (available: {presets}, or {NO_PRESET})")
    return validate_config(merge_config(_preset_data(base), data))


def _is_full_dump(data: Mapping[str, Any]) -> bool:
    """Whether ``data`` writes every field of every section, as :meth:`SystemConfig.to_yaml` does
    (the ``config`` attribute of telemetry and of a sweep case): such a file fills nothing in, so
    it needs no ``preset`` key and is read back with ``validate_config(..., dump=True)``. A dump
    written before a :data:`LATER_FIELDS` field existed lacks only that field; it counts too."""
    later = {tuple(f.split(".")) for f in LATER_FIELDS}

    def same_keys(have: Any, want: Any, path: tuple[str, ...]) -> bool:
        if not isinstance(want, dict):
            return True
        if not isinstance(have, dict):
            return False
        missing = {k for k in set(want) - set(have) if path + (k,) not in later}
        return not missing and set(have) <= set(want) and all(same_keys(have[k], want[k], path + (k,)) for k in have)

    return same_keys(dict(data), SystemConfig().to_dict(), ())


def _with_legacy_fields(data: Mapping[str, Any]) -> dict[str, Any]:
    """``data`` with each missing :data:`LATER_FIELDS` field set to its :data:`LEGACY_VALUES`."""
    out = {k: (dict(v) if isinstance(v, dict) else v) for k, v in data.items()}
    for field in LATER_FIELDS:
        section, name = field.split(".", 1)
        if isinstance(out.get(section), dict) and name not in out[section]:
            out[section][name] = LEGACY_VALUES[field]
    return out


def merge_config(
    base: Mapping[str, Any], over: Mapping[str, Any], model: type[BaseModel] | None = None
) -> dict[str, Any]:
    """Merge the explicit fields ``over`` (a file, or :meth:`SystemConfig.updated`) onto ``base``.

    Sections merge field by field; anything else in ``over`` replaces ``base``. Then a field
    that came only from ``base`` is dropped (it takes its default) where ``over`` makes it wrong:

    * it is a :class:`Requires` field whose condition ``over`` breaks (a preset's ``bands`` when
      the file sets ``colour_case``);
    * it is a condition of a :class:`Requires` field that ``over`` sets (a preset's
      ``colour_case`` when the file sets ``bands``) and its default meets the condition;
    * it is a :class:`Rescales` field and ``over`` sets one of its targets (a preset's
      ``mean_wind_speed`` when the file sets ``single_layer_wind_speed``).

    Fields set explicitly on both sides that contradict each other are left for validation to
    refuse.
    """
    model = SystemConfig if model is None else model
    out = dict(base)
    for key, value in over.items():
        info = model.model_fields.get(key)
        sections = _section_types(info.annotation) if info is not None else []
        if sections and isinstance(value, dict) and isinstance(out.get(key), dict):
            out[key] = merge_config(out[key], value, sections[0])
        else:
            out[key] = value
    if not issubclass(model, _Section):
        return out
    rules = _field_rules(model)

    def current(name: str) -> Any:
        return out[name] if name in out else model.model_fields[name].default

    for key in over:
        requires = rules.get(key, {}).get("requires")
        if requires is None or over[key] is None:
            continue
        for name, allowed in requires.conditions:
            if name not in over and name in out and out[name] not in allowed and model.model_fields[name].default in allowed:
                del out[name]
    for key in [k for k in out if k not in over and k in rules]:
        requires, rescales = rules[key]["requires"], rules[key]["rescales"]
        if requires is not None and requires.failing({n: current(n) for n, _ in requires.conditions}):
            del out[key]
        elif rescales is not None and any(t in over for t in rescales.targets):
            del out[key]
    return out


def list_presets() -> list[str]:
    """Names of the presets shipped with the package."""
    folder = resources.files("polypwfs") / "presets"
    return sorted(f.name.removesuffix(".yaml") for f in folder.iterdir() if f.name.endswith(".yaml"))


def _preset_data(name: str) -> dict[str, Any]:
    """A preset's fields as written in its YAML file (its explicit fields)."""
    names = list_presets()
    if name not in names:
        raise ConfigError(f"preset: unknown preset {name!r} (available: {', '.join(names)})")
    return yaml.safe_load((resources.files("polypwfs") / "presets" / f"{name}.yaml").read_text())


def load_preset(name: str) -> SystemConfig:
    """Load a shipped preset by name."""
    return validate_config(_preset_data(name))
