"""Bench controller: frames and E2E against the DBC, command sequencing against a scripted firmware, config, CLI.

The scripted firmware here is written from the DBC only (cantools encodes its frames, a hand-written CRC8 protects
them), so these tests check the bench against the contract, not against the bench's own codec. It runs over
python-can's ``virtual`` interface (which delivers in-process, synchronously), behind a bus that has a clock of its
own (controller/clocks.py: ``bus.clock``, ``recv`` waiting on it): a deterministic 1 ms clock on which waiting steps
the scripted firmware, so times in these tests are exact multiples of the tick; one test runs the same against a
free-running thread on the wall clock.
"""

import collections
import dataclasses
import io
import json
import math
import os
import subprocess
import sys
import threading
import time
import uuid

import can
import cantools
import pytest

from controller import bench, can_config
from controller.errors import BenchCommandError, ConfigError, InterfaceError
from plant_models import jit

DB = cantools.database.load_file(str(bench.DBC_PATH))
BY_ID = {m.frame_id: m for m in DB.messages}
TICK = 1e-3  # s, the scripted firmware's loop period (the firmware's default 1 kHz)


def crc8_autosar(data):
    """CRC-8/AUTOSAR written from its definition (poly 0x2F, init 0xFF, xorout 0xFF, no reflection)."""
    crc = 0xFF
    for byte in data:
        crc ^= byte
        for _ in range(8):
            crc = ((crc << 1) ^ 0x2F) & 0xFF if crc & 0x80 else (crc << 1) & 0xFF
    return crc ^ 0xFF


def protect(message, payload):
    """Profile 2 protection by hand: CRC over bytes 1..n-1 followed by the message's data id."""
    data_id = message.dbc.attributes["E2EDataID"].value
    payload = bytearray(payload)
    payload[0] = crc8_autosar(bytes(payload[1:]) + bytes([data_id]))
    return bytes(payload)


# --- frames and E2E --------------------------------------------------------------------------------------------------

def test_reference_crc8_has_the_catalogued_check_value():
    # CRC-8/AUTOSAR's check value from the CRC catalogue (and the AUTOSAR CRC spec): crc("123456789") = 0xDF
    assert crc8_autosar(b"123456789") == 0xDF


@pytest.mark.parametrize("name", [m.name for m in DB.messages])
def test_encode_matches_dbc_and_hand_crc(name):
    codec = bench.FrameCodec(DB)
    message = DB.get_message_by_name(name)
    for counter in range(0, 40, 3):  # wraps past 15
        values = {}
        for i, signal in enumerate(message.signals):
            if signal.name in ("CRC", "Counter"):
                continue
            span = signal.maximum - signal.minimum
            raw = signal.minimum + span * ((i * 7 + counter) % 11) / 10  # spread across the range, ends included
            values[signal.name] = round(raw / signal.scale) * signal.scale
        payload = codec.encode(name, values, counter)
        assert len(payload) == message.length
        assert payload[1] & 0x0F == counter % 16
        assert payload[0] == protect(message, payload)[0]
        decoded = message.decode(payload, decode_choices=False)
        for key, value in values.items():
            assert decoded[key] == pytest.approx(value, abs=message.get_signal_by_name(key).scale / 2)
        decoded_message, signals = codec.decode(message.frame_id, payload)
        assert decoded_message is message and signals["Counter"] == counter % 16


def test_encode_refuses_values_outside_the_dbc_range():
    codec = bench.FrameCodec(DB)
    with pytest.raises(cantools.database.EncodeError):
        codec.encode("HCM_Command", {"Request": "GRASP", "ClosingTarget": 260e3}, 0)


