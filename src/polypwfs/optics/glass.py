"""Optical glasses: Sellmeier refractive indices and prism deviation.

The index of a glass follows the Sellmeier formula with the manufacturer's (or the measuring
paper's) coefficients, shipped in ``optics/data/sellmeier.csv`` with their sources::

    n^2(lambda) - 1 = sum_{i=1..3} B_i lambda^2 / (lambda^2 - C_i)        (lambda in um, C_i in um^2)

Glasses: N-BK7, N-F2, N-SF11 (SCHOTT data sheets), fused silica (Malitson 1965) and CaF2
(Malitson 1963). The indices are those of the glass in air as the catalogues give them (relative
to air at standard conditions); the ~3e-4 difference to vacuum is common to every wavelength
to 1e-6 and cancels in the differential quantities used here (pupil separation, ADC residual).

Prism deviation, for a prism of apex angle ``alpha`` used at normal incidence on its first face
(the pyramid's flat back face, one face of an ADC prism), the exit refraction gives::

    delta(lambda) = arcsin(n(lambda) sin alpha) - alpha          (exact)
    delta(lambda) ~ (n(lambda) - 1) alpha                         (thin prism, alpha << 1)

and a cemented stack of prisms with opposed apices (a double pyramid, an ADC doublet or triplet)
deviates by the signed sum ``sum_j (n_j - 1) alpha_j`` in the thin limit; the exact form is traced
face by face in :func:`prism_stack_deviation`.
"""

from __future__ import annotations

import csv
from dataclasses import dataclass
from functools import lru_cache
from typing import Sequence
from importlib import resources

import numpy as np

__all__ = ["Glass", "get_glass", "glass_names", "prism_deviation", "prism_stack_deviation"]


@dataclass(frozen=True)
class Glass:
    """One glass: Sellmeier coefficients and the catalogue's d-line index and Abbe number.

    Attributes
    ----------
    name : str
    b : tuple of float
        Sellmeier B_1..B_3 (dimensionless).
    c : tuple of float
        Sellmeier C_1..C_3 [um^2].
    range_m : tuple of float
        Wavelength range of validity of the formula [m].
    nd, vd : float
        Catalogue index at 587.56 nm and Abbe number (for validation only).
    """

    name: str
    b: tuple[float, float, float]
    c: tuple[float, float, float]
    range_m: tuple[float, float]
    nd: float
    vd: float

    def index(self, wavelength: float | np.ndarray) -> np.ndarray:
        """Refractive index n(lambda), the Sellmeier formula above.

        Parameters
        ----------
        wavelength : float or array_like
            Wavelength [m], any shape, inside ``range_m``.

        Returns
        -------
        numpy.ndarray
            n, the shape of ``wavelength``.
        """
        lam = np.asarray(wavelength, dtype=float)
        lo, hi = self.range_m
        if np.any(lam < lo * (1 - 1e-9)) or np.any(lam > hi * (1 + 1e-9)):
            raise ValueError(
                f"glass {self.name}: wavelength {lam.min():.4g}-{lam.max():.4g} m outside the "
                f"Sellmeier range {lo:.3g}-{hi:.3g} m"
            )
        l2 = (lam * 1e6) ** 2
        n2 = 1.0 + sum(b * l2 / (l2 - c) for b, c in zip(self.b, self.c))
        return np.sqrt(n2)


@lru_cache(maxsize=1)
def _catalogue() -> dict[str, Glass]:
    text = resources.files("polypwfs.optics").joinpath("data/sellmeier.csv").read_text()
    rows = csv.DictReader(line for line in text.splitlines() if line and not line.startswith("#"))
    out = {}
    for r in rows:
        out[r["name"].lower()] = Glass(
            name=r["name"],
            b=(float(r["B1"]), float(r["B2"]), float(r["B3"])),
            c=(float(r["C1"]), float(r["C2"]), float(r["C3"])),
            range_m=(float(r["min_um"]) * 1e-6, float(r["max_um"]) * 1e-6),
            nd=float(r["nd"]),
            vd=float(r["vd"]),
        )
    return out


