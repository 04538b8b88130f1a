"""Photon lists and frames: MKID pipeline photon tables, binning into colour-band frames.

An MKID array reports photons, not frames: every event has a resonator ID (a pixel), an arrival
time and a measured wavelength. This module holds such an event list (:class:`PhotonList`), reads
and writes it in the HDF5 layout of the Mazin-lab MKID pipeline (``mkidpipeline``), and bins it
into frames per colour band, either at a fixed frame rate or at a fixed number of photons per
frame (the adaptive frame rate of Magniez et al., Sec. 2.1: "impose a fixed signal-to-noise
ratio by dynamically adjusting the frame rate based on detected photons").

File layouts (see ``docs/mkid.md``):

* **1.x** (``mkidpipeline.photontable.Photontable``, 2021 on): table ``/photons/photontable``
  with columns ``resID`` (uint32), ``time`` (uint32, microseconds since the header's
  ``UNIXSTR``), ``wavelength`` (float32, nm once wavelength-calibrated) and ``weight``
  (float32); rows sorted by ``resID`` then ``time``; the header is the set of attributes of the
  table (``UNIXSTR``, ``UNIXEND``, ``EXPTIME``, ``wavecal``, ``flags``, ``dead_time`` ...); beam
  map ``/beammap/map`` (resID image indexed ``[x, y]``) and ``/beammap/flag`` (bit mask, bit
  ``i`` = ``flags[i]``); blosc:lz4 compression. Written with PyTables, as the pipeline writes
  it (``flags`` a pickled tuple of names); read with h5py, so that nothing in an untrusted file
  is unpickled except ``flags``, through :func:`unpickle_flag_names` (strings only), and blosc
  chunks are decoded with ``blosc2`` (no HDF5 filter plugin).
* **pre-2021** (``mkidpipeline.hdf.photontable.ObsFile``): ``/Photons/PhotonTable`` with
  ``ResID, Time, Wavelength, SpecWeight, NoiseWeight``; header row in ``/header/header``
  (``startTime``, ``expTime``, ``isWvlCalibrated`` ...); beam map ``/BeamMap/Map`` and
  ``/BeamMap/Flag``. Read only.

Units: this is a file-I/O module, so photon lists keep the file's units (time in integer
microseconds, wavelength in nm); everything else (band edges, frame times) is SI.
"""

from __future__ import annotations

import io
import json
import math
import os
import pickle
import uuid
from dataclasses import dataclass, field
from fractions import Fraction
from functools import cached_property
from pathlib import Path
from typing import Any, Callable, Iterator, Sequence

import numpy as np

from ..memory import available_memory

__all__ = [
    "PhotonFileError",
    "BeamMap",
    "PhotonList",
    "PHOTON_DTYPE",
    "LEGACY_PHOTON_DTYPE",
    "FLAG_NAMES",
    "PhotonTableReader",
    "PhotonTableWriter",
    "read_photon_table",
    "write_photon_table",
    "band_index",
    "BinningError",
    "binning_memory",
    "available_memory",
    "unpickle_flag_names",
    "PIPELINE_FLAG_NAMES",
    "PROBLEM_FLAGS",
    "PIPELINE_HEADER_DEFAULTS",
    "bin_photons",
    "bin_photon_file",
    "save_frames",
    "simulate_photon_file",
]

#: Row layout of the 1.x table (``Photontable.PhotonDescription``).
PHOTON_DTYPE = np.dtype(
    [("resID", "<u4"), ("time", "<u4"), ("wavelength", "<f4"), ("weight", "<f4")]
)
#: Row layout of the pre-2021 table (``mkidcore.headers.ObsFileCols``).
LEGACY_PHOTON_DTYPE = np.dtype(
    [
        ("ResID", "<u4"),
        ("Time", "<u4"),
        ("Wavelength", "<f4"),
        ("SpecWeight", "<f4"),
        ("NoiseWeight", "<f4"),
    ]
)
#: The pipeline's pixel flags, in bit order (``mkidpipeline.pipeline.PIPELINE_FLAGS.names``,
#: mkidpipeline 1.9.0): bit ``i`` of ``/beammap/flag`` is ``PIPELINE_FLAG_NAMES[i]``. Files of
#: this package carry the same list in their ``flags`` header, so a bit means the same in both.
PIPELINE_FLAG_NAMES: tuple[str, ...] = (
    "beammap.noDacTone", "beammap.failed", "beammap.yFailed", "beammap.xFailed", "beammap.double",
    "beammap.wrongFeedline", "beammap.duplicatePixel", "flatcal.bad", "flatcal.not_all_weights_valid",
    "pixcal.hot", "pixcal.cold", "pixcal.dead", "wavecal.bad", "wavecal.failed_validation",
    "wavecal.failed_convergence", "wavecal.not_monotonic", "wavecal.not_enough_histogram_fits",
    "wavecal.not_attempted", "wavecal.no_histograms", "wavecal.histogram_fit_problems",
    "wavecal.linear", "wavecal.quadratic",
)
#: Pixel flags written by this package (a resonator without a tone is not read out: dead).
FLAG_NAMES: tuple[str, ...] = PIPELINE_FLAG_NAMES
#: Flags whose pixels binning leaves out by default: the pipeline's problem flags
#: (``mkidpipeline.pipeline.PROBLEM_FLAGS``, 1.9.0; what its ``bad_pixel_mask`` and
#: ``get_fits`` exclude). Other flags (``wavecal.linear``, ``beammap.double`` ...) describe a
#: pixel whose photons are still good.
PROBLEM_FLAGS: tuple[str, ...] = (
    "pixcal.hot", "pixcal.cold", "pixcal.dead", "beammap.noDacTone", "wavecal.bad",
    "wavecal.failed_validation", "wavecal.failed_convergence", "wavecal.not_monotonic",
    "wavecal.not_enough_histogram_fits", "wavecal.no_histograms", "wavecal.not_attempted",
)
#: Header keys the pipeline's ``Photontable`` reads, with the values this package writes unless
#: told otherwise (docs/mkid.md, "Header"). The instrument values are the pipeline's MEC ones
#: (``mkidcore.instruments.INSTRUMENT_INFO['mec']``); a simulated detector replaces them with its
#: own (:meth:`polypwfs.wfs.mkid.MKIDArray.header`).
PIPELINE_HEADER_DEFAULTS: dict[str, Any] = {
    "wavecal": "polypwfs: wavelengths in nm (simulated or already calibrated)",
    "flatcal": "",
    "speccal": "",
    "pixcal": False,
    "lincal": False,
    "cosmiccal": False,
    "dead_time": 10.0,  # firmware dead time [us]
    "min_wavelength": 700.0,  # [nm]
    "max_wavelength": 1500.0,  # [nm]
    "energy_resolution": 0.1,  # the pipeline's nominal energy bin width [eV]
    "E_BMAP": "",  # beam-map file: none, the map is in /beammap
    "data_path": "",  # raw-data folder: none
    "INSTRUME": "MEC",  # the pipeline's FITS export knows the MEC and XKID key sets only
    "hdf5_filter_note": (
        "photon table compressed with blosc (HDF5 filter 32001): read it with PyTables, "
        "or with h5py after 'import hdf5plugin'"
    ),
}
_MAX_FLAGS_PICKLE = 1 << 16  # bytes: a flag-name list is ~600; anything far larger is not one

_TIME_LIMIT_US = 2**32  # uint32 microseconds: 4294.97 s = 71.6 min after UNIXSTR
_LAYOUTS = {
    "1.x": ("photons/photontable", "beammap/map", "beammap/flag"),
    "pre-2021": ("Photons/PhotonTable", "BeamMap/Map", "BeamMap/Flag"),
}


class PhotonFileError(ValueError):
    """A photon file that cannot be used; the one-line message names the file and the problem."""


def _pipeline_filters():
    """The pipeline's table filter: ``tables.Filters(complevel=1, complib='blosc:lz4', shuffle=True)``."""
    import tables

    return tables.Filters(complevel=1, complib="blosc:lz4", shuffle=True)


