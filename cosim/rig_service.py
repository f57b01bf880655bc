"""The simulated rig as a real-time service: its CAN bus served over the socketcand protocol (:mod:`cosim.socketcand`).

Threads and who owns what:

* the **master loop** (the thread that calls :meth:`RigService.run`, the main thread under ``hcm rig serve``) owns
  the rig and its network: it steps the rig one firmware period ``dt`` at a time, paced to the wall clock (step k
  ends no earlier than ``k dt / pace`` after the start), submits the clients' frames to the bus, and sends each client
  the frames its node received. Nothing else touches the network;
* the **accept thread** takes connections and starts one **reader thread** per client, which does the handshake
  (``< hi >``, ``< open CHANNEL >``, ``< rawmode >``), then parses ``< send >`` commands and queues them, stamped with
  the wall clock at their arrival, for the master loop. Only the master loop writes to a socket after the
  handshake.

Each client is a node of its own on the simulated wire (an FD-capable ``SimBus``): it takes part in arbitration, the
other clients and the firmware receive its frames, it does not receive its own (as a SocketCAN raw socket). Frames
that arrive while the loop waits for the next deadline enter the bus at once, at the network's present (the end of
the step just computed); frames that arrive during a step enter after it.

Statistics (:meth:`RigService.summary`, SI units):

* ``steps``: the wall time each step took; an **overrun** is a step that took longer than its wall budget
  ``dt / pace`` (a simulated millisecond took more than a wall millisecond at 1x); ``max_lag_s`` is how far behind its
  deadline the loop fell at worst (a late loop runs steps back to back until it has caught up; it never skips);
* per client, the **latency** of its frames from the socket to the bus: wall time from the reader's ``recv`` to the
  frame's submission to the simulated bus.

A client that disconnects, sends something the protocol does not allow, or does not read what it is sent
(:data:`MAX_BACKLOG_BYTES`) is dropped with a log line; the rig goes on.
"""

import logging
import math
import queue
import socket
import statistics
import threading
import time

import can

from cosim import socketcand
from cosim.errors import ConfigError
from cosim.simbus import SimBus

LOG = logging.getLogger(__name__)

SETTLE_S = 0.25
"""Wall time after a client's last handshake ``< ok >`` before frames are written to it, s: python-can's client reads
that reply with one ``recv`` and compares it whole, so a frame must not arrive in the same read. Frames received
meanwhile are kept and sent after it. 0.25 s leaves a client on a loaded machine time to be scheduled (0.05 s was
once too short for a test's raw client under two busy test workers)."""
MAX_BACKLOG_BYTES = 1 << 20
"""A client with more unsent bytes than this (about 30 000 frames) is not reading: it is dropped."""
ACCEPT_POLL_S = 0.2
"""How often the accept thread looks whether the service is closing, s."""
HANDSHAKE_TIMEOUT_S = 5.0
"""A client that has not finished the handshake within this wall time is dropped, s."""


def percentile(values, q):
    """The q-quantile (0..1) of ``values`` by linear interpolation between order statistics; NaN if empty."""
    if not values:
        return math.nan
    ordered = sorted(values)
    pos = q * (len(ordered) - 1)
    lo = int(math.floor(pos))
    hi = min(lo + 1, len(ordered) - 1)
    return ordered[lo] + (ordered[hi] - ordered[lo]) * (pos - lo)


def _distribution(values):
    """count, median, p99 and max of wall-time samples, s (None when empty), as plain types."""
    if not values:
        return {"count": 0, "p50_s": None, "p99_s": None, "max_s": None}
    return {"count": len(values), "p50_s": statistics.median(values), "p99_s": percentile(values, 0.99),
            "max_s": max(values)}


class _Client:
    """One TCP connection: its socket, node on the bus (once joined), unsent bytes and counters."""

    def __init__(self, sock, address, number):
        self.sock = sock
        self.name = f"client {number} ({address[0]}:{address[1]})"
        self.bus = None
        self.backlog = bytearray()
        self.send_after = math.inf  # wall (perf_counter) time from which frames are written
        self.frames_in = self.frames_out = 0
        self.latencies = []
        self.connected_at = time.time()
        self.dropped = None  # the reason, once dropped
        self.thread = None


