"""The band-edge definitions of og_band_edges (H13) against the paper at a reduced size, and time.

The paper's optical configuration (``keck2-paper``: 10 m, 50 px per pupil image, 3 lambda/D at
every wavelength, the 500-mode correction band) on a 100 px pupil for its 20 lowest KL modes,
the configuration of ``tests/studies/test_og_band_edges.py::test_chosen_definition_against_the_paper``:
for every band set and error kind (uniform weights), each entry's ratio to the paper's table
(min-max), max |ln ratio| and the lower/upper asymmetry; and the chosen definition with r0
quoted at 550 nm instead of 500 nm. The source of the table in
docs/optical-gains.md ("Band edges").

Prints one JSON line, last.
"""

from __future__ import annotations

import json
import os
import time

import numpy as np


def main() -> None:
    import xarray as xr

    from polypwfs.config import load_preset
    from polypwfs.optics.dm import DeformableMirror
    from polypwfs.optics.modes import kl_basis
    from polypwfs.optics.pupil import pupil_from_config
    from polypwfs.studies import og_band_edges as study

    cfg = load_preset("keck2-paper").updated(**{"telescope.resolution": 100})
    basis = kl_basis(DeformableMirror(pupil_from_config(cfg.telescope), 10.0, 26), 0.08, 25.0, 20)
    wl = study.band_edge_wavelengths()
    t0 = time.perf_counter()
    g = study.per_wavelength_gains(cfg, wl, study.R0S, basis=basis, reference=0.8817e-6)
    gains_s = time.perf_counter() - t0
    gains = xr.DataArray(g, dims=("r0", "wavelength", "mode"), coords={"r0": list(study.R0S), "wavelength": wl})
    rms = study.edge_errors(gains, basis.variances).sel(weighting="uniform")
    paper = np.array([[[study.PAPER[(b, r, e)] for e in study.EDGES] for r in study.R0S] for b in study.BANDS])
    out = {"per_wavelength_gains_s": round(gains_s, 2), "n_wavelengths": int(wl.size), "loadavg": os.getloadavg()[0]}
    for bs in study.BAND_SETS:
        for ek in study.ERRORS:
            t = rms.sel(band_set=bs, error_kind=ek).transpose("band", "r0", "edge").values
            ratio, asym = t / paper, t[..., 0] / t[..., 1]
            out[f"{bs}/{ek}"] = {
                "ratio_min": round(float(ratio.min()), 3), "ratio_max": round(float(ratio.max()), 3),
                "max_abs_log_ratio": round(float(np.abs(np.log(ratio)).max()), 3),
                "asymmetry_min": round(float(asym.min()), 3), "asymmetry_max": round(float(asym.max()), 3),
            }
    # r0 quoted at 550 nm instead of 500 nm: the same turbulence has r0(500 nm) = r0 (500/550)^(6/5)
    r0_500 = np.asarray(study.R0S) * (500.0 / 550.0) ** 1.2
    g550 = study.per_wavelength_gains(cfg, wl, r0_500, basis=basis, reference=0.8817e-6)
    gains = xr.DataArray(g550, dims=("r0", "wavelength", "mode"), coords={"r0": list(study.R0S), "wavelength": wl})
    t = study.edge_errors(gains, basis.variances).sel(weighting="uniform", band_set="contiguous", error_kind="relative")
    t = t.transpose("band", "r0", "edge").values
    ratio, asym = t / paper, t[..., 0] / t[..., 1]
    out["contiguous/relative/r0_at_550nm"] = {
        "ratio_min": round(float(ratio.min()), 3), "ratio_max": round(float(ratio.max()), 3),
        "max_abs_log_ratio": round(float(np.abs(np.log(ratio)).max()), 3),
        "asymmetry_min": round(float(asym.min()), 3), "asymmetry_max": round(float(asym.max()), 3),
    }
    print(json.dumps(out))


if __name__ == "__main__":
    main()
