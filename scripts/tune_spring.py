#!/usr/bin/env python
"""Procedure 1: tune the spring feedforward ``F = c`` in closed-loop experiments over CAN.

The same script runs on the simulator (default: the in-process virtual bus with a simulated node;
``--sim-model`` with one threshold at 0 is a linear spring) and on a rig (``--interface socketcan
--channel can0``). Options as ``hil tune spring``.
"""

import sys

from hil.cli import main

if __name__ == "__main__":
    sys.exit(main(["tune", "spring", *sys.argv[1:]]))
