"""Packages of the distribution: ``hil*`` and ``firmware_sim*`` as found, plus the repository's
``dbc/`` (the one copy of the frame contract) shipped inside it as ``hil.dbc``. Everything else is
in pyproject.toml."""

from setuptools import find_packages, setup

setup(
    packages=[*find_packages(include=["hil", "hil.*", "firmware_sim", "firmware_sim.*"]), "hil.dbc"],
    package_dir={"hil.dbc": "dbc"},
)
