"""Studies at reduced size on the sweep engine: the paper's trends on the small system, and resuming."""

import json

import numpy as np
import pytest
import xarray as xr

from polypwfs.io import save_dataset
from polypwfs.studies import get_study


@pytest.mark.slow
def test_band_loops_trends_and_resume(tmp_path):
    study = get_study("band_loops")
    res = study(tmp_path, size="ci")
    # better seeing, better Strehl, for every band set
    for name in ("Z", "H", "ZYJH"):
        assert res[f"{name}_r0_16"]["strehl_k"] > res[f"{name}_r0_8"]["strehl_k"]
    # uncompensated at r0 = 8 cm the Z loop is the worst (largest optical-gain loss)
    assert res["Z_r0_8"]["strehl_k"] < res["H_r0_8"]["strehl_k"]
    # resume: a stored case is not recomputed, results.nc is rebuilt from cases/
    results = xr.load_dataset(tmp_path / "results.nc")
    case_id = str(results["case_id"].sel(pyramid_bands="Z", atmosphere_r0=0.08, repeat=0).values)
    path = tmp_path / "cases" / f"{case_id}.nc"
    case = xr.load_dataset(path)
    case["strehl_k"] = xr.DataArray(np.float64(-1.0))
    save_dataset(case, path)
    again, summary = study.run(tmp_path, size="ci")
    assert again["Z_r0_8"]["strehl_k"] == -1.0
    assert json.loads(summary.attrs["summary"])["computed"] == 0
