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


@pytest.mark.slow
def test_og_tracking_trends(tmp_path):
    res = get_study("og_tracking")(tmp_path, size="ci")
    for case in (2, 4):
        # r0 tracked within 30% in noise-free closed loop (paper: stable at 8 cm; underestimated
        # when the residual holds servo-lag error)
        for r0 in (8, 16):
            assert res[f"case{case}_500Hz_r0{r0}_comp"]["r0_mean_m"] == pytest.approx(r0 / 100, rel=0.3)
        # compensation helps at r0 = 8 cm, more at 250 Hz than at 500 Hz (paper H8, H9)
        gain500 = res[f"case{case}_500Hz_r08_comp"]["strehl_k"] - res[f"case{case}_500Hz_r08_nocomp"]["strehl_k"]
        gain250 = res[f"case{case}_250Hz_r08_comp"]["strehl_k"] - res[f"case{case}_250Hz_r08_nocomp"]["strehl_k"]
        assert gain500 > 0.01 and gain250 > gain500
