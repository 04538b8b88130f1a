"""Colour bands: standard photometric bands, bands from an MKID energy resolution, colour groups.

A :class:`Band` is a wavelength interval with a representative wavelength. The PWFS is simulated
at one wavelength per band (the paper, Sec. "Simulation framework") or at several sub-wavelengths
per band (:meth:`Band.sample_wavelengths`), weighted flat or by the photon spectrum of the guide
star. A band *group* (the paper's case 3, "Z+Y" and "J+H") spans its members' outer edges but
collects light only inside its members (:attr:`Band.segments`).

The colour cases 1-5 of the paper are in :mod:`polypwfs.spectral.cases`; photon rates per band
are in :mod:`polypwfs.spectral.photometry`. See ``docs/bands.md`` for the equations and sources.
"""

from __future__ import annotations

import math
import re
from dataclasses import dataclass
from typing import Iterable, Protocol, Sequence

import numpy as np

__all__ = [
    "Band",
    "PhotonSpectrumLike",
    "STANDARD_BANDS",
    "DEFAULT_LAMBDA0_M",
    "get_band",
    "monochromatic_band",
    "MONOCHROMATIC_WIDTH_M",
    "resolve_bands",
    "merge_bands",
    "energy_resolution",
    "bands_from_resolution",
]

#: Reference wavelength [m] of the energy resolution R0 used by default. The paper quotes MKID
#: resolutions "at 400 nm"; its Case-1 table (R0 = 19, 800-1800 nm) implies R0 * lambda0 = 7.8 um,
#: i.e. lambda0 = 410 nm, which is what we adopt so that ``bands_from_resolution(19, 800 nm,
#: 1800 nm)`` reproduces that table (see docs/bands.md, "Choice of lambda0").
DEFAULT_LAMBDA0_M = 410e-9

_MAX_BANDS = 10_000


class PhotonSpectrumLike(Protocol):
    """Anything that integrates a photon spectral density over wavelength intervals.

    ``integrate(start_m, end_m)`` broadcasts its two arrays of interval edges [m] and returns the
    photon flux in each interval [photons s^-1 m^-2] (zero for an empty interval).
    :class:`polypwfs.spectral.photometry.PhotonSpectrum` is the implementation used here.
    """

    def integrate(self, start_m: np.ndarray, end_m: np.ndarray) -> np.ndarray: ...


@dataclass(frozen=True)
class Band:
    """A colour band.

    Attributes
    ----------
    name : str
        Band name (``"Z"``, ``"H"``, ``"B3"``, ``"Z+Y"``).
    start_m, end_m : float
        Band edges [m], ``start_m < end_m``. For a group, the outer edges of its members.
    centre_m : float
        Representative (effective) wavelength [m] used when the band is simulated at one
        wavelength.
    members : tuple of Band
        For a group made by :func:`merge_bands`, the bands it is made of (sorted, disjoint);
        empty for a simple band. Light is collected only inside the members.
    """

    name: str
    start_m: float
    end_m: float
    centre_m: float
    members: tuple["Band", ...] = ()

    def __post_init__(self) -> None:
        if not (0 < self.start_m < self.end_m):
            raise ValueError(
                f"band {self.name!r}: edges must satisfy 0 < start < end (got {self.start_m}, {self.end_m} m)"
            )
        if not (self.start_m <= self.centre_m <= self.end_m):
            raise ValueError(
                f"band {self.name!r}: centre {self.centre_m} m outside [{self.start_m}, {self.end_m}] m"
            )
        for m in self.members:
            if m.start_m < self.start_m or m.end_m > self.end_m:
                raise ValueError(f"band {self.name!r}: member {m.name!r} lies outside the group edges")

    @property
    def width_m(self) -> float:
        """Band width [m]: for a group, the summed width of its members (the light-collecting width)."""
        return float(sum(b - a for a, b in self.segments))

    @property
    def segments(self) -> tuple[tuple[float, float], ...]:
        """Wavelength intervals ``(start_m, end_m)`` that collect light, sorted [m]."""
        if not self.members:
            return ((self.start_m, self.end_m),)
        return tuple((m.start_m, m.end_m) for m in self.members)

    def sample_wavelengths(
        self, n: int, spectrum: PhotonSpectrumLike | None = None
    ) -> tuple[np.ndarray, np.ndarray]:
        """Sub-wavelengths representing the band and their photon weights.

        ``n = 1`` returns the centre wavelength with weight 1 (the paper: one representative
        wavelength per band). For ``n > 1`` the light-collecting part of the band
        (:attr:`segments`) is cut into ``n`` equal-width sub-intervals; each is represented by its
        midpoint. The weight of sub-interval k is its share of the band's photons,

            w_k = N_k / sum_j N_j,   N_k = integral over sub-interval k of n_ph(lambda) d lambda,

        with ``n_ph`` the photon spectral density of ``spectrum`` (a spectral type, see
        :func:`polypwfs.spectral.photometry.stellar_spectrum`), or ``n_ph = const`` (flat
        weights 1/n) when ``spectrum`` is None. Photon weighting goes beyond the paper.

        Parameters
        ----------
        n : int
            Number of sub-wavelengths, >= 1.
        spectrum : PhotonSpectrumLike, optional
            Source photon spectrum; None for a photon-flat spectrum.

        Returns
        -------
        wavelengths : ndarray, shape (n,)  [m]
        weights : ndarray, shape (n,), summing to 1
        """
        if n < 1:
            raise ValueError(f"wavelengths_per_band: must be >= 1, got {n}")
        if n == 1:
            return np.array([self.centre_m]), np.ones(1)
        seg = np.array(self.segments)  # (n_seg, 2)
        cum = np.concatenate([[0.0], np.cumsum(seg[:, 1] - seg[:, 0])])  # (n_seg + 1,)
        u = np.linspace(0.0, cum[-1], n + 1)  # sub-interval edges in in-band coordinate
        u_mid = 0.5 * (u[1:] + u[:-1])
        k = np.clip(np.searchsorted(cum, u_mid, side="right") - 1, 0, len(seg) - 1)
        wavelengths = seg[k, 0] + (u_mid - cum[k])
        if spectrum is None:
            return wavelengths, np.full(n, 1.0 / n)
        # overlap of every sub-interval (rows) with every segment (columns)
        lo = np.maximum(u[:-1, None], cum[None, :-1])
        hi = np.minimum(u[1:, None], cum[None, 1:])
        width = np.clip(hi - lo, 0.0, None)
        start = np.where(width > 0, seg[None, :, 0] + (lo - cum[None, :-1]), seg[None, :, 0])
        photons = np.asarray(spectrum.integrate(start, start + width)).sum(axis=1)  # (n,)
        return wavelengths, photons / photons.sum()


