"""Step-hook factories the sweep tests name in ``hooks.step`` (imported on the dask workers
through PYTHONPATH): one case kills its worker process once, one case raises."""

import os
import signal
from pathlib import Path


def faulty(system, coords):
    gain = coords["control.gain"]
    marker = Path(os.environ["POLYPWFS_TEST_MARKER"])
    if gain == 0.4 and not marker.exists():
        marker.write_text(str(os.getpid()))
        os.kill(os.getpid(), signal.SIGKILL)  # the worker dies mid-case, once
    if gain == 0.5:
        raise ValueError("this case fails on purpose\nsecond line that must not be reported")
    return None
