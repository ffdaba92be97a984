"""Entry point of `hexapod-ros`. Every module of this package that defines
`register(subparsers)` adds its subcommand(s); the subcommand stores its handler as `func`,
which gets the parsed arguments and returns the exit code.

No input ends in a Python traceback: `main()` is the net under every subcommand. A
`CommandError` or `ConfigError` is one line `hexapod-ros <command>: <message>` on stderr (exit 2,
or the error's code); Ctrl-C anywhere, start-up included, is one line and exit 130; the reader
of stdout going away (`| head`) ends quietly; anything else is a bug of ours, reported as one line
`hexapod-ros <command>: internal error: <type>: <text>` with exit 70 (EX_SOFTWARE). The specific
checks belong in the subcommands; this only guarantees the form of the failure.

A Ctrl-C while the interpreter itself starts, before this module runs (site-packages' .pth
hooks: the ROS wheels' bootstrapper, editable installs; 0.3-0.7 s on a loaded machine), is taken
by `scripts/00_hexapod_ros_interrupt.pth`, which the set-up puts first in the venv's
site-packages: one line, exit 130. Not covered: the first ~30 ms of the interpreter, before
site-packages are read, where Python's own handling applies (its traceback, or -SIGINT). A
Ctrl-C whose KeyboardInterrupt a library swallows is still noted (hexapod_ros/interrupts.py).
"""
from __future__ import annotations

import os
import signal
import sys

#: exit codes: a usage or input error, a bug of ours (sysexits EX_SOFTWARE), SIGINT (128 + 2)
EXIT_USAGE, EXIT_INTERNAL, EXIT_INTERRUPTED = 2, 70, 130


def _interrupted_while_loading(signum, frame) -> None:
    """Ctrl-C before main() runs, while this module's imports load: nothing to clean up yet."""
    try:
        os.write(2, b"hexapod-ros: interrupted\n")
    finally:
        os._exit(EXIT_INTERRUPTED)


# as the program (`hexapod-ros`, `python -m hexapod_ros.cli.main`), not when imported by a test
if __name__ == "__main__" or os.path.basename(sys.argv[0] if sys.argv else "") == "hexapod-ros":
    try:
        signal.signal(signal.SIGINT, _interrupted_while_loading)
        # the start-up hook may have blocked them across the ROS wheels' re-exec (scripts/env.sh)
        signal.pthread_sigmask(signal.SIG_UNBLOCK, {signal.SIGINT, signal.SIGTERM})
    except ValueError:  # not the main thread
        pass

import argparse  # noqa: E402  (after the handler: these imports are part of the start-up)

import hexapod_ros  # noqa: E402
from hexapod_ros.interrupts import forget_ctrl_c, note_ctrl_c  # noqa: E402

#: [characters] longest exception text of an internal-error line
MAX_TEXT = 500


def build_parser() -> argparse.ArgumentParser:
    import importlib
    import pkgutil

    from hexapod_ros import cli as _cli_package

    parser = argparse.ArgumentParser(
        prog="hexapod-ros",
        description="The 3-CPS/RPPS hexapod and its active surface: kinematics, drivers, surface, bags, analysis.",
    )
    parser.add_argument("--version", action="version", version=f"hexapod_ros {hexapod_ros.__version__}")
    subparsers = parser.add_subparsers(dest="command", metavar="COMMAND")
    for info in sorted(pkgutil.iter_modules(_cli_package.__path__), key=lambda m: m.name):
        if info.name in ("main", "common") or info.name.startswith("_"):
            continue
        module = importlib.import_module(f"{_cli_package.__name__}.{info.name}")
        register = getattr(module, "register", None)
        if register is not None:
            register(subparsers)
    return parser


def _command_name(args: argparse.Namespace | None) -> str:
    """'hexapod-ros', 'hexapod-ros ik', 'hexapod-ros bag info': what the user typed, for the message."""
    words = ["hexapod-ros"]
    if args is not None and getattr(args, "command", None):
        words.append(args.command)
        sub = getattr(args, f"{args.command}_command", None)
        if isinstance(sub, str):
            words.append(sub)
    return " ".join(words)


def _say(name: str, message: str) -> None:
    """One line on stderr; a closed stderr is not worth a traceback either."""
    if sys.stderr is None:  # started with stderr closed (print would fall back to stdout)
        return
    try:
        print(f"{name}: {' '.join(message.split())}", file=sys.stderr, flush=True)
    except (OSError, ValueError):
        pass


class StdoutError(Exception):
    """Writing the output failed (a full disk, an I/O error): the user's environment, not a bug."""


class _GuardedStdout:
    """sys.stdout, whose write errors other than a reader gone (EPIPE) become StdoutError, so that
    `> /dev/full` is one line 'cannot write to stdout: No space left on device', not an internal
    error: an OSError elsewhere (a file a command writes) stays what it is."""

    def __init__(self, stream):
        self._stream = stream

    def _guard(self, call, *args):
        try:
            return call(*args)
        except BrokenPipeError:
            raise
        except OSError as exc:
            raise StdoutError(f"cannot write to stdout: {exc.strerror or exc}") from None

    def write(self, text):
        return self._guard(self._stream.write, text)

    def flush(self):
        return self._guard(self._stream.flush)

    def __getattr__(self, name):
        return getattr(self._stream, name)


