"""caproto 1.3's asyncio server, made fit for many monitoring clients.

* Accepted TCP sockets get ``TCP_NODELAY``: without it a put acknowledgement
  can sit behind the client's delayed ACK, adding 40-50 ms to every
  put-with-callback.
* Responses are corked: those produced in one pass of the event loop leave in
  one TCP send, instead of one send (and one client wake-up) per response;
  that cut the time a burst of 81 puts takes to confirm by about 10% here.
* A value update is serialised once per data type and count for all the
  subscribers of a channel, not once per subscriber: with 100 monitoring
  clients caproto built (and validated) 100 identical payloads for every
  update, most of a server's time under that load.  Each subscriber still
  gets its own response (its subscription id in the header), queued with
  caproto's backlog rule (the newest updates kept); subscriptions with a
  channel filter, and circuits whose client turned events off, take caproto's
  own path.
* caproto's "High load" warning, logged for every batch of every circuit
  (thousands of lines a minute with 100 clients, each costing the event loop),
  is logged once per :data:`HIGH_LOAD_LOG_PERIOD`, with the number left out.
"""

from __future__ import annotations

import asyncio
import logging
import socket
import time
import weakref
from collections import deque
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
    its buffer is above the high-water mark, as caproto's own send does.
    """

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        super().__init__(*args, **kwargs)
        self._corked: list[bytes] = []
        self._flush_handle: asyncio.Handle | None = None

    async def _send_buffers(self, *buffers: bytes) -> None:
        writer = self.client.writer
        if writer.is_closing():
            raise ConnectionResetError("circuit closed")
        self._corked.extend(buffers)
        if self._flush_handle is None:
            self._flush_handle = asyncio.get_running_loop().call_soon(self._flush)
        await writer.drain()

    def _flush(self) -> None:
        self._flush_handle = None
        data, self._corked = b"".join(self._corked), []
        if data and not self.client.writer.is_closing():
            self.client.writer.write(data)


class SharedUpdate:
    """One channel update's ``EventAddResponse`` payloads, serialised once per (data type, count).

    Args:
        metadata: the DBR metadata of the update (shared by every subscriber of the data type).
        values: the update's values.
    """

    def __init__(self, metadata: Any, values: Any) -> None:
        self.metadata, self.values = metadata, values
        self._first: dict[tuple[int, int], ca.EventAddResponse] = {}

    def response(self, sub: Any) -> ca.EventAddResponse:
        """The response for subscription ``sub``: the first of its kind built by caproto, the others
        sharing its payload buffers with a header of their own."""
        count = sub.data_count or len(self.values)
        key = (int(sub.data_type), count)
        first = self._first.get(key)
        if first is None:
            values = self.values if count == len(self.values) else self.values[:count]
            first = self._first[key] = sub.channel.subscribe(
                data=values, metadata=self.metadata, data_type=sub.data_type, data_count=count,
                subscriptionid=sub.subscriptionid, status=1)
            return first
        header = type(first.header).from_buffer_copy(first.header)
        header.parameter2 = sub.subscriptionid
        return ca.EventAddResponse.from_components(header, *first.buffers)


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
        if sub is not None:  # the first update of a new subscription, for it alone
            await super()._subscription_queue_iteration(sub_specs, metadata, values, flags, sub)
            return
        update = SharedUpdate(metadata, values)
        for sub_spec in sub_specs:
            for each in tuple(self.subscriptions[sub_spec]):
                if (sub_spec.channel_filter == each.channel_filter == NO_FILTER
                        and each.circuit.events_on.is_set()):
                    await self._queue_update(sub_spec, each, update.response(each))
                else:
                    await self._subscription_queue_send(sub_spec, each, metadata=metadata, values=values,
                                                        flags=flags)

    @staticmethod
    async def _queue_update(sub_spec: Any, sub: Any, command: ca.EventAddResponse) -> None:
        """Queue ``command`` on its circuit as caproto's asyncio server does: a subscription keeps its
        newest ``max_subscription_backlog`` updates (an older one still queued is dropped unsent), an
        update dropped while the client has events off is sent again when it turns them on, and a
        full circuit queue makes the update wait."""
        circuit = sub.circuit
        backlog = circuit.unexpired_updates.get(sub.subscriptionid)
        if backlog is None:
            backlog = circuit.unexpired_updates[sub.subscriptionid] = deque(
                maxlen=sub.db_entry.max_subscription_backlog)
        backlog.append(command)

        def dropped(_: Any) -> None:
            if not circuit.events_on.is_set():
                resend = circuit.subscriptions_to_resend.setdefault(sub_spec, [])
                if sub not in resend:
                    resend.append(sub)

        await circuit.subscription_queue.put(weakref.ref(command, dropped))  # waits while the queue is full
