"""The bench controller's clocks: the wall clock on hardware, a master-driven simulated network's clock."""

import time

from cosim.errors import InterfaceError

class WallClock:
    """The hardware clock: monotonic seconds; waiting is python-can's blocking ``recv``."""

    def now(self):
        """Seconds, monotonic."""
        return time.monotonic()

    def recv(self, bus, until):
        """The next frame from ``bus``, or None once ``now()`` reaches ``until``."""
        return bus.recv(timeout=max(0.0, until - self.now()))


class NetworkClock:
    """The clock of a simulated network that a co-simulation master drives (``network.time``, ``network.now()``).

    Only non-blocking use (:class:`BenchScript`, ``BenchController.service``): under a master, time moves between
    steps, never inside a wait, so a blocking wait is refused.
    """

    def __init__(self, network):
        self.network = network

    def now(self):
        return self.network.time

    def timestamp(self):
        return self.network.now()

    def recv(self, bus, until):
        raise InterfaceError("a blocking bench command cannot wait on a master-driven network; use BenchScript "
                             "(scheduled requests) or run against cosim.rig.SimulatedRig")
