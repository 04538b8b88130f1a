"""Segment piston from the per-band PWFS signals: the +-lambda/2 wrap and its removal.

Exact single-segment model. Pistoning segment j by ``p`` multiplies its part of the pupil field
by ``exp(i k p)``, ``k = 2 pi / lambda``. Everything after the pupil is linear in the field, so at
each wavelength and modulation point the detector intensity is ``|A + B e^{i k p}|^2``, and the
modulation sum keeps the form

    I_lambda(p) = I_lambda(0) + U_lambda (1 - cos k p) + V_lambda sin k p          (exact)

per pixel. A detector linear in intensity (ideal, or MKID below saturation) makes each band
frame ``F_b(p) = F_b(0) + sum_lambda [U_b,lambda (1 - cos k_lambda p) + V_b,lambda sin k_lambda p]``;
:class:`SegmentPistonModel` measures ``U, V`` of every segment by least squares on frames at a
few calibration pistons.

Likelihood estimator (the method used; not the synthetic wavelength). With Poisson counts of
variance ~ ``F_b(0)``, the negative log-likelihood of a piston is

    chi2(p) = sum_b sum_pixels (F_b - F_b(p))^2 / F_b(0)

and the estimate is its minimum over the search window ``[-R, R]`` (a grid at ``lambda_min / 64``,
refined by a parabola through the three lowest samples). One band whose wavelengths are
represented by one sample is exactly periodic in ``p`` with period ``lambda_b``: its chi2 has
equal minima at ``p + n lambda_b`` and the estimate wraps into ``(-lambda_b/2, lambda_b/2]`` --
the classical single-wavelength ambiguity. With several bands the periods differ; the
*ambiguity function* of a true piston 0,

    A(d) = 1 - chi2_0(d) / max chi2_0,        chi2_0(d) = sum_b ||F_b(d) - F_b(0)||^2 / F_b(0),

is 1 at ``d = 0`` and again only where every band is nearly in phase. The window half-width is
``R = d_alias / 2``, with ``d_alias`` the nearest secondary peak of ``A`` above ``ALIAS_LEVEL = 0.7``,
so no alias of an in-window piston is inside the window (for one band ``R = lambda / 2``). At
small pistons the likelihood is locally quadratic and its variance is the Cramer-Rao bound
``1 / sum_b I_b`` (``I_b`` the Fisher information of band b), never above one band's ``1 / I_H``.
(The synthetic-wavelength method, which differences two bands' wrapped phases to get
``Lambda = lambda_1 lambda_2 / |lambda_1 - lambda_2|``, has the same alias structure but
amplifies the phase noise by ``Lambda / lambda``; the likelihood uses every band at its own
sensitivity.)

Several segments. The model is separable up to the cross terms between segments (which live on
the shared seams); :meth:`PistonEstimator.estimate` fits the segments one after the other on the
frames minus the other segments' current models, for a few sweeps. That resolves the ambiguity
(the estimate lands in the right lobe) but neighbouring segments keep errors of tens of nm from
the neglected cross terms; :meth:`PistonEstimator.refine` removes them with Gauss-Newton steps on
the exact forward model (the sensor itself), the Jacobian by finite differences.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

__all__ = ["segment_piston_opd", "SegmentPistonModel", "PistonEstimator", "ALIAS_LEVEL"]

ALIAS_LEVEL = 0.7
"""A secondary peak of the ambiguity function above this level (it keeps less than 30% of the
chi2 contrast of the true piston) counts as an alias; lower peaks are partial coincidences of
some bands, which the others separate at any useful flux."""


def segment_piston_opd(labels: np.ndarray, pistons: np.ndarray) -> np.ndarray:
    """OPD of segment pistons [m].

    Parameters
    ----------
    labels : ndarray of int, shape (N, N)
        Segment of each pixel, -1 outside the pupil (:func:`~polypwfs.optics.pupil.keck_segment_labels`).
    pistons : ndarray, shape (..., n_segment) [m]

    Returns
    -------
    ndarray, shape (..., N, N) [m]
    """
    pistons = np.asarray(pistons, dtype=float)
    padded = np.concatenate([pistons, np.zeros(pistons.shape[:-1] + (1,))], axis=-1)  # -1 -> 0
    return padded[..., labels]


@dataclass
class SegmentPistonModel:
    """Calibrated response of the band frames to each segment's piston.

    Attributes
    ----------
    wavelengths : ndarray, shape (n_wavelength,) [m]
    reference : ndarray, shape (n_band, n_pixel)
        Band frames with no piston [counts], on the pupil footprint.
    cos_term, sin_term : ndarray, shape (n_segment, n_wavelength, n_band, n_pixel)
        ``U`` and ``V`` of the module docstring [counts].
    band_names : tuple of str
    """

    wavelengths: np.ndarray
    reference: np.ndarray
    cos_term: np.ndarray
    sin_term: np.ndarray
    band_names: tuple[str, ...]

    @classmethod
    def calibrate(cls, sensor, labels: np.ndarray, segments: np.ndarray | None = None, *, n_pistons: int | None = None) -> "SegmentPistonModel":
        """Measure ``U, V`` of every segment from noise-free frames at calibration pistons.

        The pistons are ``n_pistons`` values evenly spread over ``(0, lambda_max)`` (default
        ``4 n_wavelength + 2``); the least-squares design has columns ``1 - cos k p`` and
        ``sin k p`` for every simulated wavelength.

        Parameters
        ----------
        sensor : PolychromaticPWFS
            Its pyramid pupil must be the one ``labels`` describes.
        labels : ndarray of int, shape (N, N)
        segments : array of int, optional
            Segments to calibrate (default all); others get zero response.
        """
        labels = np.asarray(labels)
        if labels.shape != sensor.pyramid.pupil.shape:
            raise ValueError(f"labels: shape {labels.shape} must be the pupil grid's {sensor.pyramid.pupil.shape}")
        wl = np.asarray(sensor.sampling.wavelengths, dtype=float)
        n_seg = int(labels.max()) + 1
        if segments is not None and (np.min(segments) < 0 or np.max(segments) >= n_seg):
            raise ValueError(f"segments: indices must be in [0, {n_seg - 1}], got {list(np.atleast_1d(segments))}")
        segments = np.arange(n_seg) if segments is None else np.asarray(segments, dtype=int)
        n_p = 4 * wl.size + 2 if n_pistons is None else int(n_pistons)
        p = wl.max() * (np.arange(1, n_p + 1) / (n_p + 1))  # (n_p,)
        kp = 2 * np.pi * p[:, None] / wl[None, :]
        design = np.concatenate([1 - np.cos(kp), np.sin(kp)], axis=1)  # (n_p, 2 n_wl)
        pinv = np.linalg.pinv(design)
        valid = sensor.signal.valid
        ref = sensor.expected_frames(np.zeros(labels.shape))[:, valid]  # (n_band, n_pix)
        cos_t = np.zeros((n_seg, wl.size) + ref.shape)
        sin_t = np.zeros_like(cos_t)
        for j in segments:
            pist = np.zeros((n_p, n_seg))
            pist[:, j] = p
            frames = sensor.expected_frames(segment_piston_opd(labels, pist).astype(np.float32))[..., valid]
            coef = np.tensordot(pinv, frames - ref[None], axes=(1, 0))  # (2 n_wl, n_band, n_pix)
            cos_t[j], sin_t[j] = coef[: wl.size], coef[wl.size :]
        return cls(wl, ref, cos_t, sin_t, tuple(sensor.sampling.band_names))

    @property
    def n_segments(self) -> int:
        return self.cos_term.shape[0]

    def frames(self, segment: int, pistons: np.ndarray, bands: np.ndarray | None = None) -> np.ndarray:
        """Model frames minus the reference for one segment, shape (n_p, n_band_sel, n_pixel)."""
        kp = 2 * np.pi * np.asarray(pistons, dtype=float)[:, None] / self.wavelengths[None, :]
        c, s = self.cos_term[segment], self.sin_term[segment]
        if bands is not None:
            c, s = c[:, bands], s[:, bands]
        return np.tensordot(1 - np.cos(kp), c, axes=(1, 0)) + np.tensordot(np.sin(kp), s, axes=(1, 0))


class PistonEstimator:
    """Maximum-likelihood segment piston from a subset of the bands (module docstring).

    Parameters
    ----------
    model : SegmentPistonModel
    bands : sequence of str
        Bands used (e.g. ``["H"]`` or ``["Z", "Y", "J", "H"]``).
    window : float, optional
        Search half-width R [m]; default from the ambiguity function.
    reference_segment : int
        Segment whose ambiguity function sets the default window.
    """

    def __init__(self, model: SegmentPistonModel, bands, *, window: float | None = None, reference_segment: int = 0) -> None:
        unknown = [b for b in bands if b not in model.band_names]
        if unknown:
            raise ValueError(f"bands: {unknown} not among the calibrated bands {model.band_names}")
        self.model = model
        self.bands = np.array([model.band_names.index(b) for b in bands])
        self.band_names = tuple(bands)
        self.variance = np.maximum(model.reference[self.bands], 1.0)  # Poisson, (n_b, n_pix)
        lam_min = model.wavelengths.min()
        self.step = lam_min / 64
        self.alias_distance = self.ambiguity_alias(reference_segment)
        self.window = self.alias_distance / 2 if window is None else float(window)
        self.grid = np.arange(-np.floor(self.window / self.step), np.floor(self.window / self.step) + 1) * self.step

    def chi2(self, segment: int, frames_minus_ref: np.ndarray, pistons: np.ndarray) -> np.ndarray:
        """chi2 of pistons for one segment, shape (n_p,); ``frames_minus_ref`` (n_band_sel, n_pixel)."""
        d = self.model.frames(segment, pistons, self.bands) - frames_minus_ref[None]
        return np.sum(d * d / self.variance[None], axis=(1, 2))

    def ambiguity_function(self, segment: int, d: np.ndarray) -> np.ndarray:
        """``A(d) = 1 - chi2_0(d) / max chi2_0`` on the pistons ``d`` [m], shape of ``d``."""
        c = self.chi2(segment, np.zeros_like(self.variance), np.asarray(d, dtype=float))
        return 1 - c / c.max()

    def ambiguity_alias(self, segment: int, reach: float = 20e-6) -> float:
        """Smallest ``|d|`` of a secondary peak (local maximum past the main lobe) of the
        ambiguity function with ``A(d) > ALIAS_LEVEL`` [m]; ``reach`` if none."""
        d = np.arange(1, int(reach / self.step) + 1) * self.step
        a = self.ambiguity_function(segment, np.concatenate([d, -d])).reshape(2, -1).max(axis=0)
        below = np.nonzero(a < 0.5)[0]
        if below.size == 0:
            return reach
        peak = (a[1:-1] >= a[:-2]) & (a[1:-1] >= a[2:]) & (a[1:-1] > ALIAS_LEVEL)
        peak[: below[0]] = False
        idx = np.nonzero(peak)[0]
        return float(d[idx[0] + 1]) if idx.size else reach

    def _fit_one(self, segment: int, frames_minus_ref: np.ndarray) -> float:
        c = self.chi2(segment, frames_minus_ref, self.grid)
        i = int(np.clip(np.argmin(c), 1, self.grid.size - 2))
        y0, y1, y2 = c[i - 1], c[i], c[i + 1]
        den = y0 - 2 * y1 + y2
        shift = 0.5 * (y0 - y2) / den if den > 0 else 0.0
        return float(np.clip(self.grid[i] + np.clip(shift, -1, 1) * self.step, -self.window, self.window))

    def estimate(self, frames: np.ndarray, segments: np.ndarray | None = None, *, sweeps: int = 3) -> np.ndarray:
        """Piston of each segment [m] from band frames.

        Parameters
        ----------
        frames : ndarray, shape (n_band, n_pixel)
            All calibrated bands' frames on the footprint [counts] (the estimator picks its bands).
        segments : array of int, optional
            Segments to estimate (the others are taken as phased); default all.
        sweeps : int
            Passes of the segment-by-segment fit (1 suffices for a single segment).

        Returns
        -------
        ndarray, shape (n_segment_sel,) [m]
        """
        segments = np.arange(self.model.n_segments) if segments is None else np.atleast_1d(segments)
        data = np.asarray(frames, dtype=float)[self.bands] - self.model.reference[self.bands]
        p = np.zeros(segments.size)
        contrib = np.zeros((segments.size,) + data.shape)
        for _ in range(sweeps if segments.size > 1 else 1):
            for n, j in enumerate(segments):
                rest = data - (contrib.sum(axis=0) - contrib[n])
                p[n] = self._fit_one(int(j), rest)
                contrib[n] = self.model.frames(int(j), np.array([p[n]]), self.bands)[0]
        return p

    def refine(self, sensor, labels: np.ndarray, frames: np.ndarray, pistons: np.ndarray, segments: np.ndarray,
               *, iterations: int = 4, step: float = 5e-9) -> np.ndarray:
        """Gauss-Newton refinement of several segments' pistons on the exact sensor model.

        Minimises the same chi2 as :meth:`estimate` with the frames of ``sensor`` (every
        segment's piston at once, cross terms included); each iteration costs
        ``n_segment_sel + 1`` propagations. A step that raises chi2 is halved (up to 4 times).

        Parameters
        ----------
        sensor : PolychromaticPWFS
            The calibrated sensor (noise-free frames are its model).
        labels : ndarray of int, shape (N, N)
        frames : ndarray, shape (n_band, n_pixel)
            Measured frames on the footprint [counts].
        pistons : ndarray, shape (n_segment_sel,)
            Starting point [m], e.g. from :meth:`estimate`.
        segments : array of int
        iterations : int
        step : float
            Finite-difference step [m].

        Returns
        -------
        ndarray, shape (n_segment_sel,) [m]
        """
        segments = np.atleast_1d(segments)
        valid = sensor.signal.valid
        data = np.asarray(frames, dtype=float)[self.bands]
        w = 1.0 / self.variance

        def model(p_sel: np.ndarray) -> np.ndarray:
            """Frames (n_batch, n_band_sel, n_pix) for a batch of piston vectors (n_batch, n_sel)."""
            full = np.zeros((p_sel.shape[0], self.model.n_segments))
            full[:, segments] = p_sel
            f = sensor.expected_frames(segment_piston_opd(labels, full).astype(np.float32))
            return f[:, self.bands][..., valid]

        def chi2(f: np.ndarray) -> float:
            return float(np.sum((f - data) ** 2 * w))

        p = np.asarray(pistons, dtype=float).copy()
        for _ in range(iterations):
            batch = np.vstack([p, p + step * np.eye(p.size)])
            f = model(batch)
            jac = ((f[1:] - f[0]) / step).reshape(p.size, -1)  # (n_sel, n_obs)
            r = (data - f[0]).ravel()
            sw = w.ravel()
            delta = np.linalg.lstsq((jac * sw) @ jac.T, (jac * sw) @ r, rcond=None)[0]
            base = chi2(f[0])
            for _half in range(5):
                trial = p + delta
                if chi2(model(trial[None])[0]) < base:
                    p = trial
                    break
                delta = delta / 2
            else:
                break
        return p
