"""Interoperability with the real Mazin-lab pipeline (mkidpipeline 1.9.0), both ways.

The pipeline needs Python 3.10; ``.ci/mkidpipeline_env.sh`` builds its environment in
``.venv-mkidpipeline`` where a Python 3.10 exists, and ``.ci/run`` exports its interpreter as
``POLYPWFS_MKIDPIPELINE_PYTHON``. ``tests/wfs/mkidpipeline_side.py`` is the pipeline's side.
Elsewhere these tests skip, saying why.
"""

from __future__ import annotations

import json
import os
import subprocess
from pathlib import Path

import numpy as np
import pytest

from polypwfs.spectral.bands import resolve_bands
from polypwfs.wfs.photons import (
    PIPELINE_FLAG_NAMES,
    BeamMap,
    PhotonList,
    bin_photon_file,
    read_photon_table,
    write_photon_table,
)

SIDE = Path(__file__).with_name("mkidpipeline_side.py")
ROOT = Path(__file__).resolve().parents[2]


def _pipeline_python() -> str | None:
    exe = os.environ.get("POLYPWFS_MKIDPIPELINE_PYTHON") or str(ROOT / ".venv-mkidpipeline" / "bin" / "python")
    return exe if Path(exe).is_file() else None


PYTHON = _pipeline_python()
pytestmark = pytest.mark.skipif(
    PYTHON is None,
    reason="mkidpipeline 1.9.0 environment not built (needs Python 3.10: run .ci/mkidpipeline_env.sh, "
    "or set POLYPWFS_MKIDPIPELINE_PYTHON)",
)


def _side(*args, cwd) -> str:
    done = subprocess.run([PYTHON, str(SIDE), *map(str, args)], cwd=cwd, capture_output=True, text=True,
                          timeout=300)
    assert done.returncode == 0, done.stderr[-3000:]
    return done.stdout.strip().splitlines()[-1] if done.stdout.strip() else ""


@pytest.fixture(scope="module")
def pipeline_file(tmp_path_factory):
    folder = tmp_path_factory.mktemp("pipeline")
    _side("build", folder / "pipe.h5", folder / "truth.npz", 7, cwd=folder)
    return folder / "pipe.h5", np.load(folder / "truth.npz")


def test_file_written_by_the_pipeline_is_read_photon_for_photon(pipeline_file):
    path, truth = pipeline_file
    rows = truth["rows"]
    ph = read_photon_table(path)
    assert len(ph) == rows.size  # every photon accounted for
    order = np.lexsort((rows["time"], rows["resID"]))  # the pipeline sorts by resID, then time
    np.testing.assert_array_equal(ph.resid, rows["resID"][order])
    np.testing.assert_array_equal(ph.time_us, rows["time"][order])
    np.testing.assert_array_equal(ph.wavelength_nm, rows["wavelength"][order])
    np.testing.assert_array_equal(ph.weight, rows["weight"][order])
    np.testing.assert_array_equal(ph.beammap.resid, truth["residmap"])
    assert ph.beammap.flag_names == PIPELINE_FLAG_NAMES
    assert ph.unix_start == truth["start"] and ph.exposure == 2
    # the header as buildhdf wrote it: booleans (PyTables bitfields) read as booleans, '' as ''
    assert ph.header["pixcal"] is False and ph.header["flatcal"] == "" and ph.header["dead_time"] == 10
    assert ph.header["wavecal"] == "interop-test wavecal solution" and ph.header["E_BMAP"].endswith("mec.bmap")
    # the pipeline's beam-map codes 1 (noDacTone) and 5 (double) are bits 0 and 4 of the h5 map
    codes = truth["flagmap"]
    np.testing.assert_array_equal(ph.beammap.flags != 0, codes != 0)
    assert (ph.beammap.flags[codes == 1] == 1).all() and (ph.beammap.flags[codes == 5] == 1 << 4).all()
    # default exclusion = the pipeline's problem flags: noDacTone out, double kept
    np.testing.assert_array_equal(ph.beammap.excluded().T, codes == 1)
    # binning accounts for every photon; the excluded ones are the noDacTone pixels' photons
    bands = resolve_bands(["Y", "J"])
    ds = bin_photon_file(path, bands, frame_rate=10)
    a = ds.attrs
    assert a["n_photons"] == rows.size
    assert a["n_binned"] + a["n_out_of_band"] + a["n_flagged_pixels"] + a["n_outside_frames"] == rows.size
    on_bad = np.isin(rows["resID"], truth["residmap"][codes == 1])
    assert a["n_flagged_pixels"] == on_bad.sum()
    wider = bin_photon_file(path, bands, frame_rate=10, exclude_flags=["beammap.noDacTone", "beammap.double"])
    on_double = np.isin(rows["resID"], truth["residmap"][codes == 5])
    assert wider.attrs["n_flagged_pixels"] == on_bad.sum() + on_double.sum()


def test_file_written_by_polypwfs_opens_in_the_pipeline(tmp_path):
    rng = np.random.default_rng(3)
    shape = (6, 8)
    dead = np.zeros(shape, bool)
    dead[1, 2] = dead[4, 5] = True
    hot = np.zeros(shape, bool)
    hot[0, 0] = True
    bm = BeamMap.regular(shape, dead=dead, hot=hot)
    n = 20000
    ph = PhotonList(rng.choice(bm.pixel_resid, n), rng.integers(0, 1_000_000, n), rng.uniform(800, 1400, n),
                    np.ones(n), bm, 1.6e9, 1.0).sorted()
    path = write_photon_table(tmp_path / "ours.h5", ph)  # header defaults only: what a user gets
    got = json.loads(_side("read", path, cwd=tmp_path))
    assert got["flags"] == list(PIPELINE_FLAG_NAMES)
    assert got["n_flagged_noDacTone"] == 2
    assert got["n_bad_pixel_mask"] == 3  # two dead (noDacTone) + one hot: both problem flags
    assert got["n_resonators"] == bm.n_pixels - 2
    assert got["n_query"] == n
    first = got["resid_first"]
    assert got["n_query_resid"] == int((ph.resid == first).sum())
    assert got["n_query_window"] == int((ph.time_us < 500_000).sum())
    assert got["duration"] == pytest.approx(1.0)
    # get_fits: an image (x, y) -> FITS (y, x); problem pixels left out, all else counted
    assert got["fits_shape"] == [shape[0], shape[1]]
    excluded = bm.excluded()
    assert got["fits_sum"] == int((~excluded.ravel()[ph.pixel]).sum())
    assert got["fits_bad"] == 3
    assert got["header"]["dead_time"] == "10.0" and got["header"]["min_wavelength"] == "700.0"
