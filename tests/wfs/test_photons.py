"""Photon lists <-> frames: pipeline photon tables (1.x and pre-2021), validation errors, binning
at a fixed frame rate and at a fixed number of photons per frame, NetCDF output."""

from __future__ import annotations

import pickle

import numpy as np
import pytest
import tables
import xarray as xr

from polypwfs.spectral.bands import resolve_bands
from polypwfs.wfs.mkid import MKIDArray
from polypwfs.wfs.photons import (
    FLAG_NAMES,
    LEGACY_PHOTON_DTYPE,
    PIPELINE_FLAG_NAMES,
    PROBLEM_FLAGS,
    PHOTON_DTYPE,
    BeamMap,
    PhotonFileError,
    PhotonList,
    PhotonTableWriter,
    band_index,
    bin_photon_file,
    bin_photons,
    read_photon_table,
    save_frames,
    simulate_photon_file,
    unpickle_flag_names,
    write_photon_table,
)

ZYJH = resolve_bands(["Z", "Y", "J", "H"])


def _photons(n=5000, shape=(4, 5), seconds=0.1, seed=0, beammap=None) -> PhotonList:
    rng = np.random.default_rng(seed)
    bm = beammap or BeamMap.regular(shape)
    resid = rng.choice(bm.pixel_resid, n)
    time = rng.integers(0, int(seconds * 1e6), n)
    wl = rng.uniform(800, 1800, n)
    return PhotonList(resid, time, wl, np.full(n, 0.5), bm, 1.6e9, seconds).sorted()


