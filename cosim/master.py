"""The co-simulation master: blocks wired by port name, stepped on one clock, with the asked-for outputs recorded.

    diagram = Diagram()
    diagram.add(FmuBlock("plant", "GripperPlant.fmu"))
    diagram.add(PythonBlock("firmware", app, sample_time=1e-3))
    diagram.connect("plant.chamber_pressure", "firmware.pressure")
    diagram.connect("firmware.inlet_valve_cmd", "plant.inlet_valve_cmd")
    diagram.fix("plant.exhaust_valve_cmd", 0.0)
    result = Master(diagram, MasterSettings(step=1e-4, stop_time=0.5, record=("plant.chamber_pressure",))).run()

Time. The master counts integer ticks of an exact grid: the communication step and every sample period and offset
are read as exact decimal fractions and the grid tick is their greatest common divisor, so every sample instant is a
grid point. Communication point n is the exact ``t0 + n * tick`` rounded once to a double, computed from n, never by
summing steps, so time does not drift. The master steps by ``step`` and shortens a step to land on the next sample
instant, or on a block's breakpoint (a time its outputs jump, such as a scheduled command), when one falls inside it
(event scheduling on the common grid): what changes at t then acts from t on. A block without a sample time steps at
every communication point; a sampled block only at its instants ``t0 + offset + k * period``, with
``do_step(t, period)``: it reads its inputs at the instant and its outputs hold until the next one.

Order. Gauss-Seidel (default): blocks step one after another in an order given by the connections (a block after
the blocks it reads, cycles broken at the first-added block that reads nothing directly through), each reading the
newest outputs, i.e. those already advanced this step. Jacobi: every input is read at the start of the step from the
outputs at ``t_n``, then all blocks step; a block's direct feedthrough is then seen one step late, which is why
Jacobi accepts an algebraic loop that Gauss-Seidel refuses.

Incremental use. ``run()`` is ``initialize()``, ``advance_to(stop_time)``, ``terminate()``. A caller that steps the
diagram as something else happens (the simulated rig, stepped while a bench waits for a frame) calls those itself:
``advance_to(t)`` or ``advance_until(condition, t_max)`` as often as it likes, on an open-ended master
(``stop_time=None``), which keeps no history beyond the outputs it is asked to record.

Adaptive step (``MasterSettings.adaptive``): step doubling. From a saved state of every block, one step of H and two
of H/2 are taken; their difference on the chosen outputs estimates the local coupling error. If it is within
``atol + rtol |y|`` the two half steps are kept, else every block is restored (FMUs through fmi2SetFMUstate) and the
step is redone smaller. Every block must be able to roll back.
"""

import bisect
import math
import operator
from dataclasses import dataclass, field
from fractions import Fraction

import numpy as np

from cosim.blocks import did_you_mean, exact
from cosim.errors import ConfigError, NumericalError

ORDERS = ("gauss-seidel", "jacobi")
SPAN_POINTS = 256      # communication points one do_steps call may take: observers (progress) and Ctrl-C between
MAX_TICKS_PER_STEP = 1_000_000
TIME_TOLERANCE = 1e-10  # s: a time this close to a communication point is on it (advance_to / advance_until)


def _reader(reads):
    """A function returning the values of the (source block, output port) pairs ``reads``, in order: one bulk read
    (``get_outputs``) where they are all one block's, else a read per port."""
    if len({id(src) for src, _ in reads}) == 1:
        src, ports = reads[0][0], [p for _, p in reads]
        return lambda: src.get_outputs(ports)
    return lambda: [src.get_output(p) for src, p in reads]


@dataclass(frozen=True)
class AdaptiveStep:
    """Step-doubling control of the communication step on ``outputs`` ("block.port", Real)."""

    outputs: tuple
    rtol: float = 1e-4
    atol: float = 1e-9          # in the outputs' own SI units
    min_step: float = 1e-6      # s; the step is never made smaller than this
    safety: float = 0.9

    def __post_init__(self):
        object.__setattr__(self, "outputs", tuple(self.outputs))
        if not self.outputs:
            raise ConfigError("adaptive.outputs = () is not allowed: name at least one 'block.port' to control")
        for key in ("rtol", "atol", "min_step"):
            if not getattr(self, key) > 0.0:
                raise ConfigError(f"adaptive.{key} = {getattr(self, key)!r} is not allowed: must be > 0")


