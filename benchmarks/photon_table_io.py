"""Photon-table HDF5 library: PyTables (+ blosc2) against h5py + hdf5plugin, on one large table.

Writes one 1.x pipeline photon table (``/photons/photontable``, rows resID, time, wavelength,
weight; blosc:lz4, level 1, byte shuffle -- the pipeline's filter) of ``--photons`` photons
(default 1e8, a MEC-class array at its 5000 counts/pixel/s cap for 1 s), sorted by resID as the
pipeline writes it, with PyTables. Then, best of ``--repeats``, on one core (blosc threads 1):

* ``read_*_s``: read every row, chunk by chunk (``--read-rows`` rows a step), with each library (h5py + hdf5plugin only where hdf5plugin is installed);
* ``*_h5py_blosc2_s``: h5py reading the raw chunks (``read_direct_chunk``), blosc2
  decompressing them: the decoder polypwfs uses, without its validation;
* ``*_polypwfs_s``: polypwfs' own reader (h5py, blosc chunks decoded with blosc2 through
  ``read_direct_chunk``, every row validated), the one ``polypwfs mkid bin`` uses;
* ``bin_*_s``: the same read feeding polypwfs' binning into 500 Hz frames of the Z, Y, J, H
  bands (the work of ``polypwfs mkid bin``), with each library;
* ``install_*_mb``: the size on disk of what each library adds to the environment (h5py itself
  stays either way: xarray's NetCDF engine needs it).

The table is written once to ``--dir`` (default: a temporary folder, removed at the end) and
read back from the page cache, so the figures are the libraries' and the decompressor's cost,
not the disk's. Prints one JSON line.

Usage: python benchmarks/photon_table_io.py [--photons 1e8] [--repeats 3] [--chunk-rows 65536]
"""

from __future__ import annotations

import os

for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS", "BLOSC_NTHREADS"):
    os.environ[_var] = "1"

import argparse  # noqa: E402
import importlib.util  # noqa: E402
import json  # noqa: E402
import platform  # noqa: E402
import shutil  # noqa: E402
import tempfile  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402

from polypwfs.spectral.bands import resolve_bands  # noqa: E402
from polypwfs.wfs.photons import PHOTON_DTYPE, BeamMap, _Binner, _fixed_rate_frames  # noqa: E402

SHAPE = (146, 140)  # MEC
FRAME_RATE = 500.0


def package_mb(*names: str) -> float:
    """Disk size [MB] of installed packages (their folders and bundled ``.libs``)."""
    total = 0
    for name in names:
        spec = importlib.util.find_spec(name)
        if spec is None or not spec.submodule_search_locations:
            continue
        for base in list(spec.submodule_search_locations):
            for folder in (Path(base), Path(base).with_name(Path(base).name + ".libs")):
                if folder.is_dir():
                    total += sum(p.stat().st_size for p in folder.rglob("*") if p.is_file())
    return total / 1e6


def write_table(path: Path, n: int, chunk_rows: int, seconds: float, rng: np.random.Generator) -> None:
    import tables

    bm = BeamMap.regular(SHAPE)
    per_pixel = rng.multinomial(n, np.full(bm.n_pixels, 1.0 / bm.n_pixels))
    filters = tables.Filters(complevel=1, complib="blosc:lz4", shuffle=True)
    with tables.open_file(str(path), "w") as f:
        table = f.create_table("/photons", "photontable", PHOTON_DTYPE, createparents=True,
                               filters=filters, expectedrows=n, chunkshape=(chunk_rows,))
        step = 1 << 22
        rank = np.repeat(np.arange(bm.n_pixels), per_pixel)  # sorted by resID
        first = np.concatenate(([0], np.cumsum(per_pixel)))  # first row of each pixel
        resid_sorted = np.sort(bm.pixel_resid)
        for i in range(0, n, step):
            rows = np.empty(min(step, n - i), PHOTON_DTYPE)
            r = rank[i : i + step]
            rows["resID"] = resid_sorted[r]
            # the j-th photon of a pixel with c photons at (j + u) / c of the exposure: sorted in time
            j = np.arange(i, i + rows.size) - first[r]
            rows["time"] = ((j + rng.random(rows.size)) / per_pixel[r] * seconds * 1e6).astype(np.uint32)
            rows["wavelength"] = rng.uniform(800.0, 1800.0, rows.size)
            rows["weight"] = 1.0
            table.append(rows)
        f.create_array("/beammap", "map", bm.resid.astype(np.int64), createparents=True)
        f.create_array("/beammap", "flag", bm.flags)
        table.attrs["EXPTIME"] = seconds
        table.attrs["wavecal"] = "benchmark"


