"""Run one benchmark script with ``--json`` and store its output for the documentation.

    python docs/benchmarks/record.py scripts/bench_can.py [ARGS...]

writes ``docs/benchmarks/bench_can.json``: the command as run, the machine it ran on (CPU, cores,
memory, Python, the platform, the commit) and the script's JSON as printed (``result``). The site's
benchmark tables are rendered from these files at build time (``docs/hooks.py``), never by hand.
"""

from __future__ import annotations

import json
import os
import platform
import shlex
import subprocess
import sys
from pathlib import Path

HERE = Path(__file__).resolve().parent
REPO = HERE.parent.parent


def machine() -> dict[str, object]:
    """What the figures depend on: the CPU, its cores, the memory, Python, the kernel, the commit,
    and the load the machine had when the run started."""
    cpu = platform.processor() or platform.machine()
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    mem_gb = None
    try:
        kb = next(ln for ln in Path("/proc/meminfo").read_text().splitlines() if ln.startswith("MemTotal"))
        mem_gb = round(int(kb.split()[1]) / 2**20, 1)
    except (OSError, StopIteration, ValueError):
        pass
    commit = subprocess.run(
        ["git", "-C", str(REPO), "rev-parse", "--short", "HEAD"], capture_output=True, text=True
    ).stdout.strip()
    load = os.getloadavg()[0] if hasattr(os, "getloadavg") else None
    return {
        "cpu": cpu,
        "cores": os.cpu_count(),
        "memory_gb": mem_gb,
        "python": platform.python_version(),
        "platform": platform.platform(),
        "commit": commit or None,
        "load_average_1min": round(load, 2) if load is not None else None,  # other work on the machine
    }


def main(argv: list[str]) -> int:
    if not argv:
        print(__doc__.strip().splitlines()[2].strip(), file=sys.stderr)
        return 2
    script, *args = argv
    cmd = ["python", script, *args, "--json"]
    before = machine()  # the load before the run, not the run's own
    out = subprocess.run([sys.executable, script, *args, "--json"], cwd=REPO, capture_output=True, text=True)
    if out.returncode != 0:
        sys.stderr.write(out.stderr)
        return out.returncode
    doc = {"command": shlex.join(cmd), "machine": before, "result": json.loads(out.stdout)}
    target = HERE / (Path(script).stem + ".json")
    target.write_text(json.dumps(doc, indent=2) + "\n")
    print(f"wrote {target.relative_to(REPO)}", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
