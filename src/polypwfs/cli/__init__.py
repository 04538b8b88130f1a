"""The ``polypwfs`` command line (typer).

Each sub-module registers its commands on :data:`app` through a ``register(app)`` function, so
the command groups stay next to the code they drive.

Errors at the edge: every refusal is one line on stderr, ``error: <what>: <why> (<allowed>)``,
and exit status 2, whether it comes from a command (:func:`fail`, :func:`flag_errors`) or from
click's own parsing (a missing argument, a bad option value, an unknown option: :class:`_OneLineGroup`).
Messages name the flag the user typed (``--r0``, ``--resolution``), never an internal argument.
"""

from __future__ import annotations

import errno
import os
import sys
from contextlib import contextmanager
from pathlib import Path
from typing import Iterator, Mapping, NoReturn

import typer
import typer.core

try:  # typer >= 0.22 vendors click as typer._click; older typer uses click itself
    from typer._click import exceptions as _usage
except ImportError:  # pragma: no cover - depends on the installed typer
    from click import exceptions as _usage  # type: ignore[no-redef]

__all__ = ["app", "main", "fail", "flag_errors", "check_output_dir", "check_output_file"]


def fail(message: object) -> NoReturn:
    """Print ``error: message`` as one line on stderr and exit with status 2."""
    text = " ".join(str(message).split())
    typer.echo(f"error: {text}", err=True)
    raise typer.Exit(code=2)


@contextmanager
def flag_errors(flags: Mapping[str, str], *, catch: tuple[type[BaseException], ...] = (ValueError,)) -> Iterator[None]:
    """Turn a library ``ValueError("name: why")`` into a one-line CLI error naming the flag.

    ``flags`` maps the names the library uses (``"start_m"``, ``"R0"``, ``"source.throughput"``)
    to the flags the user typed (``"--from"``, ``"--resolution"``, ``"--throughput"``); the
    leading ``name:`` of the message is replaced, other messages pass unchanged.
    """
    try:
        yield
    except catch as exc:
        text = str(exc)
        head, sep, rest = text.partition(": ")
        if sep and head in flags:
            text = f"{flags[head]}: {rest}"
        fail(text)


def _probe_dir(folder: Path) -> str | None:
    """Why ``folder`` cannot hold new files, or None. Creates it (and its parents) if needed."""
    try:
        folder.mkdir(parents=True, exist_ok=True)
    except FileExistsError:
        return "exists and is not a folder"
    except OSError as exc:
        return f"cannot be created ({exc.strerror or exc})"
    if not folder.is_dir():
        return "exists and is not a folder"
    probe = folder / f".polypwfs-write-test-{os.getpid()}"
    try:
        probe.write_bytes(b"")
        probe.unlink()
    except OSError as exc:
        return f"is not writable ({exc.strerror or exc})"
    return None


def check_output_dir(folder: Path, flag: str = "--out") -> Path:
    """Make sure the output folder exists and is writable, before any work; else :func:`fail`.

    A path that is an existing file, a folder that cannot be created (``/proc/x``), or one that
    is read-only is refused at once, so no simulation time is lost on an unwritable ``--out``.
    """
    folder = Path(folder)
    why = _probe_dir(folder)
    if why is not None:
        fail(f"{flag}: {str(folder)!r} {why}; give a writable folder")
    return folder


def check_output_file(path: Path, flag: str = "--out") -> Path:
    """Make sure a file can be written at ``path`` (atomically, next to it) before any work."""
    path = Path(path)
    if path.is_dir():
        fail(f"{flag}: {str(path)!r} is a folder; give a file name")
    why = _probe_dir(path.parent)
    if why is not None:
        fail(f"{flag}: cannot write {str(path)!r}: its folder {str(path.parent)!r} {why}")
    return path


class _OneLineGroup(typer.core.TyperGroup):
    """Typer's group with click's usage errors as one line on stderr (exit status 2)."""

    def main(self, args=None, prog_name=None, complete_var=None, standalone_mode=True, **extra):  # noqa: D401
        try:
            rv = super().main(args=args, prog_name=prog_name, complete_var=complete_var, standalone_mode=False, **extra)
        except _usage.NoArgsIsHelpError as exc:
            if not standalone_mode:
                raise
            typer.echo(exc.ctx.get_help() if exc.ctx else str(exc))
            sys.exit(0)
        except _usage.ClickException as exc:
            if not standalone_mode:
                raise
            where = f"{exc.ctx.command_path}: " if getattr(exc, "ctx", None) is not None else ""
            hint = f" (see {exc.ctx.command_path} --help)" if getattr(exc, "ctx", None) is not None else ""
            typer.echo(f"error: {where}{' '.join(exc.format_message().split())}{hint}", err=True)
            sys.exit(2 if isinstance(exc, _usage.UsageError) else exc.exit_code)
        except typer.Abort:
            if not standalone_mode:
                raise
            typer.echo("error: aborted", err=True)
            sys.exit(1)
        except MemoryError:
            if not standalone_mode:
                raise
            typer.echo(
                "error: out of memory; reduce the problem size (see the memory estimate in docs/architecture.md)",
                err=True,
            )
            sys.exit(2)
        except OSError as exc:
            if exc.errno != errno.EPIPE or not standalone_mode:
                raise
            sys.exit(1)
        if standalone_mode:
            sys.exit(rv if isinstance(rv, int) else 0)
        return rv


app = typer.Typer(
    name="polypwfs",
    help="Polychromatic pyramid wavefront sensor with an MKID detector: simulate, track optical gains, run studies.",
    no_args_is_help=True,
    add_completion=False,
    pretty_exceptions_enable=False,
    cls=_OneLineGroup,
)


def _register_all() -> None:
    from . import mkid, og, reproduce, run, spectral, sweep

    for module in (run, spectral, mkid, og, sweep, reproduce):
        module.register(app)


def main() -> None:
    """Entry point of the ``polypwfs`` console script.

    The command writes figures to files and never shows them, so matplotlib gets the Agg
    backend unless ``MPLBACKEND`` says otherwise (the library modules leave the choice to the
    user: a notebook keeps its inline figures).
    """
    os.environ.setdefault("MPLBACKEND", "Agg")
    _register_all()
    app()
