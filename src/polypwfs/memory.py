"""Memory needed by a build, a run or a look-up table, estimated from the configuration alone.

Sizes inside the validated ranges can still exhaust a machine (``telescope.resolution: 2048``
needs tens of GiB, ``og-lut --r0 5:30:100000000cm`` hundreds). The commands therefore estimate
the peak memory before doing any work and refuse, in one line, when it exceeds what the machine
has available (:func:`check_memory`).

The estimate adds the arrays that dominate, in bytes (float64 = 8, complex64 = 8), with

    N = telescope.resolution            n_px = pi/4 N^2 (pupil pixels)
    L = next_fast_len(2N - 1)           n_act = dm.n_actuators^2
    n_mode = dm.n_modes                 n_band, n_wl = bands, bands x wavelengths_per_band
    n_sig = 4 pyramid.n_pixels^2        (2 n_pixels^2 for slopes)
    M = 2 samples_per_pixel (n_pixels + pupil_separation) + 8   (pyramid field size)

* kept for the whole run: modal basis ``1.5 x 8 n_px n_mode`` (float64 modes and the loop's
  copy), atmosphere ``3 x 8 (N + 2)^2`` per layer, interaction matrix ``8 n_band n_sig n_mode``;
* KL basis (transient): ``3 x 64 x 8 L^2`` (the FFT batch of :func:`~polypwfs.optics.modes.kl_basis`)
  ``+ 4 x 8 n_act^2`` (covariances and their eigen-decomposition);
* calibration (transient): modal maps ``12 N^2 n_mode`` (float64 then float32), the push-pull
  columns ``3 x`` the interaction matrix, the pyramid batch ``2 x 8 x 16 n_wl M^2``;
* reconstructors (transient): ``4 x`` the interaction matrix (SVD);
* run: telemetry ``2 x n_frames (4 (n_band + 2) n_mode + 8 (n_band + 2))`` (arrays and the
  written copy) and the long-exposure PSF ``40 n_out^2``;
* look-up table: the KL basis, maps ``16 N^2 n_mode``, mode spectra ``16 n_mode M^2``, one r0
  batch ``32 x 4 x 16 n_band M^2`` and the table ``2 x 8 n_r0 n_band n_mode`` (gains and ratios).

The peak is the kept arrays plus the largest transient. ``tests/memory/test_memory.py`` checks
the estimate against the measured peak anonymous RSS of small builds and a LUT (within a
factor 2, with a fixed glibc mmap threshold so that freed arrays leave the resident set; with
the default allocator the RSS can exceed the live arrays). The estimate leaves out the interpreter and
libraries (~150 MB), which :func:`check_memory` adds.
"""

from __future__ import annotations

import math
import os
from dataclasses import dataclass, field

__all__ = ["MemoryEstimate", "available_memory", "build_memory", "lut_memory", "check_memory", "format_bytes"]

GIB = 1024**3
BASELINE = 150 * 1024**2
"""Resident size of the interpreter with numpy, scipy, astropy and xarray loaded [bytes]."""


@dataclass(frozen=True)
class MemoryEstimate:
    """Estimated peak memory [bytes] and the terms it is made of.

    ``terms`` maps a description to ``(bytes, fields)``: the configuration fields (or CLI flags)
    that set the term, named in the refusal message when the term is the largest.
    """

    total: float
    terms: dict[str, tuple[float, tuple[str, ...]]] = field(default_factory=dict)

    def largest(self) -> tuple[str, float, tuple[str, ...]]:
        name = max(self.terms, key=lambda k: self.terms[k][0])
        return name, self.terms[name][0], self.terms[name][1]


def format_bytes(n: float) -> str:
    """``1.5 GiB``, ``320 MiB``."""
    if n >= GIB:
        return f"{n / GIB:.1f} GiB"
    return f"{n / 1024**2:.0f} MiB"


def available_memory() -> int:
    """Memory the machine can give a new allocation now [bytes]: ``MemAvailable`` of
    ``/proc/meminfo`` (Linux), else psutil's ``virtual_memory().available``."""
    try:
        with open("/proc/meminfo") as f:
            for line in f:
                if line.startswith("MemAvailable:"):
                    return int(line.split()[1]) * 1024
    except OSError:
        pass
    import psutil  # a dependency of dask.distributed

    return int(psutil.virtual_memory().available)


def _sizes(config) -> dict[str, float]:
    from scipy.fft import next_fast_len

    from .spectral.bands import resolve_bands

    tel, pyr, dm = config.telescope, config.pyramid, config.dm
    n = tel.resolution
    from .wfs.sensor import wavelengths_per_band

    bands = resolve_bands(pyr.bands, colour_case=pyr.colour_case)
    n_band = len(bands)
    return {
        "N": n,
        "n_px": math.pi / 4 * n * n,
        "L": next_fast_len(2 * n - 1, real=True),
        "n_act": dm.n_actuators**2,
        "n_mode": dm.n_modes,
        "n_band": n_band,
        "n_wl": sum(wavelengths_per_band(bands, pyr.wavelengths_per_band)),
        "n_sig": (4 if pyr.signal == "intensities" else 2) * pyr.n_pixels**2,
        "M": 2 * pyr.samples_per_pixel * (pyr.n_pixels + pyr.pupil_separation) + 8,
    }


