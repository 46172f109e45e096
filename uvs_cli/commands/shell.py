"""The ``uvs`` app that every command registers on, and how a command ends (SPEC §6). Every
command parses its options, calls one entry point of the library and prints the result; no
mathematics here.

Exit codes: 0 success; 1 a check failed (``diff``, ``calibrate-bounds --check``, ``replay`` or
``batch`` below ``--min-valid``); 2 bad usage or
bad input (a ``UvsError``: one line ``uvs: <file>: <key>: <problem>`` on stderr, no traceback);
3 an unexpected exception, i.e. a bug in uvs (one line naming it; ``--debug`` shows the traceback),
or a pool worker killed (WorkerDied, one line saying so);
130 interrupted (Ctrl-C), 143 terminated (SIGTERM); either way no partial output is left. 141 when
the reader of stdout left early (``uvs ... | head``).

Library modules are imported inside the commands, so that e.g. ``uvs calibrate-bounds`` starts
fast and never needs OpenCV or the log readers.
"""

from __future__ import annotations

import atexit
import functools
import gc
import os
import re
import sys
import traceback
from functools import lru_cache
from typing import TYPE_CHECKING, Any, Callable, NoReturn

import typer

if TYPE_CHECKING:   # rich is imported when something is printed, not before every command's work
    from rich.console import Console

from uvs_cli.version import __version__
from uvs_cli.errors import UvsError, WorkerDied, interrupt_in
from uvs_cli.workers import WORKER_ENV

# One BLAS thread in every process of the command, before anything imports numpy: uvs's
# parallelism is its processes (workers forked from this one inherit its BLAS), its matrices are
# small, and OpenBLAS's own threads only spin on the cores the workers need (a 900-frame replay
# spent 4 % more CPU with them). A variable the user set is kept.
for _name, _value in WORKER_ENV.items():
    os.environ.setdefault(_name, _value)

EXIT_CHECK_FAILED = 1
EXIT_BAD_INPUT = 2
EXIT_INTERNAL = 3
EXIT_INTERRUPTED = 130
EXIT_TERMINATED = 143  # 128 + SIGTERM, as a shell reports a process the signal killed
EXIT_BROKEN_PIPE = 141  # 128 + SIGPIPE


class Terminated(KeyboardInterrupt):
    """SIGTERM (a CI job cancelled, `timeout`, `docker stop`), raised in the main thread. A
    KeyboardInterrupt, so that it takes Ctrl-C's path everywhere: pools stopped, temporary
    output deleted, no traceback."""


_SIGTERM_SEEN = False
# Set by run(), the `uvs` console script: this process has run no OpenCV yet, so replay's workers
# may be forked from it (workers.fork_is_safe still checks). Not for the commands called inside a
# process of the caller's own (a test runner, a notebook): OpenCV's threads may have started
# there before uvs_cli.workers took its count of them, and a child forked then hangs in OpenCV.
_FRESH_PROCESS = False


def fresh_process() -> bool:
    """Whether this process is the `uvs` console script's own, which has run no OpenCV yet."""
    return _FRESH_PROCESS


def _on_sigterm(signum: int, frame: Any) -> None:
    global _SIGTERM_SEEN
    _SIGTERM_SEEN = True  # for run(): typer turns an interrupt while it parses into exit 130
    raise Terminated()

app = typer.Typer(
    name="uvs",
    help=(
        "Robust adaptive uncalibrated visual servoing (Hu, MacKunis, Gans, Dixon) replayed "
        "offline over MCAP / ROS 1 / ROS 2 image logs.\n\n"
        "Exit codes: 0 ok, 1 a check failed (diff, --check, a replay or batch with too few valid "
        "frames: --min-valid, or a camera estimate outside the bounds: --strict-bounds; a batch log that "
        "damage cost messages), 2 bad usage or input, "
        "3 internal error (a bug: rerun with --debug and report the traceback) or a worker killed, "
        "130 interrupted, 141 stdout closed early, 143 terminated."
    ),
    add_completion=False,
    rich_markup_mode=None,  # help texts hold literal brackets ([plot], [default: ...])
    no_args_is_help=True,
    pretty_exceptions_show_locals=False,
    context_settings={"help_option_names": ["-h", "--help"]},
)


