"""The package's exceptions: one root, ``HilError``, as python-can has ``CanError``.

Errors a caller causes with a bad value (a model file, a recording, a frame, an option) also derive
from ``ValueError``; errors of a run (the bus, the loop, a tuning) from ``RuntimeError``. The
``hil`` command maps the first kind to exit code 2 and the second to 1.
"""

from __future__ import annotations


class HilError(Exception):
    """Root of every error piezo-hil raises on purpose."""


class BadInput(HilError, ValueError):
    """A value given by the caller (option, file, frame) that breaks a rule; exit code 2."""


class RunError(HilError, RuntimeError):
    """A run that could not go on (bus, node, loop, tuning); exit code 1."""


class ModelFileError(BadInput):
    """A model file that cannot be used; the message names the file and the problem."""


class RecordingError(BadInput):
    """A recording that cannot be used; the message names the file and the problem."""


class ProtocolError(BadInput):
    """A frame or database that breaks the CAN contract."""


class DiagnosisError(BadInput):
    """A recording and model that cannot be diagnosed together; the message names the problem."""


class BusError(RunError):
    """A CAN bus that cannot be opened or used; the message names the interface and channel."""


class BusConfigError(BadInput, BusError):
    """A bus that cannot exist as configured (no such channel, a keyword or value the back end
    refuses): bad input, exit code 2; an interface that exists but fails to open is a ``BusError``."""


class LoopError(RunError):
    """The loop stopped on a fault; the output was driven to 0 V and disabled."""


class StaleEncoder(LoopError):
    """No valid encoder frame for more than the allowed number of ticks."""


class LoopStalled(LoopError):
    """The loop itself did not run (its process stalled) for longer than the stale limit: the
    actuator held its last command unwatched."""


class AmplifierFault(LoopError):
    """The node reports an amplifier fault."""


class NonFiniteValue(LoopError):
    """A command or measurement that is NaN or infinite."""


class ProtocolMismatch(LoopError):
    """The node speaks another protocol version or frame layout."""


class CommandsRejected(LoopError):
    """The node rejects this host's set-points as out of its amplifier's range (its ``AmpStatus``:
    ``FaultCode`` OUT_OF_RANGE, ``RejectedCount`` rising while driven): its range is narrower than
    the model file's, and the actuator does not do what the loop commands."""


class NodeMismatch(ProtocolMismatch):
    """The node's ``NodeInfo`` says another node id, axis or encoder than the host's model file."""


class NodeTooSlow(ProtocolMismatch):
    """The node's heartbeat says it cannot answer commands at the loop's rate."""


class SecondNode(LoopError):
    """More than one node answers the commands on the bus: the positions would be mixed."""


class SecondHost(LoopError):
    """Another host sends commands on the bus: two loops would drive one node."""


class NodeDisabled(LoopError):
    """The node reports its output disabled while the loop drives it."""


class StatusLost(LoopError):
    """No valid AmpStatus (or Heartbeat) from the node for too long: its state is unknown."""


class NodeNotFound(LoopError):
    """No heartbeat or encoder frame from the node at start-up."""


class Interrupted(LoopError):
    """Stopped by a signal (Ctrl-C, SIGTERM, SIGHUP)."""


class Unstable(LoopError):
    """The command swings from one amplifier limit to the other: the closed loop is unstable."""


class Saturated(LoopError):
    """The command sat at the amplifier's limits in a large share of the ticks of a short window,
    on a reference the model's inverse reaches: the loop is not in control (a delay, a slew rate
    or a resonance the feedback cannot follow, or its gains too high)."""


class EncoderScale(LoopError):
    """The position answers the first commands with a gain the model cannot have: the host's
    encoder scale (or the model's weights) is off by a factor, and driving on would drive the rail."""


class ErrorBound(LoopError):
    """The tracking error exceeds what the actuator's stroke allows: the loop is not tracking."""


class RecordingFailed(LoopError):
    """A row of the recording could not be written (a full disk): the loop stops; the rows before
    it stay readable and the sidecar says ``finished: false``."""


class UnexpectedStop(LoopError):
    """The loop stopped on an error nobody planned for; the message names it."""


class TuningError(RunError):
    """A tuning run that could not go on; the experiments already done are kept on disk."""
