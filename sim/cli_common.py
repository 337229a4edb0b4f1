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
