"""``hil demo``: the whole story on the simulator."""

from __future__ import annotations

from pathlib import Path

from hil import validate as V


def add_parser(sub) -> None:
    d = sub.add_parser("demo", help="the whole story on the simulator, no hardware needed")
    d.add_argument(
        "--out",
        type=V.path,
        default="hil-demo-output",
        help="folder for the plots and recordings (created; its parent must exist; an existing one "
        "only when empty or a previous demo's)",
    )
    d.add_argument("--force", action="store_true", help="write into an --out folder of other files")
    d.add_argument("--seconds", type=V.seconds, default=4.0, help="length of each real-time run [s]")
    d.set_defaults(fn=main)


def main(a) -> int:
    from hil.demo import demo
    from hil.files import check_outputs

    # the demo's own folder, rewritten each time; never a folder of the user's own files
    check_outputs({"--out": a.out}, folders=("--out",), scratch=("--out",), owner="demo", force=a.force)
    demo(Path(a.out), seconds=a.seconds)
    return 0
