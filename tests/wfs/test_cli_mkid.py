"""``polypwfs mkid bin``: photon file -> NetCDF frames; errors print one line and exit with code 2."""

from __future__ import annotations

import tables
import numpy as np
import pytest
import typer
import xarray as xr
from typer.testing import CliRunner

from polypwfs.cli import mkid as mkid_cli
from polypwfs.wfs.photons import BeamMap, PhotonList, write_photon_table


@pytest.fixture(scope="module")
def app() -> typer.Typer:
    app = typer.Typer(pretty_exceptions_enable=False)
    mkid_cli.register(app)

    @app.callback()
    def _root() -> None:  # keep "mkid" a sub-command even with one group
        pass

    return app


@pytest.fixture()
def photon_file(tmp_path):
    rng = np.random.default_rng(0)
    bm = BeamMap.regular((6, 8))
    n = 20000
    ph = PhotonList(rng.choice(bm.pixel_resid, n), rng.integers(0, 100_000, n), rng.uniform(800, 1800, n),
                    np.ones(n), bm, 1.6e9, 0.1).sorted()
    return write_photon_table(tmp_path / "obs.h5", ph)


def _run(app, *args):
    return CliRunner().invoke(app, [str(a) for a in args])


def test_bin_at_fixed_frame_rate(app, photon_file, tmp_path):
    out = tmp_path / "frames.nc"
    result = _run(app, "mkid", "bin", photon_file, "--bands", "Z,Y,J,H", "--frame-rate", "500", "--out", out)
    assert result.exit_code == 0, result.output
    assert "50 frames x 4 bands (Z, Y, J, H)" in result.output
    ds = xr.load_dataset(out, engine="h5netcdf")
    assert ds.counts.dims == ("time", "band", "y", "x") and ds.counts.shape == (50, 4, 6, 8)
    assert ds.attrs["n_photons"] == 20000
    assert sorted(p.name for p in tmp_path.iterdir()) == ["frames.nc", "obs.h5"]


def test_bin_colour_case_and_adaptive_frames(app, photon_file, tmp_path):
    out = tmp_path / "adaptive.nc"
    result = _run(app, "mkid", "bin", photon_file, "--bands", "3", "--snr-photons", "1000", "--out", out)
    assert result.exit_code == 0, result.output
    ds = xr.load_dataset(out, engine="h5netcdf")
    assert list(ds.band.values) == ["Z+Y", "J+H"]
    assert (ds.counts.sum(("band", "y", "x")).values >= 1000).all()
    assert (ds.time_stop.values > ds.time.values).all()


@pytest.mark.parametrize(
    "args, message",
    [
        (["--bands", "Z,Q", "--frame-rate", "500"], "--bands 'Z,Q': band: unknown band 'Q'"),
        (["--bands", "9", "--frame-rate", "500"], "unknown colour case 9"),
        (["--bands", "Z"], "give exactly one of --frame-rate"),
        (["--bands", "Z", "--frame-rate", "500", "--snr-photons", "10"], "give exactly one of"),
        (["--bands", "Z", "--frame-rate", "-5"], "--frame-rate -5: must be a positive number of Hz"),
        (["--bands", "Z", "--snr-photons", "100000000"], "--snr-photons 100000000: only"),
    ],
)
def test_bad_options_exit_2_with_one_line(app, photon_file, tmp_path, args, message):
    result = _run(app, "mkid", "bin", photon_file, *args, "--out", tmp_path / "x.nc")
    assert result.exit_code == 2
    assert message in result.output
    assert "Traceback" not in result.output and len(result.output.strip().splitlines()) == 1
    assert not (tmp_path / "x.nc").exists()


def test_bad_file_exits_2_naming_the_file(app, photon_file, tmp_path):
    with tables.open_file(str(photon_file), "a") as f:
        f.root.photons.photontable.modify_column(3, 4, column=np.array([-1.0], np.float32), colname="wavelength")
    result = _run(app, "mkid", "bin", photon_file, "--frame-rate", "500", "--out", tmp_path / "x.nc")
    assert result.exit_code == 2
    line = result.output.strip()
    assert line.startswith(f"error: {photon_file}:") and "negative, zero or non-finite wavelengths" in line
    missing = _run(app, "mkid", "bin", tmp_path / "none.h5", "--frame-rate", "500", "--out", tmp_path / "x.nc")
    assert missing.exit_code == 2 and "file not found" in missing.output
