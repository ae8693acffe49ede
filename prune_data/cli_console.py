"""The consoles and the error handling shared by the ``prune-data`` and ``prune-eval`` command lines.

Every error reaches a user as one line on stderr:

- an error the toolchain raises on purpose (:class:`~prune_data.errors.PruneError`) and a
  usage error (an unknown option, a bad choice, a value of the wrong type): ``error: ...``,
  exit code 1;
- anything else is an internal error: ``internal error: ...`` with the path of a log file
  that holds the traceback, exit code 2;
- Ctrl-C: ``interrupted``, exit code 130.

Usage::

    app = typer.Typer(cls=OneLineErrors)
    from prune_data.cli_console import err, fail, out
"""

from __future__ import annotations

import os
import sys
import time
import traceback
from pathlib import Path
from typing import Any

import typer
import typer.core
from rich.console import Console
from rich.markup import escape

from prune_data.errors import PruneError

# a message is one line whatever the terminal's width: scripts read it, and rich would wrap a long
# path onto the next line (tables still fit the width)
out = Console(soft_wrap=True)
err = Console(stderr=True, soft_wrap=True)

# typer raises the exceptions of the click it runs on (its own copy in recent versions)
_clicks = sys.modules[typer.BadParameter.__module__]
UsageError, ClickException, Abort = _clicks.UsageError, _clicks.ClickException, typer.Abort

EXIT_ERROR = 1
EXIT_INTERNAL = 2
EXIT_INTERRUPTED = 130


def state_dir() -> Path:
    """The toolchain's own folder for caches and logs: ``$PRUNE_CACHE`` or ``~/.cache/prune-toolchain``."""
    return Path(os.environ.get("PRUNE_CACHE", Path.home() / ".cache" / "prune-toolchain"))


def _say(prefix: str, text: str) -> None:
    # one line: a message from a foreign library may hold newlines
    line = escape(" ".join(str(text).split()))
    err.print(f"[bold red]{prefix}[/] {line}", highlight=False)


def fail(exc: Exception | str) -> None:
    """Print one red line on stderr and exit 1."""
    _say("error:", str(exc))
    raise typer.Exit(EXIT_ERROR)


def write_crash_log(exc: BaseException, argv: list[str]) -> Path | None:
    """Write the traceback of an internal error to ``state_dir()/logs/``; its path, or None if that fails."""
    text = "".join(traceback.format_exception(type(exc), exc, exc.__traceback__))
    name = f"crash-{time.strftime('%Y%m%d-%H%M%S')}-{os.getpid()}.log"
    for folder in (state_dir() / "logs", Path(os.environ.get("TMPDIR", "/tmp"))):
        try:
            folder.mkdir(parents=True, exist_ok=True)
            path = folder / name
            path.write_text(f"command: {' '.join(argv)}\n\n{text}")
            return path
        except OSError:
            continue
    return None


def _usage_line(exc: UsageError) -> str:
    where = exc.ctx.command_path if exc.ctx is not None else ""
    hint = f" (see {where} --help)" if where else ""
    return f"{where + ': ' if where else ''}{exc.format_message()}{hint}"


class OneLineErrors(typer.core.TyperGroup):
    """A Typer group whose every error is one line: exit 1 for the user's, 2 for internal ones."""

    def main(self, args: Any = None, prog_name: str | None = None, complete_var: str | None = None,
             standalone_mode: bool = True, **extra: Any) -> Any:
        argv = [prog_name or self.name or "", *(sys.argv[1:] if args is None else list(args))]
        try:
            rv = super().main(args=args, prog_name=prog_name, complete_var=complete_var,
                              standalone_mode=False, **extra)
            code = rv if isinstance(rv, int) else 0
        except UsageError as exc:
            _say("error:", _usage_line(exc))
            code = EXIT_ERROR
        except PruneError as exc:
            _say("error:", str(exc))
            code = EXIT_ERROR
        except (Abort, KeyboardInterrupt):
            _say("error:", "interrupted")
            code = EXIT_INTERRUPTED
        except ClickException as exc:
            _say("error:", exc.format_message())
            code = EXIT_ERROR
        except Exception as exc:  # noqa: BLE001 - the last line of defence: no traceback reaches a user
            log = write_crash_log(exc, argv)
            where = f"the traceback is in {log}" if log else "no log could be written"
            _say("internal error:", f"{type(exc).__name__}: {exc} ({where}; please report it)")
            code = EXIT_INTERNAL
        if standalone_mode:
            sys.exit(code)
        return code
