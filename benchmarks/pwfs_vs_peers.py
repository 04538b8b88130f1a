"""Our polychromatic pyramid against OOPAO's and HCIPy's modulated pyramids (issue #2).

Configuration (the paper's, Magniez et al. Table "Simulation parameters"): 10 m telescope,
200 x 200 pupil, 50 x 50 pixels per pupil image, 4 px between images, bands Z+Y+J+H at their
centre wavelengths, modulation 3 lambda_Z/D (one mirror: 3 lambda_Z/lambda lambda/D at each
band, 20/20/16/12 points). The peers run as the paper ran OOPAO: four monochromatic sensors,
one per band. All three codes see the same binary pupil (OOPAO's) and the same OPD maps.

Timing (one process; each code timed in its own blocks, after a warm-up call and a pause so
that no code pays for another's idle threads; blocks interleaved over rounds; median):

- ours: ``Pyramid(...).intensities(opd)``, default configuration (single precision,
  ``samples_per_pixel=2``: square field stop +-50 lambda_Z/D);
- OOPAO: ``OOPAO_PRECISION=32``, ``OOPAO_BACKEND=cpu``, ``compute_focal_plane=False``, the
  joblib thread count ``nJobs`` that is fastest here, ``wfs_measure(phase, integrate=False)``
  plus the binning of ``raw_data`` to detector pixels (what ours returns). Its 432 x 432 FFT is
  set by the pupil sampling and the detector layout: there is no field stop to narrow;
- HCIPy: ``ModulatedPyramidWavefrontSensorOptics(fast_modulation_method=True)``, complex64
  fields, output grid = the detector pixels (one sample each), with (a) a circular spatial
  filter of our stop's angular half-width (``num_airy = 50 lambda_Z/lambda``: the same light,
  its fastest setting doing our physics; headline) and (b) HCIPy's default filter
  (``num_airy = N/2 = 100``, the field OOPAO computes).

Agreement (full-frame signals ``s = I / sum I - I0 / sum I0`` on the whole 108 x 108 frame):
our frames are mapped onto each peer's pixel layout by the block permutation, block symmetry
and OPD sign found by :func:`identify_layout` (for OOPAO: ours(OPD) = swap(OOPAO(-OPD)), exact
at zero modulation; see docs/peers.md). Then, per band, the correlation and norm ratio of
push-pull IM columns (KL modes of a 51 x 51 DM, 10 nm rms) and the linearity curve of KL mode
30 (the signal projected on the peer's IM column, in metres). Ours runs (a) "matched": one
sensor per band at ``samples_per_pixel=4``, whose focal grid is exactly OOPAO's (432 samples,
+-100 lambda/D at every band), and (b) "default": the one polychromatic sensor that is timed.
Both use OOPAO's effective modulation radius ``r N/(N-1)`` (its tilt spans 2 pi over N-1
pixels).

Prints ONE JSON line on stdout (per-mode tables on stderr): speedup_vs_oopao, speedup_vs_hcipy,
im_correlation_oopao, linearity_max_rel_diff, ... Run: ``python benchmarks/pwfs_vs_peers.py``
(4–7 minutes on 2 shared cores).
"""

from __future__ import annotations

import os

# OOPAO reads its precision and backend once, at import
os.environ.setdefault("OOPAO_PRECISION", "32")
os.environ.setdefault("OOPAO_BACKEND", "cpu")

import contextlib
import io
import itertools
import json
import sys
import time
import warnings
from dataclasses import dataclass, field

import numpy as np

from polypwfs.optics.dm import DeformableMirror
from polypwfs.optics.modes import kl_basis
from polypwfs.spectral.bands import resolve_bands
from polypwfs.wfs.pyramid import Pyramid, modulation_point_count