class RigService:
    """Serve ``rig`` (a :class:`cosim.rig.SimulatedRig`) on ``host:port`` over socketcand, on channel ``channel``.

    Parameters
    ----------
    rig : cosim.rig.SimulatedRig
        Its network must be at t = 0; the service steps it.
    host : str
        Address to listen on (default loopback only).
    port : int
        TCP port, 0 for one the system picks (read :attr:`address` after :meth:`start`).
    channel : str
        The channel name clients must open (``< open can0 >``); it names the rig's bus.
    pace : float
        Simulated seconds per wall second (1: real time; 10: ten times real time).
    """

    def __init__(self, rig, host="127.0.0.1", port=29536, channel="can0", pace=1.0):
        if not (isinstance(pace, (int, float)) and math.isfinite(pace) and pace > 0):
            raise ConfigError(f"pace = {pace!r}: must be a positive number (simulated s per wall s)")
        self.rig, self.host, self.port, self.channel, self.pace = rig, host, port, channel, float(pace)
        self.network = rig.network
        self._inbox = queue.SimpleQueue()
        self._clients = []  # all ever connected, for the summary
        self._joined = []  # those with a node on the bus (master loop only)
        self._count = 0
        self._closing = threading.Event()
        self._listener = None
        self._accept_thread = None
        self._step_wall = []
        self._overruns = 0
        self._max_lag = 0.0
        self._started_utc = None
        self._wall_s = 0.0
        self._warm_up_s = None
        self.address = None

    # -- life cycle ----------------------------------------------------------------------------------------------
    def start(self):
        """Listen and start accepting; returns the bound ``(host, port)``. ConfigError if the address is refused."""
        try:
            infos = socket.getaddrinfo(self.host, self.port, type=socket.SOCK_STREAM)
        except (socket.gaierror, UnicodeError) as exc:
            raise ConfigError(f"--host {self.host}: not an address of this machine ({exc})") from None
        family, _, _, _, sockaddr = infos[0]
        listener = socket.socket(family, socket.SOCK_STREAM)
        listener.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        try:
            listener.bind(sockaddr)
            listener.listen(8)
        except OSError as exc:
            listener.close()
            raise ConfigError(f"--host {self.host} --port {self.port}: cannot listen there ({exc.strerror or exc}); "
                              f"give a free port (0 picks one) on an address of this machine") from None
        listener.settimeout(ACCEPT_POLL_S)
        self._listener = listener
        self.address = listener.getsockname()[:2]
        self._accept_thread = threading.Thread(target=self._accept_loop, name="rig-accept", daemon=True)
        self._accept_thread.start()
        LOG.info("listening on %s:%d (socketcand), channel %s", self.address[0], self.address[1],
                 self.channel)
        return self.address

    def run(self, duration=None, stop=None):
        """Step the rig paced to the wall clock until ``duration`` s of simulated time have passed (None: forever),
        ``stop`` (a threading.Event) is set, or KeyboardInterrupt (Ctrl-C, SIGTERM under ``hcm``) comes."""
        dt, budget = self.rig.dt, self.rig.dt / self.pace
        stop = stop or threading.Event()
        self._started_utc = time.time()
        k = round(self.rig.time / dt)  # steps already done (warm_up) count as done on time
        start = time.perf_counter() - k * budget
        # frames are stamped epoch + t: on the wall clock from here on (t running `pace` times as fast)
        self.network.epoch = time.time() - self.rig.time
        try:
            while not stop.is_set() and (duration is None or self.rig.time < duration - 0.5 * dt):
                began = time.perf_counter()
                self.rig.step()
                ended = time.perf_counter()
                k += 1
                self._step_wall.append(ended - began)
                if ended - began > budget:
                    self._overruns += 1
                deadline = start + k * budget
                self._max_lag = max(self._max_lag, ended - deadline)
                self._serve_until(deadline)
                self._forward()
        finally:
            self._wall_s = time.perf_counter() - start

    def warm_up(self):
        """One step before the pacing starts: it compiles and loads what the plant's first step needs (tens to
        hundreds of ms), which would otherwise be the session's first overrun. Returns its wall time, s."""
        began = time.perf_counter()
        self.rig.step()
        self._warm_up_s = time.perf_counter() - began
        self.network.epoch = time.time() - self.rig.time  # for a CAN log opened now; run() sets it again
        return self._warm_up_s

    def close(self):
        """Stop accepting, drop every client, take their nodes off the bus; idempotent."""
        self._closing.set()
        if self._listener is not None:
            self._listener.close()
        if self._accept_thread is not None:
            self._accept_thread.join(2 * ACCEPT_POLL_S + 1.0)
        self._handle_inbox(block_until=None)
        for client in list(self._clients):
            if client.dropped is None:
                self._drop(client, "rig stopped", level=logging.INFO)
        for client in self._clients:
            if client.thread is not None:
                client.thread.join(1.0)

    # -- the master loop's work ----------------------------------------------------------------------------------
    def _serve_until(self, deadline):
        """Take the readers' events until the wall clock reaches ``deadline`` (perf_counter s)."""
        self._handle_inbox(block_until=deadline)

    def _handle_inbox(self, block_until):
        while True:
            try:
                if block_until is None:
                    event = self._inbox.get_nowait()
                else:
                    remaining = block_until - time.perf_counter()
                    event = self._inbox.get(timeout=remaining) if remaining > 0 else self._inbox.get_nowait()
            except queue.Empty:
                return
            kind, client, payload, arrived = event
            if client.dropped is not None:
                continue
            if kind == "frame":
                self._submit(client, payload, arrived)
            elif kind == "join":
                self._join(client)
            elif kind == "echo":
                client.backlog += socketcand.ECHO.encode("ascii")
            else:
                self._drop(client, payload, logging.INFO if payload.startswith("disconnected") else logging.WARNING)

    def _join(self, client):
        client.bus = SimBus(self.channel, network=self.network, fd=True)
        client.send_after = time.perf_counter() + SETTLE_S
        self._joined.append(client)
        LOG.info("%s joined channel %s at t = %.3f s", client.name, self.channel, self.network.time)

    def _submit(self, client, msg, arrived):
        try:
            client.bus.send(msg)
        except can.CanOperationError as exc:  # a frame the bus refuses (bus-off, a fault interval)
            LOG.warning("%s: frame 0x%X not sent: %s", client.name, msg.arbitration_id, exc)
            return
        client.latencies.append(time.perf_counter() - arrived)
        client.frames_in += 1

    def _forward(self):
        """Write each joined client the frames its node received (and what it could not take before)."""
        now = time.perf_counter()
        for client in list(self._joined):
            lines = []
            while (msg := client.bus.recv(0)) is not None:
                lines.append(socketcand.format_frame(msg))
            if lines:
                client.backlog += "".join(lines).encode("ascii")
                client.frames_out += len(lines)
            if client.backlog and now >= client.send_after:
                self._flush(client)

    def _flush(self, client):
        try:
            sent = client.sock.send(client.backlog, socket.MSG_DONTWAIT)
            del client.backlog[:sent]
        except BlockingIOError:
            pass
        except (ConnectionResetError, BrokenPipeError):
            self._drop(client, "disconnected (reset: it closed with frames unread)", logging.INFO)
            return
        except OSError as exc:
            self._drop(client, f"connection lost ({exc.strerror or exc})")
            return
        if len(client.backlog) > MAX_BACKLOG_BYTES:
            self._drop(client, f"not reading: more than {MAX_BACKLOG_BYTES} bytes unsent")

    def _drop(self, client, reason, level=logging.WARNING):
        """Close a client's connection and take its node off the bus (master loop, or close())."""
        if client.dropped is not None:
            return
        client.dropped = reason
        LOG.log(level, "%s dropped: %s", client.name, reason)
        if client in self._joined:
            self._joined.remove(client)
        if client.bus is not None:
            client.bus.shutdown()
        try:
            client.sock.shutdown(socket.SHUT_RDWR)
        except OSError:
            pass
        client.sock.close()

    # -- the accept and reader threads ---------------------------------------------------------------------------
    def _accept_loop(self):
        while not self._closing.is_set():
            try:
                sock, address = self._listener.accept()
            except TimeoutError:
                continue
            except OSError:
                return  # the listener was closed
            self._count += 1
            client = _Client(sock, address, self._count)
            sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
            self._clients.append(client)
            LOG.info("%s connected", client.name)
            client.thread = threading.Thread(target=self._reader, args=(client,), name=f"rig-{client.name}",
                                             daemon=True)
            client.thread.start()

    def _reader(self, client):
        """Handshake, then queue the client's frames; any end is reported to the master loop as a 'leave'."""
        reason = "disconnected"
        try:
            tokens = self._handshake(client)
            if tokens is None:
                return
            while True:
                data = client.sock.recv(4096)
                arrived = time.perf_counter()
                if not data:
                    break
                for words in tokens.feed(data):
                    if words[0] == "send":
                        self._inbox.put(("frame", client, socketcand.parse_send(words), arrived))
                    elif words == ["echo"]:
                        self._inbox.put(("echo", client, None, arrived))
                    else:
                        raise socketcand.ProtocolError(f"'< {' '.join(words)} >' is not a raw-mode command "
                                                       f"(send, echo)")
        except socketcand.ProtocolError as exc:
            reason = f"protocol error: {exc}"
        except (ConnectionResetError, BrokenPipeError):
            reason = "disconnected (reset: it closed with frames unread)"
        except OSError as exc:
            reason = "disconnected" if self._closing.is_set() else f"connection lost ({exc.strerror or exc})"
        self._inbox.put(("leave", client, reason, time.perf_counter()))

    def _handshake(self, client):
        """The handshake: ``< hi >``, ``< open CHANNEL >``/``< ok >``, ``< rawmode >``/``< ok >``.

        Returns the Tokenizer for what follows, or None if the channel was refused."""
        sock, tokens = client.sock, socketcand.Tokenizer()
        sock.settimeout(HANDSHAKE_TIMEOUT_S)
        sock.sendall(socketcand.HELLO.encode("ascii"))
        pending = []
        for expected in ("open", "rawmode"):
            while not pending:
                data = sock.recv(512)
                if not data:
                    raise OSError("closed during the handshake")
                pending += tokens.feed(data)
            words = pending.pop(0)
            if words[0] != expected:
                raise socketcand.ProtocolError(f"handshake: expected '< {expected} ... >', "
                                               f"got '< {' '.join(words)} >'")
            if expected == "open" and words[1:] != [self.channel]:
                sock.sendall(socketcand.error_reply(f"no channel {' '.join(words[1:])}; this rig serves "
                                                    f"{self.channel}").encode("ascii"))
                self._inbox.put(("leave", client, f"asked for channel {' '.join(words[1:])!r}, not "
                                 f"{self.channel!r}", time.perf_counter()))
                return None
            if expected == "rawmode":
                # joined before the client hears its last ok: whatever another client sends once this one's
                # handshake is done comes after the join in the master loop's inbox, and reaches it
                self._inbox.put(("join", client, None, time.perf_counter()))
            sock.sendall(socketcand.OK.encode("ascii"))
        sock.settimeout(None)
        for words in pending:  # commands that came in one read with the rawmode request
            if words[0] != "send":
                raise socketcand.ProtocolError(f"'< {' '.join(words)} >' is not a raw-mode command")
            self._inbox.put(("frame", client, socketcand.parse_send(words), time.perf_counter()))
        return tokens

    # -- results -------------------------------------------------------------------------------------------------
    def summary(self):
        """What the session did, as plain types (SI units; see the module docstring)."""
        steps = self._step_wall
        return {
            "address": {"host": self.address[0], "port": self.address[1]} if self.address else None,
            "channel": self.channel,
            "pace": self.pace,
            "started_unix_s": self._started_utc,
            "sim_time_s": self.rig.time,
            "wall_time_s": self._wall_s,
            "dt_s": self.rig.dt,
            "warm_up_s": self._warm_up_s,
            "steps": dict(_distribution(steps), overruns=self._overruns,
                          overrun_fraction=self._overruns / len(steps) if steps else 0.0,
                          budget_s=self.rig.dt / self.pace, max_lag_s=max(self._max_lag, 0.0)),
            "clients": [{"name": c.name, "connected_unix_s": c.connected_at, "frames_in": c.frames_in,
                         "frames_out": c.frames_out, "dropped": c.dropped, "latency": _distribution(c.latencies)}
                        for c in self._clients],
            "latency_all": _distribution([v for c in self._clients for v in c.latencies]),
            "bus": self.network.statistics(),
            "firmware": {"state": self.rig.firmware.state_name(), "fault": self.rig.firmware.fault_name()},
        }