@dataclass(frozen=True)
class MasterSettings:
    """How the master runs. ``step`` is the communication step (s), the largest step when adaptive."""

    step: float
    stop_time: float                    # s; None: open-ended, stepped only by advance_to / advance_until
    start_time: float = 0.0
    order: str = "gauss-seidel"
    gauss_seidel_order: tuple = None    # block names, to override the order found from the connections
    record: tuple = ()                  # "block.port" names, recorded at every accepted communication point
    adaptive: AdaptiveStep = None

    def __post_init__(self):
        object.__setattr__(self, "record", tuple(self.record))
        if not self.step > 0.0:
            raise ConfigError(f"step = {self.step!r} s is not allowed: must be > 0")
        if self.stop_time is not None and not self.stop_time > self.start_time:
            raise ConfigError(f"stop_time = {self.stop_time!r} s is not allowed: must be > start_time "
                              f"({self.start_time!r} s)")
        if self.order not in ORDERS:
            raise ConfigError(f"order = {self.order!r} is not allowed: one of {', '.join(ORDERS)}"
                              f"{did_you_mean(self.order, ORDERS)}")
        if self.adaptive is not None and self.adaptive.min_step > self.step:
            raise ConfigError(f"adaptive.min_step = {self.adaptive.min_step!r} s is not allowed: must be <= step "
                              f"({self.step!r} s)")


@dataclass
class MasterResult:
    """What a run produced: the time points, the recorded signals by "block.port", and how the steps went."""

    time: np.ndarray
    signals: dict
    step_sizes: list = field(default_factory=list)   # s, every accepted step in order
    rejected: int = 0                                 # adaptive steps rejected and redone smaller
    message: str = ""

    def __getitem__(self, name):
        return self.signals[name]


