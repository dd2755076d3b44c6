"""The ``hil`` command: ``demo``, ``run``, ``sim``, ``tune``, ``identify``, ``convert``, ``diagnose``,
``monitor``, ``plot``.

One module per subcommand, each with ``add_parser(sub)`` and ``main(args) -> exit code``. Exit codes:
0 success, 1 a run stopped (a fault, a signal, an unexpected error), 2 bad input, each error in one
line. SIGINT, SIGTERM and SIGHUP are taken before anything heavy is imported, so a signal at any
moment stops the command through the same path (``hil.signals``); set ``HIL_DEBUG=1`` for a
traceback instead of the one-line error.
"""

from __future__ import annotations

import argparse
import errno
import importlib
import logging
import os
import sys

from hil.errors import BadInput, RunError
from hil.signals import STOP

COMMANDS = ("demo", "run", "sim", "tune", "learn", "identify", "convert", "diagnose", "monitor", "plot")

# a plain ValueError from a library call is the caller's bad value too (numpy, argparse types)
BAD_INPUT = (BadInput, ValueError, FileNotFoundError)


class Parser(argparse.ArgumentParser):
    """argparse with its usage errors in one line (exit code 2)."""

    def error(self, message: str):
        from hil.validate import one_line

        self.exit(2, f"{self.prog}: error: {one_line(message)} (see {self.prog} --help)\n")


MESSAGE_LIMIT = 1000  # characters of a one-line error the tool prints whole


def build_parser() -> argparse.ArgumentParser:
    p = Parser(prog="hil", description="Hysteresis-compensated piezo actuators over CAN")
    p.add_argument("-v", "--verbose", action="count", default=0, help="log what the library does (-vv: more)")
    sub = p.add_subparsers(dest="command", required=True)
    for name in COMMANDS:
        importlib.import_module(f"hil.cli.{name}").add_parser(sub)
    return p


def _say(text: str) -> None:
    try:
        print(text, file=sys.stderr)
    except (OSError, ValueError):  # the terminal is gone (SIGHUP) or stderr closed
        pass


def main(argv: list[str] | None = None) -> int:
    with STOP.installed():  # before the heavy imports: a signal during start-up is one line too
        try:
            return _main(argv)
        except RunError as exc:  # a signal before the command took over (Interrupted)
            from hil.validate import one_line

            _say(f"hil: {one_line(exc)}")
            return 1


def _keep_defaults(parser: argparse.ArgumentParser, a: argparse.Namespace) -> None:
    """Each option's default and first flag of the subcommand run, on ``a`` (``_defaults``,
    ``_flags``): what a path of a command that honours only some options refuses by name
    (``common.refuse_unused``)."""
    for act in parser._actions:  # noqa: SLF001 - argparse keeps its subparsers here only
        if isinstance(act, argparse._SubParsersAction):  # noqa: SLF001
            sub = act.choices.get(a.command)
            if sub is None:
                return
            a._defaults = {x.dest: x.default for x in sub._actions if x.option_strings}  # noqa: SLF001
            a._flags = {
                x.dest: max(x.option_strings, key=len)
                for x in sub._actions  # noqa: SLF001
                if x.option_strings and x.dest != "help"
            }
            return


def _main(argv: list[str] | None) -> int:
    from hil.validate import one_line

    try:
        parser = build_parser()
        a = parser.parse_args(argv)
    except SystemExit as exc:  # --help, or a usage error already printed in one line
        return exc.code if isinstance(exc.code, int) else 2
    _keep_defaults(parser, a)
    debug = bool(os.environ.get("HIL_DEBUG"))
    if a.verbose:
        logging.basicConfig(
            level=logging.DEBUG if a.verbose > 1 else logging.INFO,
            format="%(name)s: %(message)s",
            stream=sys.stderr,
        )
    try:
        code: int = a.fn(a)
        return code
    except BAD_INPUT as exc:
        if debug:
            raise
        # the tool's own messages whole (a path in one can be long); a library's cut (``one_line``)
        _say(f"hil {a.command}: error: {one_line(exc, MESSAGE_LIMIT)}")
        return 2
    except OSError as exc:  # an output that cannot be written, a disk that filled up
        if debug:
            raise
        if exc.errno in (errno.EIO, errno.EPIPE):  # the terminal went away (SIGHUP) or a closed pipe
            return 1
        where = f"{exc.filename}: " if getattr(exc, "filename", None) else ""
        _say(f"hil {a.command}: error: {where}{exc.strerror or one_line(exc)}")
        return 2
    except RunError as exc:
        if debug:
            raise
        _say(f"hil {a.command}: error: {one_line(exc, MESSAGE_LIMIT)}")
        return 1
    except KeyboardInterrupt:
        _say(f"hil {a.command}: interrupted")
        return 1
    except Exception as exc:  # noqa: BLE001 - never a traceback; the name says it was not planned
        if debug:
            raise
        _say(f"hil {a.command}: internal error: {type(exc).__name__}: {one_line(exc)}")
        return 1


if __name__ == "__main__":
    sys.exit(main())
