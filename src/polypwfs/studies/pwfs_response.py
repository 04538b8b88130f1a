"""Noise-free response of a pyramid to a modal basis, per band, and its photon-noise propagation:
the shared engine of the glass, registration, super-resolution and flattened-pyramid studies.

Per band ``b`` the detector frame per photon is ``F_b = sum_{lambda in b} w_lambda I_lambda``
(``I_lambda`` from :meth:`Pyramid.intensities`, ``w`` the band's photon weights). A signal is a
function ``s(F)`` (:class:`~polypwfs.wfs.pyramid.PyramidSignal`: full-frame intensities or
slopes) linear in ``F`` at fixed normalisation, with Jacobian ``J_b`` at the reference frame. With
``D_b`` the push-pull interaction matrix of ``s`` [per metre OPD] and photon noise of covariance
``diag(F_b^0) / N_b`` on the pixels, the least-squares reconstruction of the stacked bands
``c = D^+ s`` has the exact modal noise variance::

    var(c_i) = [ D^+ C D^+^T ]_ii,    C = blockdiag_b( J_b diag(F_b^0) J_b^T / N_b )     [m^2]

and the *sensitivity* ``1 / sqrt(var N)`` (N the total photons) generalises the paper's Eq.
(sensitivity) to any signal and to joint multi-band reconstruction. The paper's formula is its
upper bound (``reconstruction/noise.py``: reached for a 1/I0-weighted reconstructor and
orthogonal columns); ratios between sensors, which is what the studies report, are compared
with the same reconstructor everywhere (``docs/glass-and-pupils.md``).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..wfs.pyramid import Pyramid

__all__ = ["BandedPyramid", "signal_jacobian", "modal_noise", "response_curve"]


@dataclass
class BandedPyramid:
    """A pyramid whose wavelengths are summed into detector bands.

    Attributes
    ----------
    pyramid : Pyramid
    band_index : ndarray of int, shape (n_wavelength,)
    weights : ndarray, shape (n_wavelength,)
        Photon fraction of each wavelength within its band (sums to 1 per band).
    """

    pyramid: Pyramid
    band_index: np.ndarray
    weights: np.ndarray

    @property
    def n_bands(self) -> int:
        return int(self.band_index.max()) + 1

    def frames(self, opd: np.ndarray) -> np.ndarray:
        """Per-photon band frames, shape (n_batch, n_band, ny, nx), for OPDs (n_batch, N, N) [m]."""
        intens = self.pyramid.intensities(np.asarray(opd).reshape((-1,) + self.pyramid.pupil.shape))
        summing = np.zeros((self.n_bands, self.band_index.size))
        summing[self.band_index, np.arange(self.band_index.size)] = self.weights
        return np.einsum("bw,nwyx->nbyx", summing, intens)

    def interaction(self, maps: np.ndarray, amplitude: float, signal, batch: int = 8) -> np.ndarray:
        """Push-pull IM of ``signal.compute`` for unit-rms ``maps`` (n_mode, N, N), per metre rms.

        Returns ndarray, shape (n_band, n_signal, n_mode).
        """
        cols = []
        for i in range(0, maps.shape[0], batch):
            m = maps[i : i + batch]
            f = self.frames(np.concatenate([amplitude * m, -amplitude * m]))
            s = signal.compute(f)  # (2k, n_band, n_signal)
            k = m.shape[0]
            cols.append((s[:k] - s[k:]) / (2 * amplitude))
        return np.moveaxis(np.concatenate(cols), 0, -1)


def signal_jacobian(signal, reference: np.ndarray) -> np.ndarray:
    """Jacobian ``d s / d F`` of a :class:`PyramidSignal` at one band's reference frame.

    ``reference`` (ny, nx); returns (n_signal, ny * nx). Full-frame intensities
    ``s = F_v / T`` (T the flux on the footprint) give ``J = (E_v - s 1_v^T) / T``; slopes
    ``s = A q / nu`` (``q`` the quadrant pixels, ``nu`` their mean total per subaperture) give
    ``J = (A - s 1^T / n_valid) / nu``; both linear maps are built explicitly.
    """
    pyr = signal._pyramid
    ny, nx = reference.shape
    index = np.arange(ny * nx).reshape(ny, nx)
    f = reference.ravel()
    if signal.kind == "intensities":
        pix = index[signal.valid]
        t = f[pix].sum()
        jac = np.zeros((pix.size, ny * nx))
        jac[np.arange(pix.size), pix] = 1.0 / t
        jac[:, pix] -= (f[pix] / t)[:, None] / t
        return jac
    q = pyr.quadrants(index)[..., signal.valid]  # (2, 2, n_valid) pixel indices
    n_valid = q.shape[-1]
    nu = f[q].sum() / n_valid
    rows = np.arange(n_valid)
    a = np.zeros((2 * n_valid, ny * nx))
    for (r, c), (sx, sy) in {(0, 0): (1, 1), (1, 0): (1, -1), (0, 1): (-1, 1), (1, 1): (-1, -1)}.items():
        a[rows, q[r, c]] += sx
        a[n_valid + rows, q[r, c]] += sy
    s = a @ f / nu
    used = np.zeros(ny * nx)
    used[q.ravel()] = 1.0
    return (a - np.outer(s, used) / n_valid) / nu


def modal_noise(ims: list[np.ndarray], jacobians: list[np.ndarray], references: list[np.ndarray],
                photon_fractions: np.ndarray, rcond: float = 1e-6) -> np.ndarray:
    """Per-photon modal noise variance of the joint least-squares reconstruction of bands.

    Parameters
    ----------
    ims : list of ndarray, each (n_signal_b, n_mode)
        Per-band IMs [per metre].
    jacobians : list of ndarray, each (n_signal_b, n_pixel)
    references : list of ndarray, each (n_pixel,)
        Per-photon reference frames (flattened).
    photon_fractions : ndarray, shape (n_band,)
        Fraction of the photons each band receives.

    Returns
    -------
    ndarray, shape (n_mode,)
        ``var(c_i) N`` [m^2 photon].
    """
    d = np.concatenate(ims, axis=0)
    r = np.linalg.pinv(d, rcond=rcond)  # (n_mode, sum n_signal)
    var = np.zeros(d.shape[1])
    start = 0
    for j, f, p in zip(jacobians, references, photon_fractions):
        n = j.shape[0]
        rj = r[:, start : start + n] @ j  # (n_mode, n_pixel)
        var += (rj**2) @ f / p
        start += n
    return var


def response_curve(bp: BandedPyramid, signal, reconstructor: np.ndarray, maps: np.ndarray,
                   amplitudes: np.ndarray) -> np.ndarray:
    """Reconstructed amplitude of each mode poked alone, vs the poke amplitude.

    ``reconstructor`` (n_mode_r, n_band * n_signal) acting on the stacked band signals;
    ``maps`` (n_probe, N, N) unit rms; ``amplitudes`` (n_amp,) [m rms]. Returns (n_probe, n_amp,
    n_mode_r) [m rms]: the response of every reconstructed mode, the probe's own on its index.
    """
    n_probe = maps.shape[0]
    opd = amplitudes[None, :, None, None] * maps[:, None]  # (n_probe, n_amp, N, N)
    s = signal.compute(bp.frames(opd.reshape((-1,) + maps.shape[1:])))  # (n_probe*n_amp, n_band, n_signal)
    c = s.reshape(s.shape[0], -1) @ reconstructor.T
    return c.reshape(n_probe, amplitudes.size, -1)