def _n_layers(config) -> int:
    atm = config.atmosphere
    return {"maunakea": 7, "single": 1}.get(atm.profile, len(atm.layers) or 1)


def _kl_terms(s: dict[str, float]) -> dict[str, tuple[float, tuple[str, ...]]]:
    return {
        "KL basis FFT batch": (3 * 64 * 8 * s["L"] ** 2, ("telescope.resolution",)),
        "KL covariances": (4 * 8 * s["n_act"] ** 2, ("dm.n_actuators",)),
    }


def build_memory(config, *, run: bool = True) -> MemoryEstimate:
    """Peak memory of ``build(config)`` (and of ``run`` when ``run``), module docstring."""
    from .optics.psf import focal_samples

    s = _sizes(config)
    im = 8 * s["n_band"] * s["n_sig"] * s["n_mode"]
    im_fields = ("dm.n_modes", "pyramid.n_pixels")
    kept = {
        "modal basis": (1.5 * 8 * s["n_px"] * s["n_mode"], ("telescope.resolution", "dm.n_modes")),
        "atmosphere": (3 * 8 * (s["N"] + 2) ** 2 * _n_layers(config), ("telescope.resolution",)),
        "interaction matrix": (im, im_fields),
    }
    calibration = {
        "modal maps": (12 * s["N"] ** 2 * s["n_mode"], ("telescope.resolution", "dm.n_modes")),
        "push-pull columns": (3 * im, im_fields),
        "pyramid batch": (2 * 8 * 16 * s["n_wl"] * s["M"] ** 2, ("pyramid.n_pixels", "pyramid.wavelengths_per_band")),
    }
    phases = [_kl_terms(s), calibration, {"reconstructor SVD": (4 * im, im_fields)}]
    if run:
        n_frames = config.n_frames
        per_frame = 4 * (s["n_band"] + 2) * s["n_mode"] + 8 * (s["n_band"] + 2)
        n_out = focal_samples(s["N"], config.run.psf_oversampling)
        phases.append({
            "telemetry": (2 * n_frames * per_frame, ("run.duration", "control.frame_rate")),
            "long-exposure PSF": (40 * n_out**2, ("telescope.resolution", "run.psf_oversampling")),
        })
    peak = max(phases, key=lambda p: sum(v for v, _ in p.values()))
    terms = {**kept, **peak}
    return MemoryEstimate(sum(v for v, _ in terms.values()), terms)


def lut_memory(config, n_r0: int, *, r0_flag: str = "optical_gain.r0_points") -> MemoryEstimate:
    """Peak memory of ``build_lut(config, r0)`` with ``n_r0`` Fried parameters, module docstring."""
    s = _sizes(config)
    kept = {"modal basis": (8 * s["n_px"] * s["n_mode"], ("telescope.resolution", "dm.n_modes"))}
    model = {
        "modal maps": (16 * s["N"] ** 2 * s["n_mode"], ("telescope.resolution", "dm.n_modes")),
        "mode spectra": (16 * s["n_mode"] * s["M"] ** 2, ("dm.n_modes", "pyramid.n_pixels")),
        "r0 batch": (32 * 4 * 16 * s["n_band"] * s["M"] ** 2, ("pyramid.n_pixels",)),
        "table": (2 * 8 * n_r0 * s["n_band"] * s["n_mode"], (r0_flag,)),
    }
    peak = max([_kl_terms(s), model], key=lambda p: sum(v for v, _ in p.values()))
    terms = {**kept, **peak}
    return MemoryEstimate(sum(v for v, _ in terms.values()), terms)


def check_memory(estimate: MemoryEstimate, what: str, *, available: int | None = None) -> None:
    """Refuse (``ValueError``, one line) an estimate above the available memory.

    The message names the largest term and the fields or flags that set it, the estimate and
    the memory available, e.g. ``telescope.resolution: building the system needs about 41.3
    GiB (KL basis FFT batch 25.8 GiB), more than the 18.2 GiB available``.
    ``POLYPWFS_MEMORY_LIMIT`` (bytes, or with a unit: ``8GiB``) caps the available memory.
    """
    avail = available_memory() if available is None else int(available)
    limit = os.environ.get("POLYPWFS_MEMORY_LIMIT")
    if limit:
        avail = min(avail, _parse_bytes(limit))
    need = estimate.total + BASELINE
    if need <= avail:
        return
    name, size, fields = estimate.largest()
    raise ValueError(
        f"{fields[0]}: {what} needs about {format_bytes(need)} ({name} {format_bytes(size)}; "
        f"set by {', '.join(fields)}), more than the {format_bytes(avail)} of memory available; "
        f"reduce {' or '.join(fields)}"
    )


def _parse_bytes(text: str) -> int:
    text = text.strip()
    for suffix, factor in (("GiB", GIB), ("MiB", 1024**2), ("GB", 1e9), ("MB", 1e6), ("B", 1)):
        if text.endswith(suffix):
            return int(float(text[: -len(suffix)]) * factor)
    return int(float(text))
