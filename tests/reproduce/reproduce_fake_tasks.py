"""Task of the fake sweep study of tests/reproduce (imported by the in-process dask worker)."""

CALLS = []
"""One entry per computed case, so a test can count what a reproduction recomputed."""


def square(config, params):
    CALLS.append(params["x"])
    return {"y": float(params["x"]) ** 2}
