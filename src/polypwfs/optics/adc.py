"""Atmospheric dispersion corrector (ADC): two counter-rotating prisms, and its residual.

Atmospheric refraction lifts a star's image towards the zenith by ``R(lambda) = (n(lambda) - 1)
tan z`` (:mod:`polypwfs.atmosphere.dispersion`); relative to a reference wavelength the image is
spread along the elevation axis by ``Delta R(lambda) = R(lambda) - R(lambda_ref)``.

The ADC is a pair of identical prisms, each a cemented stack of glasses (here a triplet, as in
the GNAO ADC the paper cites) that leaves ``lambda_ref`` undeviated and disperses by
``delta(lambda) = D(lambda) - D(lambda_ref)`` with ``D`` the stack's deviation
(:func:`polypwfs.optics.glass.prism_stack_deviation`). Counter-rotated by ``+phi`` and ``-phi``
from the position where their dispersions add (Wynne 1997), the components across the elevation
axis cancel and the net dispersion is::

    A(lambda, phi) = 2 cos(phi) delta(lambda) / M                               [rad on the sky]

``M`` is the angular magnification from the sky to the ADC beam (1 for prisms specified in
sky angles). The residual dispersion, a wavelength-dependent tip/tilt, is (elevation, cross)::

    r(lambda) = ( Delta R(lambda) - cos(psi) A(lambda, phi),  -sin(psi) A(lambda, phi) )

with ``psi`` an error of the ADC's orientation with respect to the parallactic angle. The
rotation that corrects zenith angle ``z`` minimises the peak-to-valley of ``Delta R - 2 cos(phi)
delta / M`` over the band (:meth:`ADC.rotation_for`).

Analytic cases (the tests): for a well-matched ADC (``2 delta / M ~ Delta R(z_max)``) an ADC set
for zenith angle ``z_set`` while observing at ``z`` leaves ``r = (1 - tan z_set / tan z)
Delta R(lambda)``, and a rotation error ``epsilon`` leaves ``r = (1 - cos(phi + epsilon) /
cos phi) Delta R(lambda)``, both to the small design residual.

Design (:meth:`ADC.design`): the triplet's signed apex angles minimise the peak-to-valley of
``Delta R(z_design) - 2 delta`` over the design band at rotation 0 subject to zero deviation at
``lambda_ref`` (a thin-prism linear programme), then Gauss-Newton iterations make the exact ray
trace reproduce that dispersion.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.optimize import linprog, minimize_scalar

from ..atmosphere.dispersion import MAUNAKEA_DRY_PRESSURE, MAUNAKEA_TEMPERATURE, refraction_angle
from .glass import get_glass, prism_stack_deviation

__all__ = ["Air", "ADC", "AtmosphericDispersion", "atmospheric_dispersion", "LAMBDA_Z_OVER_D_MAS", "MAS", "lambda_over_d_mas"]

MAS = np.pi / 180 / 3600e3
"""One milliarcsecond [rad]."""

LAMBDA_Z_OVER_D_MAS = 17.0
"""The paper's unit for dispersion requirements: the Keck diffraction limit at the shortest PWFS
wavelength, "lambda/D = 17 mas" (Sec. "Atmospheric Dispersion Correction")."""


def lambda_over_d_mas(wavelength: float, diameter: float) -> float:
    """lambda/D [mas] (16.6 mas for Z, 881.7 nm, on Keck's 10.95 m: the paper's "17 mas")."""
    return wavelength / diameter / MAS


@dataclass(frozen=True)
class Air:
    """Site conditions and refractivity model (arguments of
    :func:`polypwfs.atmosphere.dispersion.refractivity`)."""

    pressure: float = MAUNAKEA_DRY_PRESSURE
    temperature: float = MAUNAKEA_TEMPERATURE
    model: str = "smith"
    relative_humidity: float = 0.0

    def kwargs(self) -> dict:
        return {"pressure": self.pressure, "temperature": self.temperature, "model": self.model,
                "relative_humidity": self.relative_humidity}


def atmospheric_dispersion(
    wavelength: float | np.ndarray, reference_wavelength: float, zenith_angle: float, air: Air = Air()
) -> np.ndarray:
    """``Delta R(lambda) = R(lambda) - R(lambda_ref)`` [rad], positive towards the zenith for bluer light."""
    return refraction_angle(wavelength, zenith_angle, **air.kwargs()) - refraction_angle(
        reference_wavelength, zenith_angle, **air.kwargs()
    )


@dataclass(frozen=True)
class ADC:
    """Two identical counter-rotating prism stacks.

    Attributes
    ----------
    glasses : tuple of str
        Glasses of each prism stack (e.g. a triplet).
    apex_angles : tuple of float
        Signed apex angles of the stack [rad].
    reference_wavelength : float
        Wavelength the ADC leaves undeviated [m].
    magnification : float
        Angular magnification sky -> ADC beam (1: prisms in sky angles).
    """

    glasses: tuple[str, ...]
    apex_angles: tuple[float, ...]
    reference_wavelength: float
    magnification: float = 1.0

    # ------------------------------------------------------------------ design
    @classmethod
    def design(
        cls,
        glasses: tuple[str, ...] = ("N-BK7", "fused_silica", "CaF2"),
        band: tuple[float, float] = (800e-9, 1800e-9),
        design_zenith: float = np.radians(60.0),
        reference_wavelength: float | None = None,
        air: Air = Air(),
        magnification: float = 1.0,
        n_samples: int = 101,
    ) -> "ADC":
        """Apex angles that correct ``design_zenith`` at rotation 0 over ``band`` (module docstring).

        Parameters
        ----------
        glasses : tuple of str
            Two or more glasses of :mod:`polypwfs.optics.glass`.
        band : (float, float)
            Design band [m].
        design_zenith : float
            Zenith angle corrected with the prisms' dispersions aligned [rad]; larger zenith
            angles are out of range.
        reference_wavelength : float, optional
            Undeviated wavelength [m]; default the band's mid-point.
        """
        glasses = tuple(get_glass(g).name for g in glasses)
        if len(glasses) < 2:
            raise ValueError("adc.glasses: need at least two glasses to cancel the deviation at the reference")
        lo, hi = band
        ref = 0.5 * (lo + hi) if reference_wavelength is None else float(reference_wavelength)
        lam = np.linspace(lo, hi, n_samples)
        target = atmospheric_dispersion(lam, ref, design_zenith, air) * magnification / 2.0  # per prism
        # thin prisms: delta = sum_j a_j (n_j(lam) - n_j(ref)), constraint sum_j a_j (n_j(ref) - 1) = 0;
        # minimax over the band (linear programme in the constraint's null space, a free offset
        # since the peak-to-valley residual ignores one): min t, |target - delta - c| <= t
        n = np.array([get_glass(g).index(lam) for g in glasses])  # (k, n_lam)
        n_ref = np.array([get_glass(g).index(ref) for g in glasses])  # (k,)
        null = np.linalg.svd((n_ref - 1.0)[None, :])[2][1:].T  # (k, k-1) basis of the constraint
        basis = (n - n_ref[:, None]).T @ null  # (n_lam, k-1)
        scale = np.abs(target).max()
        m = basis.shape[1]
        ones = np.ones((lam.size, 1))
        a_ub = np.block([[basis, ones, -ones], [-basis, -ones, -ones]]) / scale
        b_ub = np.concatenate([target, -target]) / scale
        cost = np.zeros(m + 2)
        cost[-1] = 1.0
        lp = linprog(cost, A_ub=a_ub, b_ub=b_ub, bounds=[(None, None)] * (m + 1) + [(0, None)], method="highs")
        if not lp.success:
            raise ValueError(f"adc.glasses: no ADC design found for {glasses} ({lp.message})")
        apex = null @ lp.x[:m]
        thin_dispersion = basis @ lp.x[:m]
        # exact ray trace: Gauss-Newton so that the traced dispersion equals the thin-prism design
        # over the band with zero deviation at the reference
        def model(a):
            d = prism_stack_deviation(glasses, a, np.append(lam, ref))
            return np.append(d[:-1] - d[-1] - thin_dispersion, d[-1]) / scale
        for _ in range(4):
            f0 = model(apex)
            step = 1e-7 * max(1.0, float(np.abs(apex).max()))
            jac = np.stack([(model(apex + step * e) - f0) / step for e in np.eye(apex.size)], axis=1)
            apex = apex - np.linalg.lstsq(jac, f0, rcond=None)[0]
        return cls(glasses, tuple(float(a) for a in apex), ref, float(magnification))

    # ------------------------------------------------------------------ optics
    def prism_dispersion(self, wavelength: float | np.ndarray) -> np.ndarray:
        """``delta(lambda) = D(lambda) - D(lambda_ref)`` of one prism stack [rad in the ADC beam]."""
        lam = np.asarray(wavelength, dtype=float)
        d = prism_stack_deviation(self.glasses, self.apex_angles, np.append(lam.ravel(), self.reference_wavelength))
        return (d[:-1] - d[-1]).reshape(lam.shape)

    def dispersion(self, wavelength: float | np.ndarray, rotation: float) -> np.ndarray:
        """Net dispersion on the sky ``A = 2 cos(phi) delta / M`` along the elevation axis [rad]."""
        return 2.0 * np.cos(rotation) * self.prism_dispersion(wavelength) / self.magnification

    def rotation_for(
        self, zenith_angle: float, air: Air = Air(), band: tuple[float, float] = (800e-9, 1800e-9), n_samples: int = 101
    ) -> float:
        """Rotation ``phi`` [rad] correcting ``zenith_angle`` over ``band``: the one minimising the
        peak-to-valley residual, in ``[0, pi/2]`` (beyond the design zenith angle it stays at 0).
        """
        lam = np.linspace(band[0], band[1], n_samples)
        dr = atmospheric_dispersion(lam, self.reference_wavelength, zenith_angle, air)
        a = self.dispersion(lam, 0.0)
        fit = minimize_scalar(lambda c: np.ptp(dr - c * a), bounds=(0.0, 1.0), method="bounded",
                              options={"xatol": 1e-10})
        return float(np.arccos(np.clip(fit.x, 0.0, 1.0)))

    def residual(
        self,
        wavelength: float | np.ndarray,
        zenith_angle: float,
        rotation: float,
        air: Air = Air(),
        orientation_error: float = 0.0,
    ) -> np.ndarray:
        """Residual dispersion ``r(lambda)`` (elevation, cross-elevation) [rad on the sky].

        Parameters
        ----------
        wavelength : array_like, shape (n_wavelength,)
            [m].
        zenith_angle : float
            True zenith angle [rad].
        rotation : float
            ADC rotation ``phi`` [rad] (0: dispersions aligned, maximum correction).
        air : Air
        orientation_error : float
            Error ``psi`` of the ADC's dispersion axis from the elevation axis [rad].

        Returns
        -------
        ndarray, shape (n_wavelength, 2)
            Relative to ``reference_wavelength``, which is undeviated by the ADC.
        """
        lam = np.atleast_1d(np.asarray(wavelength, dtype=float))
        dr = atmospheric_dispersion(lam, self.reference_wavelength, zenith_angle, air)
        a = self.dispersion(lam, rotation)
        return np.stack([dr - np.cos(orientation_error) * a, -np.sin(orientation_error) * a], axis=-1)

    def rotation_response(self, wavelength: float | np.ndarray, rotation: float) -> np.ndarray:
        """``d r_elevation / d phi = 2 sin(phi) delta(lambda) / M`` [rad/rad], shape of ``wavelength``."""
        return 2.0 * np.sin(rotation) * self.prism_dispersion(wavelength) / self.magnification


class AtmosphericDispersion:
    """Residual dispersion of one observation, as seen by the wavefront sensor: the component
    the loop asks for each sensing wavelength's tip/tilt.

    Holds the ADC, the site (``air`` for the ADC's setting, ``sky`` for the real atmosphere),
    the true zenith angle and the ADC's current rotation; :meth:`apply` moves each wavelength's
    PSF on the pyramid by its residual, so sub-wavelengths of a band blur across the band.

    Parameters
    ----------
    adc : ADC
    zenith_angle : float
        True zenith angle [rad].
    rotation : float
        ADC rotation [rad].
    air, sky : Air
        Refractivity model the ADC is set from, and the sky's.
    orientation_error : float
        [rad], see :meth:`ADC.residual`.
    parallactic_angle : float
        Direction of the elevation axis on the detector, from +x [rad].
    """

    def __init__(
        self, adc: ADC, zenith_angle: float, rotation: float, *, air: Air = Air(), sky: Air | None = None,
        orientation_error: float = 0.0, parallactic_angle: float = np.pi / 2,
    ) -> None:
        self.adc = adc
        self.zenith_angle = float(zenith_angle)
        self.rotation = float(rotation)
        self.air = air
        self.sky = air if sky is None else sky
        self.orientation_error = float(orientation_error)
        self.parallactic_angle = float(parallactic_angle)

    @classmethod
    def from_config(cls, cfg) -> "AtmosphericDispersion":
        """From an :class:`~polypwfs.config.ADCConfig` (angles in degrees there)."""
        air = Air(cfg.pressure, cfg.temperature, cfg.model, cfg.relative_humidity if cfg.model == "ciddor" else 0.0)
        sky_model = cfg.model if cfg.sky_model is None else cfg.sky_model
        sky = Air(cfg.pressure, cfg.temperature, sky_model, cfg.relative_humidity if sky_model == "ciddor" else 0.0)
        adc = ADC.design(tuple(cfg.glasses), tuple(cfg.band), np.radians(cfg.design_zenith), air=air)
        set_for = cfg.zenith_angle if cfg.set_zenith_angle is None else cfg.set_zenith_angle
        rotation = adc.rotation_for(np.radians(set_for), air, tuple(cfg.band)) + np.radians(cfg.rotation_error)
        return cls(adc, np.radians(cfg.zenith_angle), rotation, air=air, sky=sky,
                   orientation_error=np.radians(cfg.orientation_error), parallactic_angle=np.radians(cfg.parallactic_angle))

    def residual(self, wavelength: np.ndarray, rotation: float | None = None) -> np.ndarray:
        """Residual tip/tilt on the detector axes (x, y) [rad on the sky], shape (n_wavelength, 2)."""
        r = self.adc.residual(wavelength, self.zenith_angle, self.rotation if rotation is None else rotation,
                              self.sky, self.orientation_error)  # (n, 2) elevation, cross
        c, s = np.cos(self.parallactic_angle), np.sin(self.parallactic_angle)
        return np.stack([c * r[:, 0] - s * r[:, 1], s * r[:, 0] + c * r[:, 1]], axis=-1)

    def chromatic_residual(self, wavelength: np.ndarray, weights: np.ndarray | None = None) -> np.ndarray:
        """Residual with its (weighted) mean over ``wavelength`` removed, shape (n_wavelength, 2)
        [rad]: the part an AO loop, which removes the mean tilt, leaves."""
        r = self.residual(wavelength)
        w = np.full(len(r), 1.0 / len(r)) if weights is None else np.asarray(weights, float) / np.sum(weights)
        return r - w @ r

    def apply(self, pyramid, diameter: float) -> None:
        """Move each wavelength's PSF on ``pyramid`` by its residual, ``r(lambda) D / lambda``
        [lambda/D]; D the telescope diameter [m] (the pupil grid's)."""
        wl = pyramid.wavelengths
        pyramid.set_psf_offsets(self.residual(wl) * diameter / wl[:, None])
