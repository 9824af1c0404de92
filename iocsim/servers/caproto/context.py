"""caproto's asyncio server for the simulated machine, fixed for the pitfalls of caproto 1.3.

:class:`~caserver.context.FanOutContext` gives TCP_NODELAY, corked responses, updates serialised once
for all subscribers and summarised "High load" warnings (see :mod:`caserver.context`).  Here besides:

* The TCP port is owned exclusively: caproto would silently move to a random
  port when ``EPICS_CA_SERVER_PORT`` is taken while its UDP socket (with
  ``SO_REUSEPORT``) shares the port with the other server, leaving one of the
  two unreachable.  :func:`bind_tcp` fails instead, before the ring is built.
* Beacons go only to ``EPICS_CAS_BEACON_ADDR_LIST`` (set to the served
  interfaces by the command line unless given), and a beacon that nobody
  receives (no repeater running) is not logged as an error every time.
"""

from __future__ import annotations

import asyncio
import logging
import socket
from typing import Any

import caproto as ca

from caserver.context import FanOutContext
from iocsim.servers.ports import PortInUseError, bind_tcp

__all__ = ["PortInUseError", "SimContext", "bind_tcp"]

log = logging.getLogger(__name__)


class SimContext(FanOutContext):
    """The machine's caproto server on pre-bound sockets (see :class:`~caserver.context.FanOutContext`).

    Args:
        pvdb: PV name to channel data.
        sockets: from :func:`bind_tcp`; their interfaces are served.
    """

    def __init__(self, pvdb: dict[str, Any], sockets: dict[str, socket.socket]) -> None:
        super().__init__(pvdb, list(sockets))
        self._bound = sockets
        self.ca_server_port = next(iter(sockets.values())).getsockname()[1]

    async def _bind_tcp_sockets_with_consistent_port_number(self, make_socket):
        return self.ca_server_port, dict(self._bound)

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