@dataclass(frozen=True)
class Setup:
    """One comparison configuration (defaults: the paper's)."""

    resolution: int = 200
    n_pixels: int = 50
    gap: int = 4
    diameter: float = 10.0
    bands: tuple[str, ...] = ("Z", "Y", "J", "H")
    modulation: float = 3.0  # lambda/D at the first band
    n_actuators: int = 51
    coupling: float = 0.35
    r0: float = 0.08
    L0: float = 25.0
    im_modes: tuple[int, ...] = (0, 1, 2, 3, 5, 7, 10, 14, 20, 30, 40, 60, 80, 110, 150, 200, 270, 350, 430, 499)
    calibration_amplitude: float = 10e-9  # [m rms], the paper preset's
    linearity_mode: int = 30
    linearity_amplitudes: tuple[float, ...] = tuple(np.linspace(-400e-9, 400e-9, 17))
    timing_rounds: int = 6
    seed: int = 0

    @property
    def wavelengths(self) -> np.ndarray:
        return np.array([b.centre_m for b in resolve_bands(list(self.bands))])

    @property
    def modulation_radii(self) -> np.ndarray:
        """Modulation radius at each band [lambda/D]: one mirror, a fixed angle."""
        lam = self.wavelengths
        return self.modulation * lam[0] / lam

    @property
    def samples_matched(self) -> int:
        """Samples per pixel for which our focal grid is OOPAO's (one field sample per pupil pixel)."""
        return self.resolution // self.n_pixels

    @property
    def oopao_modulation_factor(self) -> float:
        """OOPAO's tilt spans 2 pi over resolution - 1 pixels: its radius is r N/(N-1) lambda/D."""
        return self.resolution / (self.resolution - 1)


# ---------------------------------------------------------------------- pixel layouts
def _dihedral(a: np.ndarray, k: int) -> np.ndarray:
    """The 8 symmetries of a square on the last two axes (k = 4 t + r: transpose t, then rotate r)."""
    if k >= 4:
        a = np.swapaxes(a, -1, -2)
    return np.rot90(a, k % 4, axes=(-2, -1))


def _blocks(frames: np.ndarray) -> list[np.ndarray]:
    """The 2 x 2 blocks (one pupil image each) of frames (..., 2B, 2B), row-major."""
    b = frames.shape[-1] // 2
    return [frames[..., :b, :b], frames[..., :b, b:], frames[..., b:, :b], frames[..., b:, b:]]


def _assemble(blocks: list[np.ndarray]) -> np.ndarray:
    return np.concatenate(
        [np.concatenate(blocks[:2], axis=-1), np.concatenate(blocks[2:], axis=-1)], axis=-2
    )


@dataclass(frozen=True)
class Layout:
    """How our detector frame maps onto a peer's: ``T(ours(opd)) = peer(sign * opd)``.

    ``T`` puts our block ``perm[i]`` at block ``i`` (2 x 2 blocks of one pupil image each,
    row-major) and applies the square symmetry ``dihedral`` to every block.
    """

    perm: tuple[int, int, int, int]
    dihedral: int
    sign: int

    def apply(self, frames: np.ndarray) -> np.ndarray:
        """Our frames (..., 2B, 2B) on the peer's layout."""
        b = _blocks(frames)
        return _assemble([_dihedral(b[p], self.dihedral) for p in self.perm])

    def invert(self, frames: np.ndarray) -> np.ndarray:
        """A peer's frames (..., 2B, 2B) on our layout."""
        k = self.dihedral if self.dihedral >= 4 else (4 - self.dihedral) % 4  # reflections: self-inverse
        b = _blocks(frames)
        out = [None] * 4
        for i, p in enumerate(self.perm):
            out[p] = _dihedral(b[i], k)
        return _assemble(out)

    def describe(self) -> str:
        return f"blocks {self.perm}, symmetry {self.dihedral}, OPD sign {self.sign:+d}"


