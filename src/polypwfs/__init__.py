"""polypwfs: polychromatic pyramid wavefront sensing with MKID detectors.

End-to-end simulation of a single-conjugate AO loop with a modulated pyramid read by an
energy-resolving MKID array, polychromatic reconstruction and optical-gain tracking, after
Magniez et al., "Polychromatic pyramid wavefront sensor with MKID technology for high contrast
imaging" (RASTI).

The names in `__all__` are the public API, importable from the package itself
(`from polypwfs import build, run, load_preset`); each lives in the module named in
[`PUBLIC_NAMES`][polypwfs.PUBLIC_NAMES] and is imported on first use, so that `import polypwfs`
(and the `polypwfs` command's start-up) stays cheap. Everything else is reachable through its
module (`polypwfs.wfs.pyramid.Pyramid`).
"""

from __future__ import annotations

import importlib
from typing import TYPE_CHECKING, Any

__version__ = "0.1.0.dev0"

PUBLIC_NAMES: dict[str, str] = {
    # configuration
    "SystemConfig": "polypwfs.config",
    "ConfigError": "polypwfs.config",
    "load_preset": "polypwfs.config",
    "load_config": "polypwfs.config",
    "validate_config": "polypwfs.config",
    "list_presets": "polypwfs.config",
    # closed loop
    "AOSystem": "polypwfs.simulation.loop",
    "LoopResult": "polypwfs.simulation.loop",
    "build": "polypwfs.simulation.loop",
    "run": "polypwfs.simulation.loop",
    "load_telemetry": "polypwfs.simulation.telemetry",
    "TelemetryError": "polypwfs.simulation.telemetry",
    # optical gains
    "OpticalGainTracker": "polypwfs.optical_gain.tracking",
    "ratios_from_series": "polypwfs.optical_gain.tracking",
    "fit_r0": "polypwfs.optical_gain.tracking",
    "R0Fit": "polypwfs.optical_gain.tracking",
    "load_or_build_lut": "polypwfs.optical_gain.lut",
    # MKID photon tables
    "PhotonList": "polypwfs.wfs.photons",
    "BeamMap": "polypwfs.wfs.photons",
    "read_photon_table": "polypwfs.wfs.photons",
    "write_photon_table": "polypwfs.wfs.photons",
    "bin_photons": "polypwfs.wfs.photons",
    "bin_photon_file": "polypwfs.wfs.photons",
    "PhotonFileError": "polypwfs.wfs.photons",
    # sweeps and studies
    "run_sweep": "polypwfs.sweep",
    "load_spec": "polypwfs.sweep",
    "get_study": "polypwfs.studies",
    "list_studies": "polypwfs.studies",
}
"""Public name -> the module that defines it (the API reference documents it there)."""

__all__ = ["__version__", *PUBLIC_NAMES]

if TYPE_CHECKING:  # the static view of the lazy imports below, for type checkers and IDEs
    from .config import ConfigError, SystemConfig, list_presets, load_config, load_preset, validate_config
    from .optical_gain.lut import load_or_build_lut
    from .optical_gain.tracking import OpticalGainTracker, R0Fit, fit_r0, ratios_from_series
    from .simulation.loop import AOSystem, LoopResult, build, run
    from .simulation.telemetry import TelemetryError, load_telemetry
    from .studies import get_study, list_studies
    from .sweep import load_spec, run_sweep
    from .wfs.photons import (
        BeamMap,
        PhotonFileError,
        PhotonList,
        bin_photon_file,
        bin_photons,
        read_photon_table,
        write_photon_table,
    )


def __getattr__(name: str) -> Any:
    """Import a public name from its module on first use (PEP 562)."""
    module = PUBLIC_NAMES.get(name)
    if module is None:
        raise AttributeError(f"module 'polypwfs' has no attribute {name!r}")
    value = getattr(importlib.import_module(module), name)
    globals()[name] = value
    return value


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(__all__))