def _stdout_gone() -> NoReturn:
    """The reader of our output left (`uvs ... | head`): stop quietly with 141, as a process
    the SIGPIPE killed, not rich's 1, which would read as "a check failed"."""
    devnull = os.open(os.devnull, os.O_WRONLY)
    os.dup2(devnull, sys.stdout.fileno())  # so that the interpreter's final flush fails no more
    raise SystemExit(EXIT_BROKEN_PIPE)


@lru_cache(maxsize=1)
def _console_class() -> type:
    from rich.console import Console

    class _Console(Console):
        def on_broken_pipe(self) -> None:
            self.quiet = True
            _stdout_gone()

    return _Console


def console(stderr: bool = False) -> "Console":
    # A fixed width off a terminal keeps tables readable in CI logs and pipes.
    stream = sys.stderr if stderr else sys.stdout
    console_class: Any = _console_class()
    return console_class(file=stream, width=None if stream.isatty() else 120, soft_wrap=True)


# Set by the app callback, which runs first on every invocation (also under CliRunner).
_STATE = {"debug": False}


def debug() -> bool:
    return bool(_STATE["debug"])




def one_line(text: str) -> str:
    """One line, the files under the working folder named from it: a config's path as the user
    gave it and the files it names (held absolute inside) then read alike."""
    line = " ".join(str(text).split())
    here = os.getcwd().rstrip(os.sep) + os.sep
    if len(here) > 1:
        line = re.sub(r"(^|[\s(\[\"'])" + re.escape(here), r"\1", line)
    return line


def fail(message: str, code: int = EXIT_BAD_INPUT) -> typer.Exit:
    typer.echo(f"uvs: {one_line(message)}", err=True)
    return typer.Exit(code)


def _is_a(exc: BaseException, name: str) -> bool:
    """Whether ``exc`` is one of click's ``name`` exceptions: by name, since typer may bring
    click's classes with it (a vendored copy) or use click's own."""
    return any(c.__name__ == name for c in type(exc).__mro__)


def _usage_line(exc: Any) -> None:
    """A usage error (a bad option value, a missing argument, an unknown command) in one line,
    as any other bad input is told: what is wrong, and where the help is."""
    ctx = getattr(exc, "ctx", None)
    sub = f"{ctx.info_name}: " if ctx is not None and ctx.parent is not None else ""
    msg = str(exc.format_message()).strip().rstrip(".")
    msg = msg[:1].lower() + msg[1:]
    where = f"{ctx.command_path} -h" if ctx is not None else "uvs -h"
    typer.echo(f"uvs: {sub}{one_line(msg)} (see {where})", err=True)


def invoke() -> int:
    """The command line parsed and run; its exit code. The parser's own errors are told here,
    a usage error in one line (exit 2)."""
    try:
        code = app(standalone_mode=False, prog_name="uvs")
    except Exception as exc:  # noqa: BLE001 - click's, by name (see _is_a)
        if _is_a(exc, "NoArgsIsHelpError"):      # `uvs` or `uvs rig` alone: the help
            exc.show()         # type: ignore[attr-defined]
            return int(getattr(exc, "exit_code", EXIT_BAD_INPUT))
        if _is_a(exc, "UsageError"):
            _usage_line(exc)
            return int(getattr(exc, "exit_code", EXIT_BAD_INPUT))
        if _is_a(exc, "ClickException"):
            exc.show()         # type: ignore[attr-defined]
            return int(getattr(exc, "exit_code", 1))
        if _is_a(exc, "Abort"):
            typer.echo("Aborted!", err=True)
            return 1
        raise
    return code if isinstance(code, int) else 0


def _traceback() -> None:
    """Under --debug, the traceback of the exception being handled, on stderr."""
    if debug():
        traceback.print_exc(file=sys.stderr)


