import pytest

# A tiny demo-based sweep: 2 sensors (H; J+H) x 2 r0, 10 KL modes, 20 frames per case.
TINY_SET = {
    "source.magnitude": None,  # the demo preset is photon-noisy through the MKID; noise-free here
    "detector.kind": "ideal",
    "dm.n_modes": 10,
    "run.duration": "0.04 s",
    "run.settle_time": "0.01 s",
    "optical_gain.tracking": False,
    "optical_gain.compensation": False,
}


@pytest.fixture(scope="session")
def tiny_spec():
    return {
        "name": "tiny",
        "base": "demo",
        "set": dict(TINY_SET),
        "grid": {"pyramid.bands": [["H"], ["J", "H"]], "atmosphere.r0": ["8 cm", "16 cm"]},
        "save": ["summary", "psd"],
    }