# --------------------------------------------------------------------------------- beam map
@dataclass(frozen=True, eq=False)
class BeamMap:
    """Resonator IDs and pixel flags of an MKID array, in the pipeline's ``[x, y]`` indexing.

    Attributes
    ----------
    resid : ndarray, shape (nx, ny), uint32
        Resonator ID of the pixel in column ``x``, row ``y`` (``/beammap/map``).
    flags : ndarray, shape (nx, ny), int64
        Bit mask per pixel (``/beammap/flag``); bit ``i`` means ``flag_names[i]``; 0 is good.
    flag_names : tuple of str
        Names of the bits (the 1.x header's ``flags``); empty when unknown.

    Frames in this package are ``(y, x)`` images, so :attr:`shape` is ``(ny, nx)`` and the flat
    pixel index of ``(x, y)`` is ``y * nx + x``.
    """

    resid: np.ndarray
    flags: np.ndarray
    flag_names: tuple[str, ...] = FLAG_NAMES

    def __post_init__(self) -> None:
        resid = np.asarray(self.resid)
        flags = np.asarray(self.flags)
        if resid.ndim != 2:
            raise ValueError(f"beam map: resID map must be 2-D, got shape {resid.shape}")
        if flags.shape != resid.shape:
            raise ValueError(
                f"beam map: flag map shape {flags.shape} does not match resID map shape {resid.shape}"
            )
        if not np.issubdtype(resid.dtype, np.integer) or (resid.size and resid.min() < 0):
            raise ValueError("beam map: resIDs must be non-negative integers")
        if resid.size and resid.max() >= 2**32:
            raise ValueError("beam map: resIDs must fit in uint32")
        uniq = np.unique(resid)
        if uniq.size != resid.size:
            raise ValueError(
                f"beam map: {resid.size - uniq.size} duplicated resIDs (each pixel needs its own)"
            )
        object.__setattr__(self, "resid", resid.astype(np.uint32, copy=False))
        object.__setattr__(self, "flags", flags.astype(np.int64, copy=False))
        object.__setattr__(self, "flag_names", tuple(self.flag_names))

    @classmethod
    def regular(
        cls,
        shape: tuple[int, int],
        dead: np.ndarray | None = None,
        hot: np.ndarray | None = None,
    ) -> "BeamMap":
        """A beam map with ``resID = y * nx + x`` for an array of ``shape = (ny, nx)``.

        ``dead`` and ``hot`` are ``(ny, nx)`` boolean masks, flagged ``beammap.noDacTone`` and
        ``pixcal.hot``.
        """
        ny, nx = (int(s) for s in shape)
        resid = np.arange(ny * nx, dtype=np.uint32).reshape(ny, nx).T
        flags = np.zeros((nx, ny), dtype=np.int64)
        if dead is not None:
            flags[np.asarray(dead, bool).T] |= 1 << FLAG_NAMES.index("beammap.noDacTone")
        if hot is not None:
            flags[np.asarray(hot, bool).T] |= 1 << FLAG_NAMES.index("pixcal.hot")
        return cls(resid, flags, FLAG_NAMES)

    @property
    def shape(self) -> tuple[int, int]:
        """Image shape ``(ny, nx)``."""
        nx, ny = self.resid.shape
        return ny, nx

    @property
    def n_pixels(self) -> int:
        return int(self.resid.size)

    @cached_property
    def pixel_resid(self) -> np.ndarray:
        """resID of each flat pixel ``y * nx + x``, shape (ny * nx,), uint32."""
        return np.ascontiguousarray(self.resid.T).ravel()

    @cached_property
    def flagged(self) -> np.ndarray:
        """Pixels with any flag set, shape (ny, nx), bool."""
        return np.ascontiguousarray(self.flags.T) != 0

    def with_flag_names(self, names: Sequence[str]) -> "BeamMap":
        """The same map with the bit names ``names`` (a file's ``flags`` header)."""
        return BeamMap(self.resid, self.flags, tuple(names))

    def flag_bitmask(self, names: Sequence[str]) -> int:
        """Bit mask of the flags ``names`` in this map's bit order.

        Names the map does not list are ignored, as the pipeline's ``FlagSet.bitmask(...,
        unknown='ignore')`` does (a file built before a flag existed cannot carry it); a name
        that neither the map nor the pipeline knows is an error.
        """
        known = set(self.flag_names) | set(PIPELINE_FLAG_NAMES)
        unknown = [n for n in names if n not in known]
        if unknown:
            raise ValueError(
                f"exclude_flags: unknown flag {unknown[0]!r} (known: {', '.join(sorted(known))})"
            )
        mask = 0
        for i, name in enumerate(self.flag_names):
            if name in names:
                mask |= 1 << i
        return mask

    def excluded(self, exclude_flags: Sequence[str] | None = None) -> np.ndarray:
        """Pixels with any of ``exclude_flags`` set, shape (ny, nx), bool.

        ``None`` means the pipeline's problem flags (:data:`PROBLEM_FLAGS`); ``()`` excludes
        nothing. A map without flag names (:attr:`flag_names` empty) excludes any set bit.
        """
        names = PROBLEM_FLAGS if exclude_flags is None else tuple(exclude_flags)
        if not names:
            return np.zeros(self.shape, bool)
        if not self.flag_names:
            return self.flagged
        return (np.ascontiguousarray(self.flags.T) & self.flag_bitmask(names)) != 0

    @cached_property
    def _lut(self) -> tuple[str, np.ndarray, np.ndarray | None]:
        pix_resid = self.pixel_resid
        top = int(pix_resid.max()) + 1 if pix_resid.size else 1
        if top <= max(1 << 22, 8 * pix_resid.size):
            # one more entry, -1, for every resID beyond the map (np.take clips onto it)
            lut = np.full(top + 1, -1, dtype=np.int32)
            lut[pix_resid] = np.arange(pix_resid.size, dtype=np.int32)
            return "dense", lut, None
        order = np.argsort(pix_resid)
        return "sorted", pix_resid[order], order.astype(np.int32)

    def pixel_of(self, resid: np.ndarray) -> np.ndarray:
        """Flat pixel index (``y * nx + x``) of each resID; -1 where the resID is not in the map.

        Parameters
        ----------
        resid : ndarray of uint32, shape (N,)

        Returns
        -------
        ndarray of int32, shape (N,)
        """
        resid = np.asarray(resid)
        kind, table, order = self._lut
        if kind == "dense":
            return np.take(table, resid, mode="clip")
        pos = np.searchsorted(table, resid)
        pos_c = np.minimum(pos, table.size - 1)
        out = order[pos_c]
        out[table[pos_c] != resid] = -1
        return out

    def unknown_resids(self, resid: np.ndarray) -> np.ndarray:
        """Boolean mask of the resIDs that are not in the map."""
        resid = np.asarray(resid)
        kind, table, _ = self._lut
        return self.pixel_of(resid) < 0

    def same_as(self, other: "BeamMap") -> bool:
        """True when both maps give every pixel the same resID."""
        return other is self or (
            other.resid.shape == self.resid.shape and np.array_equal(other.resid, self.resid)
        )