def blocks_pytables(path: Path, step: int):
    import tables

    tables.parameters.MAX_BLOSC_THREADS = 1
    with tables.open_file(str(path), "r") as f:
        table = f.get_node("/photons/photontable")
        for i in range(0, table.nrows, step):
            yield table.read(i, i + step)


def blocks_polypwfs(path: Path, step: int):
    """polypwfs' reader: h5py, blosc chunks decoded with blosc2 (no filter plugin), validated."""
    from polypwfs.wfs.photons import PhotonTableReader

    with PhotonTableReader(path) as reader:
        for resid, time_us, wavelength, weight in reader.chunks(step):
            rows = np.empty(resid.size, PHOTON_DTYPE)
            rows["resID"], rows["time"], rows["wavelength"] = resid, time_us, wavelength
            yield rows


def blocks_blosc2_direct(path: Path, step: int):
    """h5py reading the raw chunks, blosc2 decompressing them (polypwfs' decoder, no validation)."""
    import h5py

    from polypwfs.wfs.photons import _ChunkReader

    with h5py.File(path, "r") as f:
        ds = f["photons/photontable"]
        rows = _ChunkReader(ds, ValueError)
        for i in range(0, ds.shape[0], step):
            yield rows.read(i, min(i + step, ds.shape[0]))


def blocks_h5py(path: Path, step: int):
    import h5py
    import hdf5plugin  # noqa: F401  (the blosc filter)

    with h5py.File(path, "r") as f:
        ds = f["photons/photontable"]
        for i in range(0, ds.shape[0], step):
            yield ds[i : i + step]


def best(fn, repeats: int) -> float:
    out = float("inf")
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        out = min(out, time.perf_counter() - t0)
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--photons", type=float, default=1e8)
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--chunk-rows", type=int, default=1 << 16, help="HDF5 chunk length written")
    parser.add_argument("--read-rows", type=int, default=1 << 20, help="rows per read step")
    parser.add_argument("--dir", type=Path, default=None)
    args = parser.parse_args()
    if hasattr(os, "sched_setaffinity"):
        os.sched_setaffinity(0, {sorted(os.sched_getaffinity(0))[0]})
    n, seconds = int(args.photons), 1.0
    folder = Path(tempfile.mkdtemp(dir=args.dir))
    path = folder / "photons.h5"
    try:
        t0 = time.perf_counter()
        write_table(path, n, args.chunk_rows, seconds, np.random.default_rng(0))
        write_s = time.perf_counter() - t0
        bands = resolve_bands(["Z", "Y", "J", "H"])
        bm = BeamMap.regular(SHAPE)
        n_frame, frame_of, _, _ = _fixed_rate_frames(FRAME_RATE, seconds)
        results = {}
        readers = [("pytables", blocks_pytables), ("blosc2", blocks_blosc2_direct), ("polypwfs", blocks_polypwfs)]
        if importlib.util.find_spec("hdf5plugin") is not None:
            readers.append(("h5py", blocks_h5py))
        for name, blocks in readers:
            def read() -> None:
                got = sum(b.size for b in blocks(path, args.read_rows))
                assert got == n

            def binning() -> None:
                binner = _Binner(bm, bands, n_frame, frame_of, True, np.zeros(bm.shape, bool), False)
                for b in blocks(path, args.read_rows):
                    binner.add(b["resID"], b["time"], b["wavelength"])
                assert binner.cube.sum() == n

            results[name] = (best(read, args.repeats), best(binning, args.repeats))
        print(json.dumps({
            "benchmark": "photon_table_io",
            "n_photons": n,
            "chunk_rows": args.chunk_rows,
            "read_rows": args.read_rows,
            "file_mb": round(path.stat().st_size / 1e6, 1),
            "write_pytables_s": round(write_s, 2),
            "cores": 1,
            "python": platform.python_version(),
            "install_pytables_blosc2_mb": round(package_mb("tables", "blosc2", "numexpr", "ndindex", "msgpack", "cpuinfo"), 1),
            "install_hdf5plugin_mb": round(package_mb("hdf5plugin"), 1),
            "read_pytables_s": round(results["pytables"][0], 3),
            "read_h5py_hdf5plugin_s": round(results["h5py"][0], 3) if "h5py" in results else None,
            "read_h5py_blosc2_s": round(results["blosc2"][0], 3),
            "read_polypwfs_s": round(results["polypwfs"][0], 3),
            "bin_pytables_s": round(results["pytables"][1], 3),
            "bin_h5py_hdf5plugin_s": round(results["h5py"][1], 3) if "h5py" in results else None,
            "bin_h5py_blosc2_s": round(results["blosc2"][1], 3),
            "bin_polypwfs_s": round(results["polypwfs"][1], 3),
        }))
    finally:
        shutil.rmtree(folder, ignore_errors=True)


if __name__ == "__main__":
    main()
