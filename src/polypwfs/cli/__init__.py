"""The ``polypwfs`` command line (typer).

Each sub-module registers its commands on :data:`app` through a ``register(app)`` function, so
the command groups stay next to the code they drive.
"""

from __future__ import annotations

import typer

app = typer.Typer(
    name="polypwfs",
    help="Polychromatic pyramid wavefront sensor with an MKID detector: simulate, track optical gains, run studies.",
    no_args_is_help=True,
    add_completion=False,
    pretty_exceptions_enable=False,
)


def _register_all() -> None:
    from . import mkid, og, run, spectral, sweep

    for module in (run, spectral, mkid, og, sweep):
        module.register(app)


def main() -> None:
    """Entry point of the ``polypwfs`` console script."""
    _register_all()
    app()
