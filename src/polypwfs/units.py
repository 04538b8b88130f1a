"""Parsing of physical quantities at the configuration boundary.

Inside the package every number is an SI float (metres, seconds, radians, hertz). At the edge
(YAML files, the CLI, keyword arguments of public constructors) a value may be given either as
a plain number, already in SI, or as a string with units such as ``"8 cm"``, ``"1.65 um"``,
``"500 Hz"`` or ``"3 arcsec"``. Strings are parsed once, here, with :mod:`astropy.units`.
"""

from __future__ import annotations

import math
from functools import lru_cache

import astropy.units as u

__all__ = ["to_si", "parse_range", "parse_range_spec"]

_SI_UNITS = {
    "m": u.m,
    "s": u.s,
    "Hz": u.Hz,
    "rad": u.rad,
    "deg": u.deg,
    "m/s": u.m / u.s,
    "Pa": u.Pa,
    "K": u.K,
    "1": u.dimensionless_unscaled,
}


@lru_cache(maxsize=512)
def _parse(text: str) -> u.Quantity:
    return u.Quantity(text)


def to_si(value: float | int | str, unit: str, *, field: str = "value") -> float:
    """Convert ``value`` to a float in the SI unit ``unit``, refusing any other physical type.

    A quantity must have the dimension of ``unit``: ``"5 km"`` is refused for a frequency and
    ``"1e10 Hz"`` for a length. No equivalency is applied (astropy's spectral equivalencies would
    turn a length into a frequency), so a wavelength is always a length. A dimensionless target
    (``unit="1"``) accepts plain numbers and dimensionless quantities (``"50 %"``) only.

    Parameters
    ----------
    value
        A number (taken to be in ``unit`` already) or a string with units (``"8 cm"``). A string
        without units (``"0.08"``) is a number in ``unit``.
    unit
        Target unit, one of ``m, s, Hz, rad, deg, m/s, Pa, K, 1``. ``deg`` is returned in degrees.
    field
        Name of the configuration field or CLI flag, used in error messages.

    Raises
    ------
    ValueError
        If the string cannot be parsed, has another physical type than ``unit``, or is not
        finite; the one-line message names ``field`` and the expected physical type.
    """
    target = _SI_UNITS[unit]
    expected = _expected(unit)
    if isinstance(value, bool):
        raise ValueError(f"{field}: expected {expected}, got {value!r}")
    if isinstance(value, (int, float)):
        out = float(value)
    elif isinstance(value, str):
        try:
            q = _parse(value.strip())
        except (TypeError, ValueError):
            raise ValueError(f"{field}: cannot parse {value!r} as a number with units; expected {expected}") from None
        if q.unit == u.dimensionless_unscaled:
            out = float(q.value)
        else:
            try:
                out = float(q.to_value(target))
            except u.UnitsError:
                kind = str(q.unit.physical_type)
                kind = "a quantity with units" if kind == "unknown" else _article(kind)
                raise ValueError(f"{field}: {value!r} is {kind}; expected {expected}") from None
    else:
        raise ValueError(f"{field}: expected {expected}, got {type(value).__name__} {value!r}")
    if not math.isfinite(out):
        raise ValueError(f"{field}: must be finite, got {value!r}")
    return out


def _expected(unit: str) -> str:
    """``"a length [m]"``: the physical type and SI unit of a target, for error messages."""
    if unit == "1":
        return "a dimensionless number"
    return f"{_article(str(_SI_UNITS[unit].physical_type))} [{unit}]"


def _article(noun: str) -> str:
    return f"{'an' if noun[:1] in 'aeiou' else 'a'} {noun}"


def parse_range_spec(text: str, unit: str, *, field: str = "range") -> tuple[float, float, int]:
    """Parse ``"start:stop:num[unit]"`` (e.g. ``"5:30:26cm"``) into ``(start, stop, num)``, SI.

    Nothing is allocated, so a caller can check ``num`` (memory, limits) before building the grid.
    """
    try:
        start, stop, rest = text.split(":")
    except ValueError:
        raise ValueError(f"{field}: expected 'start:stop:num<unit>' (e.g. 5:30:26cm), got {text!r}") from None
    num_str = "".join(ch for ch in rest if ch.isdigit())
    unit_str = rest[len(num_str):].strip()
    if not num_str or not rest.startswith(num_str):
        raise ValueError(f"{field}: expected 'start:stop:num<unit>' with an integer num >= 1 (e.g. 5:30:26cm), got {text!r}")
    num = int(num_str)
    if num < 1:
        raise ValueError(f"{field}: number of points must be >= 1, got {num}")
    a = to_si(f"{start} {unit_str}" if unit_str else start, unit, field=field)
    b = to_si(f"{stop} {unit_str}" if unit_str else stop, unit, field=field)
    return a, b, num


def parse_range(text: str, unit: str, *, field: str = "range") -> list[float]:
    """Parse ``"start:stop:num[unit]"`` (e.g. ``"5:30:26cm"``) into ``num`` SI values, inclusive."""
    a, b, num = parse_range_spec(text, unit, field=field)
    if num == 1:
        return [a]
    return [a + (b - a) * i / (num - 1) for i in range(num)]
