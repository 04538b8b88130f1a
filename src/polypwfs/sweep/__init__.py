"""Parameter sweeps of closed loops on dask.distributed (see ``docs/sweeps.md``).

``run_sweep(spec, out, client=None)`` runs a YAML spec (grid x zip x repeats) on a
``LocalCluster`` or on the user's cluster: each sensor is built and calibrated once (and cached
on disk), every case writes ``out/cases/<case-id>.nc`` atomically as soon as it is done, a rerun
computes only the missing cases, and ``out/results.nc`` gathers them with the axes as dimensions.
"""

from .engine import TIMING_VARIABLES, assemble_results, run_sweep
from .spec import Case, SpecError, SweepSpec, expand_cases, load_spec

__all__ = ["run_sweep", "load_spec", "expand_cases", "assemble_results", "SweepSpec", "SpecError", "Case", "TIMING_VARIABLES"]