# Edges are the half-maximum points of each filter, centres the wavelength at which the zero
# point is quoted or the effective wavelength:
# - Z, Y: UKIRT WFCAM filters, 0.83-0.925 and 0.97-1.07 um (Hewett et al. 2006, MNRAS 367, 454;
#   UKIRT WFCAM filter pages); centres: effective wavelengths for Vega from Hewett et al. (2006).
# - J, H, K: MKO-NIR (Tokunaga, Simons & Vacca 2002, PASP 114, 180); centres: isophotal
#   wavelengths of Tokunaga & Vacca (2005, PASP 117, 421).
# - V, Rc, Ic (Johnson-Cousins): effective wavelength +- FWHM/2 with lambda_eff and the FWHM
#   Delta-lambda of Bessell, Castelli & Plez (1998, A&A 333, 231), Table A2.
STANDARD_BANDS: dict[str, Band] = {
    b.name: b
    for b in (
        Band("V", 0.5025e-6, 0.5875e-6, 0.545e-6),
        Band("R", 0.566e-6, 0.716e-6, 0.641e-6),
        Band("I", 0.723e-6, 0.873e-6, 0.798e-6),
        Band("Z", 0.830e-6, 0.925e-6, 0.8817e-6),
        Band("Y", 0.970e-6, 1.070e-6, 1.0305e-6),
        Band("J", 1.170e-6, 1.330e-6, 1.250e-6),
        Band("H", 1.490e-6, 1.780e-6, 1.644e-6),
        Band("K", 2.030e-6, 2.370e-6, 2.198e-6),
    )
}


MONOCHROMATIC_WIDTH_M = 1e-9
"""Width [m] of a monochromatic band (:func:`monochromatic_band`): the interval its photometry
integrates; the sensor sees its centre only."""

_MONOCHROMATIC = re.compile(r"^\s*(\d+(?:\.\d*)?|\.\d+)\s*(nm|um|µm)\s*$", re.IGNORECASE)


def monochromatic_band(wavelength_m: float) -> Band:
    """A one-wavelength band at ``wavelength_m`` [m] (100 nm - 20 um), named ``"<nm>nm"``.

    It is :data:`MONOCHROMATIC_WIDTH_M` wide, centred on the wavelength, so the photometry of the
    source has an interval to integrate; with one wavelength per band (its width is far below
    15% of its centre) the pyramid sees the centre only: a monochromatic sensor, as the paper's
    noise-versus-wavelength figure uses. ``pyramid.bands: [1250nm]`` selects one.
    """
    lam = float(wavelength_m)
    if not (100e-9 < lam < 20e-6):
        raise ValueError(f"band: a monochromatic band must lie between 100 nm and 20 um (got {lam * 1e9:g} nm)")
    half = MONOCHROMATIC_WIDTH_M / 2
    return Band(f"{lam * 1e9:.6g}nm", lam - half, lam + half, lam)


