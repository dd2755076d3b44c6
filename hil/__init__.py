"""piezo-hil: hysteresis-compensated piezo actuators over CAN."""

__version__ = "0.1.0"
