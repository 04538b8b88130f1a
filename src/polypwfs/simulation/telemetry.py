"""Loop telemetry: one preallocated record per frame, saved as an xarray Dataset (NetCDF).

The layout is the contract between the simulator and every analysis tool (OG tracker, plots,
studies); a real instrument's telemetry written in the same layout is analysed the same way.

Variables (SI units, stated in each variable's ``units`` attribute):

==================  ======================  ==================================================
name                dims                    meaning
==================  ======================  ==================================================
c_band              (time, band, mode)      per-band modal reconstruction c_lambda [m rms OPD]
c_poly              (time, mode)            polychromatic combination sum_b w_b c_b [m]
commands            (time, mode)            DM modal commands applied in the frame [m]
residual_rms_nm     (time)                  residual OPD rms over the pupil [nm]
strehl_k            (time)                  instantaneous Strehl at the metric wavelength
                                            (Marechal, exp(-(2 pi sigma / lambda)^2))
photons             (time, band)            detected counts per band in the frame (optional)
noise_variance      (band, mode)            noise variance of c_band [m^2] (optional)
==================  ======================  ==================================================

Coordinates (each with ``units`` and ``long_name``): ``time`` [s], ``band`` (names),
``wavelength`` (band) [m], ``mode`` (index), ``radial_order`` (mode). Global attributes:
``config`` (YAML of the run), ``seed``, ``name``, ``frame_rate`` [Hz] with ``frame_rate_units``
and ``frame_rate_long_name``.
"""

from __future__ import annotations

from pathlib import Path
from typing import Sequence

import numpy as np
import xarray as xr

from ..io import save_dataset

__all__ = ["TelemetryRecorder", "load_telemetry", "TelemetryError", "REQUIRED_VARIABLES"]

REQUIRED_VARIABLES = ("c_band",)

FRAME_RATE_ATTRS = {"frame_rate_units": "Hz", "frame_rate_long_name": "loop frame rate (1 / exposure time)"}
"""Units and long name of the global ``frame_rate`` attribute (a global attribute has no
attributes of its own, so they sit next to it, as ``NAME_units`` and ``NAME_long_name``)."""


class TelemetryError(ValueError):
    """A telemetry file does not follow the layout; the message names the file and the problem."""


