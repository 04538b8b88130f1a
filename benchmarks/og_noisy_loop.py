"""Issue-8 figures: og_true against the LUT, TLS vs LSQ tracking with photon noise, the
compensator on the coarse 10 m system, and step iv against a scan of single gains.

The demo system with 60 modes (4 m, 20 cm pitch, Z Y J H, r0 = 8 cm, 500 Hz, 0.8 s, updates
every 0.1 s, 0.2 s tracking window), as in tests/optical_gain/test_compensation.py and
test_noisy_loop.py. Prints the JSON object after each section (the last line is complete).

Usage: python benchmarks/og_noisy_loop.py [--cache DIR] [--skip-scan] [--scan-only] [--scan-source lut|tracker]
"""

from __future__ import annotations

import argparse
import json
import os

import numpy as np

from polypwfs.config import load_preset
from polypwfs.optical_gain.compensation import lut_gains_at
from polypwfs.optical_gain.tracking import OpticalGainTracker
from polypwfs.simulation.loop import build, run

BASE = {
    "dm.n_modes": 60, "run.duration": "0.8 s", "run.settle_time": "0.1 s",
    "optical_gain.window": "0.2 s", "optical_gain.update_period": "0.1 s", "optical_gain.truth_frames": 200,
}


def r0_from_telemetry(ds, lut, method):
    c, p = ds["c_band"].values.astype(float), ds["c_poly"].values.astype(float)
    photons = ds["photons"].values if "photons" in ds else None
    tr = OpticalGainTracker(c.shape[1], c.shape[2], method=method, noise_variance=ds["noise_variance"].values)
    for t in range(c.shape[0]):
        tr.update(c[t], p[t], None if photons is None else photons[t])
    return tr.fit_r0(lut["optical_gain"]).r0


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--cache", default="og-noisy-cache")
    ap.add_argument("--skip-scan", action="store_true")
    ap.add_argument("--scan-only", action="store_true")
    ap.add_argument("--scan-source", choices=("lut", "tracker"), default="lut")
    args = ap.parse_args()
    out = {"loadavg": os.getloadavg()}
    lut = None
    if args.scan_only:
        return scan(args, out)

    system = build(load_preset("demo").updated(**BASE))
    lut = system.optical_gain_lut(args.cache)
    system.reset(**{"optical_gain.compensation": True})
    r = run(system)
    ds = r.telemetry
    g = ds["og_true"].values
    out["noise_free"] = {
        "r0_tracked_m": r.summary["r0_tracked_m"],
        "og_true_band_mean": g.mean(axis=1).tolist(),
        "og_true_over_lut_at_tracked_r0": (g.mean(1) / lut_gains_at(lut["optical_gain"], r.summary["r0_tracked_m"]).mean(1)).tolist(),
        "og_true_over_lut_at_true_r0": (g.mean(1) / lut_gains_at(lut["optical_gain"], 0.08).mean(1)).tolist(),
        "og_status": r.summary["og_status"],
        "strehl_k": r.summary["strehl_k"],
    }

    noisy = {}
    for mag in (9.0, 11.0):
        s = build(load_preset("demo").updated(**{**BASE, "source.magnitude": mag, "optical_gain.compensation": False, "optical_gain.truth_frames": 0}))
        s.lut = lut
        rr = run(s)
        noisy[f"H={mag:g}"] = {
            "photons_per_frame": rr.telemetry["photons"].values.mean(axis=0).tolist(),
            "noise_rms_nm_per_band": (np.sqrt(rr.telemetry["noise_variance"].values.sum(axis=1)) * 1e9).tolist(),
            "r0_tls_m": r0_from_telemetry(rr.telemetry, lut, "tls"),
            "r0_lsq_m": r0_from_telemetry(rr.telemetry, lut, "lsq"),
        }
    out["noisy_tracking"] = noisy
    print(json.dumps(out), flush=True)

    coarse = build(load_preset("demo").updated(**{**BASE, "telescope.diameter": "10 m", "optical_gain.truth_frames": 0}))
    coarse.optical_gain_lut(args.cache)
    res = {}
    for comp in (False, True):
        coarse.reset(**{"optical_gain.compensation": comp})
        rr = run(coarse)
        res["comp" if comp else "plain"] = {"strehl_k": rr.summary["strehl_k"], "residual_rms_nm": rr.summary["residual_rms_nm"],
                                            "og_status": rr.summary.get("og_status")}
    out["coarse_10m"] = res
    print(json.dumps(out), flush=True)

    if not args.skip_scan:
        scan(args, out, lut)
    else:
        print(json.dumps(out))


def late_rms(result, start_s: float) -> float:
    """Residual rms [nm] over the frames after ``start_s`` (the modal gains are optimised from
    the first update with a full pseudo-open-loop buffer, 0.4 s, on)."""
    ds = result.telemetry
    keep = ds["time"].values >= start_s
    return float(np.sqrt(np.mean(ds["residual_rms_nm"].values[keep] ** 2)))


def scan(args, out, lut=None) -> None:
    """Step iv against a scan of five single gains, H = 8 and H = 13 (same turbulence and noise).

    The configuration of ``tests/optical_gain/test_noisy_loop.py`` (ideal photon-counting
    detector), compensated with the LUT's gains at the configured r0 in every run so that the
    runs differ only in their modal gains (``docs/modal-gains.md``); ``--scan-source tracker``
    compensates with the TLS tracker instead (each run then has its own r0 fits).
    """
    result = {}
    source = {"optical_gain.source": "lut", "optical_gain.tracking": False} if args.scan_source == "lut" else {
        "optical_gain.source": "tracker", "optical_gain.tracking": True, "optical_gain.method": "tls"}
    for mag in (8.0, 13.0):
        s = build(load_preset("demo").updated(**{**BASE, "source.magnitude": mag, "optical_gain.truth_frames": 0,
                                                 "detector.kind": "ideal", "optical_gain.compensation": True, **source}))
        if lut is not None:
            s.lut = lut
        else:
            s.optical_gain_lut(args.cache)
        row = {}
        for gain in (0.1, 0.2, 0.3, 0.4, 0.5):
            s.reset(**{"control.gain": gain, "control.optimise_gains": False})
            r = run(s)
            row[f"g={gain}"] = {"all": r.summary["residual_rms_nm"], "late": late_rms(r, 0.5)}
        s.reset(**{"control.gain": 0.4, "control.optimise_gains": True})
        r = run(s)
        row["optimised"] = {"all": r.summary["residual_rms_nm"], "late": late_rms(r, 0.5)}
        result[f"H={mag:g}"] = row
    out["step_iv_scan_residual_rms_nm"] = result
    print(json.dumps(out))




if __name__ == "__main__":
    main()