def correlation(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Normalised inner product over the last two axes (full-frame signals have zero mean: Pearson)."""
    num = (a * b).sum(axis=(-2, -1))
    return num / np.sqrt((a * a).sum(axis=(-2, -1)) * (b * b).sum(axis=(-2, -1)))


def identify_layout(ours, peer, opds: np.ndarray) -> tuple[Layout, float]:
    """Block permutation, block symmetry and OPD sign that best map our responses on a peer's.

    ``ours(opd)``, ``peer(opd)``: normalised frames (n, 2B, 2B) for OPDs (n, N, N) [m]. The OPDs
    should be large enough (~1 rad) for the even-order response to tell the sign apart.
    Returns the layout and the mean correlation it reaches.
    """
    flat = np.zeros_like(opds[:1])
    mine = ours(opds) - ours(flat)
    theirs = {s: peer(s * opds) - peer(flat) for s in (1, -1)}
    best = None
    for perm in itertools.permutations(range(4)):
        for k in range(8):
            mapped = Layout(perm, k, 1).apply(mine)
            for s in (1, -1):
                score = float(correlation(mapped, theirs[s]).mean())
                if best is None or score > best[0]:
                    best = (score, Layout(perm, k, s))
    return best[1], best[0]


def normalised(frames: np.ndarray) -> np.ndarray:
    """``I / sum(I)`` over the whole frame (last two axes)."""
    return frames / frames.sum(axis=(-2, -1), keepdims=True)


# ---------------------------------------------------------------------- the three codes
@contextlib.contextmanager
def _quiet():
    """OOPAO prints tables and warnings at every construction and calibration."""
    with contextlib.redirect_stdout(io.StringIO()), warnings.catch_warnings():
        warnings.simplefilter("ignore")
        yield


class OopaoBand:
    """One monochromatic OOPAO pyramid in its fastest CPU settings."""

    def __init__(self, setup: Setup, wavelength: float, modulation: float) -> None:
        with _quiet():
            from OOPAO.Pyramid import Pyramid as OopaoPyramid
            from OOPAO.Source import Source
            from OOPAO.Telescope import Telescope

            self.telescope = Telescope(resolution=setup.resolution, diameter=setup.diameter)
            self.source = Source("I", 0.0)  # OOPAO has no Z or Y band: set the wavelength itself
            self.source.wavelength = wavelength
            self.source * self.telescope
            self.wfs = OopaoPyramid(
                nSubap=setup.n_pixels,
                telescope=self.telescope,
                modulation=modulation,
                lightRatio=0.0,  # every pixel valid: full-frame signals on the whole frame
                n_pix_separation=setup.gap,
                postProcessing="fullFrame",
            )
        self.wfs.compute_focal_plane = False  # no modulation-camera image
        self.wavelength = wavelength
        self._bin = setup.resolution // setup.n_pixels
        self._k = np.float32(2 * np.pi / wavelength)

    @property
    def n_points(self) -> int:
        return self.wfs.nTheta

    def frame(self, opd: np.ndarray) -> np.ndarray:
        """Detector frame (2B, 2B) for one OPD [m] (the timed call)."""
        self.wfs.wfs_measure(phase_in=opd.astype(np.float32) * self._k, integrate=False)
        raw = self.wfs.raw_data
        n, f = raw.shape[0] // self._bin, self._bin
        return raw.reshape(n, f, n, f).sum(axis=(1, 3))

    def measure(self, opd: np.ndarray) -> np.ndarray:
        """OOPAO's complete measurement (detector and full-frame signal), for information."""
        self.wfs.wfs_measure(phase_in=opd.astype(np.float32) * self._k)
        return self.wfs.signal

    def signals(self, opds: np.ndarray) -> np.ndarray:
        """OOPAO's own full-frame signals (n, 2B, 2B) for a stack of OPDs (its batched path)."""
        cube = np.ascontiguousarray(np.moveaxis(opds.astype(np.float32) * self._k, 0, -1))
        with _quiet():
            self.wfs.wfs_measure(phase_in=cube)
        return np.moveaxis(np.asarray(self.wfs.signal_2D), -1, 0)

    def normalised_frames(self, opds: np.ndarray) -> np.ndarray:
        return normalised(np.stack([self.frame(o) for o in opds]))


class HcipyBand:
    """One monochromatic HCIPy modulated pyramid with the fast modulation method."""

    def __init__(self, setup: Setup, pupil: np.ndarray, wavelength: float, modulation_rad: float,
                 n_points: int, num_airy: float | None) -> None:
        import hcipy as hc

        self._hc = hc
        d, n_det = setup.diameter, 2 * (setup.n_pixels + setup.gap)
        self.pupil_grid = hc.make_pupil_grid(setup.resolution, d)
        self.aperture = pupil.ravel().astype(np.float32)  # grid order: x fastest, as our (y, x) arrays
        output_grid = hc.make_pupil_grid(n_det, n_det / setup.n_pixels * d)  # one sample per pixel
        optics = hc.PyramidWavefrontSensorOptics(
            self.pupil_grid, output_grid,
            separation=(setup.n_pixels + setup.gap) / setup.n_pixels * d,
            pupil_diameter=d, wavelength_0=wavelength, num_airy=num_airy,
        )
        self.optics = hc.ModulatedPyramidWavefrontSensorOptics(
            optics, modulation_rad, num_steps=n_points, fast_modulation_method=True
        )
        self.focal_samples = int(optics.focal_grid.shape[0])
        self.wavelength = wavelength
        self._k = np.float32(2 * np.pi / wavelength)
        self._shape = (n_det, n_det)

    def frame(self, opd: np.ndarray) -> np.ndarray:
        """Detector frame (2B, 2B) for one OPD [m] (the timed call)."""
        hc = self._hc
        e = (self.aperture * np.exp(1j * self._k * opd.ravel().astype(np.float32))).astype(np.complex64)
        out = self.optics.forward(hc.Wavefront(hc.Field(e, self.pupil_grid), self.wavelength))
        image = out[0].power
        for w in out[1:]:
            image = image + w.power
        return np.asarray(image).reshape(self._shape)

    def normalised_frames(self, opds: np.ndarray) -> np.ndarray:
        return normalised(np.stack([self.frame(o) for o in opds]))


def ours_normalised(pyr: Pyramid, opds: np.ndarray, batch: int = 8) -> np.ndarray:
    """Normalised frames of one of our sensors, shape (n, n_wavelength, 2B, 2B)."""
    out = [pyr.intensities(opds[i : i + batch]) for i in range(0, len(opds), batch)]
    return normalised(np.concatenate(out).astype(np.float64))


@dataclass
class Codes:
    """The sensors of one comparison, built once."""

    pupil: np.ndarray
    oopao: list[OopaoBand]
    ours: Pyramid  # default configuration, the one timed
    ours_agree: Pyramid  # default configuration at OOPAO's effective modulation radius
    matched: list[Pyramid]  # one per band, OOPAO's focal grid
    hcipy_fast: list[HcipyBand] = field(default_factory=list)  # our stop's angular width
    hcipy_wide: list[HcipyBand] = field(default_factory=list)  # HCIPy's default spatial filter


def build(setup: Setup, with_hcipy: bool = True) -> Codes:
    """OOPAO (its binary pupil is the pupil of all three codes), ours, and HCIPy."""
    lam, radii = setup.wavelengths, setup.modulation_radii
    oopao = [OopaoBand(setup, l, r) for l, r in zip(lam, radii)]
    pupil = oopao[0].telescope.pupil.astype(float)
    kw = dict(n_pixels=setup.n_pixels, pupil_separation=setup.gap, precision="single")
    ours = Pyramid(pupil, lam, modulation=setup.modulation, **kw)
    counts = [o.n_points for o in oopao]
    if counts != list(ours.modulation_counts) or counts != [modulation_point_count(r) for r in radii]:
        raise RuntimeError(f"modulation points differ: OOPAO {counts}, ours {ours.modulation_counts}")
    f = setup.oopao_modulation_factor
    codes = Codes(
        pupil=pupil,
        oopao=oopao,
        ours=ours,
        ours_agree=Pyramid(pupil, lam, modulation=setup.modulation * f, **kw),
        matched=[
            Pyramid(pupil, [l], modulation=r * f, samples_per_pixel=setup.samples_matched, **kw)
            for l, r in zip(lam, radii)
        ],
    )
    if with_hcipy:
        mod_rad = setup.modulation * lam[0] / setup.diameter  # one angle for every band
        stop = ours.field_stop * lam[0] / lam  # our stop's half-width at each band [lambda/D]
        for l, n, s in zip(lam, counts, stop):
            codes.hcipy_fast.append(HcipyBand(setup, pupil, l, mod_rad, n, num_airy=float(s)))
            codes.hcipy_wide.append(HcipyBand(setup, pupil, l, mod_rad, n, num_airy=None))
    return codes


# ---------------------------------------------------------------------- timing
def _block(fn, n: int) -> list[float]:
    """``n`` timed calls after a pause and an untimed one (absorbs other codes' spinning threads)."""
    time.sleep(0.2)
    fn()
    out = []
    for _ in range(n):
        t0 = time.perf_counter()
        fn()
        out.append(time.perf_counter() - t0)
    return out


def measure_timing(codes: Codes, setup: Setup, opd: np.ndarray) -> dict:
    """Median ms of one polychromatic frame (all bands) for each code."""
    job_ms = {}
    for n_jobs in sorted({1, 2, 4, 6, os.cpu_count() or 1}):
        for o in codes.oopao:
            o.wfs.nJobs = n_jobs
        job_ms[n_jobs] = 1e3 * float(np.median(_block(lambda: [o.frame(opd) for o in codes.oopao], 3)))
    n_jobs = min(job_ms, key=job_ms.get)
    for o in codes.oopao:
        o.wfs.nJobs = n_jobs

    frames = {
        "ours": (lambda: codes.ours.intensities(opd), 10),
        "oopao": (lambda: [o.frame(opd) for o in codes.oopao], 3),
        "oopao_full_measure": (lambda: [o.measure(opd) for o in codes.oopao], 1),
    }
    if codes.hcipy_fast:
        frames["hcipy"] = (lambda: [h.frame(opd) for h in codes.hcipy_fast], 3)
        frames["hcipy_default_filter"] = (lambda: [h.frame(opd) for h in codes.hcipy_wide], 2)
    samples = {name: [] for name in frames}
    for _ in range(setup.timing_rounds):
        for name, (fn, n) in frames.items():
            samples[name] += _block(fn, n)
    out = {f"{name}_ms": 1e3 * float(np.median(t)) for name, t in samples.items()}
    out.update({f"{name}_min_ms": 1e3 * float(np.min(t)) for name, t in samples.items()})
    out["oopao_n_jobs"] = n_jobs
    out["oopao_ms_by_n_jobs"] = {k: round(v, 1) for k, v in job_ms.items()}
    return out


# ---------------------------------------------------------------------- agreement
def push_pull_columns(frames_of, modes: np.ndarray, amplitude: float) -> np.ndarray:
    """IM columns (n_mode, ..., 2B, 2B) [per m] from ``frames_of(opds)`` (signals or normalised frames)."""
    s = frames_of(np.concatenate([modes, -modes]) * amplitude)
    n = len(modes)
    return (s[:n] - s[n:]) / (2 * amplitude)


def linearity_curve(signals: np.ndarray, column: np.ndarray) -> np.ndarray:
    """Projection of signals (n_amp, 2B, 2B) on an IM column [per m]: the amplitude it reads [m]."""
    return (signals * column).sum(axis=(-2, -1)) / (column * column).sum()


def compare(setup: Setup, mine: dict, theirs: dict, layout: Layout) -> dict:
    """Our IM and linearity signals (our layout) against a peer's (its layout).

    ``mine``/``theirs``: ``{"im": (n_band, n_mode, 2B, 2B), "lin": (n_band, n_amp, 2B, 2B)}``.
    Linearity: both signals are projected on the peer's IM column of the linearity mode;
    ``linearity_rel`` is ``max |r_ours - r_peer| / max |r_peer|`` per band. With the OPD-sign
    convention undone, ours should read ``sign * r_peer(sign * a)`` (``linearity_rel_sign_mapped``).
    """
    im = layout.sign * layout.apply(mine["im"])
    peer_im = theirs["im"]
    corr = correlation(im, peer_im)  # (n_band, n_mode)
    norm_ratio = np.sqrt((im**2).sum(axis=(-2, -1)) / (peer_im**2).sum(axis=(-2, -1)))
    j = setup.im_modes.index(setup.linearity_mode)
    lin = layout.sign * layout.apply(mine["lin"])
    rel, rel_sign, r_mine, r_theirs = [], [], [], []
    for b in range(peer_im.shape[0]):
        col = peer_im[b, j]
        r_peer = linearity_curve(theirs["lin"][b], col)
        r_ours = linearity_curve(lin[b], col)
        r_peer_signed = layout.sign * (r_peer if layout.sign > 0 else r_peer[::-1])  # symmetric amplitudes
        peak = np.abs(r_peer).max()
        rel.append(float(np.abs(r_ours - r_peer).max() / peak))
        rel_sign.append(float(np.abs(r_ours - r_peer_signed).max() / peak))
        r_mine.append(r_ours)
        r_theirs.append(r_peer)
    return {
        "corr": corr,
        "norm_ratio": norm_ratio,
        "linearity_rel": rel,
        "linearity_rel_sign_mapped": rel_sign,
        "curve_ours": np.array(r_mine),
        "curve_peer": np.array(r_theirs),
    }


def kl_maps(setup: Setup, pupil: np.ndarray) -> np.ndarray:
    """Unit-rms KL modes ``setup.im_modes`` on the pupil grid, shape (n_mode, N, N)."""
    dm = DeformableMirror(pupil, setup.diameter, setup.n_actuators, setup.coupling)
    basis = kl_basis(dm, setup.r0, setup.L0, max(setup.im_modes) + 1)
    return basis.maps(np.array(setup.im_modes))


def _ours_signals(pyr: Pyramid):
    flat = np.zeros((1,) + pyr.pupil.shape, np.float32)
    ref = ours_normalised(pyr, flat)[0]
    return lambda opds: ours_normalised(pyr, opds) - ref


def _ours_measurements(pyrs: list[Pyramid], modes: np.ndarray, lin_opds: np.ndarray, amp: float) -> dict:
    """IM columns and linearity signals of one polychromatic sensor or of one sensor per band."""
    im = [push_pull_columns(_ours_signals(p), modes, amp) for p in pyrs]  # (n_mode, n_wl, 2B, 2B)
    lin = [_ours_signals(p)(lin_opds) for p in pyrs]
    return {"im": np.concatenate([np.moveaxis(x, 1, 0) for x in im]),
            "lin": np.concatenate([np.moveaxis(x, 1, 0) for x in lin])}


def _peer_measurements(signal_fns: list, modes: np.ndarray, lin_opds: np.ndarray, amp: float) -> dict:
    return {"im": np.stack([push_pull_columns(f, modes, amp) for f in signal_fns]),
            "lin": np.stack([f(lin_opds) for f in signal_fns])}


def measure_agreement(codes: Codes, setup: Setup, modes: np.ndarray) -> dict:
    """Layouts, IM correlations and linearity of ours against OOPAO (and HCIPy if built)."""
    lam = setup.wavelengths
    rng = np.random.default_rng(setup.seed)
    pupil, res = codes.pupil, setup.resolution
    flat = np.zeros((1, res, res), np.float32)
    amp = setup.calibration_amplitude
    j_lin = setup.im_modes.index(setup.linearity_mode)
    lin_opds = (np.array(setup.linearity_amplitudes)[:, None, None] * modes[j_lin][None]).astype(np.float32)

    # a smooth probe of ~0.6 rad rms at the first band, for the layout identification
    k = min(12, len(modes))
    probe = np.einsum("k,kij->ij", rng.standard_normal(k), modes[:k])
    probe *= 0.1 * lam[0] / np.sqrt((probe**2 * pupil).sum() / pupil.sum())
    probe = probe[None].astype(np.float32)

    # OOPAO layout at zero modulation (our model and OOPAO's are then the same sums), then checked
    # with modulation on the matched sensor
    oopao_0 = OopaoBand(setup, lam[0], 0.0)
    ours_0 = Pyramid(pupil, lam[:1], n_pixels=setup.n_pixels, modulation=0.0, pupil_separation=setup.gap,
                     samples_per_pixel=setup.samples_matched, precision="single")
    layout_o, score_o = identify_layout(lambda o: ours_normalised(ours_0, o)[:, 0], oopao_0.normalised_frames, probe)
    mod0_diff = float(
        np.abs(layout_o.apply(ours_normalised(ours_0, probe)[:, 0]) - oopao_0.normalised_frames(layout_o.sign * probe)).max()
        / oopao_0.normalised_frames(flat).max()
    )
    layout_o_mod, score_o_mod = identify_layout(
        lambda o: ours_normalised(codes.matched[0], o)[:, 0], codes.oopao[0].normalised_frames, probe
    )

    theirs_o = _peer_measurements([o.signals for o in codes.oopao], modes, lin_opds, amp)
    matched = _ours_measurements(codes.matched, modes, lin_opds, amp)
    default = _ours_measurements([codes.ours_agree], modes, lin_opds, amp)
    out = {
        "layout_oopao": layout_o, "layout_oopao_score": score_o, "layout_oopao_mod0_max_rel_diff": mod0_diff,
        "layout_oopao_modulated": layout_o_mod, "layout_oopao_modulated_score": score_o_mod,
        "oopao_matched": compare(setup, matched, theirs_o, layout_o),
        "oopao_default": compare(setup, default, theirs_o, layout_o),
        "oopao_measurements": theirs_o,  # OOPAO's IM columns and linearity signals, for other checks
        "linearity_opds": lin_opds,
    }
    if codes.hcipy_wide:
        layout_h, score_h = identify_layout(
            lambda o: ours_normalised(codes.matched[0], o)[:, 0], codes.hcipy_wide[0].normalised_frames, probe
        )
        refs = [h.normalised_frames(flat)[0] for h in codes.hcipy_wide]
        fns = [lambda o, h=h, r=r: h.normalised_frames(o) - r for h, r in zip(codes.hcipy_wide, refs)]
        theirs_h = _peer_measurements(fns, modes, lin_opds, amp)
        out.update({
            "layout_hcipy": layout_h, "layout_hcipy_score": score_h,
            "hcipy_matched": compare(setup, matched, theirs_h, layout_h),
        })
        # the two peers against each other, on our layout (a yardstick for our differences)
        o_im = layout_o.sign * layout_o.invert(theirs_o["im"])
        h_im = layout_h.sign * layout_h.invert(theirs_h["im"])
        out["oopao_vs_hcipy_corr"] = correlation(o_im, h_im)
        out["oopao_vs_hcipy_norm_ratio"] = np.sqrt((h_im**2).sum(axis=(-2, -1)) / (o_im**2).sum(axis=(-2, -1)))
    return out


# ---------------------------------------------------------------------- summary
def _r(x, n=4):
    return np.round(np.asarray(x, dtype=float), n).tolist()


def summary(setup: Setup, codes: Codes, timing: dict, agreement: dict) -> dict:
    no_tilt = np.array([i > 1 for i in setup.im_modes])  # KL modes 0 and 1 are the tilts
    m, d = agreement["oopao_matched"], agreement["oopao_default"]
    out = {
        "benchmark": "pwfs_vs_peers",
        "bands": list(setup.bands),
        "wavelengths_nm": _r(1e9 * setup.wavelengths, 1),
        "modulation_points": [int(n) for n in codes.ours.modulation_counts],
        "cpu_count": os.cpu_count(),
        "ours_ms": round(timing["ours_ms"], 2),
        "oopao_ms": round(timing["oopao_ms"], 1),
        "speedup_vs_oopao": round(timing["oopao_ms"] / timing["ours_ms"], 2),
        "speedup_vs_oopao_best": round(timing["oopao_min_ms"] / timing["ours_min_ms"], 2),
        "ours_min_ms": round(timing["ours_min_ms"], 2),
        "oopao_min_ms": round(timing["oopao_min_ms"], 1),
        "oopao_full_measure_ms": round(timing["oopao_full_measure_ms"], 1),
        "oopao_n_jobs": timing["oopao_n_jobs"],
        "oopao_ms_by_n_jobs": timing["oopao_ms_by_n_jobs"],
    }
    if "hcipy_ms" in timing:
        out.update({
            "hcipy_ms": round(timing["hcipy_ms"], 1),
            "speedup_vs_hcipy": round(timing["hcipy_ms"] / timing["ours_ms"], 2),
            "speedup_vs_hcipy_best": round(timing["hcipy_min_ms"] / timing["ours_min_ms"], 2),
            "hcipy_min_ms": round(timing["hcipy_min_ms"], 1),
            "hcipy_default_filter_ms": round(timing["hcipy_default_filter_ms"], 1),
            "speedup_vs_hcipy_default_filter": round(timing["hcipy_default_filter_ms"] / timing["ours_ms"], 2),
            "hcipy_focal_samples": [h.focal_samples for h in codes.hcipy_fast],
        })
    out.update({
        "im_correlation_oopao": round(float(m["corr"].min()), 4),
        "im_correlation_oopao_per_band": _r(m["corr"].min(axis=1)),
        "im_correlation_oopao_median": round(float(np.median(m["corr"])), 4),
        "im_correlation_oopao_without_tiptilt": round(float(m["corr"][:, no_tilt].min()), 4),
        "im_norm_ratio_oopao": _r([m["norm_ratio"].min(), m["norm_ratio"].max()]),
        "tiptilt_norm_ratio_oopao_per_band": _r(m["norm_ratio"][:, 0]),
        "linearity_max_rel_diff": round(max(m["linearity_rel"]), 4),
        "linearity_max_rel_diff_per_band": _r(m["linearity_rel"]),
        "linearity_max_rel_diff_sign_mapped": round(max(m["linearity_rel_sign_mapped"]), 4),
        "im_correlation_oopao_default_stop": round(float(d["corr"].min()), 4),
        "im_correlation_oopao_default_stop_without_tiptilt": round(float(d["corr"][:, no_tilt].min()), 4),
        "im_norm_ratio_oopao_default_stop": _r([d["norm_ratio"].min(), d["norm_ratio"].max()]),
        "linearity_max_rel_diff_default_stop": round(max(d["linearity_rel"]), 4),
        "linearity_max_rel_diff_default_stop_per_band": _r(d["linearity_rel"]),
        "layout_oopao": agreement["layout_oopao"].describe(),
        "layout_oopao_mod0_max_rel_diff": float(f"{agreement['layout_oopao_mod0_max_rel_diff']:.2e}"),
        "layout_oopao_modulated": agreement["layout_oopao_modulated"].describe(),
    })
    if "hcipy_matched" in agreement:
        h = agreement["hcipy_matched"]
        ov = agreement["oopao_vs_hcipy_corr"]
        out.update({
            "im_correlation_hcipy": round(float(h["corr"].min()), 4),
            "im_correlation_hcipy_median": round(float(np.median(h["corr"])), 4),
            "im_correlation_hcipy_without_tiptilt": round(float(h["corr"][:, no_tilt].min()), 4),
            "im_norm_ratio_hcipy": _r([h["norm_ratio"].min(), h["norm_ratio"].max()]),
            "linearity_max_rel_diff_hcipy": round(max(h["linearity_rel"]), 4),
            "im_correlation_oopao_vs_hcipy": round(float(ov.min()), 4),
            "im_correlation_oopao_vs_hcipy_without_tiptilt": round(float(ov[:, no_tilt].min()), 4),
            "tiptilt_norm_ratio_hcipy_over_oopao_per_band": _r(agreement["oopao_vs_hcipy_norm_ratio"][:, 0]),
            "layout_hcipy": agreement["layout_hcipy"].describe(),
        })
    return out


def main(setup: Setup = Setup()) -> dict:
    t0 = time.perf_counter()
    load_start = os.getloadavg()[0]  # other processes on the machine inflate every median
    codes = build(setup)
    rng = np.random.default_rng(setup.seed)
    opd = (rng.standard_normal(codes.pupil.shape) * 50e-9 * codes.pupil).astype(np.float32)
    timing = measure_timing(codes, setup, opd)
    modes = kl_maps(setup, codes.pupil).astype(np.float32)
    agreement = measure_agreement(codes, setup, modes)
    out = summary(setup, codes, timing, agreement)
    out["ours_fft_backend"], out["ours_kernel"] = codes.ours.fft_backend, codes.ours.kernel
    out["elapsed_s"] = round(time.perf_counter() - t0, 1)
    out["load_average_1min"] = [round(load_start, 2), round(os.getloadavg()[0], 2)]
    for name in ("oopao_matched", "oopao_default", "hcipy_matched"):
        if name in agreement:
            r = agreement[name]
            print(f"# {name}: IM corr per mode and band {setup.im_modes}:", file=sys.stderr)
            for b, band in enumerate(setup.bands):
                print(f"#   {band}: corr {_r(r['corr'][b], 3)} norm ratio {_r(r['norm_ratio'][b], 3)}",
                      file=sys.stderr)
    print(json.dumps(out))
    return out


if __name__ == "__main__":
    main()