class TelemetryRecorder:
    """Preallocated per-frame telemetry.

    Parameters
    ----------
    n_frames, band_names, band_wavelengths, radial_order
        Sizes and coordinates.
    frame_rate : float
        [Hz]
    """

    def __init__(
        self,
        n_frames: int,
        band_names: Sequence[str],
        band_wavelengths: np.ndarray,
        radial_order: np.ndarray,
        frame_rate: float,
        dtype=np.float32,
    ) -> None:
        nb, nm = len(band_names), len(radial_order)
        self.band_names = tuple(band_names)
        self.band_wavelengths = np.asarray(band_wavelengths, float)
        self.radial_order = np.asarray(radial_order, int)
        self.frame_rate = float(frame_rate)
        self.c_band = np.full((n_frames, nb, nm), np.nan, dtype)
        self.c_poly = np.full((n_frames, nm), np.nan, dtype)
        self.commands = np.full((n_frames, nm), np.nan, dtype)
        self.residual_rms_nm = np.full(n_frames, np.nan)
        self.strehl_k = np.full(n_frames, np.nan)
        self.photons = np.full((n_frames, nb), np.nan)
        self.n = 0

    def record(
        self,
        c_band: np.ndarray,
        c_poly: np.ndarray,
        commands: np.ndarray,
        residual_rms_m: float,
        strehl: float,
        photons: np.ndarray | None = None,
    ) -> None:
        """Store one frame (copies into the preallocated arrays)."""
        t = self.n
        self.c_band[t] = c_band
        self.c_poly[t] = c_poly
        self.commands[t] = commands
        self.residual_rms_nm[t] = residual_rms_m * 1e9
        self.strehl_k[t] = strehl
        if photons is not None:
            self.photons[t] = photons
        self.n += 1

    def to_dataset(self, attrs: dict | None = None, extra: dict | None = None) -> xr.Dataset:
        """The recorded frames as a Dataset (see the module docstring for the layout)."""
        n = self.n
        time = np.arange(n) / self.frame_rate
        coords = {
            "time": ("time", time, {"units": "s", "long_name": "time since the loop start"}),
            "band": ("band", list(self.band_names), {"long_name": "colour band of the MKID detector", "units": "1"}),
            "wavelength": ("band", self.band_wavelengths, {"units": "m", "long_name": "band centre wavelength"}),
            "mode": ("mode", np.arange(self.radial_order.size), {"units": "1", "long_name": "KL mode index, in order of decreasing turbulent variance"}),
            "radial_order": ("mode", self.radial_order, {"units": "1", "long_name": "radial order of the KL mode (the paper's mapping, docs/dm-and-modes.md)"}),
        }
        data = {
            "c_band": (("time", "band", "mode"), self.c_band[:n], {"units": "m", "long_name": "per-band modal coefficients"}),
            "c_poly": (("time", "mode"), self.c_poly[:n], {"units": "m", "long_name": "polychromatic modal coefficients"}),
            "commands": (("time", "mode"), self.commands[:n], {"units": "m", "long_name": "DM modal commands"}),
            "residual_rms_nm": (("time",), self.residual_rms_nm[:n], {"units": "nm", "long_name": "residual OPD rms over the pupil"}),
            "strehl_k": (("time",), self.strehl_k[:n], {"units": "1", "long_name": "Marechal Strehl at the metric wavelength"}),
        }
        if np.isfinite(self.photons[:n]).any():
            data["photons"] = (("time", "band"), self.photons[:n], {"units": "counts", "long_name": "detected photon counts per band in the frame"})
        ds = xr.Dataset(data, coords=coords, attrs={**FRAME_RATE_ATTRS, "frame_rate": self.frame_rate, **(attrs or {})})
        for name, value in (extra or {}).items():
            ds[name] = value
        return ds

    def save(self, path: str | Path, attrs: dict | None = None, extra: dict | None = None) -> xr.Dataset:
        """Write ``telemetry.nc`` atomically and return the Dataset."""
        ds = self.to_dataset(attrs, extra)
        save_dataset(ds, path)
        return ds


def load_telemetry(path: str | Path) -> xr.Dataset:
    """Open and validate telemetry (simulated or from an instrument).

    Raises
    ------
    TelemetryError
        Missing file, missing ``c_band`` or wrong dimensions, a ``time`` axis that is not
        increasing; the message names the file.
    """
    path = Path(path)
    if not path.exists():
        raise TelemetryError(f"{path}: file not found")
    try:
        ds = xr.load_dataset(path, engine="h5netcdf")
    except Exception as exc:  # noqa: BLE001 - any reader failure becomes one clear line
        raise TelemetryError(f"{path}: not a readable NetCDF/HDF5 telemetry file ({exc.__class__.__name__}: {exc})") from None
    for name in REQUIRED_VARIABLES:
        if name not in ds:
            raise TelemetryError(f"{path}: missing variable {name!r} (dims time, band, mode)")
    if ds["c_band"].dims != ("time", "band", "mode"):
        raise TelemetryError(f"{path}: c_band has dims {ds['c_band'].dims}, expected ('time', 'band', 'mode')")
    if "time" in ds.coords and ds.sizes["time"] > 1 and not np.all(np.diff(ds["time"].values) > 0):
        raise TelemetryError(f"{path}: time coordinate is not strictly increasing")
    if "wavelength" in ds.coords and ds.sizes["band"] > 1 and not np.all(np.diff(ds["wavelength"].values) > 0):
        raise TelemetryError(f"{path}: bands must be sorted by increasing wavelength")
    return ds
