"""piezo-hil: hysteresis-compensated piezo actuators over CAN."""

from importlib import metadata

try:  # the one copy of the version is pyproject.toml's, read from the installed metadata
    __version__ = metadata.version("piezo-hil")
except metadata.PackageNotFoundError:  # a checkout used without installing
    __version__ = "0+unknown"