def glass_names() -> tuple[str, ...]:
    """Names of the shipped glasses."""
    return tuple(g.name for g in _catalogue().values())


def get_glass(name: str | Glass) -> Glass:
    """A shipped glass by name (case-insensitive), e.g. ``"N-BK7"``, ``"fused_silica"``."""
    if isinstance(name, Glass):
        return name
    try:
        return _catalogue()[str(name).lower()]
    except KeyError:
        raise ValueError(f"glass: unknown glass {name!r} (available: {', '.join(glass_names())})") from None


def prism_deviation(
    glass: str | Glass, apex_angle: float, wavelength: float | np.ndarray, *, thin: bool = False
) -> np.ndarray:
    """Deviation of a prism used at normal incidence on its first face [rad].

    ``delta = arcsin(n sin alpha) - alpha`` (exact), or ``(n - 1) alpha`` with ``thin=True``.

    Parameters
    ----------
    glass : str or Glass
    apex_angle : float
        Apex angle alpha [rad], 0 < alpha and n sin(alpha) < 1 (no total internal reflection).
    wavelength : float or array_like
        [m], any shape.
    """
    n = get_glass(glass).index(wavelength)
    if thin:
        return (n - 1.0) * apex_angle
    s = n * np.sin(apex_angle)
    if np.any(s >= 1):
        raise ValueError(f"apex_angle: {apex_angle} rad gives total internal reflection (n sin(alpha) >= 1)")
    return np.arcsin(s) - apex_angle


def prism_stack_deviation(
    glasses: "Sequence[str | Glass]",
    apex_angles: "tuple[float, ...] | list[float] | np.ndarray",
    wavelength: float | np.ndarray,
    *,
    thin: bool = False,
) -> np.ndarray:
    """Deviation of a cemented stack of prisms (double pyramid face, ADC doublet or triplet) [rad].

    Glass ``j`` lies between faces ``j`` and ``j + 1``; face 0 (the entrance) is normal to the
    incoming ray and face ``j`` is tilted by ``t_j = sum_{i<j} alpha_i`` from it (signed apex
    angles: opposed prisms have opposite signs). Exact ray trace in the principal section: at
    face ``j`` the ray, at angle ``d`` from the entrance normal (towards the base of the first
    prism), meets the face at incidence ``d + t_j`` and refracts by Snell's law,
    ``n_j sin(d + t_j) = n_{j+1} sin(d' + t_j)``, with ``n = 1`` after the last glass.
    Thin-prism limit (``thin=True``): ``delta = sum_j (n_j - 1) alpha_j``.

    Parameters
    ----------
    glasses : sequence of str or Glass, length k
    apex_angles : sequence of float, length k
        Signed apex angles [rad].
    wavelength : float or array_like
        [m], any shape.

    Returns
    -------
    numpy.ndarray
        Deviation [rad], the shape of ``wavelength``; positive towards the first prism's base.
    """
    if len(glasses) != len(apex_angles) or not len(glasses):
        raise ValueError("prism stack: give one apex angle per glass (at least one)")
    lam = np.asarray(wavelength, dtype=float)
    n = [get_glass(g).index(lam) for g in glasses] + [np.ones_like(lam)]
    if thin:
        return sum((nj - 1.0) * a for nj, a in zip(n, apex_angles))
    d = np.zeros_like(lam)
    tilt = 0.0
    for j, a in enumerate(apex_angles):
        tilt += a
        s = n[j] / n[j + 1] * np.sin(d + tilt)
        if np.any(np.abs(s) >= 1):
            raise ValueError(f"prism stack: total internal reflection at face {j + 1} (apex angles {list(apex_angles)})")
        d = np.arcsin(s) - tilt
    return d
