"""The wheel runs on its own: built from the repository's files, installed into a fresh venv, and
``hil run`` from a folder outside the repository finds the DBC shipped inside it."""

import os
import shutil
import subprocess
import sys
import sysconfig
import tomllib
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
SKIP = {
    ".venv",
    "venv",
    ".git",
    "build",
    "dist",
    "__pycache__",
    ".pytest_cache",
    ".ruff_cache",
    ".hypothesis",
}


def _sources(dest: Path) -> Path:
    """A copy of the source tree (no venv, no build output), so the build leaves the repo as it is."""
    shutil.copytree(
        ROOT, dest, ignore=lambda d, names: [n for n in names if n in SKIP or n.endswith(".egg-info")]
    )
    return dest


def _clean_env() -> dict:
    env = {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH", "PIEZO_HIL_DBC", "VIRTUAL_ENV")}
    env["PYTHONNOUSERSITE"] = "1"
    return env


@pytest.mark.slow
def test_wheel_installs_and_runs_outside_the_repository(tmp_path):
    src = _sources(tmp_path / "src")
    dist = tmp_path / "dist"
    pip = [sys.executable, "-m", "pip", "--disable-pip-version-check", "-q"]
    build = [*pip, "wheel", "--no-deps", "--no-build-isolation", "-w", str(dist), str(src)]
    subprocess.run(build, check=True, env=_clean_env(), capture_output=True)
    (wheel,) = dist.glob("piezo_hil-*.whl")

    venv = tmp_path / "venv"
    subprocess.run([sys.executable, "-m", "venv", "--without-pip", str(venv)], check=True)
    py = venv / "bin" / "python"
    subprocess.run(
        [*pip, "--python", str(py), "install", "--no-deps", str(wheel)], check=True, env=_clean_env()
    )
    # the dependencies come from this interpreter's site-packages, appended after the venv's own
    # (a path in a .pth file does not run that folder's .pth files: the editable install stays out)
    site = Path(
        subprocess.run(
            [str(py), "-c", "import sysconfig; print(sysconfig.get_paths()['purelib'])"],
            check=True,
            capture_output=True,
            text=True,
        ).stdout.strip()
    )
    (site / "deps.pth").write_text(sysconfig.get_paths()["purelib"] + "\n")

    away = tmp_path / "elsewhere"
    away.mkdir()
    where = subprocess.run(
        [
            str(py),
            "-c",
            "import hil, hil.protocol as P; print(hil.__file__); print(P.dbc_path()); print(hil.__version__)",
        ],
        cwd=away,
        env=_clean_env(),
        check=True,
        capture_output=True,
        text=True,
    ).stdout.split()
    assert all(Path(p).is_relative_to(venv) for p in where[:2]), where
    assert Path(where[1]).is_file(), f"the DBC is not in the wheel: {where[1]}"
    assert where[2] == tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]["version"]
    assert (Path(where[0]).parent / "py.typed").is_file()

    res = subprocess.run(
        [
            str(venv / "bin" / "hil"),
            "run",
            "--duration",
            "0.5",
            "--record",
            "run.csv",
            "--interface",
            "virtual",
        ],
        cwd=away,
        env=_clean_env(),
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert res.returncode == 0, res.stderr
    assert "500 ticks" in res.stdout
    assert len((away / "run.csv").read_text().splitlines()) == 501  # header + one row per tick
