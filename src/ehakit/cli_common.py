"""What every ``ehakit`` command shares: exit codes, the one error mapping, ``--rig``.

A leaf module (typer and the preset name only), so the subsystem commands can use it at
import time without importing ``ehakit.cli``, which registers them.

Exit codes (README "Exit status"):

- 0  success (warnings, if any, are printed and stored in the results)
- 1  a simulation diverged (``simulate``; the run's time and state are printed)
- 2  bad input: an option, parameter, file or output folder (one ``error: ...`` line)
- 3  internal error: a bug in ehakit (``EHAKIT_DEBUG=1`` shows the traceback)
- 130 interrupted (Ctrl-C); the line after ``error:`` says how to continue, if one can

A command body runs inside :func:`guarded` (decorator) or :func:`error_exit` (context
manager); nothing else catches exceptions to print them. Raise :class:`CliError` for an
input problem found in the command itself; library code raises
:class:`~ehakit.params.ParameterError` (or any ``ValueError``/``OSError``), which map to 2.
Call :func:`set_interrupt_hint` to say how to resume if the user presses Ctrl-C.
"""

from __future__ import annotations

import contextlib
import contextvars
import functools
import os
import shlex
import sys
from collections.abc import Callable, Iterator
from typing import Annotated, Any, TypeVar

import typer

from ehakit.params.presets import DEFAULT_RIG

#: Largest seed the commands take: runs keep their seed as a 64-bit integer (result tables).
MAX_SEED = 2**63 - 1
EXIT_OK = 0
EXIT_DIVERGED = 1
EXIT_BAD_INPUT = 2
EXIT_INTERNAL = 3
EXIT_INTERRUPTED = 130

RigOption = Annotated[
    str | None,
    typer.Option(
        "--rig",
        "--plant",
        metavar="PRESET|FILE",
        help=f"Truth rig: a preset name (see `ehakit list`) or a rig TOML file "
        f"(base = PRESET plus changes). Default: {DEFAULT_RIG}.",
        show_default=False,
    ),
]


class CliError(Exception):
    """A failure the user can fix; ``code`` is the exit status."""

    def __init__(self, message: str, code: int = EXIT_BAD_INPUT):
        super().__init__(message)
        self.code = code


_HINT: contextvars.ContextVar[Any] = contextvars.ContextVar("ehakit_hint", default=None)


def set_interrupt_hint(text: str | Callable[[], str | None] | None) -> None:
    """What to print after ``error: interrupted`` if Ctrl-C stops the current command
    (a callable is asked at that moment, e.g. to mention --resume only if there is a run)."""
    _HINT.set(text)


_ARGV: list[str] | None = None  # the arguments of this `ehakit` invocation (set by main)


def record_command_line(argv: list[str] | None) -> None:
    """Remember the arguments ``ehakit`` was started with (for :func:`resume_command`);
    ``None`` forgets them when the invocation ends."""
    global _ARGV
    _ARGV = None if argv is None else list(argv)


def resume_command(fallback: str, replace: dict[str, str] | None = None) -> str:
    """The command that continues this run: the user's own arguments (every option that
    fixes the run, e.g. tune's ``--variations``), ``--force`` dropped, ``--resume`` added,
    quoted for a shell; ``replace`` maps an option to a new value (``{"-c": "pid"}``).
    ``fallback`` (a full command) is used when the arguments are unknown (called as a
    library, not through :func:`ehakit.cli.main`)."""
    if _ARGV is None:
        return fallback
    replace = replace or {}
    args, it = [], iter(_ARGV)
    for a in it:
        opt, eq, _ = a.partition("=")
        if a == "--force":
            continue
        if opt in replace and eq:
            args.append(f"{opt}={replace[opt]}")
        elif a in replace:
            args += [a, replace[a]]
            next(it, None)
        else:
            args.append(a)
    if "--resume" not in args:
        args.append("--resume")
    return shlex.join(["ehakit", *args])


