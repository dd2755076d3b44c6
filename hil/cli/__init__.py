"""The ``hil`` command: ``demo``, ``run``, ``sim``, ``tune``, ``identify``, ``convert``, ``diagnose``,
``monitor``, ``plot``.

One module per subcommand, each with ``add_parser(sub)`` and ``main(args) -> exit code``. Exit codes:
0 success, 1 a run stopped on a fault, 2 bad input, each error in one line.
"""

from __future__ import annotations

import argparse
import logging
import sys

from hil.cli import convert, demo, diagnose, identify, monitor, plot, run, sim, tune
from hil.errors import BadInput, RunError

COMMANDS = (demo, run, sim, tune, identify, convert, diagnose, monitor, plot)

# a plain ValueError from a library call is the caller's bad value too (numpy, argparse types)
BAD_INPUT = (BadInput, ValueError, FileNotFoundError)


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="hil", description="Hysteresis-compensated piezo actuators over CAN")
    p.add_argument("-v", "--verbose", action="count", default=0, help="log what the library does (-vv: more)")
    sub = p.add_subparsers(dest="command", required=True)
    for mod in COMMANDS:
        mod.add_parser(sub)
    return p


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    a = parser.parse_args(argv)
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
        print(f"hil {a.command}: error: {exc}", file=sys.stderr)
        return 2
    except RunError as exc:
        print(f"hil {a.command}: error: {exc}", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        print(f"hil {a.command}: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