class Diagram:
    """Blocks and the connections between their ports, by name."""

    def __init__(self):
        self.blocks = {}
        self.connections = []   # (src block, src port, dst block, dst port)
        self.fixed = {}         # (block, input) -> constant value

    def add(self, block):
        if block.name in self.blocks:
            raise ConfigError(f"block name {block.name!r} is used twice")
        self.blocks[block.name] = block
        return block

    def connect(self, source, destination):
        """Wire output ``source`` ("block.port") to input ``destination``."""
        src = self.resolve(source, "output")
        dst = self.resolve(destination, "input")
        self._check_undriven(dst, destination)
        self.connections.append(src + dst)

    def fix(self, destination, value):
        """Hold input ``destination`` ("block.port") at a constant ``value``."""
        dst = self.resolve(destination, "input")
        self._check_undriven(dst, destination)
        self.fixed[dst] = value

    def _check_undriven(self, dst, text):
        drivers = [f"{c[0]}.{c[1]}" for c in self.connections if c[2:] == dst]
        drivers += ["a fixed value"] if dst in self.fixed else []
        if drivers:
            raise ConfigError(f"{text}: input already driven by {drivers[0]}; an input takes exactly one driver")

    def resolve(self, text, kind):
        """(block name, port) of "block.port", checked to be an existing port of that kind."""
        block_name, dot, port = str(text).partition(".")
        if not dot or not port:
            raise ConfigError(f"port {text!r} is not allowed: write 'block.port'")
        block = self.blocks.get(block_name)
        if block is None:
            raise ConfigError(f"{text}: no block named {block_name!r}{did_you_mean(block_name, self.blocks)}; "
                              f"blocks: {', '.join(self.blocks) or 'none'}")
        block.check_port(port, kind)
        return block_name, port

    # --- build-time checks ---------------------------------------------------------------------------------------
    def check(self, order):
        """Refuse a dangling input and, for Gauss-Seidel, an algebraic loop; return the Gauss-Seidel block order.

        An input that its block gives a start value (``Block.input_defaults``, as an FMU's input variables have one)
        holds that value when nothing drives it."""
        driven = {c[2:] for c in self.connections} | set(self.fixed)
        for b in self.blocks.values():
            for i, value in b.input_defaults.items():
                if (b.name, i) not in driven:
                    self.fixed[(b.name, i)] = value
                    driven.add((b.name, i))
        dangling = [f"{b.name}.{i}" for b in self.blocks.values() for i in b.inputs if (b.name, i) not in driven]
        if dangling:
            raise ConfigError(f"dangling input{'s' if len(dangling) > 1 else ''} {', '.join(dangling)}: connect "
                              f"each input to an output, or hold it with Diagram.fix(port, value)")
        loop = self.algebraic_loop()
        if loop and order == "gauss-seidel":
            raise ConfigError(
                f"algebraic loop {' -> '.join(loop)}: each block on it passes an input straight to an output, so no "
                f"stepping order can give every block its newest input. Break the loop with a block that has state "
                f"(no direct feedthrough), or use order = 'jacobi', which reads every input from the previous "
                f"communication point and so delays each connection by one step")

    def algebraic_loop(self):
        """A cycle of connections and direct feedthroughs as "block.port" names (outputs and the inputs they drive,
        e.g. ``[a.y, b.u, b.z, a.v, a.y]``), or [] if there is none."""
        readers = {}   # output (block, port) -> [(input it drives, output that follows that input instantly)]
        for sb, sp, db, dp in self.connections:
            through = sorted(o for i, o in self.blocks[db].feedthrough if i == dp)
            readers.setdefault((sb, sp), []).extend(((db, dp), (db, o)) for o in through)
        state, path = {}, []   # path: alternating output, input, output ...

        def visit(node):
            state[node] = "open"
            path.append(node)
            for via, nxt in readers.get(node, ()):
                if state.get(nxt) == "open":
                    return path[path.index(nxt):] + [via, nxt]
                if nxt not in state:
                    path.append(via)
                    found = visit(nxt)
                    if found:
                        return found
                    path.pop()
            state[node] = "done"
            path.pop()
            return []

        for node in list(readers):
            if node not in state:
                found = visit(node)
                if found:
                    return [f"{b}.{p}" for b, p in found]
        return []

    def gauss_seidel_order(self):
        """Block names: each after the blocks it reads where the connections allow; a block that reads another
        through a direct feedthrough always after it."""
        edges = {(sb, db, any(i == dp for i, _ in self.blocks[db].feedthrough))
                 for sb, sp, db, dp in self.connections if sb != db}
        remaining = list(self.blocks)
        order = []
        while remaining:
            inbound = {b: [(s, hard) for s, d, hard in edges if d == b and s in remaining] for b in remaining}
            ready = [b for b in remaining if not inbound[b]]
            ready = ready or [b for b in remaining if not any(hard for _, hard in inbound[b])]
            if not ready:
                raise ConfigError(f"blocks {', '.join(remaining)} read each other through direct feedthroughs; "
                                  f"no Gauss-Seidel order exists: use order = 'jacobi'")
            order.append(ready[0])
            remaining.remove(ready[0])
        return order

    def check_order(self, names):
        if sorted(names) != sorted(self.blocks):
            raise ConfigError(f"gauss_seidel_order = {list(names)!r} is not allowed: it must list every block "
                              f"once ({', '.join(self.blocks)})")
        rank = {n: k for k, n in enumerate(names)}
        for sb, sp, db, dp in self.connections:
            if sb != db and any(i == dp for i, _ in self.blocks[db].feedthrough) and rank[sb] > rank[db]:
                raise ConfigError(f"gauss_seidel_order: {db} reads {sb}.{sp} through a direct feedthrough and "
                                  f"must come after {sb}")
        return list(names)


def _gcd(a, b):
    """Greatest common divisor of two positive fractions."""
    return Fraction(math.gcd(a.numerator * b.denominator, b.numerator * a.denominator), a.denominator * b.denominator)


