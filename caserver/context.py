"""caproto 1.3's asyncio server, made fit for many monitoring clients.

* Accepted TCP sockets get ``TCP_NODELAY``: without it a put acknowledgement
  can sit behind the client's delayed ACK, adding 40-50 ms to every
  put-with-callback.
* Responses are corked: those produced in one pass of the event loop leave in
  one TCP send, instead of one send (and one client wake-up) per response;
  that cut the time a burst of puts to every corrector takes to confirm by about 10% here.
* A value update is serialised once per data type and count for all the
  subscribers of a channel, not once per subscriber, and written straight into
  each subscriber's corked send: with 100 monitoring clients, caproto's own
  path (a payload built and validated per subscriber, a queue, a ``wait_for``
  task and a protocol check per response) took most of a server's time.  While
  a client's transport is above its high-water mark, only the newest update of
  each of its subscriptions is held back and sent once the transport drains
  (caproto's rule too: new news before old), so a slow client neither blocks
  the others nor is flooded.  Subscriptions with a channel filter, and circuits
  whose client turned events off, take caproto's own path.
* caproto's "High load" warning, logged for every batch of every circuit
  (thousands of lines a minute with 100 clients, each costing the event loop),
  is logged once per :data:`HIGH_LOAD_LOG_PERIOD`, with the number left out.
"""

from __future__ import annotations

import asyncio
import logging
import socket
import time
from typing import Any

import caproto as ca
from caproto.asyncio.server import Context, VirtualCircuit

__all__ = ["CorkedCircuit", "FanOutContext", "SharedUpdate"]

#: The channel filter of a channel named without one (no ``.{"dbnd": ...}`` or the like after its name).
NO_FILTER = ca.ChannelFilter(ts=None, dbnd=None, arr=None, sync=None)

#: Shortest time between two of caproto's "High load" warnings in the log [s].
HIGH_LOAD_LOG_PERIOD = 10.0


class HighLoadSummary(logging.Filter):
    """Lets one of caproto's per-batch "High load" warnings through per :data:`HIGH_LOAD_LOG_PERIOD`,
    saying how many were left out since the last one."""

    def __init__(self) -> None:
        super().__init__()
        self._next = 0.0
        self._left_out = 0

    def filter(self, record: logging.LogRecord) -> bool:
        if not str(record.msg).startswith("High load."):
            return True
        now = time.monotonic()
        if now < self._next:
            self._left_out += 1
            return False
        if self._left_out:
            record.msg = f"{record.msg} ({self._left_out} more such warnings not shown)"
        self._next, self._left_out = now + HIGH_LOAD_LOG_PERIOD, 0
        return True


_HIGH_LOAD = HighLoadSummary()


class CorkedCircuit(VirtualCircuit):
    """A server circuit that sends the responses of one event-loop pass together.

    Back-pressure is kept: a response waits for the transport to drain when
    its buffer is above the high-water mark, as caproto's own send does; a
    monitor update given to :meth:`send_update` never waits (see there).
    """

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        super().__init__(*args, **kwargs)
        self._corked: list[bytes] = []
        self._corked_bytes = 0
        self._flush_handle: asyncio.Handle | None = None
        self._high_water: int | None = None  # the transport's high-water mark, read once
        #: the newest held-back update of each subscription (id: sub_spec, sub, bytes), in arrival order
        self._held: dict[int, tuple[Any, Any, bytes]] = {}
        self._releasing: asyncio.Task | None = None

    async def _send_buffers(self, *buffers: bytes) -> None:
        writer = self.client.writer
        if writer.is_closing():
            raise ConnectionResetError("circuit closed")
        self._cork(b"".join(buffers))
        await writer.drain()

    def _cork(self, data: bytes) -> None:
        self._corked.append(data)
        self._corked_bytes += len(data)
        if self._flush_handle is None:
            self._flush_handle = asyncio.get_running_loop().call_soon(self._flush)

    def _flush(self) -> None:
        self._flush_handle = None
        data, self._corked, self._corked_bytes = b"".join(self._corked), [], 0
        if data and not self.client.writer.is_closing():
            self.client.writer.write(data)

    def send_update(self, sub_spec: Any, sub: Any, data: bytes) -> None:
        """Send the monitor update ``data`` (a whole ``EventAddResponse``) of ``sub`` with this pass's
        responses; while the transport is congested, hold it instead, replacing the subscription's
        older held update, until the transport drains (updates of one subscription never overtake).

        It runs once per subscriber of every update (8,100 times for a write of every setpoint watched by
        100 clients), so the common case touches no more than it must; :meth:`_flush` skips a closed
        transport."""
        transport = self.client.writer.transport
        if self._high_water is None:
            self._high_water = transport.get_write_buffer_limits()[1]
        if not self._held and transport.get_write_buffer_size() + self._corked_bytes <= self._high_water:
            self._corked.append(data)
            self._corked_bytes += len(data)
            if self._flush_handle is None:
                self._flush_handle = asyncio.get_running_loop().call_soon(self._flush)
            return
        if self.client.writer.is_closing():
            return
        self._held.pop(sub.subscriptionid, None)
        self._held[sub.subscriptionid] = (sub_spec, sub, data)
        if self._releasing is None:
            self._releasing = asyncio.get_running_loop().create_task(self._release_held())

    async def _release_held(self) -> None:
        """Send the held updates once the transport has drained; those of subscriptions cancelled
        meanwhile are dropped, those arriving after the client turned events off are resent by caproto
        when it turns them on again."""
        writer = self.client.writer
        try:
            while self._held:
                await asyncio.sleep(0)  # let the corked bytes reach the transport first
                await writer.drain()
                if writer.is_closing():
                    break
                held, self._held = self._held, {}
                live = self.circuit.event_add_commands
                for subscriptionid, (sub_spec, sub, data) in held.items():
                    if subscriptionid not in live:
                        continue
                    if self.events_on.is_set():
                        self._cork(data)
                    else:
                        resend = self.subscriptions_to_resend.setdefault(sub_spec, [])
                        if sub not in resend:
                            resend.append(sub)
        except (ConnectionError, OSError):
            pass  # the circuit is gone; caproto cleans up its subscriptions
        finally:
            self._held.clear()
            self._releasing = None