def get_band(name: str) -> Band:
    """Look up a standard band by name (case-insensitive), or a monochromatic band given as a
    wavelength (``"1250nm"``, ``"1.25um"``; :func:`monochromatic_band`)."""
    key = name.strip().upper()
    if key in STANDARD_BANDS:
        return STANDARD_BANDS[key]
    match = _MONOCHROMATIC.match(name)
    if match is not None:
        value, unit = float(match.group(1)), match.group(2).lower()
        return monochromatic_band(value / (1e9 if unit == "nm" else 1e6))
    raise ValueError(
        f"band: unknown band {name!r} (known: {', '.join(STANDARD_BANDS)}, or a wavelength such as 1250nm)"
    )


def merge_bands(bands: Sequence[Band], name: str | None = None) -> Band:
    """Merge bands into one colour group (the paper's case 3: Z+Y, J+H).

    The group spans the outer edges of its members and collects light only inside them (the
    atmospheric absorption gaps between Z and Y, J and H stay dark). Its centre is the
    width-weighted mean of the members' centres.

    Parameters
    ----------
    bands : sequence of Band
        Disjoint bands (groups are flattened into their members).
    name : str, optional
        Group name; default the members' names joined by ``"+"``.
    """
    if not bands:
        raise ValueError("merge_bands: needs at least one band")
    members = sorted(
        (m for b in bands for m in (b.members or (b,))), key=lambda b: b.start_m
    )
    for a, b in zip(members[:-1], members[1:]):
        if a.end_m > b.start_m + 1e-15:
            raise ValueError(f"merge_bands: bands {a.name} and {b.name} overlap")
    w = np.array([b.width_m for b in members])
    centre = float(np.sum(w * [b.centre_m for b in members]) / w.sum())
    return Band(
        name or "+".join(b.name for b in bands),
        members[0].start_m,
        members[-1].end_m,
        centre,
        tuple(members) if len(members) > 1 else (),
    )


def _check_sorted(bands: Sequence[Band]) -> None:
    names = [b.name for b in bands]
    duplicate = next((n for i, n in enumerate(names) if n in names[:i]), None)
    if duplicate is not None:
        raise ValueError(f"pyramid.bands: duplicate band {duplicate} (each band once, from short to long)")
    for a, b in zip(bands[:-1], bands[1:]):
        if not a.centre_m < b.centre_m:
            raise ValueError(
                "pyramid.bands: wavelengths must be sorted from short to long "
                f"({a.name} at {a.centre_m * 1e9:.0f} nm comes before {b.name} at {b.centre_m * 1e9:.0f} nm)"
            )
        if a.end_m > b.start_m + 1e-15:
            raise ValueError(f"pyramid.bands: bands {a.name} and {b.name} overlap")


def resolve_bands(names: Iterable[str], colour_case: int | None = None) -> tuple[Band, ...]:
    """Turn a list of band names (or a colour case) into sorted, validated :class:`Band` objects.

    A name ``"Z+Y"`` denotes the merged group of Z and Y. ``colour_case`` (1-5, the paper's
    Sec. "Colour bands distribution") takes precedence over ``names``.
    """
    if colour_case is not None:
        from .cases import colour_case as _case

        bands = _case(colour_case)
    else:
        names = list(names)
        if not names:
            raise ValueError("pyramid.bands: at least one band is required")
        found: list[Band] = []
        for name in names:
            parts = [p for p in name.split("+") if p]
            if len(parts) > 1:
                found.append(merge_bands([get_band(p) for p in parts], name))
            else:
                found.append(get_band(name))
        bands = tuple(found)
    _check_sorted(bands)
    return tuple(bands)


