#!/usr/bin/env python
"""Procedure 2: tune the hysteresis feedforward weights in closed-loop experiments over CAN.

The same script runs on the simulator (default: the in-process virtual bus with a simulated node)
and on a rig (``--interface socketcan --channel can0``). Options as ``hil tune hysteresis``.
"""

import sys

from hil.cli import main

if __name__ == "__main__":
    sys.exit(main(["tune", "hysteresis", *sys.argv[1:]]))