def _reference_counts(ph: PhotonList, bands, frame_us: int, n_frames: int) -> np.ndarray:
    """Slow, obvious binning to compare with."""
    ny, nx = ph.beammap.shape
    out = np.zeros((n_frames, len(bands), ny, nx), int)
    for r, t, w in zip(ph.resid, ph.time_us, ph.wavelength_nm.astype(float)):
        f = t // frame_us
        b = [i for i, band in enumerate(bands) if band.start_m * 1e9 <= w < band.end_m * 1e9]
        if f < n_frames and b:
            p = int(ph.beammap.pixel_of(np.array([r]))[0])
            out[f, b[0], p // nx, p % nx] += 1
    return out


# ------------------------------------------------------------------------------ beam maps
def test_regular_beam_map_and_lookup():
    bm = BeamMap.regular((3, 4), dead=np.eye(3, 4, dtype=bool))
    assert bm.shape == (3, 4) and bm.resid.shape == (4, 3)  # pipeline indexing [x, y]
    assert bm.resid[2, 1] == 1 * 4 + 2  # resID = y * nx + x
    np.testing.assert_array_equal(bm.pixel_of(np.array([0, 6, 11, 99])), [0, 6, 11, -1])
    assert bm.flagged[1, 1] and not bm.flagged[0, 1]
    assert bm.flags[1, 1] == 1  # bit 0 = beammap.noDacTone
    sparse = BeamMap(np.array([[10_000_000, 7], [3, 99_999_999]], np.uint32), np.zeros((2, 2)))
    np.testing.assert_array_equal(sparse.pixel_of(np.array([3, 99_999_999, 5])), [1, 3, -1])


def test_beam_map_errors():
    with pytest.raises(ValueError, match="duplicated resIDs"):
        BeamMap(np.zeros((2, 2), np.uint32), np.zeros((2, 2)))
    with pytest.raises(ValueError, match="does not match"):
        BeamMap(np.arange(4).reshape(2, 2), np.zeros((3, 2)))


def test_band_index_is_exact_at_edges():
    rng = np.random.default_rng(5)
    edges = np.array([[b.start_m, b.end_m] for b in ZYJH]).ravel() * 1e9
    near = (edges[:, None] + rng.normal(0, 0.02, (edges.size, 2000))).ravel()
    wl = np.concatenate([near, rng.uniform(0, 3000, 20000), [830.0, 925.0, 1780.0]]).astype(np.float32)
    got = band_index(wl, ZYJH)
    w64 = wl.astype(np.float64)
    ref = np.full(wl.size, 4)
    for i, b in enumerate(ZYJH):
        ref[(w64 >= b.start_m * 1e9) & (w64 < b.end_m * 1e9)] = i
    np.testing.assert_array_equal(got, ref)
    assert got[-3:].tolist() == [0, 4, 4]  # [start, end)


# ----------------------------------------------------------------------- 1.x round trip
def test_round_trip_1x_layout(tmp_path):
    ph = _photons()
    path = write_photon_table(tmp_path / "obs.h5", ph, header={"target": "HIP 1234"})
    with tables.open_file(str(path)) as f:
        table = f.get_node("/photons/photontable")
        assert table.dtype == PHOTON_DTYPE
        # the pipeline's filter: tables.Filters(complevel=1, complib='blosc:lz4', shuffle=True)
        assert (table.filters.complib, table.filters.complevel, table.filters.shuffle) == ("blosc:lz4", 1, True)
        assert f.get_node("/beammap/map").shape == (5, 4) and f.get_node("/beammap/flag").shape == (5, 4)
        # PyTables' own reading of the header: 'flags' is the pickled tuple the pipeline stores
        assert table.attrs.flags == FLAG_NAMES and isinstance(table.attrs.flags, tuple)
        assert "E_BMAP" in table.attrs and "M_BMAP" not in table.attrs
        for key in ("energy_resolution", "min_wavelength", "max_wavelength", "dead_time", "UNIXSTR",
                    "UNIXEND", "EXPTIME", "wavecal", "flatcal", "speccal", "pixcal", "lincal", "cosmiccal",
                    "data_path", "INSTRUME"):
            assert key in table.attrs, key
        rows = table.read()
    assert np.all(np.lexsort((rows["time"], rows["resID"])) == np.arange(rows.size))
    back = read_photon_table(path)
    for name in ("resid", "time_us", "wavelength_nm", "weight"):
        np.testing.assert_array_equal(getattr(back, name), getattr(ph, name))
    assert back.unix_start == 1.6e9 and back.exposure == pytest.approx(0.1)
    assert back.header["target"] == "HIP 1234" and back.header["layout"] == "1.x"
    assert back.header["UNIXEND"] == pytest.approx(1.6e9 + 0.1)
    assert back.beammap.flag_names == FLAG_NAMES
    np.testing.assert_array_equal(back.beammap.resid, ph.beammap.resid)


def test_streaming_writer_spills_and_merges_sorted(tmp_path):
    bm = BeamMap.regular((4, 5))
    parts = [_photons(3000, seconds=0.01, seed=s) for s in range(6)]
    for k, p in enumerate(parts):
        p.unix_start = 1.6e9 + 0.01 * k
    with PhotonTableWriter(tmp_path / "s.h5", bm, unix_start=1.6e9, buffer_photons=4000) as w:
        for p in parts:
            w.append(p)
        assert w._scratch_path is not None and w._scratch_path.exists()  # it did spill
    leftovers = [p.name for p in tmp_path.iterdir() if p.name != "s.h5"]
    assert leftovers == []
    back = read_photon_table(tmp_path / "s.h5")
    ref = PhotonList.concatenate(parts).sorted()
    np.testing.assert_array_equal(back.resid, ref.resid)
    np.testing.assert_array_equal(back.time_us, ref.time_us)
    np.testing.assert_array_equal(back.wavelength_nm, ref.wavelength_nm)
    assert back.exposure == pytest.approx(0.06)


def test_writer_is_atomic_on_error(tmp_path):
    target = tmp_path / "never.h5"
    with pytest.raises(RuntimeError):
        with PhotonTableWriter(target, BeamMap.regular((2, 2)), unix_start=1.6e9, buffer_photons=10) as w:
            w.append(_photons(100, shape=(2, 2)))
            assert w._scratch_path.exists()  # spilled to scratch before the crash
            raise RuntimeError("simulated crash")
    assert list(tmp_path.iterdir()) == []


# ---------------------------------------------------------------- pre-2021 layout (read)
def _write_legacy(path, ph: PhotonList, *, calibrated=True, spec=0.5, noise=0.8):
    rows = np.empty(len(ph), LEGACY_PHOTON_DTYPE)
    rows["ResID"], rows["Time"], rows["Wavelength"] = ph.resid, ph.time_us, ph.wavelength_nm
    rows["SpecWeight"], rows["NoiseWeight"] = spec, noise
    header = np.zeros(1, [("startTime", "<i4"), ("expTime", "<i4"), ("isWvlCalibrated", "?"),
                          ("target", "S255"), ("beammapFile", "S255")])
    header["startTime"], header["expTime"], header["isWvlCalibrated"] = 1_550_000_000, 1, calibrated
    header["target"] = b"HD 1160"
    with tables.open_file(str(path), "w") as f:
        f.create_table("/Photons", "PhotonTable", rows, createparents=True,
                       filters=tables.Filters(complevel=1, complib="blosc:lz4"))
        f.create_array("/BeamMap", "Map", ph.beammap.resid.astype(np.int64), createparents=True)
        f.create_array("/BeamMap", "Flag", ph.beammap.flags)
        f.create_table("/header", "header", header, createparents=True)


def test_read_pre_2021_layout(tmp_path):
    ph = _photons(seconds=1.0)
    _write_legacy(tmp_path / "old.h5", ph)
    back = read_photon_table(tmp_path / "old.h5")
    np.testing.assert_array_equal(back.resid, ph.resid)
    np.testing.assert_array_equal(back.time_us, ph.time_us)
    np.testing.assert_allclose(back.weight, 0.4)  # SpecWeight x NoiseWeight
    assert back.unix_start == 1_550_000_000 and back.exposure == 1.0
    assert back.header["target"] == "HD 1160" and back.header["layout"] == "pre-2021"
    # binning the old file gives the same frames as the new one
    write_photon_table(tmp_path / "new.h5", ph)
    a = bin_photon_file(tmp_path / "old.h5", ZYJH, frame_rate=100, chunk_rows=777)
    b = bin_photon_file(tmp_path / "new.h5", ZYJH, frame_rate=100)
    np.testing.assert_array_equal(a.counts.values, b.counts.values)
    assert a.attrs["layout"] == "pre-2021" and b.attrs["layout"] == "1.x"


# ------------------------------------------------------------------------- bad files
def _good_file(path, ph=None):
    write_photon_table(path, ph or _photons(200))
    return path


def _edit(path, fn):
    with tables.open_file(str(path), "a") as f:
        fn(f)


def _table(f):
    return f.get_node("/photons/photontable")


def _replace_rows(f, rows):
    old = _table(f)
    new = f.create_table("/photons", "new", rows)
    old.attrs._f_copy(new)
    old.remove()
    new.move("/photons", "photontable")


BAD_FILES = {
    "missing table": (lambda f: f.remove_node("/photons", recursive=True), "no photon table"),
    "missing beam map": (lambda f: f.remove_node("/beammap/flag"), r"no beam map \(/beammap/flag missing\)"),
    "flag map shape": (lambda f: _replace_flag_map(f, np.zeros((2, 2))), "flag map shape"),
    "unknown resID": (lambda f: _table(f).modify_rows(0, 1, rows=[(999, 0, 1000.0, 1.0)]),
                      "beam map does not match: 1 photons have resIDs"),
    "unsorted times": (lambda f: _replace_rows(f, _swap_times(_table(f).read())), "unsorted times: resID"),
    "negative wavelength": (lambda f: _set_wavelength(f, -350.0), "negative, zero or non-finite wavelengths"),
    "nan wavelength": (lambda f: _set_wavelength(f, np.nan), "negative, zero or non-finite wavelengths"),
    "time overflow": (lambda f: _replace_rows(f, _int64_times(_table(f).read())), "time overflow"),
    "exposure overflow": (lambda f: _table(f).attrs.__setitem__("EXPTIME", 5000.0), "time overflow: EXPTIME"),
    # the pipeline's buildhdf writes wavecal = '' (a null dataspace in PyTables) until wavecal runs
    "not wavelength-calibrated": (lambda f: _table(f).attrs.__setitem__("wavecal", ""),
                                  "not wavelength-calibrated"),
    "missing column": (lambda f: _replace_rows(f, _drop_weight(_table(f).read())), "missing column"),
    # a pickle that would call os.system when unpickled: refused, never run
    "malicious flags pickle": (
        lambda f: _table(f).attrs.__setitem__("flags", np.bytes_(b"cos\nsystem\n(S'touch PWNED'\ntR.")),
        r"'flags' header attribute refused: pickle refused \(refused global os.system\)"),
    "flags pickle of numbers": (
        lambda f: _table(f).attrs.__setitem__("flags", np.bytes_(pickle.dumps((1, 2), protocol=0))),
        "'flags' header attribute refused: pickle holds a tuple, not a tuple or list of strings"),
}


def _replace_flag_map(f, flags):
    f.remove_node("/beammap/flag")
    f.create_array("/beammap", "flag", flags)


def _swap_times(rows):
    rows = rows.copy()
    first = np.flatnonzero(rows["resID"][1:] == rows["resID"][:-1])[0]
    rows["time"][first] = rows["time"][first + 1] + 5  # a pixel's photon now goes back in time
    return rows


def _int64_times(rows):
    out = np.empty(rows.size, [("resID", "<u4"), ("time", "<i8"), ("wavelength", "<f4"), ("weight", "<f4")])
    for name in out.dtype.names:
        out[name] = rows[name]
    out["time"][-1] = 2**32 + 10
    return out


def _drop_weight(rows):
    out = np.empty(rows.size, [("resID", "<u4"), ("time", "<u4"), ("wavelength", "<f4")])
    for name in out.dtype.names:
        out[name] = rows[name]
    return out


def _set_wavelength(f, value):
    _table(f).modify_column(7, 8, column=np.array([value], np.float32), colname="wavelength")


@pytest.mark.parametrize("case", list(BAD_FILES))
def test_bad_files_fail_with_one_line_naming_file_and_problem(tmp_path, case):
    edit, message = BAD_FILES[case]
    path = _good_file(tmp_path / f"{case.replace(' ', '_')}.h5")
    _edit(path, edit)
    with pytest.raises(PhotonFileError, match=message) as info:
        read_photon_table(path)
    text = str(info.value)
    assert "\n" not in text and text.startswith(str(path))
    with pytest.raises(PhotonFileError, match=message):  # streaming binning validates the same
        bin_photon_file(path, ZYJH, frame_rate=100, chunk_rows=64)


def test_malicious_flags_pickle_is_refused_without_running(tmp_path, monkeypatch):
    # a pickle whose loading would run os.system('touch PWNED') in the current folder
    monkeypatch.chdir(tmp_path)
    path = _good_file(tmp_path / "evil.h5")
    _edit(path, BAD_FILES["malicious flags pickle"][0])
    with pytest.raises(PhotonFileError, match="refused global os.system") as info:
        read_photon_table(path)
    assert "\n" not in str(info.value) and str(info.value).startswith(str(path))
    assert not (tmp_path / "PWNED").exists()  # nothing was executed


def test_flags_header_pickled_by_the_pipeline_is_read_and_other_pickles_skipped(tmp_path):
    # PyTables pickles (protocol 0) what it cannot store natively: the pipeline's 'flags' tuple,
    # a list written by an older pipeline, metadata objects; only 'flags' is ever unpickled
    names = ("beammap.noDacTone", "pixcal.hot", "wavecal.linear")
    path = _good_file(tmp_path / "pt.h5")
    _edit(path, lambda f: (_table(f).attrs.__setitem__("flags", np.bytes_(pickle.dumps(list(names), protocol=0))),
                           _table(f).attrs.__setitem__("metadata", np.bytes_(b"cos\nsystem\n(S'x'\ntR."))))
    back = read_photon_table(path)
    assert back.beammap.flag_names == names
    assert "flags" not in back.header and "metadata" not in back.header  # never unpickled
    assert back.header["flatcal"] == ""


def test_unpickle_flag_names_accepts_only_strings():
    assert unpickle_flag_names(pickle.dumps(("a", "b"), protocol=0)) == ("a", "b")
    assert unpickle_flag_names(pickle.dumps(["a"], protocol=4)) == ("a",)
    for bad, message in [
        (pickle.dumps({"a": 1}), "holds a dict"),
        (pickle.dumps(("a", 1)), "not a tuple or list of strings"),
        (pickle.dumps(np.float64(1.0)), "refused global"),
        (b"not a pickle.", "pickle refused"),
    ]:
        with pytest.raises(ValueError, match=message):
            unpickle_flag_names(bad)


def test_missing_and_non_hdf5_files(tmp_path):
    with pytest.raises(PhotonFileError, match="file not found"):
        read_photon_table(tmp_path / "nope.h5")
    (tmp_path / "text.h5").write_text("not hdf5")
    with pytest.raises(PhotonFileError, match="not a readable HDF5 file$"):
        read_photon_table(tmp_path / "text.h5")
    with pytest.raises(PhotonFileError, match="is a directory, not a photon file"):
        read_photon_table(tmp_path)


def test_problem_flags_are_excluded_by_default_and_configurable():
    bm = BeamMap(np.arange(6, dtype=np.uint32).reshape(3, 2), np.zeros((3, 2), np.int64))
    flags = bm.flags.copy()
    bit = {n: 1 << i for i, n in enumerate(PIPELINE_FLAG_NAMES)}
    flags[0, 0] = bit["pixcal.hot"]  # a problem flag (mkidpipeline.pipeline.PROBLEM_FLAGS)
    flags[1, 0] = bit["wavecal.linear"]  # not a problem: a linear wavecal fit is still a calibration
    flags[2, 1] = bit["beammap.double"] | bit["wavecal.bad"]
    bm = BeamMap(bm.resid, flags, PIPELINE_FLAG_NAMES)
    assert "pixcal.hot" in PROBLEM_FLAGS and "wavecal.linear" not in PROBLEM_FLAGS
    np.testing.assert_array_equal(bm.excluded().T, [[1, 0], [0, 0], [0, 1]])
    np.testing.assert_array_equal(bm.excluded(["wavecal.linear"]).T, [[0, 0], [1, 0], [0, 0]])
    assert not bm.excluded(()).any()
    with pytest.raises(ValueError, match="unknown flag 'pixcal.warm'"):
        bm.excluded(["pixcal.warm"])
    rng = np.random.default_rng(2)
    ph = PhotonList(rng.choice(bm.pixel_resid, 600), rng.integers(0, 10_000, 600), rng.uniform(1000, 1300, 600),
                    np.ones(600), bm, 0.0, 0.01).sorted()
    ds = bin_photons(ph, ZYJH, frame_rate=100)
    on = bm.excluded().ravel()[ph.pixel]
    assert ds.attrs["n_flagged_pixels"] == on.sum() and ds.attrs["exclude_flags"] == ",".join(PROBLEM_FLAGS)
    everything = bin_photons(ph, ZYJH, frame_rate=100, exclude_flags=())
    assert everything.attrs["n_flagged_pixels"] == 0


def test_time_sorted_files_are_accepted(tmp_path):
    ph = _photons(500)
    order = np.argsort(ph.time_us, kind="stable")
    rows = ph.to_records()[order]
    path = _good_file(tmp_path / "t.h5", ph)
    _edit(path, lambda f: _table(f).modify_rows(0, rows.size, rows=rows))
    back = read_photon_table(path)
    assert len(back) == 500
    a = bin_photon_file(path, ZYJH, frame_rate=50, chunk_rows=100)
    np.testing.assert_array_equal(a.counts.values, bin_photons(ph, ZYJH, frame_rate=50).counts.values)


def test_writer_refuses_time_overflow(tmp_path):
    ph = _photons(10)
    ph.unix_start += 4300.0  # 4300 s after UNIXSTR: beyond 2^32 us
    with pytest.raises(PhotonFileError, match="time overflow"):
        with PhotonTableWriter(tmp_path / "o.h5", ph.beammap, unix_start=ph.unix_start - 4300.0) as w:
            w.append(ph)
    assert list(tmp_path.iterdir()) == []


# ------------------------------------------------------------------------------ binning
def test_fixed_rate_binning_matches_reference_and_accounts_for_every_photon():
    bm = BeamMap.regular((4, 5), dead=np.eye(4, 5, dtype=bool))
    ph = _photons(4000, seconds=0.0105, beammap=bm)  # 5 complete 2 ms frames and a partial one
    ds = bin_photons(ph, ZYJH, frame_rate=500)
    assert ds.counts.dims == ("time", "band", "y", "x") and ds.counts.shape == (5, 4, 4, 5)
    np.testing.assert_allclose(ds.time.values, [0, 0.002, 0.004, 0.006, 0.008])
    np.testing.assert_allclose(ds.time_stop.values - ds.time.values, 0.002)
    assert list(ds.band.values) == ["Z", "Y", "J", "H"]
    np.testing.assert_allclose(ds.band_start.values, [b.start_m for b in ZYJH])
    flagged_ref = _reference_counts(ph, ZYJH, 2000, 5)
    ref = flagged_ref * ~bm.flagged
    np.testing.assert_array_equal(ds.counts.values, ref)
    a = ds.attrs
    assert a["n_photons"] == 4000
    assert a["n_binned"] + a["n_out_of_band"] + a["n_flagged_pixels"] + a["n_outside_frames"] == 4000
    assert a["n_outside_frames"] == int((ph.time_us >= 10000).sum())
    assert a["n_binned"] == ref.sum() and a["n_flagged_pixels"] > 0
    assert a["n_out_of_band"] == ds.out_of_band.values.sum()
    with_flagged = bin_photons(ph, ZYJH, frame_rate=500, include_flagged=True)
    np.testing.assert_array_equal(with_flagged.counts.values, flagged_ref)
    weighted = bin_photons(ph, ZYJH, frame_rate=500, weighted=True)
    np.testing.assert_allclose(weighted.counts.values, 0.5 * ref)


def test_non_integer_frame_period_and_unsorted_lists():
    ph = _photons(3000, seconds=0.03)
    shuffled = ph._take(np.random.default_rng(1).permutation(len(ph)))  # frame-major path
    a = bin_photons(ph, ZYJH, frame_rate=300)  # 3333.33 us frames
    b = bin_photons(shuffled, ZYJH, frame_rate=300)
    assert a.counts.shape[0] == 9
    np.testing.assert_array_equal(a.counts.values, b.counts.values)
    frame = np.floor(ph.time_us * 300 / 1e6).astype(int)
    assert a.attrs["n_binned"] + a.attrs["n_out_of_band"] == (frame < 9).sum()


def test_adaptive_frames_hold_n_pupil_photons():
    ph = _photons(6000, seconds=0.05)
    pupil = np.zeros((4, 5), bool)
    pupil[1:3, 1:4] = True
    ds = bin_photons(ph, ZYJH, snr_photons=200, pupil=pupil)
    in_pupil = ds.counts.values[:, :, pupil].sum((1, 2))
    assert (in_pupil >= 200).all() and (in_pupil <= 203).all()  # ties in the closing microsecond
    assert ds.attrs["frame_mode"] == "fixed_photons" and ds.attrs["snr_photons"] == 200
    np.testing.assert_allclose(ds.time.values[1:], ds.time_stop.values[:-1])
    assert ds.time.values[0] == 0 and (ds.time_stop.values > ds.time.values).all()
    a = ds.attrs
    assert a["n_binned"] + a["n_out_of_band"] + a["n_outside_frames"] == 6000
    with pytest.raises(ValueError, match="fewer than one frame of"):
        bin_photons(ph, ZYJH, snr_photons=10**6)
    with pytest.raises(ValueError, match="exactly one of"):
        bin_photons(ph, ZYJH, frame_rate=500, snr_photons=10)


def test_file_binning_equals_in_memory_binning_both_modes(tmp_path):
    ph = _photons(8000, seconds=0.05)
    path = write_photon_table(tmp_path / "p.h5", ph)
    for kw in (dict(frame_rate=500), dict(snr_photons=500)):
        a = bin_photon_file(path, ZYJH, chunk_rows=1000, **kw)
        b = bin_photons(ph, ZYJH, **kw)
        np.testing.assert_array_equal(a.counts.values, b.counts.values)
        np.testing.assert_array_equal(a.out_of_band.values, b.out_of_band.values)
        np.testing.assert_allclose(a.time.values, b.time.values)


def test_save_frames_is_atomic_netcdf(tmp_path):
    ds = bin_photons(_photons(), ZYJH, frame_rate=100)
    out = save_frames(ds, tmp_path / "frames.nc")
    assert [p.name for p in tmp_path.iterdir()] == ["frames.nc"]
    back = xr.load_dataset(out, engine="h5netcdf")
    np.testing.assert_array_equal(back.counts.values, ds.counts.values)
    assert list(back.band.values) == ["Z", "Y", "J", "H"] and back.time.attrs["units"] == "s"
    assert back.attrs["n_photons"] == ds.attrs["n_photons"]


# -------------------------------------------------------------------------- simulation
def test_simulate_photon_file_streams_events_to_a_1x_file(tmp_path):
    wl = np.array([b.centre_m for b in ZYJH])
    det = MKIDArray(ZYJH, wl, (3, 4), dead_pixels=np.eye(3, 4, dtype=bool), max_count_rate=None)
    intensity = np.full((4, 3, 4), 1 / 12)
    rates = np.full(4, 12 * 2000.0)
    calls = []

    def intensity_fn(t):
        calls.append(t)
        return intensity

    path = simulate_photon_file(tmp_path / "sim.h5", intensity_fn, rates, 0.05, 500, det,
                                np.random.default_rng(0), unix_start=1.7e9, buffer_photons=500)
    assert len(calls) == 25 and calls[1] == pytest.approx(0.002)
    back = read_photon_table(path)
    assert back.unix_start == 1.7e9 and back.exposure == pytest.approx(0.05)
    assert back.header["dead_time"] == pytest.approx(10.0) and back.header["polypwfs_R0"] == 19
    expected = det.expected_frame(intensity, rates, 0.05, out_of_band=True).sum()
    assert abs(len(back) - expected) < 5 * np.sqrt(expected)
    assert not np.isin(back.resid, det.beammap.pixel_resid[det.dead_pixels.ravel()]).any()
    ds = bin_photon_file(path, ZYJH, frame_rate=500)
    assert ds.counts.shape == (25, 4, 3, 4) and ds.attrs["n_outside_frames"] == 0
    with pytest.raises(PhotonFileError, match="time overflow"):
        simulate_photon_file(tmp_path / "long.h5", intensity_fn, rates, 5000.0, 500, det, np.random.default_rng(0))
    other = BeamMap(np.arange(100, 112, dtype=np.uint32).reshape(4, 3), np.zeros((4, 3)))
    relabelled = simulate_photon_file(tmp_path / "bm.h5", intensity_fn, rates, 0.004, 500, det,
                                      np.random.default_rng(0), beammap=other)
    assert read_photon_table(relabelled).resid.min() >= 100