# --------------------------------------------------------------------------- MKID bands
def energy_resolution(
    wavelength_m: float | np.ndarray,
    R0: float,
    *,
    alpha: float = 1.0,
    lambda0_m: float = DEFAULT_LAMBDA0_M,
) -> float | np.ndarray:
    """Energy resolution of an MKID, R(lambda) = E / FWHM_E = R0 (lambda0 / lambda)^alpha.

    ``alpha = 1`` is a constant energy FWHM (R proportional to E, the Mazin-lab simulators'
    convention); ``alpha = 0.5`` is the Fano limit (R proportional to sqrt(E)). The paper's
    Eq. (``eq:energy_res``) prints R = R0 * lambda / lambda0, but its Case-1 table follows the
    alpha = 1 law written here (R falls with wavelength); see docs/bands.md.

    Parameters
    ----------
    wavelength_m : float or ndarray  [m]
    R0 : float
        Resolution at ``lambda0_m``.
    alpha : float
        Exponent of the law, >= 0.
    lambda0_m : float
        Reference wavelength of ``R0`` [m].

    Returns
    -------
    float or ndarray, same shape as ``wavelength_m`` (dimensionless).
    """
    return R0 * (lambda0_m / np.asarray(wavelength_m, dtype=float)) ** alpha


def bands_from_resolution(
    R0: float,
    start_m: float,
    end_m: float,
    *,
    alpha: float = 1.0,
    lambda0_m: float = DEFAULT_LAMBDA0_M,
    prefix: str = "B",
) -> tuple[Band, ...]:
    """Contiguous colour bands resolvable by an MKID with resolution R(lambda) between two wavelengths.

    Band centres are one resolution element (one FWHM) apart, the first half an FWHM above
    ``start_m``, and the edges lie halfway between neighbouring centres:

        dl(lambda) = lambda / R(lambda) = lambda^(1 + alpha) / (R0 lambda0^alpha)   (FWHM in wavelength)
        c_1 = start + dl(start) / 2,   c_(k+1) = c_k + dl(c_k)
        edges: e_0 = start,  e_k = (c_k + c_(k+1)) / 2

    Bands are kept while their upper edge e_k <= ``end_m``; the light between the last edge and
    ``end_m`` is not used. With R0 = 19, lambda0 = 410 nm, alpha = 1 over 800-1800 nm this gives
    the paper's Case-1 table (Sec. "Colour bands distribution", Table ``tab:Case_1``) within
    0.4% on every edge (docs/bands.md).

    Parameters
    ----------
    R0 : float
        Energy resolution E/FWHM at ``lambda0_m``, > 0.
    start_m, end_m : float
        Wavelength range [m], 0 < start < end.
    alpha : float
        Exponent of R(lambda) = R0 (lambda0/lambda)^alpha: 1 = constant energy FWHM (default),
        0.5 = Fano limited.
    lambda0_m : float
        Reference wavelength of ``R0`` [m] (default :data:`DEFAULT_LAMBDA0_M`).
    prefix : str
        Bands are named ``prefix + "1"``, ``prefix + "2"``, ... from short to long wavelength.

    Returns
    -------
    tuple of Band, length n_band, sorted by wavelength.

    Raises
    ------
    ValueError
        Naming the argument, its value and the allowed range, or when no band fits.
    """
    for label, value in (("R0", R0), ("alpha", alpha), ("lambda0_m", lambda0_m),
                         ("start_m", start_m), ("end_m", end_m)):
        if not math.isfinite(value):
            raise ValueError(f"{label}: must be finite, got {value!r}")
    if R0 <= 0:
        raise ValueError(f"R0: energy resolution must be > 0, got {R0}")
    if not 0 <= alpha <= 2:
        raise ValueError(f"alpha: resolution exponent must be in [0, 2], got {alpha}")
    if lambda0_m <= 0:
        raise ValueError(f"lambda0_m: reference wavelength must be > 0 m, got {lambda0_m}")
    if not 0 < start_m < end_m:
        raise ValueError(
            f"start_m: must satisfy 0 < start < end (got start = {start_m:.6g} m, end = {end_m:.6g} m)"
        )

    def fwhm(lam: float) -> float:
        return lam ** (1.0 + alpha) / (R0 * lambda0_m**alpha)

    centres = [start_m + 0.5 * fwhm(start_m)]
    edges = [start_m]
    tol = 1e-12 * end_m
    while True:
        nxt = centres[-1] + fwhm(centres[-1])
        upper = 0.5 * (centres[-1] + nxt)
        if upper > end_m + tol:
            centres.pop()
            break
        edges.append(upper)
        centres.append(nxt)
        if len(centres) > _MAX_BANDS:
            raise ValueError(
                f"R0: {R0} gives more than {_MAX_BANDS} bands between {start_m} and {end_m} m"
            )
    if not centres:
        raise ValueError(
            f"R0: no band of one FWHM (R0 = {R0} at {lambda0_m * 1e9:.0f} nm, alpha = {alpha}) fits "
            f"between {start_m * 1e9:.1f} and {end_m * 1e9:.1f} nm; raise R0 or widen the range"
        )
    return tuple(
        Band(f"{prefix}{k + 1}", edges[k], edges[k + 1], centres[k]) for k in range(len(centres))
    )