class SharedUpdate:
    """One channel update's ``EventAddResponse`` bytes, serialised once per (data type, count).

    Args:
        metadata: the DBR metadata of the update (shared by every subscriber of the data type).
        values: the update's values.
    """

    #: Offset of the subscription id (``parameter2``) in a CA header, plain or extended.
    SUBSCRIPTION_ID = slice(12, 16)

    def __init__(self, metadata: Any, values: Any) -> None:
        self.metadata, self.values = metadata, values
        self._parts: dict[tuple[int, int], tuple[bytes, bytes]] = {}

    def data(self, sub: Any) -> bytes:
        """The response for subscription ``sub``: built (and validated) by caproto for the first
        subscriber of its data type and count, the others' the same bytes with their own id."""
        key = (sub.data_type, sub.data_count)
        parts = self._parts.get(key)
        if parts is None:
            count = sub.data_count or len(self.values)
            values = self.values if count == len(self.values) else self.values[:count]
            first = sub.channel.subscribe(data=values, metadata=self.metadata, data_type=sub.data_type,
                                          data_count=count, subscriptionid=sub.subscriptionid, status=1)
            raw = bytes(first.header) + b"".join(bytes(b) for b in first.buffers)
            parts = self._parts[key] = (raw[: self.SUBSCRIPTION_ID.start], raw[self.SUBSCRIPTION_ID.stop :])
        head, tail = parts
        return head + sub.subscriptionid.to_bytes(4, "big") + tail


class FanOutContext(Context):
    """caproto's asyncio server with TCP_NODELAY, corked responses, updates serialised once for all
    subscribers and its "High load" warnings summarised."""

    CircuitClass = CorkedCircuit

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        super().__init__(*args, **kwargs)
        circuit_log = logging.getLogger("caproto.circ")
        if _HIGH_LOAD not in circuit_log.filters:
            circuit_log.addFilter(_HIGH_LOAD)

    async def tcp_handler(self, client, addr):
        sock = client.writer.get_extra_info("socket")
        if sock is not None:
            sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        await super().tcp_handler(client, addr)

    async def _subscription_queue_iteration(self, sub_specs, metadata, values, flags, sub):
        update = SharedUpdate(metadata, values)
        for sub_spec in sub_specs:
            # a given ``sub``: the first update of a new subscription, or one resent when events came on
            direct = sub_spec.channel_filter == NO_FILTER  # a sub_spec's subscriptions share its filter
            for each in ((sub,) if sub is not None else tuple(self.subscriptions[sub_spec])):
                circuit = each.circuit
                if direct and circuit.events_on.is_set():
                    circuit.send_update(sub_spec, each, update.data(each))
                else:
                    await self._subscription_queue_send(sub_spec, each, metadata=metadata, values=values,
                                                        flags=flags)
