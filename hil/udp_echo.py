"""python-can's ``udp_multicast`` without the bus's own frames.

The multicast loopback that lets processes on one machine hear each other also hands the sender
every datagram it sent; python-can unpacks each and returns it as a received frame (its
``receive_own_messages`` is documented as unsupported, i.e. off). A host driving three axes
receives three such echoes a tick besides the three answers, and unpacking them was the largest
part of its CPU per tick across processes. Here each datagram sent is remembered by its bytes
until it comes back, and is dropped unread: what the bus returns is what python-can promises.
"""

from __future__ import annotations

import collections
import time
from typing import Any

import can
from can.interfaces.udp_multicast import UdpMulticastBus
from can.interfaces.udp_multicast.utils import pack_message, unpack_message

# datagrams sent whose echo has not come back yet, at most (an echo lost to a full socket buffer
# must not be waited for forever: the oldest are forgotten)
PENDING_ECHOES = 256


class EchoFreeUdpMulticastBus(UdpMulticastBus):
    """``can.interfaces.udp_multicast.UdpMulticastBus`` that does not receive its own frames.

    A datagram of the same bytes from another process (the same frame and timestamp) is taken
    for the echo in its place: the two are indistinguishable, and one of them is still
    received."""

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        super().__init__(*args, **kwargs)
        self._pending: collections.OrderedDict[bytes, int] = collections.OrderedDict()
        self.echoes_dropped = 0

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        if self._can_protocol is not can.CanProtocol.CAN_FD and msg.is_fd:
            raise can.CanOperationError("cannot send FD message over bus with CAN FD disabled")
        data = pack_message(msg)
        self._multicast.send(data, timeout)
        pending = self._pending
        pending[data] = pending.get(data, 0) + 1
        if len(pending) > PENDING_ECHOES:
            pending.popitem(last=False)

    def _recv_internal(self, timeout: float | None) -> tuple[can.Message | None, bool]:
        end = None if timeout is None else time.perf_counter() + timeout
        pending = self._pending
        while True:
            left = None if end is None else max(0.0, end - time.perf_counter())
            result = self._multicast.recv(left)
            if not result:
                return None, False
            data, _, timestamp = result
            n = pending.get(data)
            if n:  # our own datagram, back through the loopback
                if n == 1:
                    del pending[data]
                else:
                    pending[data] = n - 1
                self.echoes_dropped += 1
                continue
            try:
                msg = unpack_message(data, replace={"timestamp": timestamp}, check=True)
            except Exception as exc:
                raise can.CanOperationError("could not unpack received message") from exc
            if self._can_protocol is not can.CanProtocol.CAN_FD and msg.is_fd:
                continue
            return msg, False