class Master:
    """Steps a checked :class:`Diagram` under :class:`MasterSettings`; see the module docstring."""

    def __init__(self, diagram, settings):
        self.diagram = diagram
        self.settings = settings
        diagram.check(settings.order)
        if settings.order == "jacobi":          # every block reads the outputs at t_n: order is irrelevant
            self.order = list(diagram.blocks)
        elif settings.gauss_seidel_order:
            self.order = diagram.check_order(settings.gauss_seidel_order)
        else:
            self.order = diagram.gauss_seidel_order()
        self.blocks = [diagram.blocks[n] for n in self.order]
        self._record = [diagram.resolve(name, "output") for name in settings.record]
        self._readers = self._make_readers()
        self._make_grid()
        self._make_plan()
        if settings.adaptive is not None:
            self._controlled = [diagram.resolve(name, "output") for name in settings.adaptive.outputs]
            stuck = [b.name for b in self.blocks if not b.can_rollback]
            if stuck:
                raise ConfigError(f"adaptive step needs every block to roll back; {', '.join(stuck)} cannot "
                                  f"(an FMU needs canGetAndSetFMUstate, a Python object get_state/set_state)")
        self.n = 0
        self._recorder = None
        self._numeric = None        # (row length, picker of its numeric slots): see _numbers

    # --- grid ------------------------------------------------------------------------------------------------------
    def _make_grid(self):
        s = self.settings
        tick = exact(s.step)
        start = exact(s.start_time)
        stop = math.inf if s.stop_time is None else exact(s.stop_time)
        for b in self.blocks:
            if b.sample_time is not None:
                period, offset = b.sample_time.fractions()
                tick = _gcd(tick, period)
                tick = _gcd(tick, offset) if offset else tick
        breakpoints = sorted({exact(t) for b in self.blocks for t in b.breakpoints if start < exact(t) < stop})
        for t in breakpoints:
            tick = _gcd(tick, t - start)
        self.base_ticks = 1                     # ticks per grid point
        if s.adaptive is not None:               # finer ticks down to min_step, by halving
            halvings = max(1, math.ceil(math.log2(float(tick) / s.adaptive.min_step)) + 1)  # 2 ticks <= min_step
            self.base_ticks = 2 ** halvings
            tick = tick / self.base_ticks
        span = tick * self.base_ticks if s.stop_time is None else exact(s.stop_time) - exact(s.start_time)
        if (span / tick).denominator != 1:
            raise ConfigError(f"stop_time - start_time = {float(span)!r} s is not allowed: it must be a whole "
                              f"number of communication steps of {float(tick * self.base_ticks)!r} s")
        if exact(s.step) / tick > MAX_TICKS_PER_STEP * self.base_ticks:
            raise ConfigError(f"step = {s.step!r} s and the sample times need a grid of {float(tick)!r} s, more "
                              f"than {MAX_TICKS_PER_STEP} points per step: choose commensurate sample times")
        self.tick = tick
        self.tick_s = float(tick)
        self.t0 = float(s.start_time)
        # time_at(n) = (a + n b) / c: the exact start + n tick over a common denominator, one correctly rounded
        # division of Python integers
        c = start.denominator * tick.denominator
        self._time_terms = (start.numerator * tick.denominator, tick.numerator * start.denominator, c)
        self.n_stop = None if s.stop_time is None else int(span / tick)
        self.step_ticks = int(exact(s.step) / tick)
        self.breakpoint_ticks = [int((t - start) / tick) for t in breakpoints]
        self.sampling = {}                        # block name -> (period, offset) in ticks
        for b in self.blocks:
            if b.sample_time is not None:
                period, offset = b.sample_time.fractions()
                self.sampling[b.name] = (int(period / tick), int(offset / tick))

    def time_at(self, n):
        """Communication point n, s: the exact time start + n tick, rounded once to the nearest double (so a command
        stamped 0.3 s finds the master at exactly 0.3, and a twin forming the grid as float(k * step) finds the
        same points)."""
        a, b, c = self._time_terms
        return (a + n * b) / c

    def _due(self, name, n):
        period, offset = self.sampling[name]
        return n >= offset and (n - offset) % period == 0

    def _next_instant(self, n, n_end):
        """The first sample instant of any sampled block, or breakpoint of any block, strictly after tick n, or
        ``n_end``."""
        nxt = n_end
        for period, offset in self.sampling.values():
            k = offset if n < offset else offset + ((n - offset) // period + 1) * period
            nxt = min(nxt, k)
        i = bisect.bisect_right(self.breakpoint_ticks, n)
        if i < len(self.breakpoint_ticks):
            nxt = min(nxt, self.breakpoint_ticks[i])
        return nxt

    # --- plan: bound methods and port lists, so a step does no lookups -------------------------------------------
    def _make_plan(self):
        blocks = self.diagram.blocks
        sources = {(db, dp): (blocks[sb], sp) for sb, sp, db, dp in self.diagram.connections}
        self._plan = []
        for b in self.blocks:
            wired = [i for i in b.inputs if (b.name, i) in sources]
            period = None if b.sample_time is None else float(b.sample_time.period)
            self._plan.append((b, wired, _reader([sources[(b.name, i)] for i in wired]), period))
        self._batch = self._batch_plan(sources)

    def _batch_plan(self, sources):
        """The spans plan (see :meth:`_advance_spans`), or None when the diagram must be stepped point by point:
        Gauss-Seidel at a fixed step, no sampled block, one block that can step many times in one call, every other
        block either a piecewise-constant source (reading nothing) or a port-less observer, and that block's inputs
        driven by those sources or held fixed."""
        s = self.settings
        if s.order != "gauss-seidel" or s.adaptive is not None or self.sampling:
            return None
        many = [b for b in self.blocks if b.can_step_many]
        if len(many) != 1:
            return None
        block = many[0]
        others = [b for b in self.blocks if b is not block]
        if any(b.inputs or (b.outputs and not b.piecewise_constant) for b in others):
            return None
        if any(src is block for src, _ in sources.values()):      # it reads itself: an algebraic loop anyway
            return None
        record = [(0, p) if b == block.name else (1, (self.diagram.blocks[b], p)) for b, p in self._record]
        ports = [p for kind, p in record if kind == 0]
        # a recorded row: the block's columns and the sources' held values, at these places of the record
        self._batch_columns = ([k for k, (kind, _) in enumerate(record) if kind == 0],
                               [k for k, (kind, _) in enumerate(record) if kind != 0])
        return block, [b for b in others if b.outputs], [b for b in others if not b.outputs], record, ports

    # --- running ---------------------------------------------------------------------------------------------------
    def initialize(self, recorder=None):
        """Initialize every block at the start time, make the inputs consistent with the outputs at t0, and start
        the record (the first recorded point is t0) in ``recorder`` (``cosim.recorder``; default: in memory)."""
        from cosim.recorder import MemoryRecorder

        self._recorder = None
        recorder = MemoryRecorder() if recorder is None else recorder
        expected = None if self.settings.adaptive or self.n_stop is None else \
            math.ceil(self.n_stop / self.step_ticks) + 1   # points, at least
        self._times, self._rows = recorder.open(self.settings.record, expected)
        self._recorder = recorder
        t0 = self.t0
        for b in self.blocks:
            b.initialize(t0)
        for (block, port), value in self.diagram.fixed.items():
            self.diagram.blocks[block].set_input(port, value)
        self._held = {}  # block name -> the input values last set on it (see _step)
        for b, names, reads, _ in self._plan:
            if names:
                self._held[b.name] = reads()
                b.set_inputs(names, self._held[b.name])
        self.n = 0
        self._m = self.step_ticks                    # the adaptive step, ticks, carried from call to call
        self._keep = self.n_stop is not None or bool(self._record)
        self._steps, self._rejected = [], 0
        if self._keep:
            self._times.append(self.time)
            self._rows.append(self._row())

    def terminate(self):
        for b in self.blocks:
            b.terminate()

    @property
    def time(self):
        return self.time_at(self.n)

    def advance(self, h):
        """Take one communication step of ``h`` s (a whole number of grid ticks) with the chosen order; nothing is
        recorded (a caller's own rollback: see save / restore)."""
        ticks = round(h / self.tick_s)
        if ticks <= 0 or abs(ticks * self.tick_s - h) > 1e-9 * h:
            raise ConfigError(f"step {h!r} s is not a whole number of grid ticks of {self.tick_s!r} s")
        if self._next_instant(self.n, self.n + ticks) < self.n + ticks:
            raise ConfigError(f"a step of {h!r} s from t = {self.time!r} s would skip a sample instant")
        self._step(self.n, ticks)

    def advance_to(self, t):
        """Step (recording as ``run`` does) to the first grid point at or after ``t`` (s), shortening the last step
        to land on it as on a sample instant; returns the time reached. Times within 0.1 ns of a grid point count
        as on it (below the simulated bus's 1 ns resolution, far above the rounding of a double near 1e5 s)."""
        self._advance(self._tick_at_or_after(t), None)
        return self.time

    def advance_until(self, condition, t_max):
        """Step until ``condition()`` is true after a step (returns True) or the first grid point at or after
        ``t_max`` (s) is reached as in :meth:`advance_to` (returns False). ``condition`` runs after every step."""
        return self._advance(self._tick_at_or_after(t_max), condition)

    def result(self):
        """A :class:`MasterResult` of what was recorded since :meth:`initialize`: closes the recorder (the default,
        in-memory one may be read again; a streaming one is finished)."""
        time, signals = self._recorder.close()
        steps, rejected = self._steps, self._rejected
        message = f"{len(steps)} steps" + (f", {rejected} rejected and redone smaller" if rejected else "")
        return MasterResult(time, signals, steps, rejected, message)

    def _tick_at_or_after(self, t):
        if self.n_stop is not None and t > self.time_at(self.n_stop) + TIME_TOLERANCE:
            raise ConfigError(f"t = {t!r} s is past stop_time = {self.settings.stop_time!r} s")
        ticks = (t - self.t0 - min(TIME_TOLERANCE, 1e-3 * self.tick_s)) / self.tick_s
        n = max(self.n, math.ceil(ticks))
        return n + (-n % self.base_ticks)            # a communication point of the (adaptive) base grid

    def _advance(self, n_end, until):
        if self.settings.adaptive is None:
            return self._advance_fixed(n_end, until)
        return self._advance_adaptive(n_end, until)

    def _step(self, n, m):
        """Advance every block from tick n to tick n + m (sampled blocks only at their instants)."""
        t = self.time_at(n)
        h = m * self.tick_s
        held = self._held  # a block's inputs hold (zero-order) between steps: set only those that changed
        if self.settings.order == "jacobi":
            due = [(b, names, reads(), period)
                   for b, names, reads, period in self._plan if period is None or self._due(b.name, n)]
            for b, names, values, period in due:
                if names and values != held.get(b.name):
                    b.set_inputs(names, values)
                    held[b.name] = values
                b.do_step(t, h if period is None else period)
        else:
            for b, names, reads, period in self._plan:
                if period is not None and not self._due(b.name, n):
                    continue
                if names:
                    values = reads()
                    if values != held.get(b.name):
                        b.set_inputs(names, values)
                        held[b.name] = values
                b.do_step(t, h if period is None else period)
        self.n = n + m

    def _make_readers(self):
        """One bulk read per block of the recorded outputs, and where each value goes in the row."""
        by_block = {}
        for k, (b, p) in enumerate(self._record):
            by_block.setdefault(b, []).append((k, p))
        return [(self.diagram.blocks[b].get_outputs, [p for _, p in kp], [k for k, _ in kp])
                for b, kp in by_block.items()]

    def _row(self):
        if len(self._readers) == 1 and self._readers[0][2] == list(range(len(self._record))):
            row = self._readers[0][0](self._readers[0][1])         # one block, in order: its list is the row
        else:
            row = [None] * len(self._record)
            for read, ports, slots in self._readers:
                for k, value in zip(slots, read(ports)):
                    row[k] = value
        self._check_row(row, self.time)
        return row

    def _check_row(self, row, t):
        """Raise NumericalError naming the first recorded output in ``row`` (the point at time t) that is not
        finite."""
        try:
            total = sum(row)                           # finite if every value is (an overflow is looked at below)
        except TypeError:                              # a text output (a firmware state's name): the numbers only
            try:
                total = sum(self._numbers(row))
            except TypeError:                          # something else that is not a number
                total = sum(v for v in row if isinstance(v, (int, float)))
        if not math.isfinite(total):
            for name, value in zip(self.settings.record, row):
                if isinstance(value, float) and not math.isfinite(value):
                    raise NumericalError(f"{name} = {value} at t = {t!r} s: the simulation blew up")

    def _numbers(self, row):
        """The values of a row that also holds text, but for the slots that held text in the first such row of its
        length (a text output stays text)."""
        if self._numeric is None or self._numeric[0] != len(row):
            slots = [k for k, v in enumerate(row) if not isinstance(v, str)]
            pick = operator.itemgetter(*slots) if len(slots) > 1 else (lambda r, s=slots: [r[k] for k in s])
            self._numeric = (len(row), pick)
        return self._numeric[1](row)

    def run(self, recorder=None, until=None):
        """Initialize, step to the stop time, terminate; return a :class:`MasterResult`.

        ``recorder`` (``cosim.recorder``; default: in memory) receives every accepted communication point's row and
        decides what the result keeps. ``until``: a condition run after every step; the run ends at the first step
        after which it holds, if that comes before the stop time."""
        if self.n_stop is None:
            raise ConfigError("run() needs MasterSettings.stop_time; an open-ended master is stepped with "
                              "advance_to / advance_until")
        try:
            self.initialize(recorder)
            self._advance(self.n_stop, until)
        except BaseException:
            if self._recorder is not None:
                self._recorder.abort()
            raise
        finally:
            self.terminate()
        return self.result()

    def _accepted(self, m):
        """Book one accepted step of m ticks (the master is at its end)."""
        if self._keep:
            self._steps.append(m * self.tick_s)
            self._times.append(self.time)
            self._rows.append(self._row())

    def _advance_fixed(self, n_end, until):
        """Steps of ``step`` up to tick n_end, each shortened to land on a sample instant that falls inside it."""
        if until is None and self._batch is not None:
            return self._advance_spans(n_end)
        breakpoint_ = self._next_instant(self.n, n_end)
        keep, step_ticks = self._keep, self.step_ticks
        while self.n < n_end:
            m = min(step_ticks, breakpoint_ - self.n)
            self._step(self.n, m)
            if self.n >= breakpoint_:
                breakpoint_ = self._next_instant(self.n, n_end)
            if keep:
                self._accepted(m)
            if until is not None and until():
                return True
        return False

    def _advance_spans(self, n_end):
        """The same steps as :meth:`_advance_fixed`, taken span by span: between two breakpoints nothing the block
        reads can change and nothing reads it, so its steps over the span (at most SPAN_POINTS of them) are one
        ``do_steps`` call, which returns every step's recorded outputs as the rows of an array (the same numbers as
        stepping it point by point). The sources step once at the span's start (their values over it), the
        observers once at its end. The span's rows go to the recorder as one table where it takes tables
        (``add_table``), else row by row."""
        block, sources, observers, record, ports = self._batch
        names, reads = next((n, r) for b, n, r, _ in self._plan if b is block)
        add_table = getattr(self._recorder, "add_table", None)
        while self.n < n_end:
            n0, nb = self.n, self._next_instant(self.n, n_end)
            nb = min(nb, n0 + SPAN_POINTS * self.step_ticks)
            ends = np.append(np.arange(n0 + self.step_ticks, nb, self.step_ticks, dtype=np.int64), nb)
            starts = np.concatenate(([n0], ends[:-1]))
            t, span = self.time_at(n0), (nb - n0) * self.tick_s
            for src in sources:
                src.do_step(t, span)
            if names:
                values = reads()
                if values != self._held.get(block.name):
                    block.set_inputs(names, values)
                    self._held[block.name] = values
            steps = (ends - starts) * self.tick_s
            times = self.times_at(ends)                    # the span's points; each step starts where the last ended
            outputs = block.do_steps(np.concatenate(([t], times[:-1])), steps, ports)
            for obs in observers:
                obs.do_step(t, span)
            self.n = nb
            if self._keep:
                held = [p[0].get_output(p[1]) for kind, p in record if kind != 0]        # the sources'
                numeric = all(isinstance(v, (int, float)) for v in held)        # else a text among them
                table = np.empty((len(ends), len(record)), dtype=float if numeric else object)
                table[:, self._batch_columns[0]] = outputs
                table[:, self._batch_columns[1]] = held
                self._steps.extend(steps.tolist())
                if numeric:
                    self._check_table(table, times)
                else:
                    for row, te in zip(table.tolist(), times.tolist()):
                        self._check_row(row, te)
                if numeric and add_table is not None:
                    add_table(times, table)
                else:
                    self._times.extend(times.tolist())
                    self._rows.extend(table.tolist())
        return False

    def times_at(self, ns):
        """:meth:`time_at` of each tick of the integer array ``ns``, as an array: one IEEE division of integers
        below 2**53 is correctly rounded, as Python's division of its integers is (above, Python's is used)."""
        a, b, c = self._time_terms
        top = a + int(ns[-1]) * b if len(ns) else 0
        if max(abs(a), abs(top), c) < 2 ** 53:
            return (a + ns.astype(np.float64) * b) / c
        return np.array([self.time_at(int(n)) for n in ns])

    def _check_table(self, table, times):
        """Raise NumericalError naming the first recorded output in ``table`` (a span's rows, at ``times``) that is
        not finite, and its time, as :meth:`_check_row` does for a row."""
        bad = np.flatnonzero(~np.isfinite(table.ravel()))
        if bad.size:
            row, k = divmod(int(bad[0]), table.shape[1])
            raise NumericalError(f"{self.settings.record[k]} = {float(table[row, k])} at t = {float(times[row])!r} s: "
                                 f"the simulation blew up")

    # --- adaptive step: step doubling with rollback --------------------------------------------------------------
    def save(self):
        """A snapshot of every block (for :meth:`restore`)."""
        return self.n, [b.get_state() for b in self.blocks]

    def restore(self, snapshot):
        n, states = snapshot
        for b, state in zip(self.blocks, states):
            b.set_state(state)
        self._held.clear()  # a restored block's inputs may be older than the values last set: set them all again
        self.n = n

    def release(self, snapshot):
        for b, state in zip(self.blocks, snapshot[1]):
            b.release_state(state)

    def _controlled_values(self):
        return np.array([float(self.diagram.blocks[b].get_output(p)) for b, p in self._controlled])

    def _advance_adaptive(self, n_end, until):
        a = self.settings.adaptive
        m_max = self.step_ticks
        m = self._m
        while self.n < n_end:
            n = self.n
            m = min(m, self._next_instant(n, n_end) - n)
            m -= m % 2                                   # the grid guarantees every breakpoint is an even tick
            snapshot = self.save()
            self._step(n, m)
            y_full = self._controlled_values()
            self.restore(snapshot)
            self._step(n, m // 2)
            mid_time, mid_row = self.time, self._row() if self._keep else None
            self._step(n + m // 2, m // 2)
            y_half = self._controlled_values()
            scale = a.atol + a.rtol * np.abs(y_half)
            err = float(np.max(np.abs(y_half - y_full) / scale))
            if not math.isfinite(err):
                raise NumericalError(f"adaptive step: error estimate {err} at t = {self.time_at(n)!r} s")
            if err <= 1.0 or m == 2:
                self.release(snapshot)
                if self._keep:
                    self._times.append(mid_time)
                    self._rows.append(mid_row)
                    self._steps.append(m // 2 * self.tick_s)
                self._accepted(m // 2)
                factor = 2.0 if err == 0.0 else min(2.0, a.safety * err ** -0.5)
                m = max(2, min(m_max, 2 * int(m * factor / 2)))
                if until is not None and until():
                    self._m = m
                    return True
            else:
                self.restore(snapshot)
                self.release(snapshot)
                self._rejected += 1
                m = max(2, 2 * int(m * max(0.2, a.safety * err ** -0.5) / 2))
        self._m = m
        return False
