"""caproto's asyncio server, fixed for three pitfalls of caproto 1.3.

* Accepted TCP sockets get ``TCP_NODELAY``: without it a put acknowledgement
  can sit behind the client's delayed ACK, adding 40-50 ms to every
  put-with-callback.
* The TCP port is owned exclusively: caproto would silently move to a random
  port when ``EPICS_CA_SERVER_PORT`` is taken while its UDP socket (with
  ``SO_REUSEPORT``) shares the port with the other server, leaving one of the
  two unreachable.  :func:`bind_tcp` fails instead, before the ring is built.
* Responses are corked: those produced in one pass of the event loop leave in
  one TCP send, instead of one send (and one client wake-up) per response;
  that cut the time a burst of 81 puts takes to confirm by about 10% here.
* A value update is serialised once per data type and count for all the
  subscribers of a channel, not once per subscriber: with 100 monitoring
  clients caproto built (and validated) 100 identical payloads for every
  setpoint write, most of the server's time under that load.  Each subscriber
  still gets its own response (its subscription id in the header), queued with
  caproto's backlog rule (the newest updates kept); subscriptions with a
  channel filter, and circuits whose client turned events off, take caproto's
  own path.
* Beacons go only to ``EPICS_CAS_BEACON_ADDR_LIST`` (set to the served
  interfaces by the command line unless given), and a beacon that nobody
  receives (no repeater running) is not logged as an error every time.
"""

from __future__ import annotations

import asyncio
import logging
import socket
import weakref
from collections import deque
from typing import Any

import caproto as ca
from caproto.asyncio.server import Context, VirtualCircuit

from iocsim.servers.ports import PortInUseError, bind_tcp

__all__ = ["CorkedCircuit", "PortInUseError", "SimContext", "bind_tcp"]

#: The channel filter of a channel named without one (no ``.{"dbnd": ...}`` or the like after its name).
NO_FILTER = ca.ChannelFilter(ts=None, dbnd=None, arr=None, sync=None)

log = logging.getLogger(__name__)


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


class SimContext(Context):
    """An asyncio caproto server on pre-bound sockets, with TCP_NODELAY, corked responses and
    updates serialised once for all subscribers.

    Args:
        pvdb: PV name to channel data.
        sockets: from :func:`bind_tcp`; their interfaces are served.
    """

    CircuitClass = CorkedCircuit

    def __init__(self, pvdb: dict[str, Any], sockets: dict[str, socket.socket]) -> None:
        super().__init__(pvdb, list(sockets))
        self._bound = sockets
        self.ca_server_port = next(iter(sockets.values())).getsockname()[1]

    async def _bind_tcp_sockets_with_consistent_port_number(self, make_socket):
        return self.ca_server_port, dict(self._bound)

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

        await circuit.subscription_queue.put(weakref.ref(command, dropped))  # waits while the circuit's queue is full

    async def broadcast_beacon_loop(self):
        period, max_period = 0.02, float(self.environ["EPICS_CAS_BEACON_PERIOD"])
        while True:
            for address, (interface, sock) in self.beacon_socks.items():
                beacon = ca.Beacon(13, self.port, self.beacon_count, interface)
                try:
                    await sock.send(self.broadcaster.send(beacon))
                except OSError as exc:  # nobody listening on the beacon port
                    log.debug("beacon to %s:%d not delivered: %s", *address, exc)
            self.beacon_count += 1
            period = min(max_period, period * 2)
            await asyncio.sleep(period)