def errors(func: Callable[..., Any]) -> Callable[..., Any]:
    """Map UvsError to exit 2 and anything unexpected to exit 3, one line each; --debug prints
    the traceback first, with the same exit code (a script's checks must not change with it)."""

    @functools.wraps(func)
    def wrapper(*args: Any, **kwargs: Any) -> Any:
        try:
            return func(*args, **kwargs)
        except (typer.Exit, typer.Abort, typer.TyperException):
            raise
        except BrokenPipeError:  # typer.echo, where rich's console is not the writer
            _stdout_gone()
        except UvsError as exc:
            _traceback()
            raise fail(getattr(exc, "cli_message", None) or str(exc)) from None
        except KeyboardInterrupt as exc:
            # writers have already removed their temporary files; 130 = killed by SIGINT, not
            # click's "Aborted!" with exit 1, which would read as "a check failed"
            _traceback()
            raise fail(*_interrupted(exc)) from None
        except WorkerDied as exc:  # not a bug of ours to show a traceback of: say what happened
            _traceback()
            raise fail(str(exc), EXIT_INTERNAL) from None
        except Exception as exc:  # a bug: say so in one line, keep the traceback for --debug
            if interrupt_in(exc) is not None:   # an interrupt Python wrapped (a class being built)
                raise fail(*_interrupted(interrupt_in(exc))) from None
            _traceback()
            raise fail(
                f"internal error: {type(exc).__name__}: {exc}"
                + ("" if debug() else " (run with --debug for the traceback)"),
                EXIT_INTERNAL,
            ) from None

    return wrapper


def _before_a_command(exc: KeyboardInterrupt) -> int:
    """An interrupt before a command runs (while the parser builds it and imports its modules):
    its own handler (errors) is not there yet; nothing was written, nothing started. Said in one
    line; the exit code."""
    word = "terminated" if isinstance(exc, Terminated) else "interrupted"
    print(f"uvs: {word}", file=sys.stderr)
    return EXIT_TERMINATED if isinstance(exc, Terminated) else EXIT_INTERRUPTED


def _interrupted(exc: KeyboardInterrupt) -> tuple[str, int]:
    """The one line and exit code of an interrupt: with the output it left unwritten, which the
    writer (or the replay) noted on it."""
    word, code = ("terminated", EXIT_TERMINATED) if isinstance(exc, Terminated) \
        else ("interrupted", EXIT_INTERRUPTED)
    what = "; ".join(getattr(exc, "__notes__", ()))
    return (f"{word}: {what}" if what else word), code


def _version(value: bool) -> None:
    if value:
        typer.echo(f"uvs {__version__}")
        raise typer.Exit()


@app.callback()
def main(
    ctx: typer.Context,
    debug: bool = typer.Option(
        False, "--debug", envvar="UVS_DEBUG", help="Show the traceback before the one-line message (the exit code stays the same)."
    ),
    version: bool = typer.Option(
        False, "--version", callback=_version, is_eager=True, help="Print the version and exit."
    ),
) -> None:
    _STATE["debug"] = debug
    ctx.obj = {"debug": debug}



def run() -> None:
    """The `uvs` console script. SIGTERM is handled as Ctrl-C is (exit 143). After either (the
    work already cleaned up) it leaves with os._exit: a normal interpreter exit joins the worker
    pool's threads, which a worker terminated mid-result can wedge forever."""
    import signal

    global _FRESH_PROCESS
    _FRESH_PROCESS = True
    signal.signal(signal.SIGTERM, _on_sigterm)
    # the last thing the process does: the interpreter's final collection then skips every
    # object alive (numpy's, OpenCV's, the type stores'), which the OS reclaims anyway; it took
    # 0.075 of the 0.1 s a replay spent exiting, a tenth of a 90-frame replay
    atexit.register(gc.freeze)
    # --debug is the command's, but users type it after the subcommand too (`uvs replay ...
    # --debug`), where the parser would refuse it: it is taken wherever it stands
    if "--debug" in sys.argv[2:]:
        sys.argv = [sys.argv[0], "--debug"] + [a for a in sys.argv[1:] if a != "--debug"]
    try:
        try:
            code = invoke()
        except KeyboardInterrupt as exc:
            code = _before_a_command(exc)
        except Exception as exc:    # an interrupt Python wrapped, while a class was being built
            stop = interrupt_in(exc)
            if stop is None:
                raise
            code = _before_a_command(stop)
        raise SystemExit(code)
    except SystemExit as exc:
        if exc.code in (EXIT_INTERRUPTED, EXIT_TERMINATED):
            from uvs_cli.workers import release_semaphores

            release_semaphores()
            if _SIGTERM_SEEN and exc.code == EXIT_INTERRUPTED:
                print("uvs: terminated", file=sys.stderr)
            sys.stdout.flush()
            sys.stderr.flush()
            os._exit(EXIT_TERMINATED if _SIGTERM_SEEN else exc.code)
        raise