def typer_app(**options: Any) -> typer.Typer:
    """A ``typer.Typer`` for an ehakit command group, with the settings every group shares.

    Help text is plain (``rich_markup_mode=None``): rich markup would read the units in
    help strings, ``[s]``, ``[kg]``, ``[deg]``, ``[rad/s²]``, as style tags and delete them
    ("Length ."), and the rich layout shows a ``<bool>`` metavar on every flag.
    """
    defaults: dict[str, Any] = {
        "add_completion": False,
        "no_args_is_help": True,
        "pretty_exceptions_enable": False,
        "rich_markup_mode": None,
        "context_settings": {"help_option_names": ["-h", "--help"]},
    }
    return typer.Typer(**{**defaults, **options})


def progress_bar(*columns: Any, console: Any = None, **options: Any):
    """A rich ``Progress`` on stderr, shown only on a terminal: to a file or pipe it prints
    nothing (it used to leave its last state as a line before an ``error:`` line)."""
    from rich.console import Console
    from rich.progress import Progress

    console = console or Console(stderr=True, highlight=False)
    return Progress(*columns, console=console, disable=not console.is_terminal, **options)


def fail(message: str, code: int = EXIT_BAD_INPUT) -> typer.Exit:
    """Print ``error: <message>`` (one line) on stderr and return the ``typer.Exit`` to raise."""
    text = " ".join(str(message).split())
    print(f"error: {text}", file=sys.stderr, flush=True)
    return typer.Exit(code)


def exit_code(exc: BaseException) -> int:
    """The exit status of an exception raised by a command body."""
    if isinstance(exc, CliError):
        return exc.code
    if isinstance(exc, KeyboardInterrupt):
        return EXIT_INTERRUPTED
    sim = sys.modules.get("ehakit.sim.run")
    if sim is not None and isinstance(exc, sim.SimulationError):
        return EXIT_DIVERGED
    if isinstance(exc, (ValueError, OSError, KeyError)):
        return EXIT_BAD_INPUT
    return EXIT_INTERNAL


def _message(exc: BaseException) -> str:
    if isinstance(exc, KeyboardInterrupt):
        hint = _HINT.get()
        hint = hint() if callable(hint) else hint
        return "interrupted" + (f"; {hint}" if hint else "")
    if isinstance(exc, OSError) and exc.filename is not None and exc.strerror:
        return f"{exc.filename}: {exc.strerror}"
    if isinstance(exc, KeyError):  # str(KeyError) adds quotes; a sentence is shown as is
        text = str(exc.args[0]) if exc.args else ""
        return text if " " in text else f"unknown name {text!r}"
    if exit_code(exc) == EXIT_INTERNAL:
        return (
            f"internal error ({type(exc).__name__}: {exc}); set EHAKIT_DEBUG=1 to see the "
            "traceback, and please report it"
        )
    return str(exc) or type(exc).__name__


@contextlib.contextmanager
def error_exit() -> Iterator[None]:
    """Turn every exception of the block into one ``error: ...`` line and its exit code."""
    token = _HINT.set(None)
    try:
        yield
    except (typer.Exit, typer.Abort, SystemExit, typer.TyperException):
        raise  # exits and click's usage errors: typer (or ehakit.cli.main) reports them
    except BaseException as exc:
        if os.environ.get("EHAKIT_DEBUG") and exit_code(exc) == EXIT_INTERNAL:
            raise
        raise fail(_message(exc), exit_code(exc)) from None
    finally:
        _HINT.reset(token)


F = TypeVar("F", bound=Callable[..., Any])


def guarded(fn: F) -> F:
    """Decorator for a typer command: its body runs inside :func:`error_exit`."""

    @functools.wraps(fn)
    def wrapper(*args: Any, **kwargs: Any) -> Any:
        with error_exit():
            return fn(*args, **kwargs)

    return wrapper  # type: ignore[return-value]


def print_warnings(warnings: list[str]) -> None:
    """Print each warning as ``warning: ...`` on stderr (results files carry them too)."""
    for w in warnings:
        print(f"warning: {w}", file=sys.stderr, flush=True)


__all__ = [
    "EXIT_BAD_INPUT",
    "EXIT_DIVERGED",
    "EXIT_INTERNAL",
    "EXIT_INTERRUPTED",
    "EXIT_OK",
    "CliError",
    "RigOption",
    "error_exit",
    "exit_code",
    "fail",
    "guarded",
    "print_warnings",
    "progress_bar",
    "record_command_line",
    "resume_command",
    "set_interrupt_hint",
    "typer_app",
]
