"""``hil demo``: the whole story on the simulator."""

from __future__ import annotations

from pathlib import Path


def add_parser(sub) -> None:
    d = sub.add_parser("demo", help="the whole story on the simulator, no hardware needed")
    d.add_argument("--out", default="hil-demo-output", help="folder for the plots and recordings")
    d.add_argument("--seconds", type=float, default=4.0, help="length of each real-time run [s]")
    d.set_defaults(fn=main)


def main(a) -> int:
    from hil.demo import demo

    demo(Path(a.out), seconds=a.seconds)
    return 0