def test_every_single_bit_flip_is_rejected():
    # a CRC with a non-zero x^0 term and degree 8 detects every single-bit error in an 8-byte frame
    codec = bench.FrameCodec(DB)
    good = codec.encode("HCM_Telemetry", {"State": 3, "ClosingPressure": 123e3}, 5)
    for bit in range(64):
        bad = bytearray(good)
        bad[bit // 8] ^= 1 << (bit % 8)
        with pytest.raises(bench.E2EError):
            codec.decode(0x200, bytes(bad))
    with pytest.raises(bench.E2EError, match="length"):
        codec.decode(0x200, good[:7])
    assert codec.decode(0x7FF, good) == (None, None)


def test_wrong_data_id_is_rejected():
    # a frame protected with another message's data id must not pass (the data id is part of the CRC)
    telemetry, status = DB.get_message_by_name("HCM_Telemetry"), DB.get_message_by_name("HCM_Status")
    payload = bytearray(telemetry.encode({s.name: 0 for s in telemetry.signals}))
    payload[0] = crc8_autosar(bytes(payload[1:]) + bytes([status.dbc.attributes["E2EDataID"].value]))
    with pytest.raises(bench.E2EError, match="CRC"):
        bench.FrameCodec(DB).decode(telemetry.frame_id, bytes(payload))


def test_counter_check_rejects_repeats_and_counts_gaps():
    check = bench.CounterCheck()
    assert [check.accept(c) for c in (14, 15, 15, 0, 3, 3, 4)] == [True, True, False, True, True, False, True]
    assert check.lost == 2  # 1 and 2 missing between 0 and 3


# --- a scripted firmware, written from the DBC ------------------------------------------------------------------------

@dataclasses.dataclass
class Script:
    inflate_ticks: int = 30      # GRASP -> SNAPPED
    snapped_ticks: int = 10      # SNAPPED -> HOLDING
    release_ticks: int = 40      # RELEASE -> OPEN
    refuse_above: float = 200e3  # ClosingTarget above this is refused (Pa)
    drop_commands: int = 0       # the first N commands are lost
    ignore_commands: bool = False
    fault_on_grasp: str = ""     # go to FAULT with this code instead of inflating
    start_fault: str = ""        # start in FAULT with this code (e.g. left by an earlier session)
    mute_in: str = ""            # stop sending telemetry once in this state (a firmware that hangs there)
    corrupt_every: int = 0       # every k-th telemetry frame goes out with a broken CRC
    replay_every: int = 0        # every k-th telemetry frame is followed by a copy of itself


class ScriptedFirmware:
    """A firmware stand-in that follows the DBC's comments: states, CommandRefused, status counters, E2E checks."""

    def __init__(self, bus, script):
        self.bus, self.script = bus, script
        self.tick = 0
        self.state, self.fault, self.timer = "OPEN", "NONE", 0
        if script.start_fault:
            self.state, self.fault = "FAULT", script.start_fault
        self.refused, self.refused_count = 0, 0
        self.rx = {"HCM_Command": None, "HCM_Heartbeat": None}
        self.rejected_counter = 0
        self.commands = []     # (time, request)
        self.heartbeats = []   # times
        self.tx_counter = {"HCM_Telemetry": 0, "HCM_Status": 0}
        self.telemetry_sent = self.corrupted = self.replayed = 0
        self.muted = False

    @property
    def time(self):
        return self.tick * TICK

    def step(self):
        while (msg := self.bus.recv(timeout=0)) is not None:
            self._receive(msg)
        self._advance_state()
        self.muted = self.muted or self.state == self.script.mute_in
        if self.tick % 10 == 0 and not self.muted:
            self._send_telemetry()
        if self.tick % 100 == 0:
            self._send("HCM_Status", {"RefusedRange": self.refused_count, "RejectedCounter": self.rejected_counter})
        self.tick += 1

    def _receive(self, msg):
        message = BY_ID.get(msg.arbitration_id)
        if message is None or message.name not in self.rx:
            return
        assert protect(message, msg.data) == bytes(msg.data), "the bench sent a frame with a wrong CRC"
        signals = message.decode(bytes(msg.data))
        last = self.rx[message.name]
        self.rx[message.name] = signals["Counter"]
        if last is not None and signals["Counter"] == last:
            self.rejected_counter += 1
            return
        if message.name == "HCM_Heartbeat":
            self.heartbeats.append(self.time)
            return
        self.commands.append((self.time, str(signals["Request"])))
        if self.script.drop_commands > 0:
            self.script.drop_commands -= 1
            return
        if self.script.ignore_commands:
            return
        if signals["ClosingTarget"] > self.script.refuse_above:
            self.refused, self.refused_count = 1, self.refused_count + 1
            return
        self.refused = 0
        request = str(signals["Request"])
        if request == "GRASP" and self.state == "OPEN":
            if self.script.fault_on_grasp:
                self.state, self.fault = "FAULT", self.script.fault_on_grasp
            else:
                self.state, self.timer = "INFLATING", self.script.inflate_ticks
        elif request == "RELEASE" and self.state in ("INFLATING", "SNAPPED", "HOLDING"):
            self.state, self.timer = "RELEASING", self.script.release_ticks
        elif request == "RESET_FAULT" and self.state == "FAULT":
            self.state, self.fault = "OPEN", "NONE"

    def _advance_state(self):
        if self.state not in ("INFLATING", "SNAPPED", "RELEASING"):
            return
        self.timer -= 1
        if self.timer > 0:
            return
        if self.state == "INFLATING":
            self.state, self.timer = "SNAPPED", self.script.snapped_ticks
        else:
            self.state = "HOLDING" if self.state == "SNAPPED" else "OPEN"

    def _send_telemetry(self):
        pressure = {"INFLATING": 100e3, "SNAPPED": 150e3}.get(self.state, 0.0)
        valves = {"INFLATING": (1, 0, 0, 0), "SNAPPED": (1, 0, 0, 0), "RELEASING": (0, 1, 1, 0)}.get(
            self.state, (0, 0, 0, 0))
        payload = self._send("HCM_Telemetry", {
            "State": self.state, "FaultCode": self.fault, "ClosingPressure": pressure, "CommandRefused": self.refused,
            "ClosingInletValve": valves[0], "ClosingExhaustValve": valves[1], "ReleaseInletValve": valves[2],
            "ReleaseExhaustValve": valves[3]})
        self.telemetry_sent += 1
        if self.script.replay_every and self.telemetry_sent % self.script.replay_every == 0:
            self.bus.send(can.Message(arbitration_id=0x200, data=payload, is_extended_id=False))
            self.replayed += 1

    def _send(self, name, signals):
        message = DB.get_message_by_name(name)
        values = {s.name: 0 for s in message.signals}
        values.update(signals, Counter=self.tx_counter[name])
        self.tx_counter[name] = (self.tx_counter[name] + 1) % 16
        payload = protect(message, message.encode(values))
        if name == "HCM_Telemetry" and self.script.corrupt_every and \
                (self.telemetry_sent + 1) % self.script.corrupt_every == 0:
            payload = bytes([payload[0] ^ 0x5A]) + payload[1:]
            self.corrupted += 1
        self.bus.send(can.Message(arbitration_id=message.frame_id, data=payload, is_extended_id=False))
        return payload


class SteppedBus(can.BusABC):
    """A bus with a clock of its own (controller/clocks.py), written here from that contract alone: python-can's
    virtual interface on the scripted firmware's 1 ms clock; ``recv(timeout)`` steps the firmware while it waits."""

    EPOCH = 1.7e9  # Unix time of the firmware's tick 0

    def __init__(self, channel, firmware):
        self.inner = can.Bus(interface="virtual", channel=channel)
        self.firmware = firmware
        self.clock = self
        self.channel_info = f"stepped {self.inner.channel_info}"
        super().__init__(channel)

    def now(self):
        return self.firmware.time

    def timestamp(self):
        return self.EPOCH + self.firmware.time

    def send(self, msg, timeout=None):
        self.inner.send(msg)

    def recv(self, timeout=None):
        deadline = self.now() + (timeout or 0.0)
        while (msg := self.inner.recv(timeout=0)) is None and self.now() < deadline:
            self.firmware.step()
        if msg is not None:
            msg.timestamp = self.timestamp()  # stamped on this bus's clock, as its contract says
        return msg

    def shutdown(self):
        self.inner.shutdown()
        super().shutdown()


@pytest.fixture
def rig(tmp_path):
    """(controller factory, firmware), each pair on a fresh virtual channel; buses shut down afterwards."""
    buses = []

    def make(script=None, params=bench.BenchParams(), log=None, channel_suffix=""):
        channel = f"bench-{uuid.uuid4()}{channel_suffix}"
        script = script or Script()
        firmware = ScriptedFirmware(can.Bus(interface="virtual", channel=channel), script)
        bench_bus = SteppedBus(channel, firmware)
        buses.extend([bench_bus, firmware.bus])
        session = bench.SessionLog(tmp_path / "log", log) if log else None
        controller = bench.BenchController(bench_bus, params=params, log=session)
        assert controller.clock is bench_bus  # found on the bus by duck typing
        return controller, firmware

    yield make
    for bus in buses:
        bus.shutdown()


# --- sequencing -------------------------------------------------------------------------------------------------------

def test_grasp_then_release_reach_holding_then_open(rig):
    controller, firmware = rig()
    result = controller.grasp()
    assert controller.snapshot().state == "HOLDING" and firmware.state == "HOLDING"
    # the firmware reaches HOLDING inflate+snapped ticks after the command; the bench sees it on the next telemetry
    # frame (every 10 ticks), one tick late at most for the send -> receive order inside a tick
    expected = (firmware.script.inflate_ticks + firmware.script.snapped_ticks) * TICK
    assert expected <= result.transitions[0].duration <= expected + 11 * TICK
    assert controller.snapshot().valves == (0, 0, 0, 0)
    controller.release()
    assert controller.snapshot().state == "OPEN" and firmware.state == "OPEN"
    assert [r for _, r in firmware.commands] == ["GRASP", "RELEASE"]
    assert firmware.rejected_counter == 0


def test_heartbeat_at_the_dbc_cycle_time(rig):
    controller, firmware = rig()
    controller.grasp()
    controller.release()
    period = DB.get_message_by_name("HCM_Heartbeat").cycle_time * 1e-3
    gaps = [b - a for a, b in zip(firmware.heartbeats, firmware.heartbeats[1:])]
    assert len(gaps) > 3
    # on the 1 ms grid the heartbeat goes out at the first tick at or after each due time
    assert all(abs(g - period) <= TICK + 1e-9 for g in gaps), gaps


def test_refused_command_raises_a_clear_error(rig):
    controller, firmware = rig(params=bench.BenchParams(closing_target=220e3))
    with pytest.raises(BenchCommandError, match="GRASP: refused by the firmware.*ClosingTarget=220 kPa"):
        controller.grasp()
    assert firmware.state == "OPEN" and len(firmware.commands) == 1  # a refusal is not repeated


def test_lost_commands_are_repeated_with_fresh_counters(rig):
    controller, firmware = rig(script=Script(drop_commands=2))
    result = controller.grasp()
    assert result.transitions[0].repeats == 2
    assert [r for _, r in firmware.commands] == ["GRASP"] * 3
    assert firmware.rejected_counter == 0  # each repeat carried a new counter


def test_no_reaction_gives_up_after_the_repeats(rig):
    params = bench.BenchParams(max_repeats=3)
    controller, firmware = rig(script=Script(ignore_commands=True), params=params)
    with pytest.raises(BenchCommandError, match="no reaction.*after 4 sends"):
        controller.grasp()
    assert len(firmware.commands) == 4
    times = [t for t, _ in firmware.commands]
    assert all(b - a >= params.ack_timeout - TICK for a, b in zip(times, times[1:]))


def test_telemetry_going_silent_is_reported(rig):
    params = bench.BenchParams()
    controller, firmware = rig(script=Script(mute_in="SNAPPED"), params=params)
    with pytest.raises(BenchCommandError, match="no valid HCM_Telemetry frame within 0.5 s since state "
                                                      "INFLATING"):
        controller.grasp()
    # it gives up at the first tick after one telemetry timeout past the last frame it saw (the last 10 ms frame
    # before SNAPPED), long before the 2 s grasp timeout
    snapped_tick = round(firmware.commands[0][0] / TICK) + firmware.script.inflate_ticks - 1
    last_frame = (snapped_tick - 1) // 10 * 10 * TICK
    assert last_frame + params.telemetry_timeout < firmware.time <= last_frame + params.telemetry_timeout + 2 * TICK


def test_fault_is_reported_with_its_code(rig):
    controller, _ = rig(script=Script(fault_on_grasp="INFLATE_TIMEOUT"))
    with pytest.raises(BenchCommandError, match="FAULT INFLATE_TIMEOUT"):
        controller.grasp()


def test_a_stale_command_timeout_is_cleared_first(rig):
    # the firmware latches COMMAND_TIMEOUT whenever a session's heartbeats stop: the next session clears it
    controller, firmware = rig(script=Script(start_fault="COMMAND_TIMEOUT"))
    controller.grasp()
    assert [r for _, r in firmware.commands] == ["RESET_FAULT", "GRASP"]
    assert firmware.state == "HOLDING"


def test_other_faults_need_the_reset_flag(rig):
    controller, firmware = rig(script=Script(start_fault="OVERPRESSURE"))
    with pytest.raises(BenchCommandError, match="GRASP: firmware in FAULT OVERPRESSURE.*--reset-fault"):
        controller.grasp()
    assert firmware.commands == []
    controller, firmware = rig(script=Script(start_fault="OVERPRESSURE"),
                               params=bench.BenchParams(reset_faults=("*",)))
    controller.grasp()
    assert [r for _, r in firmware.commands] == ["RESET_FAULT", "GRASP"]


def test_corrupt_and_replayed_telemetry_is_dropped_and_counted(rig):
    script = Script(corrupt_every=2, replay_every=3)
    controller, firmware = rig(script=script)
    controller.grasp()
    controller.release()
    controller.service()  # drain what is already on the bus so both sides count the same frames
    snap = controller.snapshot()
    assert snap.state == "OPEN"
    assert firmware.corrupted >= 4 and firmware.replayed >= 3
    # a replay of a frame that was itself corrupted is dropped for its CRC, not as a repeat
    both = math.lcm(script.corrupt_every, script.replay_every)
    corrupt_replays = sum(1 for k in range(1, firmware.telemetry_sent + 1) if k % both == 0)
    assert snap.rx_rejected_crc == firmware.corrupted + corrupt_replays
    assert snap.rx_rejected_counter == firmware.replayed - corrupt_replays
    assert snap.telemetry_frames == firmware.telemetry_sent - firmware.corrupted
    # each dropped corrupt frame leaves a one-frame gap in the counters (unless it was the last one sent)
    assert firmware.corrupted - 1 <= snap.rx_lost <= firmware.corrupted


def test_cycle_keeps_its_schedule(rig):
    controller, firmware = rig()
    result = controller.cycle(3, 2.0)
    assert [t.request for t in result.transitions] == ["GRASP", "RELEASE"] * 3
    sent = [t for t, _ in firmware.commands]
    # edges at start + k/(2F); the firmware receives each within its tick
    edges = [sent[0] + k * 0.25 for k in range(6)]
    assert sent == pytest.approx(edges, abs=TICK + 1e-9)
    assert firmware.state == "OPEN"


def test_cycle_too_fast_for_the_gripper_names_the_cycle(rig):
    controller, _ = rig(script=Script(inflate_ticks=150))
    with pytest.raises(BenchCommandError, match=r"cycle 1/2: .*not HOLDING"):
        controller.cycle(2, 5.0)


@pytest.mark.parametrize("cycles, rate, field", [(0, 1.0, "cycle N"), (bench.MAX_CYCLES + 1, 1.0, "cycle N"),
                                                 (2.5, 1.0, "cycle N"), (3, 0.0, "cycle F"),
                                                 (3, math.nan, "cycle F"), (3, 50.0, "cycle F")])
def test_cycle_out_of_range_is_refused(cycles, rate, field):
    with pytest.raises(ConfigError, match=f"^{field}: {cycles if field == 'cycle N' else rate!r}"):
        bench.check_cycle_request(cycles, rate)


@pytest.mark.parametrize("can_name", ["can.asc", "can.log", "can.blf"])
def test_session_log_reads_back_frame_for_frame(rig, tmp_path, can_name):
    # the virtual channel's name ends in the digits of a uuid: python-can's BLF writer would overflow on it
    controller, firmware = rig(log=can_name, channel_suffix="1234567890")
    controller.grasp()
    snap = controller.snapshot()
    controller.close()
    frames = list(can.LogReader(str(tmp_path / "log" / can_name)))
    if can_name != "can.log":  # candump's format has no direction
        sent = [f for f in frames if not f.is_rx]
        assert len(sent) == snap.commands_sent + snap.heartbeats_sent
    by_id = collections.Counter(f.arbitration_id for f in frames)
    assert (by_id[0x100], by_id[0x110]) == (snap.commands_sent, snap.heartbeats_sent)
    assert sum(1 for f in frames if f.arbitration_id == 0x200) == snap.telemetry_frames
    codec = bench.FrameCodec(DB)
    assert all(codec.decode(f.arbitration_id, f.data)[0] is not None for f in frames)
    rows = (tmp_path / "log" / "telemetry.csv").read_text().splitlines()
    assert rows[0].split(",")[:5] == ["time_s", "rx_timestamp", "state", "fault", "closing_pressure_kPa"]
    times = [float(row.split(",")[0]) for row in rows[1:]]
    # telemetry every 10 ms on the scripted firmware's clock, taken by the bench within the tick it arrives
    assert all(abs(b - a - 0.010) < 1e-9 for a, b in zip(times, times[1:]))
    assert len(rows) - 1 == snap.telemetry_frames
    session = json.loads((tmp_path / "log" / "session.json").read_text())
    assert session["final"]["state"] == "HOLDING"
    assert any("GRASP -> HOLDING" in e["event"] for e in session["events"])


def test_status_without_firmware_is_an_interface_error():
    with can.Bus(interface="virtual", channel=f"bench-{uuid.uuid4()}") as bus:
        controller = bench.BenchController(bus)
        with pytest.raises(InterfaceError, match="no valid HCM_Telemetry frame within 0.05 s"):
            controller.status(timeout=0.05)


def test_against_a_free_running_firmware_thread():
    """The same grasp/release with WallClock and the scripted firmware in its own thread at about 1 kHz."""
    channel = f"bench-{uuid.uuid4()}"
    firmware = ScriptedFirmware(can.Bus(interface="virtual", channel=channel), Script())
    stop = threading.Event()

    def run():
        while not stop.is_set():
            firmware.step()
            time.sleep(TICK)

    thread = threading.Thread(target=run, daemon=True)
    thread.start()
    try:
        with can.Bus(interface="virtual", channel=channel) as bus:
            # generous ack timeout: on a loaded machine the firmware thread may lag; a repeat is harmless anyway
            controller = bench.BenchController(bus, params=bench.BenchParams(ack_timeout=0.5))
            controller.grasp()
            assert controller.snapshot().state == "HOLDING"
            controller.release()
            assert controller.snapshot().state == "OPEN"
    finally:
        stop.set()
        thread.join()
        firmware.bus.shutdown()


# --- against the simulated rig: the real firmware over the simulated HAL, the plant, the simulated bus ------------

@pytest.fixture
def sim_rig():
    from cosim.rig import SimulatedRig

    # the rig's 1 ms plant step (cosim.rig.PLANT_STEP, as behind `hcm bench --interface hcmsim`) keeps this test at a
    # few seconds; the checks below are the plant's states and its energy bookkeeping, which do not depend on that step
    sim = SimulatedRig()
    bus = can.Bus(interface="hcmsim", channel="rig0", network=sim.network)
    yield sim, bus
    bus.shutdown()
    sim.close()


def test_grasp_hold_release_on_the_simulated_rig(sim_rig):
    sim, bus = sim_rig
    controller = bench.BenchController(bus)
    assert controller.clock is bus.clock  # the rig's simulated time, found on the bus (controller/clocks.py)
    assert sim.plant.output("finger_open") and not sim.plant.output("finger_closed")
    controller.grasp()
    assert controller.snapshot().state == "HOLDING" and sim.firmware.state_name() == "HOLDING"
    assert sim.plant.output("finger_closed")
    assert controller.clock.now() == pytest.approx(sim.time, abs=1e-12)  # one clock: the bus's is the rig's
    spent = sim.plant.output("valve_energy")
    air = sim.plant.output("air_mass_used")
    assert spent > 0.0  # the grasp itself costs coil energy
    controller.wait_for(lambda s: s.state != "HOLDING", 0.2)  # hold for 0.2 s of simulated time
    snap = controller.snapshot()
    assert snap.state == "HOLDING" and snap.valves == (0, 0, 0, 0)
    assert sim.hal.valves == [0.0, 0.0, 0.0, 0.0]
    # bistable: holding costs nothing. Coil energy is a sum of zero terms (exact); the air drawn is a state of the
    # implicit integrator, which with the inlets shut moves only by round-off (relative 1e-12 allowed; a leak of
    # 1e-3 of the grasp's mean inlet flow over the 0.2 s hold would move it by about 2e-3 relative)
    assert sim.plant.output("valve_energy") == spent
    assert sim.plant.output("air_mass_used") == pytest.approx(air, rel=1e-12)
    assert sim.plant.output("finger_closed")
    controller.release()
    assert controller.snapshot().state == "OPEN" and sim.plant.output("finger_open")
    assert not sim.plant.output("finger_closed")
    assert sim.plant.output("valve_energy") > spent
    snap = controller.snapshot()
    assert snap.fw_rejected_corrupt == snap.fw_rejected_counter == snap.rx_rejected_crc == 0


def test_rig_watchdog_fires_when_the_bench_goes_quiet(sim_rig):
    sim, bus = sim_rig
    controller = bench.BenchController(bus)
    controller.status()
    quiet_from = sim.time
    sim.advance_to(quiet_from + 2 * sim.config.watchdog_timeout)  # no heartbeats
    assert (sim.firmware.state_name(), sim.firmware.fault_name()) == ("FAULT", "COMMAND_TIMEOUT")
    assert sim.hal.valves == [0.0, 0.0, 0.0, 0.0]
    controller.grasp()  # the next command clears the stale timeout first
    assert sim.plant.output("finger_closed")
    # quiet again while holding: the safe state closes every valve and the bistable finger stays closed
    sim.advance_to(sim.time + 2 * sim.config.watchdog_timeout)
    assert (sim.firmware.state_name(), sim.firmware.fault_name()) == ("FAULT", "COMMAND_TIMEOUT")
    assert sim.hal.valves == [0.0, 0.0, 0.0, 0.0] and sim.plant.output("finger_closed")
    result = controller.release()  # RESET_FAULT returns the firmware to HOLDING, then RELEASE opens
    assert [(t.request, t.reached) for t in result.transitions] == [("RESET_FAULT", "HOLDING"), ("RELEASE", "OPEN")]
    assert sim.plant.output("finger_open")


def test_the_rig_steps_only_while_a_bus_waits_and_always_makes_progress(sim_rig):
    sim, bus = sim_rig
    assert bus.recv(timeout=0) is None and sim.time == 0.0  # nothing waits: nothing moves
    msg = bus.recv(timeout=1.0)
    # the firmware's first telemetry frame goes out in its first loop (t = 0) and ends one frame time later; the
    # rig stops at the end of the step in which it completed
    assert msg.arbitration_id == 0x200 and sim.time == pytest.approx(sim.dt, abs=1e-12)
    assert 0.0 < msg.timestamp - sim.network.epoch <= sim.time
    before = sim.time
    while bus.recv(timeout=0) is not None:
        pass
    bus.recv(timeout=1e-12)  # less than the bus's 1 ns resolution: still one step, never a stall
    assert sim.time == pytest.approx(before + sim.dt, abs=1e-12)


def test_the_bench_reaches_the_rig_through_python_can_alone():
    from cosim.rig import rig_of

    bus = can.Bus(interface="hcmsim", channel="rig-alone", rig="gripper")
    other = can.Bus(interface="hcmsim", channel="rig-alone", rig="gripper", receive_own_messages=False)
    rig = rig_of(bus)
    try:
        assert rig is not None and rig_of(other) is rig  # a second bus on the channel joins the same rig
        controller = bench.BenchController(bus)
        controller.grasp()
        assert rig.firmware.state_name() == "HOLDING" and rig.plant.output("finger_closed")
        assert other.recv(timeout=0) is not None  # the other bus saw the same wire
    finally:
        bus.shutdown()
    assert rig.network.waiter is not None  # `other` still holds it
    other.shutdown()
    assert rig.network.waiter is None  # closed with its last bus
    with can.Bus(interface="hcmsim", channel="rig-alone", rig="gripper") as again:
        fresh = rig_of(again)
        assert fresh is not rig and fresh.time == 0.0 and fresh.firmware.state_name() == "OPEN"


@pytest.mark.parametrize("options, message", [
    ({"rig": "crane"}, "hcmsim: rig = 'crane': must be one of gripper"),
    ({"rig": "gripper", "rig_plant_step": "fast"}, "hcmsim: rig_plant_step = 'fast': must be a positive number"),
    ({"rig": "gripper", "rig_firmware_config": "/nonexistent/config.json"},
     "hcmsim: rig_firmware_config = '/nonexistent/config.json': .*No such file"),
])
def test_rig_options_are_checked_with_the_option_named(options, message):
    with pytest.raises(ConfigError, match=message) as info:
        can.Bus(interface="hcmsim", channel="rig-bad", **options)
    assert isinstance(info.value, can.CanInitializationError)  # what a python-can user catches, too


def test_a_firmware_config_the_firmware_refuses_is_refused_naming_the_option(tmp_path):
    config = json.loads((bench.DBC_PATH.parent / "config.json").read_text())
    path = tmp_path / "fw.json"
    path.write_text(json.dumps(dict(config, loop_period=-1.0)))
    with pytest.raises(ConfigError, match=f"hcmsim: rig_firmware_config = '{path}': .*loop_period"):
        can.Bus(interface="hcmsim", channel="rig-bad", rig="gripper", rig_firmware_config=str(path))


def test_a_scene_network_refuses_a_blocking_wait():
    # under a scene's master the network moves only between the master's steps: a blocking command cannot wait
    from cosim.blocks import PythonBlock
    from cosim.can_scene import CanBlocks, CanScene
    from cosim.master import Diagram
    from plant_models.gripper import GripperPlant

    diagram = Diagram()
    diagram.add(PythonBlock("plant", GripperPlant()))
    blocks = CanBlocks(CanScene(), diagram)
    bus = can.Bus(interface="hcmsim", channel="rig0", network=blocks.network)
    try:
        with pytest.raises(InterfaceError, match="cannot wait on a network stepped by a scene's master"):
            bench.BenchController(bus).status(timeout=0.1)
        assert blocks.network.time == 0.0
    finally:
        bus.shutdown()
        blocks.close()


def test_a_bus_without_a_clock_runs_on_the_wall_clock():
    class CanClockRate:  # a vendor's bus whose `clock` is the CAN controller's frequency, not a time base
        clock = 80_000_000

    assert isinstance(bench.bus_clock(CanClockRate()), bench.WallClock)
    with can.Bus(interface="virtual", channel=f"bench-{uuid.uuid4()}") as bus:
        assert isinstance(bench.BenchController(bus).clock, bench.WallClock)


def test_bench_script_refuses_unknown_requests():
    with can.Bus(interface="virtual", channel=f"bench-{uuid.uuid4()}") as bus:
        controller = bench.BenchController(bus)
        with pytest.raises(ConfigError, match="request 'GRAB' at t = 0.1 s is not one of GRASP, RELEASE"):
            bench.BenchScript(controller, [(0.1, "GRAB")])
        with pytest.raises(ConfigError, match="time -1 s of GRASP"):
            bench.BenchScript(controller, [(-1, "GRASP")])


# --- configuration layers -----------------------------------------------------------------------------------------

@pytest.fixture
def clean_env(monkeypatch, tmp_path):
    for key in list(os.environ):
        if key.startswith("CAN_"):
            monkeypatch.delenv(key)
    monkeypatch.setattr(can.util, "CONFIG_FILES", [str(tmp_path / "can.conf")])
    monkeypatch.setattr(can, "rc", {})
    return tmp_path


def test_flags_win_over_environment_over_file(clean_env, monkeypatch):
    (clean_env / "can.conf").write_text("[default]\ninterface = pcan\nchannel = PCAN_USBBUS1\nbitrate = 250000\n")
    config = can_config.resolve()
    assert (config["interface"], config["channel"], config["bitrate"]) == ("pcan", "PCAN_USBBUS1", 250000)
    monkeypatch.setenv("CAN_INTERFACE", "virtual")
    monkeypatch.setenv("CAN_CHANNEL", "envchan")
    config = can_config.resolve()
    assert (config["interface"], config["channel"], config["bitrate"]) == ("virtual", "envchan", 250000)
    config = can_config.resolve(interface="socketcan", channel="can1", bitrate=1_000_000)
    assert (config["interface"], config["channel"], config["bitrate"]) == ("socketcan", "can1", 1_000_000)


def test_config_file_section_and_explicit_file(clean_env):
    path = clean_env / "bench.ini"
    path.write_text("[default]\ninterface = kvaser\nchannel = 0\n[rig]\ninterface = virtual\nchannel = rigchan\n")
    assert can_config.resolve(config_file=str(path))["interface"] == "kvaser"
    config = can_config.resolve(config_file=str(path), context="rig")
    assert (config["interface"], config["channel"], config["bitrate"]) == ("virtual", "rigchan",
                                                                          can_config.DEFAULT_BITRATE)


def test_config_errors_name_the_field(clean_env, monkeypatch):
    with pytest.raises(ConfigError, match="interface: none configured"):
        can_config.resolve()
    with pytest.raises(ConfigError, match="interface: 'nosuch' is not a python-can interface; known: .*socketcan"):
        can_config.resolve(interface="nosuch")
    monkeypatch.setenv("CAN_INTERFACE", "alsonot")
    with pytest.raises(ConfigError, match="'alsonot'"):
        can_config.resolve()
    with pytest.raises(ConfigError, match=r"bitrate: 5000000 bit/s is outside 10000\.\.1000000"):
        can_config.resolve(interface="virtual", bitrate=5_000_000)


def test_open_bus_failure_names_interface_and_channel(clean_env):
    config = can_config.resolve(interface="socketcan", channel="vcan0")
    with pytest.raises(InterfaceError, match="cannot open CAN interface 'socketcan' channel 'vcan0': ") as info:
        can_config.open_bus(config)
    assert "\n" not in str(info.value)


# --- the command line ---------------------------------------------------------------------------------------------

def run_cli(*argv, tmp_path, env=None):
    env = {**{k: v for k, v in os.environ.items() if not k.startswith("CAN_")}, **(env or {})}
    env["HOME"] = str(tmp_path)  # no ~/can.conf of the user
    env["HCM_CACHE_DIR"] = jit.cache_root()  # ...but the compiled kernels' cache where it was (else a compile)
    return subprocess.run([sys.executable, "-m", "cosim.cli", *argv], capture_output=True, text=True, timeout=60,
                          cwd=tmp_path, env=env)


def test_cli_interface_that_cannot_open_is_one_line(tmp_path):
    start = time.monotonic()
    done = run_cli("bench", "--interface", "socketcan", "--channel", "vcan0", "status", tmp_path=tmp_path)
    elapsed = time.monotonic() - start
    assert done.returncode == 4, done.stderr
    lines = done.stderr.strip().splitlines()
    assert len(lines) == 1 and "Traceback" not in done.stderr, done.stderr
    assert lines[0].startswith("error: cannot open CAN interface 'socketcan' channel 'vcan0'")
    assert elapsed < 30  # "within seconds": bounded loosely, the process start dominates on a loaded machine
    assert not (tmp_path / "bench_logs").exists()  # nothing written for a session that never opened


def test_cli_grasp_on_the_simulated_rig_writes_its_log(tmp_path):
    done = run_cli("bench", "--interface", "hcmsim", "--log-dir", "session", "grasp", tmp_path=tmp_path)
    assert done.returncode == 0, done.stderr
    out = done.stdout.splitlines()
    assert out[0] == "bench: hcmsim channel 'rig0' at 500 kbit/s (simulated rig, simulated time)"
    assert any(line.startswith("grasp: HOLDING after") for line in out)
    assert any("state=INFLATING" in line for line in out) and "\x1b" not in done.stdout  # plain lines, no tty
    frames = list(can.LogReader(str(tmp_path / "session" / "can.asc")))
    assert {f.arbitration_id for f in frames} == {0x100, 0x110, 0x200, 0x210}
    session = json.loads((tmp_path / "session" / "session.json").read_text())
    assert session["final"]["state"] == "HOLDING" and session["result"]["command"] == "grasp"


def test_cli_target_refused_by_the_real_firmware(tmp_path):
    # 220 kPa is inside the DBC's ClosingTarget range (0..250 kPa) but above the firmware's target_max (200 kPa)
    done = run_cli("bench", "--interface", "hcmsim", "--no-log", "--target-pressure", "220", "grasp",
                   tmp_path=tmp_path)
    assert done.returncode == 5
    assert done.stderr.strip() == ("error: GRASP: refused by the firmware (a value out of its configured range: "
                                   "ClosingTarget=220 kPa, ReleaseTarget=150 kPa, Mode=BANG_BANG)")
    assert not (tmp_path / "bench_logs").exists()
    done = run_cli("bench", "--interface", "hcmsim", "--target-pressure", "300", "grasp", tmp_path=tmp_path)
    assert done.returncode == 2
    assert done.stderr.strip() == "error: closing_target: 300 kPa is outside the DBC's 0..250 kPa for ClosingTarget"
    assert not (tmp_path / "bench_logs").exists()  # refused before anything was opened


def test_cli_rig_options_come_through_python_cans_config_layers(tmp_path):
    # ~/can.conf names the interface and points the rig at a firmware config whose target_max (120 kPa) is below
    # the bench's 150 kPa: the real firmware on the rig refuses the GRASP, which only happens if the option reached it
    config = json.loads((bench.DBC_PATH.parent / "config.json").read_text())
    (tmp_path / "fw.json").write_text(json.dumps(dict(config, target_max=120e3)))
    (tmp_path / "can.conf").write_text(f"[default]\ninterface = hcmsim\nrig_firmware_config = {tmp_path / 'fw.json'}\n")
    done = run_cli("bench", "--no-log", "grasp", tmp_path=tmp_path)
    assert done.returncode == 5, done.stderr
    assert done.stderr.startswith("error: GRASP: refused by the firmware")
    assert done.stdout.splitlines()[0] == "bench: hcmsim channel 'rig0' at 500 kbit/s (simulated rig, simulated time)"
    done = run_cli("bench", "--interface", "hcmsim", "--no-log", "status", tmp_path=tmp_path,
                   env={"CAN_CONFIG": json.dumps({"rig": "crane"})})
    assert done.returncode == 2
    assert done.stderr.strip() == "error: hcmsim: rig = 'crane': must be one of gripper"
    # the layers configure the user's bus only, not the firmware's node inside the rig (which would otherwise be
    # handed rig= too, and a bitrate its network does not run at)
    (tmp_path / "can.conf").unlink()
    done = run_cli("bench", "--interface", "hcmsim", "--no-log", "status", tmp_path=tmp_path,
                   env={"CAN_CONFIG": json.dumps({"rig": "gripper", "rig_plant_step": "0.0005"}),
                        "CAN_BITRATE": "250000"})
    assert done.returncode == 0, done.stderr
    assert done.stdout.splitlines()[0] == "bench: hcmsim channel 'rig0' at 250 kbit/s (simulated rig, simulated time)"


def test_cli_cycle_out_of_range_is_refused_before_opening(tmp_path):
    done = run_cli("bench", "--interface", "socketcan", "--channel", "vcan0", "cycle", "3", "40", tmp_path=tmp_path)
    assert done.returncode == 2
    assert done.stderr.strip() == "error: cycle F: 40 Hz is outside 0.01..5 Hz (each half period must leave " \
                                  "time for a snap)"


def test_rig_under_seeded_faults_is_reproducible_and_e2e_drops_the_corruption(tmp_path):
    # a blocking grasp on the rig with seeded corruption: the same seed must give the byte-identical CAN log, and
    # the E2E checks on both sides must catch the corrupted frames (the bench repeats what the firmware dropped)
    from cosim.rig import SimulatedRig
    from cosim.simbus import FaultConfig

    faults = FaultConfig(corrupt_probability=0.05, corrupt_mode="undetected")
    results = []
    for run in ("a", "b"):
        rig = SimulatedRig(seed=3, faults=faults)
        rig.network.open_log(tmp_path / f"{run}.asc")
        bus = can.Bus(interface="hcmsim", channel="rig0", network=rig.network)
        controller = bench.BenchController(bus)
        controller.grasp()
        controller.wait_for(lambda s: False, 0.1)
        rig.network.close_logs()
        results.append((controller.snapshot(), rig.network.statistics(), rig.outputs()))
        bus.shutdown()
        rig.close()
    assert (tmp_path / "a.asc").read_bytes() == (tmp_path / "b.asc").read_bytes()
    snap, stats, outputs = results[0]
    assert snap.state == "HOLDING" and outputs["finger_closed"]
    frames = list(can.LogReader(str(tmp_path / "a.asc")))
    assert len(frames) == stats["frames"] > 0
    assert stats["corrupted"] > 0
    # each corrupted frame was dropped by whichever side received it (the firmware counts its own in HCM_Status,
    # which it sends every 100 ms, so its last count may lag by the frames since then)
    assert 0 < snap.rx_rejected_crc + snap.fw_rejected_corrupt <= stats["corrupted"]


class FakeTerminal(io.StringIO):
    def isatty(self):
        return True


def test_telemetry_view_redraws_a_table_on_a_terminal_and_prints_lines_otherwise(monkeypatch):
    from controller.cli_bench import TelemetryView

    snaps = [bench.Snapshot(time=0.01 * k, state=s, closing_pressure=1e3 * k, release_pressure=0.0)
             for k, s in enumerate(["OPEN", "OPEN", "INFLATING", "HOLDING"])]
    clock = iter(range(100))  # wall clock in whole seconds: every update is due for a redraw
    monkeypatch.setattr("controller.cli_bench.time.monotonic", lambda: float(next(clock)))
    term = FakeTerminal()
    view = TelemetryView(term)
    for snap in snaps:
        view.update(snap)
    view.update(snaps[-1], "send RELEASE")
    rows = len(snaps[-1].table_rows())
    text = term.getvalue()
    assert text.count(f"\x1b[{rows}F\x1b[J") == len(snaps)  # each redraw and the event line erase the table first
    assert text.endswith("send RELEASE\n")
    assert "closing_pressure_kPa" in text and "HOLDING" in text
    plain = io.StringIO()
    view = TelemetryView(plain)
    for snap in snaps:
        view.update(snap)
    lines = plain.getvalue().splitlines()
    assert [line.split()[1] for line in lines] == ["state=OPEN", "state=INFLATING", "state=HOLDING"]
    assert "\x1b" not in plain.getvalue()
