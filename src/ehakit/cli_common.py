"""What every ``ehakit`` command shares: exit codes, the error line and the ``--rig`` option.

A leaf module (typer and the preset name only), so the subsystem commands can use it at
import time without importing ``ehakit.cli``, which registers them.
"""

from __future__ import annotations

import sys
from typing import Annotated

import typer

from ehakit.params.presets import DEFAULT_RIG

EXIT_BAD_INPUT = 2
EXIT_DIVERGED = 1
EXIT_INTERNAL = 3

RigOption = Annotated[
    str | None,
    typer.Option(
        "--rig",
        "--plant",
        metavar="PRESET|FILE",
        help=f"Truth rig: a preset name (see `ehakit list`) or a rig TOML file. "
        f"Default: {DEFAULT_RIG}.",
        show_default=False,
    ),
]


def fail(message: str, code: int = EXIT_BAD_INPUT) -> typer.Exit:
    """Print ``error: <message>`` on stderr and return the ``typer.Exit`` to raise."""
    print(f"error: {message}", file=sys.stderr)
    return typer.Exit(code)