# ------------------------------------------------------------------------------ photon list
@dataclass(eq=False)
class PhotonList:
    """An MKID event list: one row per detected photon, as in a pipeline photon table.

    Attributes
    ----------
    resid : ndarray, shape (N,), uint32
        Resonator ID of the pixel that detected the photon (see :attr:`beammap`).
    time_us : ndarray, shape (N,), uint32
        Arrival time [integer microseconds since :attr:`unix_start`] (the 1 MHz readout tick).
    wavelength_nm : ndarray, shape (N,), float32
        Measured wavelength [nm], ``hc / E_measured``.
    weight : ndarray, shape (N,), float32
        Calibration weight (1 for raw or simulated photons).
    beammap : BeamMap
        Maps resIDs to pixels and flags.
    unix_start : float
        Time origin [s] (the header's ``UNIXSTR``; 0 for simulations).
    exposure : float
        Duration covered [s]: photons have ``0 <= time_us < exposure * 1e6``.
    header : dict
        Other header keys (read from, or to be written to, a file).
    """

    resid: np.ndarray
    time_us: np.ndarray
    wavelength_nm: np.ndarray
    weight: np.ndarray
    beammap: BeamMap
    unix_start: float = 0.0
    exposure: float = 0.0
    header: dict[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        self.resid = np.asarray(self.resid, dtype=np.uint32)
        self.time_us = np.asarray(self.time_us, dtype=np.uint32)
        self.wavelength_nm = np.asarray(self.wavelength_nm, dtype=np.float32)
        self.weight = np.asarray(self.weight, dtype=np.float32)
        n = self.resid.shape
        for name in ("time_us", "wavelength_nm", "weight"):
            if getattr(self, name).shape != n:
                raise ValueError(
                    f"PhotonList.{name}: shape {getattr(self, name).shape} differs from resid {n}"
                )

    def __len__(self) -> int:
        return int(self.resid.size)

    @classmethod
    def empty(cls, beammap: BeamMap, unix_start: float = 0.0, exposure: float = 0.0) -> "PhotonList":
        z = np.zeros(0)
        return cls(z, z, z, z, beammap, unix_start, exposure)

    @property
    def pixel(self) -> np.ndarray:
        """Flat pixel index ``y * nx + x`` of each photon, shape (N,), int32."""
        return self.beammap.pixel_of(self.resid)

    @property
    def x(self) -> np.ndarray:
        return self.pixel % self.beammap.shape[1]

    @property
    def y(self) -> np.ndarray:
        return self.pixel // self.beammap.shape[1]

    @property
    def time(self) -> np.ndarray:
        """Arrival time [s] since :attr:`unix_start`, float64."""
        return self.time_us * 1e-6

    @property
    def wavelength(self) -> np.ndarray:
        """Measured wavelength [m], float64."""
        return self.wavelength_nm.astype(np.float64) * 1e-9

    def to_records(self) -> np.ndarray:
        """The rows as a structured array of :data:`PHOTON_DTYPE` (a 1.x table)."""
        rec = np.empty(len(self), dtype=PHOTON_DTYPE)
        rec["resID"], rec["time"] = self.resid, self.time_us
        rec["wavelength"], rec["weight"] = self.wavelength_nm, self.weight
        return rec

    def sorted(self) -> "PhotonList":
        """A copy sorted by resID then time (the 1.x file order)."""
        order = np.lexsort((self.time_us, self.resid))
        return self._take(order)

    def _take(self, index: np.ndarray) -> "PhotonList":
        return PhotonList(
            self.resid[index], self.time_us[index], self.wavelength_nm[index], self.weight[index],
            self.beammap, self.unix_start, self.exposure, dict(self.header),
        )

    def with_beammap(self, beammap: BeamMap) -> "PhotonList":
        """The same photons, relabelled with the resIDs that ``beammap`` gives their pixels."""
        if beammap.same_as(self.beammap):
            return self
        if beammap.shape != self.beammap.shape:
            raise ValueError(
                f"beam map: shape {beammap.shape} does not match the photon list's {self.beammap.shape}"
            )
        resid = beammap.pixel_resid[self.pixel]
        return PhotonList(
            resid, self.time_us, self.wavelength_nm, self.weight, beammap,
            self.unix_start, self.exposure, dict(self.header),
        )

    @classmethod
    def concatenate(cls, lists: Sequence["PhotonList"]) -> "PhotonList":
        """Join photon lists of one array, shifting times onto the earliest ``unix_start``."""
        if not lists:
            raise ValueError("PhotonList.concatenate: needs at least one list")
        bm = lists[0].beammap
        start = min(p.unix_start for p in lists)
        stop = max(p.unix_start + p.exposure for p in lists)
        parts = [p.with_beammap(bm) for p in lists]
        times = []
        for p in parts:
            offset = int(round((p.unix_start - start) * 1e6))
            t = p.time_us.astype(np.int64) + offset
            if t.size and t.max() >= _TIME_LIMIT_US:
                raise ValueError("PhotonList.concatenate: time overflow past 2^32 us")
            times.append(t)
        return cls(
            np.concatenate([p.resid for p in parts]),
            np.concatenate(times).astype(np.uint32),
            np.concatenate([p.wavelength_nm for p in parts]),
            np.concatenate([p.weight for p in parts]),
            bm, start, stop - start, dict(lists[0].header),
        )


# ---------------------------------------------------------------------------------- reading
class _FlagNamesUnpickler(pickle.Unpickler):
    """Unpickler for the ``flags`` header: builds strings, tuples and lists, and nothing else.

    The 1.x header stores the flag names as a Python tuple, which PyTables pickles (protocol 0).
    A pickle can name any importable callable; this one refuses every global (``find_class``) and
    persistent reference, so only the built-in opcodes for str, tuple and list can run.
    """

    def find_class(self, module: str, name: str) -> Any:
        raise pickle.UnpicklingError(f"refused global {module}.{name}")

    def persistent_load(self, pid: Any) -> Any:
        raise pickle.UnpicklingError("refused persistent reference")


def unpickle_flag_names(data: bytes) -> tuple[str, ...]:
    """Flag names from a pickled tuple (or list) of strings, without running arbitrary pickles.

    Raises
    ------
    ValueError
        One line: what the pickle holds instead of a tuple or list of strings.
    """
    if len(data) > _MAX_FLAGS_PICKLE:
        raise ValueError(f"pickle of {len(data)} bytes is too large for a list of flag names")
    try:
        value = _FlagNamesUnpickler(io.BytesIO(bytes(data)), encoding="utf-8").load()
    except Exception as exc:  # any failure of an untrusted pickle is a refusal, in one line
        reason = " ".join(str(exc).split()) or type(exc).__name__
        raise ValueError(f"pickle refused ({reason}); only a tuple or list of strings is accepted") from None
    if not isinstance(value, (tuple, list)) or not all(isinstance(v, str) for v in value):
        raise ValueError(
            f"pickle holds a {type(value).__name__}, not a tuple or list of strings"
        )
    return tuple(value)


def _plain(value: Any) -> Any:
    """A raw HDF5 attribute value (as h5py reads it) -> plain Python; ``_UNDECODED`` for
    pickles and opaque data."""
    import h5py

    if isinstance(value, h5py.Empty):
        return ""  # PyTables writes '' as a null dataspace
    if isinstance(value, (bytes, np.bytes_)):
        raw = bytes(value)
        if raw.endswith(b"."):
            return _UNDECODED  # what PyTables takes for a pickle (and would unpickle): never unpickled
        return raw.decode("utf-8", "replace")
    if isinstance(value, np.str_):
        return str(value)
    if isinstance(value, np.void):
        return _UNDECODED
    if isinstance(value, np.generic):
        return value.item()
    if isinstance(value, np.ndarray):
        if value.dtype.kind in "SO":
            return tuple(v.decode("utf-8", "replace") if isinstance(v, bytes) else str(v) for v in value.ravel())
        if value.dtype.kind == "U":
            return tuple(str(v) for v in value.ravel())
        if value.dtype.kind in "biuf":
            return value.item() if value.size == 1 else value.tolist()
        return _UNDECODED
    if isinstance(value, (str, int, float, bool)):
        return value
    return _UNDECODED


_UNDECODED = object()
_PYTABLES_SYSTEM_ATTRS = {"CLASS", "VERSION", "TITLE", "NROWS", "FILTERS", "AUTO_INDEX"}
_BLOSC_FILTER = 32001  # the HDF5 filter ID of blosc (1.x format), what the pipeline writes


class _ChunkReader:
    """Rows ``[start, stop)`` of a 1-D HDF5 table, blosc-compressed or not.

    h5py decodes the built-in filters itself; a blosc-compressed table (filter 32001) is read
    chunk by chunk with ``read_direct_chunk`` and decompressed with the ``blosc2`` package
    (which PyTables brings along; Blosc2 reads the Blosc1 format), so that no HDF5 filter
    plugin is needed.
    """

    def __init__(self, dataset: Any, error: Callable[[str], Exception]) -> None:
        import h5py

        self.ds = dataset
        plist = dataset.id.get_create_plist()
        filters = [plist.get_filter(i)[0] for i in range(plist.get_nfilters())]
        self.blosc = _BLOSC_FILTER in filters
        if self.blosc and filters != [_BLOSC_FILTER]:
            raise error(f"photon table filters {filters}: blosc combined with other filters is not supported")
        for fid in filters:
            if fid != _BLOSC_FILTER and not h5py.h5z.filter_avail(fid):
                raise error(f"photon table compressed with HDF5 filter {fid}, which cannot be decoded here")
        self.chunk = int(dataset.chunks[0]) if dataset.chunks else 0

    def read(self, start: int, stop: int) -> np.ndarray:
        if not self.blosc or stop <= start:
            return self.ds[start:stop]
        import blosc2

        c, dtype, dsid = self.chunk, self.ds.dtype, self.ds.id
        parts = []
        for k in range(start // c, (stop - 1) // c + 1):
            mask, raw = dsid.read_direct_chunk((k * c,))
            data = raw if mask & 1 else blosc2.decompress(raw)
            rows = np.frombuffer(data, dtype, count=c)
            parts.append(rows[max(start - k * c, 0) : min(stop - k * c, c)])
        return np.concatenate(parts) if len(parts) > 1 else parts[0].copy()


def _open_hdf5(path: Path):
    """Open an HDF5 file read-only with h5py; a one-line :class:`PhotonFileError` if that fails.

    Not PyTables: opening a table node with PyTables unpickles every attribute that looks like
    a pickle (``tables.AttributeSet.__init__``), which would run code from an untrusted file.
    """
    import h5py

    if path.is_dir():
        raise PhotonFileError(f"{path}: is a directory, not a photon file")
    if not path.exists():
        raise PhotonFileError(f"{path}: file not found")
    try:
        return h5py.File(path, "r")
    except (OSError, ValueError):
        # the library's own message is HDF5 internals; say what it means for the user
        raise PhotonFileError(f"{path}: not a readable HDF5 file") from None


class PhotonTableReader:
    """Open a pipeline photon file (1.x or pre-2021 layout), validate it, and read it in chunks.

    Every check raises :class:`PhotonFileError` with the file name and the problem in one line:
    missing table or beam map, a flag map that does not match the resID map, photons whose resID
    is not in the beam map, times that go backwards within a resID, times past the uint32
    microsecond range, negative, zero or NaN wavelengths, a ``flags`` header that is not a
    pickled tuple of strings, or (with ``require_wavecal``) a file whose wavelength column still
    holds phases. Attributes are read raw: nothing in the file is unpickled except the ``flags``
    names, through :func:`unpickle_flag_names`.

    Parameters
    ----------
    path : path-like
    require_wavecal : bool
        Refuse files whose header says they are not wavelength-calibrated.
    """

    def __init__(self, path: str | os.PathLike, *, require_wavecal: bool = True) -> None:
        self.path = Path(path)
        self._file = _open_hdf5(self.path)
        try:
            self._open(require_wavecal)
        except BaseException:
            self._file.close()
            raise

    def _error(self, problem: str) -> PhotonFileError:
        return PhotonFileError(f"{self.path}: {problem}")

    def _node(self, name: str) -> Any:
        return self._file[name]

    def _open(self, require_wavecal: bool) -> None:
        import h5py

        f = self._file
        for layout, (table, bmap, bflag) in _LAYOUTS.items():
            if table in f:
                break
        else:
            raise self._error(
                "no photon table (expected /photons/photontable (1.x) or /Photons/PhotonTable (pre-2021))"
            )
        self.layout = layout
        self._table = self._node(table)
        columns = PHOTON_DTYPE.names if layout == "1.x" else LEGACY_PHOTON_DTYPE.names
        names = getattr(getattr(self._table, "dtype", None), "names", None) or ()
        missing = [c for c in columns if c not in names]
        if not isinstance(self._table, h5py.Dataset) or self._table.ndim != 1 or missing:
            raise self._error(
                f"/{table}: missing column(s) {', '.join(missing) or '(not a 1-D table)'}"
                f" (has {', '.join(names) or 'no columns'})"
            )
        self._columns = columns
        for name in (bmap, bflag):
            if name not in f:
                raise self._error(f"no beam map (/{name} missing)")
        try:
            self.beammap = BeamMap(self._node(bmap)[()], self._node(bflag)[()], ())
        except ValueError as exc:
            raise self._error(str(exc)) from None
        self.header = self._read_header()
        if layout == "1.x":
            self.beammap = self.beammap.with_flag_names(self._flag_names())
            self.unix_start = float(self.header.get("UNIXSTR", 0.0) or 0.0)
            exposure = self.header.get("EXPTIME")
            calibrated = self.header.get("wavecal", True)
        else:
            # pre-2021 flag bits follow an older, unnamed convention: any set bit excludes
            self.unix_start = float(self.header.get("startTime", 0) or 0)
            exposure = self.header.get("expTime")
            calibrated = self.header.get("isWvlCalibrated", True)
        if require_wavecal and not calibrated:
            raise self._error(
                "not wavelength-calibrated (its wavelength column holds pulse phases); run the "
                "pipeline's wavecal first"
            )
        self.n_rows = int(self._table.shape[0])
        self._rows = _ChunkReader(self._table, self._error)
        self._exposure_header = None if exposure in (None, "") else float(exposure)
        if self._exposure_header is not None and self._exposure_header * 1e6 > _TIME_LIMIT_US:
            raise self._error(
                f"time overflow: EXPTIME = {self._exposure_header:g} s exceeds the uint32 "
                f"microsecond range ({_TIME_LIMIT_US / 1e6:.2f} s)"
            )

    def _raw_attr(self, name: str) -> Any:
        import h5py

        value = self._table.attrs[name]  # h5py: the stored value as it is, never unpickled
        if isinstance(self._table.attrs.get_id(name).get_type(), h5py.h5t.TypeBitfieldID):
            return bool(np.asarray(value).any())  # PyTables stores booleans as 8-bit bitfields
        return value

    def _user_attrs(self) -> list[str]:
        return [k for k in self._table.attrs if k not in _PYTABLES_SYSTEM_ATTRS and not k.startswith("FIELD_")]

    def _flag_names(self) -> tuple[str, ...]:
        """The header's flag names; the pipeline's set when the file has none (as the pipeline)."""
        if "flags" not in self._table.attrs:
            return PIPELINE_FLAG_NAMES
        raw = self._raw_attr("flags")
        if isinstance(raw, (bytes, np.bytes_)):
            try:
                names = unpickle_flag_names(bytes(raw))
            except ValueError as exc:
                raise self._error(f"'flags' header attribute refused: {exc}") from None
        else:
            names = _plain(raw)
            if isinstance(names, str):
                names = (names,) if names else ()
            if not isinstance(names, tuple) or not all(isinstance(n, str) for n in names):
                raise self._error("'flags' header attribute is not a list of flag names")
        return names or PIPELINE_FLAG_NAMES

    def _read_header(self) -> dict[str, Any]:
        header: dict[str, Any] = {}
        if self.layout == "1.x":
            for key in self._user_attrs():
                if key == "flags":
                    continue
                try:
                    value = _plain(self._raw_attr(key))
                except Exception:  # an attribute of a type that cannot be read: skip it
                    value = _UNDECODED
                if value is not _UNDECODED:
                    header[key] = value
            return header
        if "header/header" in self._file:
            rows = self._node("header/header")[()]
            if rows.size and rows.dtype.names:
                row = rows.ravel()[0]
                for key in rows.dtype.names:
                    value = _plain(row[key])
                    if value is not _UNDECODED and key != "metadata":
                        header[key] = value
        return header

    # ------------------------------------------------------------------------- reading rows
    def __enter__(self) -> "PhotonTableReader":
        return self

    def __exit__(self, *exc: Any) -> None:
        self.close()

    def close(self) -> None:
        self._file.close()

    def chunks(self, rows: int = 1 << 20) -> Iterator[tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]]:
        """Yield validated ``(resid, time_us, wavelength_nm, weight)`` blocks of up to ``rows`` rows.

        Validation runs as the rows stream past; a bad row raises :class:`PhotonFileError`.
        """
        state = {"resid_sorted": True, "time_sorted": True, "last": None}
        for start in range(0, self.n_rows, rows):
            block = self._rows.read(start, min(start + rows, self.n_rows))
            if self.layout == "1.x":
                resid, time = block["resID"], block["time"]
                wavelength, weight = block["wavelength"], block["weight"]
            else:
                resid, time = block["ResID"], block["Time"]
                wavelength = block["Wavelength"]
                weight = block["SpecWeight"].astype(np.float32) * block["NoiseWeight"]
            resid, time = self._check_integers(resid, time, start)
            self._check_wavelengths(wavelength, start)
            bad = self.beammap.unknown_resids(resid)
            if bad.any():
                first = int(np.flatnonzero(bad)[0])
                raise self._error(
                    f"beam map does not match: {int(bad.sum())} photons have resIDs that are not "
                    f"in /beammap/map (first: resID {int(resid[first])} at row {start + first})"
                )
            self._check_order(resid, time, start, state)
            yield resid, time, wavelength.astype(np.float32, copy=False), weight.astype(np.float32, copy=False)

    def _check_integers(self, resid: np.ndarray, time: np.ndarray, start: int) -> tuple[np.ndarray, np.ndarray]:
        for name, col in (("resID", resid), ("time", time)):
            if not np.issubdtype(col.dtype, np.integer):
                raise self._error(f"{name} column has dtype {col.dtype}, expected uint32")
        if time.dtype != np.uint32 and time.size:
            lo, hi = int(time.min()), int(time.max())
            if lo < 0 or hi >= _TIME_LIMIT_US:
                row = int(np.argmax(time)) if hi >= _TIME_LIMIT_US else int(np.argmin(time))
                raise self._error(
                    f"time overflow: time {int(time[row])} us at row {start + row} is outside "
                    f"the uint32 microsecond range [0, 2^32)"
                )
        if resid.dtype != np.uint32 and resid.size and (resid.min() < 0 or resid.max() >= 2**32):
            raise self._error("resID outside the uint32 range")
        return resid.astype(np.uint32, copy=False), time.astype(np.uint32, copy=False)

    def _check_wavelengths(self, wavelength: np.ndarray, start: int) -> None:
        if wavelength.size == 0:
            return
        lo, hi = wavelength.min(), wavelength.max()  # NaN propagates into both
        if lo > 0 and hi < np.inf:
            return
        bad = ~(wavelength > 0) | ~np.isfinite(wavelength)
        first = int(np.flatnonzero(bad)[0])
        raise self._error(
            f"{int(bad.sum())} photons have negative, zero or non-finite wavelengths "
            f"(first: {float(wavelength[first])!r} nm at row {start + first})"
        )

    def _check_order(self, resid: np.ndarray, time: np.ndarray, start: int, state: dict) -> None:
        if resid.size == 0:
            return
        if state["last"] is not None:
            resid = np.concatenate(([state["last"][0]], resid))
            time = np.concatenate(([state["last"][1]], time))
            start -= 1
        # comparisons of neighbours in the columns' own unsigned type (no int64 differences)
        r0, r1, t0, t1 = resid[:-1], resid[1:], time[:-1], time[1:]
        if state["resid_sorted"] and (r1 < r0).any():
            state["resid_sorted"] = False
        if state["time_sorted"] and (t1 < t0).any():
            state["time_sorted"] = False
        if state["resid_sorted"]:
            goes_back = t1 < t0
            if goes_back.any():
                back = np.flatnonzero(goes_back & (r1 == r0))
                if back.size:
                    i = int(back[0]) + 1
                    raise self._error(
                        f"unsorted times: resID {int(resid[i])} goes back in time at row {start + i} "
                        f"({int(time[i - 1])} -> {int(time[i])} us)"
                    )
        elif not state["time_sorted"]:
            raise self._error(
                f"rows are sorted neither by resID then time nor by time (near row {start + 1})"
            )
        state["last"] = (resid[-1], time[-1])

    @property
    def exposure(self) -> float | None:
        """``EXPTIME`` (``expTime``) from the header [s], or None when absent."""
        return self._exposure_header

    def read(self) -> PhotonList:
        """Read and validate the whole table into a :class:`PhotonList`."""
        parts = list(self.chunks())
        if parts:
            resid, time, wl, w = (np.concatenate(c) for c in zip(*parts))
        else:
            resid = time = wl = w = np.zeros(0)
        exposure = self._exposure_header
        if exposure is None:
            exposure = (float(time.max()) + 1) * 1e-6 if len(time) else 0.0
        return PhotonList(resid, time, wl, w, self.beammap, self.unix_start, exposure, dict(self.header))


def read_photon_table(path: str | os.PathLike, *, require_wavecal: bool = True) -> PhotonList:
    """Read a 1.x or pre-2021 pipeline photon file into a :class:`PhotonList` (validated)."""
    with PhotonTableReader(path, require_wavecal=require_wavecal) as reader:
        photons = reader.read()
    photons.header["layout"] = reader.layout
    return photons


# ---------------------------------------------------------------------------------- writing
def _temp_sibling(path: Path, tag: str) -> Path:
    return path.with_name(f".{path.name}.{uuid.uuid4().hex[:8]}.{tag}")


class PhotonTableWriter:
    """Stream photons into a 1.x-layout photon file, written atomically with PyTables.

    Photons arrive in any number of :meth:`append` calls (frame after frame) and are kept in
    memory only up to ``buffer_photons``; fuller buffers are spilled, sorted, to a raw scratch
    file. :meth:`close` merges the sorted blocks resID range by resID range into the final table
    (sorted by resID then time, blosc:lz4 level 1 with byte shuffle, as the pipeline's
    ``buildhdf``), adds the beam map and the header (:data:`PIPELINE_HEADER_DEFAULTS`, then the
    ``header`` given), and moves the file into place with :func:`os.replace`. On an exception
    inside ``with``, or :meth:`abort`, nothing is left behind.

    Parameters
    ----------
    path : path-like
        Destination file.
    beammap : BeamMap
        Beam map written to ``/beammap``; appended photon lists are relabelled onto it.
    unix_start : float
        ``UNIXSTR`` [s]: time zero of the ``time`` column.
    header : dict, optional
        Extra header keys (attributes of the table); they override the defaults.
    buffer_photons : int
        Photons held in memory before spilling (and rows per merge step).
    chunk_rows : int
        HDF5 chunk length of the table [rows].
    """

    def __init__(
        self,
        path: str | os.PathLike,
        beammap: BeamMap,
        *,
        unix_start: float = 0.0,
        header: dict[str, Any] | None = None,
        buffer_photons: int = 1 << 22,
        chunk_rows: int = 1 << 16,
    ) -> None:
        self.path = Path(path)
        if self.path.is_dir():
            raise PhotonFileError(f"{self.path}: is a directory; give the photon file's name")
        if not self.path.parent.is_dir():
            raise PhotonFileError(f"{self.path}: directory {self.path.parent} does not exist")
        self.beammap = beammap
        self.unix_start = float(unix_start)
        self.header = dict(header or {})
        self.buffer_photons = int(buffer_photons)
        self.chunk_rows = int(chunk_rows)
        self._buffer: list[np.ndarray] = []
        self._buffered = 0
        self._scratch_path: Path | None = None
        self._scratch = None
        self._scratch_rows = 0
        self._blocks: list[tuple[int, np.ndarray]] = []  # (first row, offsets per resID rank)
        self._ranks = np.sort(beammap.pixel_resid)
        self._stop_us = 0
        self.n_photons = 0
        self._closed = False

    def __enter__(self) -> "PhotonTableWriter":
        return self

    def __exit__(self, exc_type: Any, *exc: Any) -> None:
        if exc_type is None:
            self.close()
        else:
            self.abort()

    def append(self, photons: PhotonList) -> None:
        """Add a photon list (any order; its ``unix_start`` may differ from the file's)."""
        if self._closed:
            raise ValueError("PhotonTableWriter: already closed")
        if photons.beammap.shape != self.beammap.shape:
            raise PhotonFileError(
                f"{self.path}: beam map does not match: photons from a {photons.beammap.shape} "
                f"array, file beam map {self.beammap.shape}"
            )
        photons = photons.with_beammap(self.beammap)
        offset = int(round((photons.unix_start - self.unix_start) * 1e6))
        if offset < 0:
            raise PhotonFileError(
                f"{self.path}: photons start {-offset} us before UNIXSTR = {self.unix_start} s"
            )
        stop = offset + int(math.ceil(photons.exposure * 1e6 - 1e-6))
        t = photons.time_us.astype(np.int64) + offset
        if stop > _TIME_LIMIT_US or (t.size and t.max() >= _TIME_LIMIT_US):
            raise PhotonFileError(
                f"{self.path}: time overflow: data reach {max(stop, int(t.max()) if t.size else 0) / 1e6:.2f} s "
                f"after UNIXSTR, past the uint32 microsecond range ({_TIME_LIMIT_US / 1e6:.2f} s)"
            )
        self._stop_us = max(self._stop_us, stop, int(t.max()) + 1 if t.size else 0)
        rec = photons.to_records()
        rec["time"] = t
        self._buffer.append(rec)
        self._buffered += rec.size
        self.n_photons += rec.size
        if self._buffered >= self.buffer_photons:
            self._spill()

    def _sorted_buffer(self) -> np.ndarray:
        data = np.concatenate(self._buffer) if self._buffer else np.zeros(0, PHOTON_DTYPE)
        self._buffer, self._buffered = [], 0
        return data[np.lexsort((data["time"], data["resID"]))]

    def _spill(self) -> None:
        data = self._sorted_buffer()
        if self._scratch is None:
            self._scratch_path = _temp_sibling(self.path, "scratch")
            self._scratch = open(self._scratch_path, "wb")
        data.tofile(self._scratch)
        first = self._scratch_rows
        self._scratch_rows += data.size
        self._blocks.append((first, np.searchsorted(data["resID"], np.append(self._ranks, 2**32))))

    def _merged(self) -> Iterator[np.ndarray]:
        """Sorted rows in resID ranges of about ``buffer_photons`` photons."""
        if not self._blocks:
            yield self._sorted_buffer()
            return
        self._spill()
        self._scratch.flush()
        rows = np.memmap(self._scratch_path, dtype=PHOTON_DTYPE, mode="r", shape=(self._scratch_rows,))
        counts = sum(np.diff(off) for _, off in self._blocks)
        cum = np.concatenate(([0], np.cumsum(counts)))
        r0 = 0
        while r0 < self._ranks.size:
            r1 = int(np.searchsorted(cum, cum[r0] + self.buffer_photons, side="right")) - 1
            r1 = min(max(r1, r0 + 1), self._ranks.size)
            parts = [rows[first + off[r0] : first + off[r1]] for first, off in self._blocks]
            data = np.concatenate(parts)
            yield data[np.lexsort((data["time"], data["resID"]))]
            r0 = r1
        del rows

    def close(self) -> Path:
        """Write the final table, beam map and header; move the file into place."""
        import tables

        if self._closed:
            return self.path
        tmp = _temp_sibling(self.path, "tmp")
        try:
            with tables.open_file(str(tmp), "w", title="MKID Photon File") as f:
                group = f.create_group("/", "photons", "Photon Information")
                table = f.create_table(
                    group, "photontable", description=PHOTON_DTYPE, title="Photon Datatable",
                    expectedrows=max(self.n_photons, 1), filters=_pipeline_filters(),
                    chunkshape=(self.chunk_rows,),
                )
                for data in self._merged():
                    table.append(data)
                table.flush()
                for key, value in self._header().items():
                    table.attrs[key] = value
                bm = f.create_group("/", "beammap", "Beammap Information", filters=_pipeline_filters())
                f.create_array(bm, "map", self.beammap.resid.astype(np.int64), "resID map")
                f.create_array(bm, "flag", self.beammap.flags, "flag map")
            os.replace(tmp, self.path)
        except BaseException:
            tmp.unlink(missing_ok=True)
            raise
        finally:
            self._close_scratch()
            self._closed = True
        return self.path

    def abort(self) -> None:
        """Discard everything written so far."""
        self._close_scratch()
        self._buffer, self._closed = [], True

    def _close_scratch(self) -> None:
        if self._scratch is not None:
            self._scratch.close()
            self._scratch = None
        if self._scratch_path is not None:
            self._scratch_path.unlink(missing_ok=True)
            self._scratch_path = None

    def _header(self) -> dict[str, Any]:
        """The header: every key the pipeline reads, then the caller's keys.

        Values go to PyTables as Python objects, so they are stored as the pipeline stores them:
        the ``flags`` tuple pickled, booleans as HDF5 bitfields, ``''`` as an empty string.
        """
        exposure = self._stop_us / 1e6
        header: dict[str, Any] = dict(PIPELINE_HEADER_DEFAULTS)
        header.update({
            "flags": tuple(self.beammap.flag_names or FLAG_NAMES),
            "UNIXSTR": self.unix_start,
            "UNIXEND": self.unix_start + exposure,
            "EXPTIME": exposure,
        })
        user = dict(self.header)
        if "M_BMAP" in user:  # the pre-1.9 name of the beam-map file key
            user.setdefault("E_BMAP", user.pop("M_BMAP"))
        for key in ("flags", "UNIXSTR", "UNIXEND", "EXPTIME"):
            user.pop(key, None)  # these describe the data written, not the caller's wishes
        header.update(user)
        out = {}
        for key, value in header.items():
            if value is None:
                continue
            if isinstance(value, dict):
                value = json.dumps(value, default=str)
            elif isinstance(value, np.ndarray) and value.dtype == object:
                value = tuple(str(v) for v in value)
            elif isinstance(value, list) and all(isinstance(v, str) for v in value):
                value = tuple(value)
            elif isinstance(value, list):
                value = np.asarray(value)
            elif isinstance(value, np.generic):
                value = value.item()
            out[key] = value
        return out


def write_photon_table(
    path: str | os.PathLike, photons: PhotonList, *, header: dict[str, Any] | None = None
) -> Path:
    """Write a :class:`PhotonList` as a 1.x-layout photon file (atomically)."""
    merged = dict(photons.header)
    merged.pop("layout", None)
    merged.update(header or {})
    with PhotonTableWriter(path, photons.beammap, unix_start=photons.unix_start, header=merged) as w:
        w.append(photons)
    return Path(path)


# ---------------------------------------------------------------------------------- binning
class _BandLookup:
    """Measured wavelength [nm] -> band index (``n_band`` = outside every band), exact and fast.

    A table on a 0.05 nm grid gives the band of most photons with one ``np.take``; grid cells
    within one cell of a band edge are resolved exactly with ``np.searchsorted`` on the edges.
    """

    STEP_NM = 0.05

    def __init__(self, bands: Sequence[Any]) -> None:
        starts = np.array([b.start_m for b in bands], float) * 1e9
        ends = np.array([b.end_m for b in bands], float) * 1e9
        if np.any(starts[1:] < ends[:-1]):
            raise ValueError("bands: must be sorted and must not overlap")
        self.n_band = len(bands)
        self.edges = np.empty(2 * self.n_band)
        self.edges[0::2], self.edges[1::2] = starts, ends
        top = ends.max() * 1.001 + 1.0
        n = int(math.ceil(top / self.STEP_NM)) + 2
        centres = (np.arange(n) + 0.5) * self.STEP_NM
        lut = self._exact(centres).astype(np.uint8)
        cells = np.floor(self.edges / self.STEP_NM).astype(np.int64)
        for d in (-1, 0, 1):
            lut[np.clip(cells + d, 0, n - 1)] = 255
        lut[-1] = self.n_band  # everything beyond the table: longer than every band
        self.lut = lut
        self.inv_step = np.float32(1.0 / self.STEP_NM)

    def _exact(self, wavelength_nm: np.ndarray) -> np.ndarray:
        k = np.searchsorted(self.edges, wavelength_nm, side="right")
        return np.where(k % 2 == 1, k // 2, self.n_band)

    def __call__(self, wavelength_nm: np.ndarray, *, qi: np.ndarray | None = None,
                 out: np.ndarray | None = None) -> np.ndarray:
        """Band index of each wavelength [nm], shape (N,), uint8 (``n_band`` for none).

        ``qi`` (int32) and ``out`` (uint8) are optional work buffers of length N.
        """
        n = wavelength_nm.shape[0]
        qi = np.empty(n, np.int32) if qi is None else qi
        out = np.empty(n, np.uint8) if out is None else out
        # float -> int32 cell; NaN, negative and huge values (int32 overflow gives INT_MIN) clip
        # to cell 0, which is below every band, and cells past the table to its last (no band)
        np.multiply(wavelength_nm, self.inv_step, out=qi, casting="unsafe")
        np.take(self.lut, qi, out=out, mode="clip")
        fix = np.flatnonzero(out == 255)
        if fix.size:
            out[fix] = self._exact(wavelength_nm[fix].astype(np.float64))
        return out


def band_index(wavelength_nm: np.ndarray, bands: Sequence[Any]) -> np.ndarray:
    """Colour band of each measured wavelength.

    Parameters
    ----------
    wavelength_nm : ndarray, shape (N,)
        Measured wavelengths [nm].
    bands : sequence of Band
        Sorted, non-overlapping bands; band ``b`` is ``[start_m, end_m)``.

    Returns
    -------
    ndarray of uint8, shape (N,)
        Band index, or ``len(bands)`` for a wavelength outside every band.
    """
    return _BandLookup(bands)(np.asarray(wavelength_nm, dtype=np.float32))


class _Binner:
    """Accumulates photons into a (pixel rank, frame, band) or (frame, band, pixel rank) cube.

    Pixel ranks follow the resID order, so a resID-sorted file touches one small contiguous part
    of a pixel-major cube per chunk (a time-sorted one, of a frame-major cube). Extra slots make
    every photon land somewhere, so that the totals can be reported: rank ``n_rank`` collects
    photons on flagged pixels, rank ``n_rank + 1`` photons with a resID unknown to the beam map,
    frame ``n_frame`` photons after the last frame and band ``n_band`` photons outside every band.
    """

    def __init__(self, beammap: BeamMap, bands: Sequence[Any], n_frame: int, frame_of: Callable,
                 pixel_major: bool, excluded: np.ndarray, weighted: bool) -> None:
        self.bands = list(bands)
        self.lookup = _BandLookup(self.bands)
        self.beammap = beammap
        self.n_band, self.n_frame = len(self.bands), int(n_frame)
        rank_resid = np.sort(beammap.pixel_resid)
        self.rank_pixel = beammap.pixel_of(rank_resid).astype(np.int64)
        self.n_rank = rank_resid.size
        nb1, nf1, nr2 = self.n_band + 1, self.n_frame + 1, self.n_rank + 2
        if pixel_major:
            self.s_rank, self.s_frame, self.s_band = nf1 * nb1, nb1, 1
        else:
            self.s_rank, self.s_frame, self.s_band = 1, nb1 * nr2, nr2
        self.pixel_major = pixel_major
        rank_term = np.arange(self.n_rank, dtype=np.int64)
        excluded = np.asarray(excluded, bool)
        rank_term[excluded.ravel()[self.rank_pixel]] = self.n_rank
        self.flagged = excluded
        unknown = (self.n_rank + 1) * self.s_rank
        top = int(rank_resid.max()) + 1 if rank_resid.size else 0
        if top <= max(1 << 22, 8 * self.n_rank):
            # one more entry for every resID beyond the map (np.take clips onto it)
            self._rank_lut = np.full(top + 1, unknown, np.int64)
            self._rank_lut[rank_resid] = rank_term * self.s_rank
        else:
            self._rank_lut = None
            self._rank_sorted = rank_resid
            self._rank_term = np.append(rank_term * self.s_rank, unknown)
        self.frame_of = frame_of
        self.cube = np.zeros(nr2 * nf1 * nb1, np.float64 if weighted else np.uint32)
        self.weighted = weighted

    def rank_offset(self, resid: np.ndarray, out: np.ndarray) -> np.ndarray:
        """Cube offset of each photon's pixel rank, written into ``out`` (int64)."""
        if self._rank_lut is not None:
            return np.take(self._rank_lut, resid, out=out, mode="clip")
        pos = np.searchsorted(self._rank_sorted, resid)
        pos[self._rank_sorted[np.minimum(pos, self.n_rank - 1)] != resid] = self.n_rank
        out[...] = self._rank_term[pos]
        return out

    def add(self, resid: np.ndarray, time_us: np.ndarray, wavelength_nm: np.ndarray,
            weight: np.ndarray | None = None, step: int = 1 << 15) -> None:
        """Bin photons (validated arrays).

        Cache-sized steps through preallocated buffers (no large temporaries). The flat cube index
        of a photon is ``rank offset + frame * s_frame + band * s_band``; the frame and band
        terms are formed in uint32 (every partial sum is below the cube size, < 2^32), the rank
        offset comes from an int64 table, and each step is added with one ``np.add.at`` (local in
        the cube when the photons are sorted by resID or by time: the layout follows the order).
        """
        idx = np.empty(step, np.int64)
        small = np.empty(step, np.uint32)
        scratch = np.empty(step, np.uint32)
        qi = np.empty(step, np.int32)
        codes = np.empty(step, np.uint8)
        lookup, s_frame, s_band = self.lookup, np.uint32(self.s_frame), np.uint32(self.s_band)
        one = self.cube.dtype.type(1)
        for i in range(0, resid.size, step):
            sl = slice(i, i + step)
            m = min(step, resid.size - i)
            ix, sm = idx[:m], small[:m]
            self.rank_offset(resid[sl], out=ix)
            self.frame_of(time_us[sl], out=sm)
            if s_frame != 1:
                np.multiply(sm, s_frame, out=sm)
            band = lookup(wavelength_nm[sl], qi=qi[:m], out=codes[:m])
            if s_band == 1:
                np.add(sm, band, out=sm)
            else:
                np.multiply(band, s_band, out=scratch[:m])
                np.add(sm, scratch[:m], out=sm)
            np.add(ix, sm, out=ix)
            if self.weighted and weight is not None:
                np.add.at(self.cube, ix, weight[sl].astype(np.float64))
            else:
                np.add.at(self.cube, ix, one)  # a scalar of the cube's dtype: numpy's fast path

    def result(self) -> tuple[np.ndarray, np.ndarray, dict[str, float]]:
        """counts (n_frame, n_band, ny, nx), out_of_band (n_frame, ny, nx) and the tallies."""
        nb1, nf1, nr2 = self.n_band + 1, self.n_frame + 1, self.n_rank + 2
        if self.pixel_major:
            cube = self.cube.reshape(nr2, nf1, nb1).transpose(1, 2, 0)
        else:
            cube = self.cube.reshape(nf1, nb1, nr2)
        unknown = float(cube[:, :, self.n_rank + 1].sum(dtype=np.float64))
        if unknown:
            raise ValueError(f"beam map does not match: {unknown:.0f} photons have resIDs not in the beam map")
        ny, nx = self.beammap.shape
        if np.array_equal(self.rank_pixel, np.arange(self.n_rank)):
            full = cube[: self.n_frame, :, : self.n_rank]  # a view: ranks are in pixel order
        else:
            full = np.zeros((self.n_frame, nb1, ny * nx), self.cube.dtype)
            full[:, :, self.rank_pixel] = cube[: self.n_frame, :, : self.n_rank]
        full = full.reshape(self.n_frame, nb1, ny, nx)
        tallies = {
            "n_photons": float(self.cube.sum(dtype=np.float64)),
            "n_outside_frames": float(cube[self.n_frame].sum(dtype=np.float64)),
            "n_flagged_pixels": float(cube[: self.n_frame, :, self.n_rank].sum(dtype=np.float64)),
            "n_out_of_band": float(full[:, self.n_band].sum(dtype=np.float64)),
        }
        tallies["n_binned"] = float(full[:, : self.n_band].sum(dtype=np.float64))
        return full[:, : self.n_band], full[:, self.n_band], tallies


def _looks_sorted(resid: np.ndarray) -> bool:
    """Whether resIDs look sorted (a sample of 4096): it only chooses the faster cube layout."""
    sample = resid[:: max(1, resid.size // 4096)]
    return bool(np.all(sample[1:] >= sample[:-1]))


class BinningError(ValueError):
    """A binning request that cannot be met; ``field`` names the argument to blame.

    ``str(error)`` is ``"<field>: <problem>"``; a command line shows ``problem`` after the flag
    the user typed (``--frame-rate``, ``--snr-photons``, ``--exclude-flags``).
    """

    def __init__(self, field: str, problem: str) -> None:
        super().__init__(f"{field}: {problem}")
        self.field, self.problem = field, problem


def _format_bytes(n: float) -> str:
    for unit, size in (("TiB", 2**40), ("GiB", 2**30), ("MiB", 2**20)):
        if n >= size:
            return f"{n / size:.1f} {unit}"
    return f"{n / 1024:.1f} KiB"


def binning_memory(n_frame: int, n_pixels: int, n_band: int, weighted: bool = False) -> int:
    """Bytes that binning into ``n_frame`` frames needs at most.

    The cube ``(n_pixels + 2) (n_frame + 1) (n_band + 1)`` of uint32 counts (float64 when
    weighted), once more for the frames handed out when the resIDs are not in pixel order, and
    the frame start/stop times.
    """
    cells = (n_pixels + 2) * (n_frame + 1) * (n_band + 1)
    return int(2 * cells * (8 if weighted else 4) + 16 * (n_frame + 1))


def _check_memory(field: str, what: str, n_frame: int, n_pixels: int, n_band: int, weighted: bool) -> None:
    need = binning_memory(n_frame, n_pixels, n_band, weighted)
    have = available_memory()
    if need > have:
        raise BinningError(
            field,
            f"{what} {n_frame:,} frames of {n_band} bands x {n_pixels:,} pixels, which need "
            f"{_format_bytes(need)} of memory; this machine has {_format_bytes(have)} available",
        )


def _fixed_rate_frames(frame_rate: float, exposure: float, n_pixels: int = 0, n_band: int = 0,
                       weighted: bool = False) -> tuple[int, Callable, np.ndarray, np.ndarray]:
    """Number of complete frames, time -> frame function, and frame start/stop times [s].

    Refuses (:class:`BinningError` on ``frame_rate``) a rate that gives no complete frame in
    ``exposure`` or more frames than memory holds (for ``n_pixels`` pixels and ``n_band`` bands).
    """
    if not (frame_rate > 0 and math.isfinite(frame_rate)):
        raise BinningError("frame_rate", f"must be a positive number of Hz, got {frame_rate!r}")
    period_us = Fraction(10**6) / Fraction(frame_rate).limit_denominator(10**6)
    n_frame = int(math.floor(Fraction(exposure).limit_denominator(10**9) * 10**6 / period_us + Fraction(1, 10**9)))
    if n_frame < 1:
        raise BinningError(
            "frame_rate",
            f"{frame_rate:g} Hz gives no complete frame in the {exposure:g} s exposure (one frame "
            f"lasts {1 / frame_rate:g} s); use at least {1 / exposure:.6g} Hz" if exposure > 0
            else "the exposure is empty: no frame can be made",
        )
    if n_pixels:
        _check_memory("frame_rate", f"{frame_rate:g} Hz over {exposure:g} s makes", n_frame, n_pixels, n_band, weighted)
    p, q = period_us.numerator, period_us.denominator
    cap = n_frame  # photons after the last complete frame go to the overflow frame
    if q == 1 and p < 2**32:
        pu, cap_u = np.uint32(p), np.uint32(min(cap, 2**32 - 1))

        def frame_of(t: np.ndarray, out: np.ndarray | None = None) -> np.ndarray:
            out = np.empty(t.shape, np.uint32) if out is None else out
            np.floor_divide(t, pu, out=out, casting="unsafe")
            np.minimum(out, cap_u, out=out)
            return out
    else:
        def frame_of(t: np.ndarray, out: np.ndarray | None = None) -> np.ndarray:
            f = (t.astype(np.int64) * q) // p
            np.minimum(f, cap, out=f)
            if out is None:
                return f
            np.copyto(out, f, casting="unsafe")
            return out
    edges = np.arange(n_frame + 1) * (float(period_us) * 1e-6)
    return n_frame, frame_of, edges[:-1], edges[1:]


def _snr_frames(times_us: np.ndarray, n_photons: int) -> tuple[int, Callable, np.ndarray, np.ndarray]:
    """Frames of ``n_photons`` pupil photons each (see :func:`bin_photons`)."""
    n_photons = int(n_photons)
    if n_photons < 1:
        raise BinningError("snr_photons", f"must be >= 1 photon per frame, got {n_photons}")
    times = np.sort(times_us)
    if times.size < n_photons:
        raise BinningError(
            "snr_photons",
            f"only {times.size} in-band photons in the pupil, fewer than one frame of {n_photons}",
        )
    stops = []
    first = 0  # index of the first photon of the current frame
    while first + n_photons <= times.size:
        stop = int(times[first + n_photons - 1]) + 1  # end of the tick of the N-th photon
        stops.append(stop)
        first = int(np.searchsorted(times, stop, side="left"))
    stops = np.array(stops, np.int64)
    n_frame = stops.size
    starts = np.concatenate(([0], stops[:-1]))

    def frame_of(t: np.ndarray, out: np.ndarray | None = None) -> np.ndarray:
        f = np.searchsorted(stops, t, side="right")
        if out is None:
            return f
        np.copyto(out, f, casting="unsafe")
        return out

    return n_frame, frame_of, starts * 1e-6, stops * 1e-6


def _pupil_selector(beammap: BeamMap, pupil: np.ndarray | None, excluded: np.ndarray) -> np.ndarray:
    """Boolean per flat pixel: counts towards the photons-per-frame target."""
    ny, nx = beammap.shape
    sel = np.ones(ny * nx, bool) if pupil is None else np.asarray(pupil, bool).ravel().copy()
    if sel.size != ny * nx:
        raise ValueError(f"pupil: mask shape {np.shape(pupil)} does not match the array {beammap.shape}")
    sel &= ~excluded.ravel()
    return sel


def _dataset(binner: _Binner, starts: np.ndarray, stops: np.ndarray, attrs: dict[str, Any]):
    import xarray as xr

    counts, out_of_band, tallies = binner.result()
    ny, nx = binner.beammap.shape
    ds = xr.Dataset(
        {
            "counts": (("time", "band", "y", "x"), counts, {
                "long_name": "photons per frame, colour band and pixel",
                "units": "photons" if not binner.weighted else "weighted photons"}),
            "out_of_band": (("time", "y", "x"), out_of_band, {
                "long_name": "photons whose measured wavelength is outside every band"}),
            "flagged": (("y", "x"), binner.flagged.astype(np.uint8), {
                "long_name": "pixel excluded by its flags (its photons are not binned)"}),
        },
        coords={
            "time": ("time", np.asarray(starts, float), {"units": "s", "long_name": "frame start"}),
            "time_stop": ("time", np.asarray(stops, float), {"units": "s", "long_name": "frame stop"}),
            "band": ("band", [b.name for b in binner.bands]),
            "band_start": ("band", [b.start_m for b in binner.bands], {"units": "m"}),
            "band_end": ("band", [b.end_m for b in binner.bands], {"units": "m"}),
            "band_centre": ("band", [b.centre_m for b in binner.bands], {"units": "m"}),
            "y": ("y", np.arange(ny)),
            "x": ("x", np.arange(nx)),
        },
    )
    ds.attrs.update(attrs)
    ds.attrs.update(tallies)
    ds.attrs["weighted"] = int(binner.weighted)
    return ds


def _check_mode(frame_rate: float | None, snr_photons: int | None) -> None:
    if (frame_rate is None) == (snr_photons is None):
        raise BinningError("frame_rate", "give exactly one of frame_rate (Hz) or snr_photons (photons per frame)")


def _excluded(beammap: BeamMap, exclude_flags: Sequence[str] | None, include_flagged: bool) -> np.ndarray:
    if include_flagged:
        if exclude_flags:
            raise BinningError("exclude_flags", "give exclude_flags or include_flagged, not both")
        return np.zeros(beammap.shape, bool)
    try:
        return beammap.excluded(exclude_flags)
    except ValueError as exc:
        raise BinningError("exclude_flags", str(exc).split(": ", 1)[-1]) from None


def bin_photons(
    photons: PhotonList,
    bands: Sequence[Any],
    *,
    frame_rate: float | None = None,
    snr_photons: int | None = None,
    pupil: np.ndarray | None = None,
    exclude_flags: Sequence[str] | None = None,
    include_flagged: bool = False,
    weighted: bool = False,
):
    """Bin an event list into frames per colour band.

    Two frame clocks:

    * ``frame_rate`` [Hz]: frame ``k`` covers ``[k, k+1) / frame_rate`` after ``unix_start``;
      only complete frames within ``exposure`` are kept (a rate that gives none is refused).
    * ``snr_photons = N``: a frame closes at the end of the microsecond tick in which it
      received its N-th in-band photon on a kept pixel of ``pupil`` (the adaptive frame
      rate: fixed photon noise per frame). Frames hold N photons, or a few more when several
      arrive in the closing tick; the incomplete last frame is not kept.

    Nothing is dropped silently: the attributes ``n_outside_frames``, ``n_flagged_pixels``,
    ``n_out_of_band`` and ``n_binned`` add up to ``n_photons``, and ``out_of_band`` holds the
    photons outside every band per frame and pixel. The memory the frames need is estimated
    first (:func:`binning_memory`); more than is available raises :class:`BinningError`.

    Parameters
    ----------
    photons : PhotonList
    bands : sequence of Band
        Sorted, non-overlapping colour bands.
    frame_rate : float, optional
        Fixed frame rate [Hz].
    snr_photons : int, optional
        Photons per frame in the pupil.
    pupil : ndarray of bool, shape (ny, nx), optional
        Pixels that count towards ``snr_photons`` (default: all kept pixels).
    exclude_flags : sequence of str, optional
        Pixel flags whose photons are not binned (counted in ``n_flagged_pixels``); default the
        pipeline's problem flags :data:`PROBLEM_FLAGS`; ``()`` keeps every pixel.
    include_flagged : bool
        Same as ``exclude_flags=()``.
    weighted : bool
        Sum the ``weight`` column instead of counting photons.

    Returns
    -------
    xarray.Dataset
        ``counts`` (time, band, y, x), ``out_of_band`` (time, y, x), ``flagged`` (y, x: the
        excluded pixels); coordinates ``time`` / ``time_stop`` (frame start / stop [s]),
        ``band`` (names), ``band_start`` / ``band_end`` / ``band_centre`` [m]; attribute
        ``exclude_flags`` (the names, comma-separated).
    """
    _check_mode(frame_rate, snr_photons)
    bands = list(bands)
    bm = photons.beammap
    excluded = _excluded(bm, exclude_flags, include_flagged)
    if snr_photons is not None:
        sel = _pupil_selector(bm, pupil, excluded)
        in_band = _BandLookup(bands)(photons.wavelength_nm) < len(bands)
        counted = in_band & sel[photons.pixel]
        n_frame, frame_of, starts, stops = _snr_frames(photons.time_us[counted], snr_photons)
        _check_memory("snr_photons", f"{snr_photons} photons per frame make", n_frame, bm.n_pixels, len(bands), weighted)
    else:
        n_frame, frame_of, starts, stops = _fixed_rate_frames(frame_rate, photons.exposure, bm.n_pixels, len(bands), weighted)
    pixel_major = _looks_sorted(photons.resid)
    binner = _Binner(bm, bands, n_frame, frame_of, pixel_major, excluded, weighted)
    binner.add(photons.resid, photons.time_us, photons.wavelength_nm, photons.weight if weighted else None)
    attrs = _frame_attrs(frame_rate, snr_photons, photons.unix_start, photons.exposure,
                         str(photons.header.get("source", "photon list")), bm, exclude_flags, include_flagged)
    return _dataset(binner, starts, stops, attrs)


def _frame_attrs(frame_rate, snr_photons, unix_start, exposure, source, bm, exclude_flags, include_flagged):
    names = () if include_flagged else (PROBLEM_FLAGS if exclude_flags is None else tuple(exclude_flags))
    return {
        "frame_mode": "fixed_rate" if frame_rate is not None else "fixed_photons",
        "frame_rate": float(frame_rate) if frame_rate is not None else 0.0,
        "snr_photons": int(snr_photons) if snr_photons is not None else 0,
        "unix_start": float(unix_start),
        "exposure": float(exposure) if exposure is not None else float("nan"),
        "source": source,
        "exclude_flags": ",".join(names) if bm.flag_names or not names else "any flag",
    }


def bin_photon_file(
    path: str | os.PathLike,
    bands: Sequence[Any],
    *,
    frame_rate: float | None = None,
    snr_photons: int | None = None,
    pupil: np.ndarray | None = None,
    exclude_flags: Sequence[str] | None = None,
    include_flagged: bool = False,
    weighted: bool = False,
    require_wavecal: bool = True,
    chunk_rows: int = 1 << 20,
):
    """Bin a pipeline photon file (1.x or pre-2021) chunk by chunk; see :func:`bin_photons`.

    The file is validated as it streams (:class:`PhotonTableReader`); the adaptive mode reads it
    twice (photon times first, then the binning).
    """
    _check_mode(frame_rate, snr_photons)
    bands = list(bands)
    with PhotonTableReader(path, require_wavecal=require_wavecal) as reader:
        bm = reader.beammap
        excluded = _excluded(bm, exclude_flags, include_flagged)
        if snr_photons is not None:
            sel = _pupil_selector(bm, pupil, excluded)
            lookup = _BandLookup(bands)
            times = [t[(lookup(w) < len(bands)) & sel[bm.pixel_of(r)]]
                     for r, t, w, _ in reader.chunks(chunk_rows)]
            times = np.concatenate(times) if times else np.zeros(0, np.uint32)
            n_frame, frame_of, starts, stops = _snr_frames(times, snr_photons)
            _check_memory("snr_photons", f"{snr_photons} photons per frame make", n_frame, bm.n_pixels, len(bands), weighted)
            exposure = reader.exposure
        else:
            exposure = reader.exposure
            if exposure is None:  # no EXPTIME: the last photon ends the exposure
                last = max((int(t.max()) for _, t, _, _ in reader.chunks(chunk_rows) if t.size), default=-1)
                exposure = (last + 1) * 1e-6
            n_frame, frame_of, starts, stops = _fixed_rate_frames(frame_rate, exposure, bm.n_pixels, len(bands), weighted)
        binner = None
        for resid, time, wl, w in reader.chunks(chunk_rows):
            if binner is None:
                binner = _Binner(bm, bands, n_frame, frame_of, _looks_sorted(resid), excluded, weighted)
            binner.add(resid, time, wl, w if weighted else None)
        if binner is None:
            binner = _Binner(bm, bands, n_frame, frame_of, True, excluded, weighted)
        attrs = _frame_attrs(frame_rate, snr_photons, reader.unix_start, exposure, str(Path(path)), bm,
                             exclude_flags, include_flagged)
        attrs["layout"] = reader.layout
    return _dataset(binner, starts, stops, attrs)


def save_frames(ds: Any, path: str | os.PathLike) -> Path:
    """Save a frames Dataset to NetCDF (h5netcdf engine) atomically: temp file, then os.replace."""
    path = Path(path)
    tmp = _temp_sibling(path, "tmp")
    encoding = {name: {"zlib": True, "complevel": 1} for name in ("counts", "out_of_band") if name in ds}
    try:
        ds.to_netcdf(tmp, engine="h5netcdf", encoding=encoding)
        os.replace(tmp, path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise
    return path


# ------------------------------------------------------------------------------- simulation
def simulate_photon_file(
    path: str | os.PathLike,
    intensity_fn: Callable[[float], np.ndarray],
    rates: np.ndarray,
    seconds: float,
    frame_rate: float,
    detector: Any,
    rng: np.random.Generator,
    beammap: BeamMap | None = None,
    *,
    unix_start: float = 0.0,
    header: dict[str, Any] | None = None,
    buffer_photons: int = 1 << 22,
) -> Path:
    """Simulate an MKID observation photon by photon and stream it to a 1.x photon file.

    For each of ``round(seconds * frame_rate)`` steps of ``1 / frame_rate`` the detector's
    ``events`` (:meth:`polypwfs.wfs.mkid.MKIDArray.events`) turns the intensity of that step
    into photons, which go straight to a :class:`PhotonTableWriter` (the whole observation is
    never held in memory); the file appears atomically when complete.

    Parameters
    ----------
    path : path-like
        Output file.
    intensity_fn : callable
        ``intensity_fn(t)`` -> detector-plane intensity at time ``t`` [s] (start of the step),
        shape (n_wavelength, ny, nx), fraction of the photons entering the pyramid per pixel.
    rates : ndarray, shape (n_wavelength,)
        Photon rate entering the pyramid per wavelength sample [photons/s].
    seconds : float
        Duration [s]; must stay within the uint32 microsecond clock (4294.97 s).
    frame_rate : float
        Steps per second [Hz] (the time resolution of the intensity, not a detector frame).
    detector : MKIDArray or IdealDetector
    rng : numpy.random.Generator
    beammap : BeamMap, optional
        Beam map of the file (default: the detector's).
    unix_start : float
        ``UNIXSTR`` of the file [s].
    header : dict, optional
        Extra header keys; the detector's own description (``detector.header()``) is added.
    """
    path = Path(path)
    if not (seconds > 0 and frame_rate > 0):
        raise ValueError(f"simulate_photon_file: seconds ({seconds}) and frame_rate ({frame_rate}) must be > 0")
    if seconds * 1e6 >= _TIME_LIMIT_US:
        raise PhotonFileError(
            f"{path}: time overflow: {seconds:g} s exceeds the uint32 microsecond clock "
            f"({_TIME_LIMIT_US / 1e6:.2f} s); split the observation into several files"
        )
    beammap = beammap or detector.beammap
    if beammap.shape != detector.shape:
        raise PhotonFileError(
            f"{path}: beam map does not match: beam map {beammap.shape}, detector {detector.shape}"
        )
    full_header = dict(detector.header()) if hasattr(detector, "header") else {}
    full_header.update(header or {})
    n_steps = max(1, int(round(seconds * frame_rate)))
    step = 1.0 / frame_rate
    with PhotonTableWriter(path, beammap, unix_start=unix_start, header=full_header,
                           buffer_photons=buffer_photons) as writer:
        for k in range(n_steps):
            t0 = k * step
            photons = detector.events(intensity_fn(t0), rates, step, rng, t0=t0)
            photons.unix_start += unix_start
            writer.append(photons)
    return path