def _stdout_reader_gone() -> bool:
    """True when stdout is a pipe whose reading end is closed (POLLERR on the writing end)."""
    try:
        import select

        poller = select.poll()
        poller.register(sys.stdout.fileno(), select.POLLOUT)
        return any(events & (select.POLLERR | select.POLLHUP) for _, events in poller.poll(0))
    except (OSError, ValueError, AttributeError):
        return False


def _silence_stdout() -> None:
    """Point stdout at /dev/null so that the interpreter's final flush has nowhere to fail."""
    try:
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
    except (OSError, ValueError):
        pass


def _internal_error_text(exc: BaseException) -> str:
    text = " ".join(str(exc).split())
    if len(text) > MAX_TEXT:
        text = text[:MAX_TEXT] + "..."
    return f"internal error: {type(exc).__name__}: {text}" if text else f"internal error: {type(exc).__name__}"


def _user_error_code(exc: Exception) -> int | None:
    """The exit code of a user's error (CommandError, ConfigError), None for anything else."""
    try:
        from hexapod_ros.cli.common import CommandError
        from hexapod_ros.config_loading import ConfigError
    except Exception:  # the package itself is broken: everything is internal
        return None
    if isinstance(exc, CommandError):
        return exc.code
    if isinstance(exc, ConfigError):
        return EXIT_USAGE
    return None


class _CtrlC:
    """Our own SIGINT handler, for the time of main(): it raises KeyboardInterrupt as Python's does,
    and remembers that it did, because some libraries turn the KeyboardInterrupt into another
    exception (rclpy's import, as an ImportError) or shut down on SIGINT and fail afterwards: after
    a Ctrl-C, whatever ends the command is reported as the interruption it is. While the outcome
    is being reported (`calm()`), a second Ctrl-C only counts."""

    def __init__(self) -> None:
        self.seen = False
        self.raising = True
        self.previous = None
        self.installed = False

    def _handler(self, signum, frame) -> None:
        self.seen = True
        note_ctrl_c()  # kept even if a library swallows the KeyboardInterrupt (hexapod_ros/interrupts.py)
        if self.raising:
            raise KeyboardInterrupt

    def install(self) -> None:
        import threading

        if threading.current_thread() is threading.main_thread():
            self.previous = signal.signal(signal.SIGINT, self._handler)
            self.installed = True

    def calm(self) -> None:
        self.raising = False

    def uninstall(self, process_is_ending: bool) -> None:
        """Put back the previous handler; at the end of the process the default one, so that a
        Ctrl-C in the interpreter's shutdown (an exit handler) ends it without a traceback."""
        if self.installed:
            signal.signal(signal.SIGINT, signal.SIG_DFL if process_is_ending else self.previous)


def _guess_command(argv: list[str] | None) -> argparse.Namespace | None:
    """Before the arguments are parsed, the command is the first word that is not an option."""
    words = sys.argv[1:] if argv is None else argv
    command = next((w for w in words if not w.startswith("-")), None)
    return argparse.Namespace(command=command) if command else None


def main(argv: list[str] | None = None) -> int:
    """Run `hexapod-ros ARGV` (default: the process's own arguments); returns the exit code."""
    ctrl_c = _CtrlC()
    ctrl_c.install()
    args = _guess_command(argv)
    if argv is None and sys.stdout is not None:  # as the program only: tests capture stdout their way
        sys.stdout = _GuardedStdout(sys.stdout)
    try:
        parser = build_parser()
        args = parser.parse_args(argv)
        if not getattr(args, "func", None):
            parser.print_help()
            return EXIT_USAGE
        code = int(args.func(args) or 0)
        if sys.stdout is not None:  # None: started with stdout closed (`>&-`), print wrote nothing
            sys.stdout.flush()  # a reader gone is found here, inside the net, not in the interpreter's exit
        return code
    except KeyboardInterrupt:
        ctrl_c.calm()
        _say(_command_name(args), "interrupted")
        return EXIT_INTERRUPTED
    except BrokenPipeError as exc:
        ctrl_c.calm()
        if _stdout_reader_gone():
            # the reader went away (`| head`): not an error of ours
            _silence_stdout()
            return 0
        _say(_command_name(args), "interrupted" if ctrl_c.seen else _internal_error_text(exc))
        return EXIT_INTERRUPTED if ctrl_c.seen else EXIT_INTERNAL
    except StdoutError as exc:
        ctrl_c.calm()
        _silence_stdout()  # the interpreter's final flush would fail the same way
        _say(_command_name(args), str(exc))
        return 1
    except Exception as exc:
        ctrl_c.calm()
        code = _user_error_code(exc)
        if code is not None:
            _say(_command_name(args), str(exc))
            return code
        if ctrl_c.seen:  # the exception is how a library reacted to the Ctrl-C
            _say(_command_name(args), "interrupted")
            return EXIT_INTERRUPTED
        _say(_command_name(args), _internal_error_text(exc))
        return EXIT_INTERNAL
    finally:
        ctrl_c.uninstall(process_is_ending=argv is None)
        forget_ctrl_c()


if __name__ == "__main__":
    sys.exit(main())
