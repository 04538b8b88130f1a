"""The mkidpipeline side of the interoperability test (run by the pipeline's own Python 3.10).

Not a test module: ``tests/wfs/test_mkid_pipeline_interop.py`` runs it in the environment that
``.ci/mkidpipeline_env.sh`` builds (mkidpipeline 1.9.0), as

* ``build OUT.h5 TRUTH.npz SEED``: photons written by the pipeline's own writer
  (``mkidpipeline.steps.buildhdf.HDFBuilder``, the MEC beam map with some pixels flagged
  ``beammap.noDacTone`` and ``beammap.double``), then marked wavelength-calibrated as the
  pipeline's wavecal step does (``Photontable.update_header('wavecal', ...)``); the photons and
  flags go to TRUTH.npz;
* ``read IN.h5``: the file opened with ``mkidpipeline.photontable.Photontable``; prints one JSON
  line with what ``flags``, ``flagged``, ``bad_pixel_mask``, ``resonators``, ``query`` and
  ``get_fits`` return.
"""

import json
import sys
import warnings

warnings.simplefilter("ignore")

import numpy as np  # noqa: E402


def build(out, truth, seed):
    from mkidcore.binfile.mkidbin import PhotonNumpyType
    from mkidcore.instruments import InstrumentInfo
    from mkidcore.objects import Beammap

    import mkidpipeline.steps.buildhdf as buildhdf
    from mkidpipeline.photontable import Photontable

    rng = np.random.default_rng(seed)
    bmap = Beammap("MEC")
    pixels = rng.permutation(bmap.flags.size)  # the beam map's per-resonator flag codes
    bmap.flags[pixels[:40]] = 1  # beammap.noDacTone (a problem flag)
    bmap.flags[pixels[40:70]] = 5  # beammap.double (not a problem flag)
    n = 30000
    rows = np.zeros(n, dtype=PhotonNumpyType)
    rows["resID"] = rng.choice(bmap.residmap.ravel(), n)
    rows["time"] = rng.integers(0, 2_000_000, n)  # [us] after UNIXSTR: 2 s
    rows["wavelength"] = rng.uniform(700.0, 1500.0, n)
    rows["weight"] = rng.uniform(0.5, 1.0, n)
    start = 1_600_000_000
    builder = buildhdf.HDFBuilder(beammap=bmap, instrument=InstrumentInfo("MEC"), outdir=".",
                                  starttime=start, inttime=2, user_h5file=out, force=True)
    builder.run(data=rows.copy())
    pt = Photontable(out, mode="write")
    pt.update_header("wavecal", "interop-test wavecal solution")
    pt.update_header("INSTRUME", "MEC")  # as the observing metadata would
    del pt
    np.savez(truth, rows=rows, residmap=bmap.residmap, flagmap=bmap.flagmap, start=start)


def read(path):
    from mkidpipeline.photontable import Photontable

    pt = Photontable(path)
    flags = pt.flags
    names = list(flags.names)
    noda = pt.flagged(["beammap.noDacTone"])
    bad = pt.bad_pixel_mask
    resonators = list(pt.resonators(exclude=["beammap.noDacTone"]))
    rows = pt.query()
    first = int(pt.beamImage.ravel()[0])
    one = pt.query(resid=first)
    window = pt.query(start=0.0, intt=0.5)
    fits = pt.get_fits(rate=False, derotate=False)
    science = fits["SCIENCE"].data
    print(json.dumps({
        "flags": names,
        "n_flagged_noDacTone": int(np.sum(noda)),
        "n_bad_pixel_mask": int(np.sum(bad)),
        "n_resonators": len(resonators),
        "n_query": int(len(rows)),
        "n_query_resid": int(len(one)),
        "resid_first": first,
        "n_query_window": int(len(window)),
        "duration": float(pt.duration),
        "fits_shape": list(science.shape),
        "fits_sum": float(science.sum()),
        "fits_bad": int(np.sum(fits["BAD"].data != 0)),
        "header": {k: str(pt.query_header(k)) for k in ("dead_time", "energy_resolution", "min_wavelength",
                                                         "max_wavelength", "E_BMAP", "wavecal")},
    }))


if __name__ == "__main__":
    if sys.argv[1] == "build":
        build(sys.argv[2], sys.argv[3], int(sys.argv[4]))
    elif sys.argv[1] == "read":
        read(sys.argv[2])
    else:
        raise SystemExit(f"unknown command {sys.argv[1]!r}")
