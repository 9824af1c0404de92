"""The soft IOC serving the simulated ring over Channel Access (caproto).

``settings`` reads the ``ioc`` configuration section, ``magnets`` and
``faults`` hold the device state, ``model`` runs the ring on a worker thread,
``channels`` and ``server`` build the PVs, ``context`` is caproto's asyncio
server with its pitfalls fixed.  The ``iocsim`` command is in
:mod:`iocsim.cli`.
"""
