"""Memory estimates (polypwfs.memory) against the measured peak RSS of small builds."""

from __future__ import annotations

import json
import os
import subprocess
import sys

import pytest

from polypwfs.config import load_preset
from polypwfs.memory import BASELINE, MemoryEstimate, available_memory, build_memory, check_memory, lut_memory

# Runs in a fresh interpreter: the anonymous resident memory (RssAnon: arrays, not the pages of
# the libraries, which the kernel drops and reloads under memory pressure) before the work, and
# its peak during the work, sampled every millisecond by a thread.
_MEASURE = """
import json, sys, threading, time
from polypwfs.config import load_preset
from polypwfs.memory import build_memory, lut_memory
from polypwfs.optical_gain.lut import build_lut
from polypwfs.simulation.loop import build
cfg = load_preset("demo").updated(**json.loads(sys.argv[2]))
def anon():
    return next(int(l.split()[1]) * 1024 for l in open("/proc/self/status") if l.startswith("RssAnon"))
before, peak, done = anon(), [0], threading.Event()
def sample():
    while not done.is_set():
        peak[0] = max(peak[0], anon()); time.sleep(0.001)
thread = threading.Thread(target=sample); thread.start()
if sys.argv[1] == "build":
    build(cfg); estimate = build_memory(cfg, run=False).total
else:
    build_lut(cfg, [0.05 + 0.01 * i for i in range(26)]); estimate = lut_memory(cfg, 26).total
done.set(); thread.join()
print(json.dumps({"measured": max(peak[0], anon()) - before, "estimate": estimate}))
"""

# glibc raises its mmap threshold after the first large free, after which freed arrays can stay
# resident by an amount that depends on thread timing. A fixed threshold returns every freed
# array to the OS, so the peak is the peak of the live arrays: the quantity the estimate counts.
_ALLOCATOR = {"MALLOC_MMAP_THRESHOLD_": "131072", "MALLOC_ARENA_MAX": "2"}


def _measure(kind: str, changes: dict) -> dict:
    env = {**os.environ, **_ALLOCATOR}
    out = subprocess.run(
        [sys.executable, "-c", _MEASURE, kind, json.dumps(changes)], capture_output=True, text=True, check=True, env=env
    )
    return json.loads(out.stdout.strip().splitlines()[-1])


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="reads /proc/self/status")
@pytest.mark.parametrize(
    "kind,changes",
    [
        ("build", {}),  # the demo system: 80 px pupil, 100 modes, 4 bands
        pytest.param("build", {"telescope.resolution": 120, "pyramid.n_pixels": 30, "dm.n_actuators": 31,
                               "dm.n_modes": 150, "pyramid.bands": ["J", "H"]}, marks=pytest.mark.slow),
        ("lut", {}),
    ],
)
def test_estimate_within_a_factor_2_of_the_measured_peak(kind, changes):
    """The documented formula (module docstring of polypwfs.memory) is within 2x of the peak RSS
    increase of the work it estimates; a wrong term (a missing factor N^2, a lost batch) fails this."""
    m = _measure(kind, changes)
    assert 0.5 <= m["estimate"] / m["measured"] <= 2.0, m


def test_estimate_scales_with_the_arrays_that_dominate():
    """KL FFT batch ~ L^2 ~ 4 N^2, modal maps ~ N^2 n_mode, LUT table ~ n_r0 (module docstring)."""
    cfg = load_preset("keck2-paper")
    big = cfg.updated(**{"telescope.resolution": 400})
    a, b = build_memory(cfg, run=False), build_memory(big, run=False)
    assert b.terms["modal maps"][0] == pytest.approx(4 * a.terms["modal maps"][0])
    assert lut_memory(cfg, 2000).terms["table"][0] == pytest.approx(1000 * lut_memory(cfg, 2).terms["table"][0])
    # the paper's 2000-frame run keeps 2 x 2000 x (4 x 6 x 500 + 8 x 6) bytes of telemetry
    assert build_memory(cfg).total >= 2 * 2000 * (4 * 6 * 500 + 8 * 6)


def test_refusal_names_the_field_the_estimate_and_the_memory():
    est = MemoryEstimate(30 * 1024**3, {"modal maps": (20 * 1024**3, ("telescope.resolution", "dm.n_modes")),
                                        "telemetry": (10 * 1024**3, ("run.duration",))})
    with pytest.raises(ValueError) as info:
        check_memory(est, "building the system", available=8 * 1024**3)
    msg = str(info.value)
    assert msg.startswith("telescope.resolution: building the system needs about 30.1 GiB")
    assert "modal maps 20.0 GiB" in msg and "8.0 GiB of memory available" in msg and "\n" not in msg
    check_memory(est, "building the system", available=int(est.total + BASELINE))  # exactly enough: accepted


def test_available_memory_is_read_from_the_machine():
    total = next(int(l.split()[1]) * 1024 for l in open("/proc/meminfo") if l.startswith("MemTotal"))
    assert 0 < available_memory() <= total
