"""What every console script shares: logging to stderr and the one way errors are shown."""

from __future__ import annotations

import logging
import sys
import warnings

import typer


def setup_logging(verbose: bool = False, quiet_level: int = logging.INFO) -> None:
    """Logs go to stderr (stdout is for results and ``--json``)."""
    logging.basicConfig(
        level=logging.DEBUG if verbose else quiet_level,
        stream=sys.stderr,
        format="%(levelname)s %(message)s",
    )
    warnings.filterwarnings("ignore", category=UserWarning, module="sapien")
    logging.getLogger("matplotlib").setLevel(logging.WARNING)


def fail(e: Exception) -> None:
    """Print ``error: ...`` in red on stderr and exit with status 2."""
    typer.secho(f"error: {e}", fg="red", err=True)
    raise typer.Exit(2)


def user_errors(fn):
    """Decorate a command: bad input (a :class:`SimError`) ends it with one red line and
    exit code 2, also where the app is called without :func:`run_app` (tests' CliRunner)."""
    import functools

    from sim.errors import SimError

    @functools.wraps(fn)
    def wrapper(*args, **kwargs):
        try:
            return fn(*args, **kwargs)
        except SimError as e:
            fail(e)

    return wrapper


def run_app(app: typer.Typer) -> None:
    """Run a console script; user errors that escape a command end in one line, not a
    traceback: a :class:`SimError` (bad input, settings, files) or an ``OSError`` from the
    file system (permission denied, disk full, a file where a folder was expected)."""
    from sim.errors import SimError

    try:
        app(standalone_mode=True)
    except SimError as e:
        typer.secho(f"error: {e}", fg="red", err=True)
        sys.exit(2)
    except OSError as e:
        where = f" {e.filename}" if getattr(e, "filename", None) else ""
        typer.secho(f"error:{where}: {e.strerror or e}", fg="red", err=True)
        sys.exit(2)
