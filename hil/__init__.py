"""piezo-hil: hysteresis-compensated piezo actuators over CAN.

The main names are importable from the package itself (``from hil import PrandtlIshlinskii,
Experiment, run``); each loads its module on first use, so ``import hil`` stays cheap (no numba,
scipy or python-can until a name needs them).
"""

import importlib as _importlib

# public name -> the module that defines it
_EXPORTS = {
    "PrandtlIshlinskii": "hil.hysteresis",
    "HybridMEM": "hil.hysteresis",
    "InverseFeedforward": "hil.hysteresis",
    "play": "hil.hysteresis",
    "Model": "hil.model",
    "load_model": "hil.model",
    "Feedback": "hil.control",
    "HysteresisFeedforward": "hil.control",
    "SpringFeedforward": "hil.control",
    "NoFeedforward": "hil.control",
    "BusConfig": "hil.bus",
    "open_bus": "hil.bus",
    "Codec": "hil.protocol",
    "HilLoop": "hil.loop",
    "NodeLink": "hil.node_link",
    "LoopStats": "hil.stats",
    "Experiment": "hil.experiment",
    "Result": "hil.experiment",
    "run": "hil.experiment",
    "Recording": "hil.recording",
    "RecordingWriter": "hil.recording",
    "load_recording": "hil.formats",
    "Trajectory": "hil.trajectories",
    "Runner": "hil.tuning",
    "tune_hysteresis": "hil.tuning",
    "tune_spring": "hil.tuning",
    "identify": "hil.identify",
    "diagnose": "hil.diagnose",
    "AugmentedFeedforward": "hil.compensation",
    "NotInvertible": "hil.compensation",
    "learn": "hil.compensation.ilc",
    "LearntFeedforward": "hil.compensation.ilc",
    "Monitor": "hil.monitor",
    "plot_recordings": "hil.plots",
    "export_recording": "hil.export",
    "HilError": "hil.errors",
    "BadInput": "hil.errors",
    "RunError": "hil.errors",
}

__all__ = ["__version__", *_EXPORTS]


def _version() -> str:
    """The one copy of the version is pyproject.toml's, read from the installed metadata (on first
    use: ``importlib.metadata`` is the slowest import ``hil`` had, and ``hil run`` takes its
    signals only once ``hil.cli`` is imported)."""
    from importlib import metadata

    try:
        return metadata.version("piezo-hil")
    except metadata.PackageNotFoundError:  # a checkout used without installing
        return "0+unknown"


def __getattr__(name: str) -> object:
    """Load a public name's module on first use (PEP 562)."""
    if name == "__version__":
        globals()[name] = value = _version()
        return value
    module = _EXPORTS.get(name)
    if module is None:
        raise AttributeError(f"module 'hil' has no attribute {name!r}")
    value = getattr(_importlib.import_module(module), name)
    globals()[name] = value
    return value


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(_EXPORTS))
