"""The simulated CAN bus: frame bits and timing, arbitration, python-can behaviour, faults, logs, determinism.

Times on the wire are compared in integer bit times; absolute timestamps are Unix floats near 1.77e9 s, whose
resolution is 2**-22 s = 0.24 us, so timestamp checks use TS_TOL = 1 us (well below one bit time of 2 us).
"""

import math
import random
from datetime import datetime

import can
import pytest

from cosim.errors import BenchError, ConfigError
from cosim.simbus import FaultConfig, SimASCWriter, SimBus, SimNetwork
from cosim.simbus_frame import (MAX_EXTENDED_ID, MAX_STANDARD_ID, crc15, frame_layout, stuff, to_bits,
                                 unstuffed_bits, worst_case_bits)

BIT = 2e-6  # s per bit at 500 kbit/s
TS_TOL = 1e-6


def std(arbitration_id, data=b"", **kw):
    return can.Message(arbitration_id=arbitration_id, is_extended_id=False, data=data, **kw)


def ext(arbitration_id, data=b"", **kw):
    return can.Message(arbitration_id=arbitration_id, is_extended_id=True, data=data, **kw)


def rel(net, msg):
    """Receive time of msg in simulated seconds."""
    return msg.timestamp - net.epoch


@pytest.fixture
def net():
    return SimNetwork()


@pytest.fixture
def pair(net):
    a, b = SimBus("rig0", network=net), SimBus("rig0", network=net)
    yield a, b
    a.shutdown()
    b.shutdown()


def drain(bus, timeout=1.0):
    out = []
    while (msg := bus.recv(timeout)) is not None:
        out.append(msg)
    return out


# --- frame bits -----------------------------------------------------------------------------------------------------
def crc_by_division(bits):
    """Independent reference: remainder of M(x) x^15 divided by the CAN generator polynomial (0xC599 with x^15)."""
    rem = int("".join(map(str, bits)) or "0", 2) << 15
    while rem.bit_length() >= 16:
        rem ^= 0xC599 << (rem.bit_length() - 16)
    return rem


def test_crc15_matches_catalogue_check_value_and_polynomial_division():
    # CRC-15/CAN check value over ASCII "123456789" (Greg Cook's CRC catalogue, reveng): 0x059E
    assert crc15([b for c in b"123456789" for b in to_bits(c, 8)]) == 0x059E
    rng = random.Random(5)
    for _ in range(200):
        bits = [rng.randrange(2) for _ in range(rng.randrange(1, 120))]
        assert crc15(bits) == crc_by_division(bits)


def test_stuffing_hand_examples():
    assert stuff([0] * 5) == [0] * 5 + [1]
    assert stuff([0] * 10) == [0] * 5 + [1] + [0] * 5 + [1]
    # the stuff bit starts the next run: 11111 [0] 0000 is five dominant bits, so another stuff bit follows
    assert stuff([1] * 5 + [0] * 4) == [1] * 5 + [0] + [0] * 4 + [1]
    assert stuff([0, 1] * 10) == [0, 1] * 10


def test_all_dominant_frame_counted_by_hand():
    # id 0x000, DLC 0: SOF..DLC are 19 dominant bits and the CRC of zeros is 0, so 34 dominant bits in a row;
    # a stuff bit after bits 5, 10, ..., 30 gives 6. Tail 10 bits: EOF ends at bit 50, intermission to 53.
    layout = frame_layout(0, False, False, 0, b"")
    assert (layout.crc, layout.unstuffed_bits, layout.stuff_bits) == (0, 34, 6)
    assert (layout.eof_bits, layout.total_bits) == (50, 53)


def test_id_7ff_frame_counted_by_hand():
    # SOF 0 | id 11111111111 | RTR IDE r0 000 | DLC 0000 | CRC 0x272F = 010011100101111
    # stuff: after id bits 5 and 10 (a 0 each), after the fifth of the seven dominant bits RTR..DLC (a 1);
    # the remaining "00" + CRC "010011100101111" has no run of five: 3 stuff bits, EOF at 34 + 3 + 10 = 47.
    body = unstuffed_bits(0x7FF, False, False, 0, b"")
    assert "".join(map(str, body)) == "0" + "1" * 11 + "000" + "0000"
    assert crc_by_division(body) == 0x272F
    layout = frame_layout(0x7FF, False, False, 0, b"")
    assert (layout.crc, layout.stuff_bits, layout.eof_bits, layout.total_bits) == (0x272F, 3, 47, 50)


def test_frame_lengths_within_nominal_and_worst_case_bounds():
    rng = random.Random(11)
    patterns = (0x00, 0xFF, 0x0F, 0xF0, 0x3C, 0xC3)
    longest = 0
    for _ in range(3000):
        n = rng.randrange(9)
        is_ext = rng.random() < 0.5
        data = bytes(rng.choice(patterns) if rng.random() < 0.7 else rng.randrange(256) for _ in range(n))
        ident = rng.choice((0, rng.randrange(0x1FFFFFFF if is_ext else 0x7FF)))
        layout = frame_layout(ident, is_ext, False, n, data)
        nominal = (54 if is_ext else 34) + 8 * n + 13
        assert nominal <= layout.total_bits <= worst_case_bits(n, is_ext)
        if n == 8 and not is_ext:
            longest = max(longest, layout.total_bits)
    assert worst_case_bits(8, False) == 135 and worst_case_bits(8, True) == 160
    assert longest * BIT <= 270e-6  # facts.md: an 8-byte standard frame at 500 kbit/s takes at most about 270 us


def test_frame_layout_is_the_bit_lists_crc_and_stuffing():
    # frame_layout works on one integer; the bit-list functions above (checked by hand and by polynomial division)
    # give the same CRC and stuff bits for every kind of frame: standard and extended ids at their extremes,
    # remote frames, 0-8 bytes, runs of equal bits and random payloads.
    rng = random.Random(17)
    for _ in range(5000):
        is_ext, is_remote = rng.random() < 0.5, rng.random() < 0.2
        n = rng.randrange(9)
        data = b"" if is_remote else bytes(rng.choice((0x00, 0xFF, 0x0F, rng.randrange(256))) for _ in range(n))
        top = MAX_EXTENDED_ID if is_ext else MAX_STANDARD_ID
        ident = rng.choice((0, top, rng.randrange(top + 1)))
        head = unstuffed_bits(ident, is_ext, is_remote, n, data)
        head += to_bits(crc15(head), 15)
        layout = frame_layout(ident, is_ext, is_remote, n, data)
        assert (layout.crc, layout.unstuffed_bits, layout.stuff_bits) == (crc15(head[:-15]), len(head),
                                                                           len(stuff(head)) - len(head))


def test_remote_frame_has_no_data_field_but_keeps_dlc():
    remote = frame_layout(0x123, False, True, 8, b"")
    assert remote.unstuffed_bits == 34  # DLC 8 is sent, no data bits follow


# --- timing on the bus ----------------------------------------------------------------------------------------------
def test_receive_timestamp_is_end_of_frame_and_frames_follow_back_to_back(net, pair):
    a, b = pair
    a.send(std(0x000))
    a.send(std(0x000))
    first, second = b.recv(1.0), b.recv(1.0)
    assert rel(net, first) == pytest.approx(50 * BIT, abs=TS_TOL)
    assert rel(net, second) == pytest.approx((53 + 50) * BIT, abs=TS_TOL)  # starts after the 3-bit intermission
    assert net.time == pytest.approx(103 * BIT, abs=1e-12)  # the clock stands at the second frame's end
    assert first.is_rx and first.channel == "rig0" and not first.is_extended_id


def test_bitrate_scales_frame_time():
    slow = SimNetwork(bitrate=125_000)
    a, b = SimBus("c", network=slow), SimBus("c", network=slow)
    a.send(std(0x7FF))
    assert rel(slow, b.recv(1.0)) == pytest.approx(47 * 8e-6, abs=TS_TOL)
    a.shutdown(), b.shutdown()


# --- arbitration ----------------------------------------------------------------------------------------------------
def test_arbitration_lowest_id_first_when_ready_together(net):
    senders = [SimBus("rig0", network=net) for _ in range(3)]
    monitor = SimBus("rig0", network=net)
    for bus, ident in zip(senders, (0x300, 0x100, 0x200)):
        bus.send(std(ident, b"\x55"))
    got = drain(monitor)
    assert [m.arbitration_id for m in got] == [0x100, 0x200, 0x300]
    start = 0
    for msg in got:
        layout = frame_layout(msg.arbitration_id, False, False, 1, b"\x55")
        assert rel(net, msg) == pytest.approx((start + layout.eof_bits) * BIT, abs=TS_TOL)
        start += layout.total_bits
    for bus in senders + [monitor]:
        bus.shutdown()


def test_frame_arriving_during_transmission_waits_then_arbitrates(net):
    a, b, c, mon = (SimBus("rig0", network=net) for _ in range(4))
    net.driven = True  # step the clock by hand
    a.send(std(0x300, bytes(8)))
    net.advance_to(50e-6)  # 0x300 is on the wire
    b.send(std(0x200))
    c.send(std(0x001))  # lower id, but the bus is busy: it waits for idle and then beats 0x200
    net.advance_to(0.01)
    assert [m.arbitration_id for m in drain(mon)] == [0x300, 0x001, 0x200]
    for bus in (a, b, c, mon):
        bus.shutdown()


def test_standard_beats_extended_with_same_base_and_data_beats_remote(net):
    senders = [SimBus("rig0", network=net) for _ in range(4)]
    mon = SimBus("rig0", network=net)
    frames = [ext(0x100 << 18), std(0x100, is_remote_frame=True, dlc=0), std(0x100), ext(0x0FF << 18 | 0x3FFFF)]
    for bus, msg in zip(senders, frames):
        bus.send(msg)
    got = [(m.arbitration_id, m.is_extended_id, m.is_remote_frame) for m in drain(mon)]
    # extended base 0x0FF beats any base 0x100; std data (RTR 0) > std remote (RTR 1) > extended (SRR/IDE 1)
    assert got == [(0x0FF << 18 | 0x3FFFF, True, False), (0x100, False, False), (0x100, False, True),
                   (0x100 << 18, True, False)]
    for bus in senders + [mon]:
        bus.shutdown()


def test_channels_are_separate_wires(net):
    a0, b0 = SimBus("rig0", network=net), SimBus("rig0", network=net)
    a1, b1 = SimBus("rig1", network=net), SimBus("rig1", network=net)
    a0.send(std(0x000))
    a1.send(std(0x000))
    m0, m1 = b0.recv(1.0), b1.recv(1.0)
    assert rel(net, m0) == pytest.approx(50 * BIT, abs=TS_TOL) == rel(net, m1)  # no arbitration across channels
    assert b0.recv(0) is None and b1.recv(0) is None
    for bus in (a0, b0, a1, b1):
        bus.shutdown()


# --- behaves as python-can's interfaces do --------------------------------------------------------------------------
def test_entry_point_opens_hcmsim(net):
    with can.Bus(interface="hcmsim", channel="rig0", network=net) as a, \
            can.Bus(interface="hcmsim", channel="rig0", network=net) as b:
        assert isinstance(a, SimBus) and a.network is net
        a.send(std(0x42, b"\x01\x02"))
        msg = b.recv(1.0)
        assert msg.arbitration_id == 0x42 and msg.data == b"\x01\x02"


def test_default_network_is_per_process_and_resettable():
    SimNetwork.reset_default()
    try:
        with can.Bus(interface="hcmsim", channel="d") as a, can.Bus(interface="hcmsim", channel="d") as b:
            assert a.network is b.network is SimNetwork.default()
            a.send(std(1))
            assert b.recv(1.0) is not None
        first = SimNetwork.default()
        SimNetwork.reset_default()
        assert SimNetwork.default() is not first and SimNetwork.default().time == 0.0
    finally:
        SimNetwork.reset_default()


def test_networks_do_not_share_channels():
    n1, n2 = SimNetwork(), SimNetwork()
    a, b = SimBus("rig0", network=n1), SimBus("rig0", network=n2)
    a.send(std(1))
    assert b.recv(1.0) is None
    a.shutdown(), b.shutdown()


def test_own_messages_only_when_asked(net):
    plain, echo = SimBus("rig0", network=net), SimBus("rig0", network=net, receive_own_messages=True)
    other = SimBus("rig0", network=net)
    plain.send(std(1))
    echo.send(std(2))
    assert [m.arbitration_id for m in drain(plain)] == [2]
    own = drain(echo)
    assert [(m.arbitration_id, m.is_rx) for m in own] == [(1, True), (2, False)]
    assert [m.arbitration_id for m in drain(other)] == [1, 2]
    for bus in (plain, echo, other):
        bus.shutdown()


def test_recv_timeout_advances_simulated_clock_exactly(net, pair):
    a, b = pair
    assert b.recv(0.25) is None
    assert net.time == pytest.approx(0.25, abs=1e-12)
    assert b.recv(0) is None and net.time == pytest.approx(0.25, abs=1e-12)
    a.send(std(7))
    assert b.recv(0) is None  # not yet on the wire's end: a frame takes 100 us
    msg = b.recv(1.0)
    eof = frame_layout(7, False, False, 0, b"").eof_bits * BIT
    assert msg.arbitration_id == 7 and rel(net, msg) == pytest.approx(0.25 + eof, abs=TS_TOL)
    assert net.time == pytest.approx(0.25 + eof, abs=1e-12)  # recv stops the clock at the frame it returns


def test_recv_without_timeout_waits_for_next_frame_or_returns_none_when_nothing_can_come(net, pair):
    a, b = pair
    assert b.recv() is None and net.time == 0.0  # nothing queued, on the wire or periodic
    net.advance_to(1.0)
    a.send(std(0x000))
    msg = b.recv()
    assert rel(net, msg) == pytest.approx(1.0 + 50 * BIT, abs=TS_TOL)
    t_msg = net.time
    task = a.send_periodic(std(0x10), 0.5)
    b.set_filters([{"can_id": 0x20, "can_mask": 0x7FF}])  # never matches: recv() gives up at the horizon
    assert b.recv() is None
    assert net.time == pytest.approx(t_msg + net.block_horizon_s, abs=1e-9)
    task.stop()


def test_filters_apply_and_timeout_counts_on_simulated_time(net, pair):
    a, b = pair
    b.set_filters([{"can_id": 0x200, "can_mask": 0x700, "extended": False}])
    a.send(std(0x100))
    a.send(std(0x2AB))
    a.send(ext(0x200))
    msg = b.recv(1.0)
    assert msg.arbitration_id == 0x2AB
    assert b.recv(0.1) is None  # the extended frame is filtered out
    b.set_filters(None)
    a.send(std(0x100))
    assert b.recv(1.0).arbitration_id == 0x100


def test_shutdown_twice_and_send_after_shutdown_raises(net):
    bus = SimBus("rig0", network=net)
    bus.shutdown()
    bus.shutdown()
    with pytest.raises(can.CanOperationError):
        bus.send(std(1))
    with pytest.raises(can.CanOperationError):
        bus.recv(0.1)


def test_frames_classical_can_cannot_carry_are_refused(net, pair):
    a, _ = pair
    bad = [std(0x800), ext(0x20000000), can.Message(arbitration_id=1, is_fd=True, data=bytes(12)),
           std(1, b"\x00", dlc=3), can.Message(is_error_frame=True)]
    for msg in bad:
        with pytest.raises(can.CanOperationError) as info:
            a.send(msg)
        assert isinstance(info.value, BenchError)


def test_bad_configuration_is_reported(net):
    with pytest.raises(can.CanInitializationError):
        can.Bus(interface="hcmsim", channel="rig0", network=net, bitrate=250_000)
    with pytest.raises(ConfigError, match="bitrate"):
        SimBus("rig0", network=net, bitrate=1)
    with pytest.raises(ConfigError, match="drop_probability"):
        FaultConfig(drop_probability=1.5)
    with pytest.raises(ConfigError, match="bus_off"):
        FaultConfig(bus_off=((0.2, 0.1),))
    with pytest.raises(ConfigError, match="bus_off"):
        FaultConfig(bus_off=((0.0, 0.3), (0.2, 0.4)))
    with pytest.raises(ConfigError, match="corrupt_mode"):
        FaultConfig(corrupt_mode="sometimes")
    with pytest.raises(ConfigError, match="bitrate"):
        SimNetwork(bitrate=0)


def test_rx_queue_overrun_drops_oldest(net, pair):
    a, _ = pair
    small = SimBus("rig0", network=net, rx_queue_size=2)
    for i in range(4):
        a.send(std(i))
    net.advance_to(0.01)
    assert [m.arbitration_id for m in drain(small, 0)] == [2, 3] and small.rx_overruns == 2
    small.shutdown()


# --- driven by a master ---------------------------------------------------------------------------------------------
def test_master_advance_delivers_by_end_of_frame():
    net = SimNetwork(driven=True)
    a, b = SimBus("rig0", network=net), SimBus("rig0", network=net)
    a.send(std(0x000))
    assert b.recv(1.0) is None and net.time == 0.0  # driven: recv never moves the clock
    net.advance_to(49 * BIT)
    assert b.recv(0) is None  # still on the wire
    net.advance_to(50 * BIT)
    assert rel(net, b.recv(0)) == pytest.approx(50 * BIT, abs=TS_TOL)
    net.advance_to(0.1)
    assert net.time == 0.1
    with pytest.raises(BenchError):
        net.advance_to(0.05)
    a.shutdown(), b.shutdown()


def test_periodic_send_runs_on_simulated_clock():
    net = SimNetwork(driven=True)
    a, b = SimBus("rig0", network=net), SimBus("rig0", network=net)
    counter = []

    def bump(msg):
        counter.append(len(counter))
        msg.data[0] = len(counter) % 256

    a.send_periodic(std(0x000, b"\x00"), 0.010, duration=0.055, modifier_callback=bump)
    for k in range(1, 101):  # a master stepping at 1 ms for 0.1 s
        net.advance_to(k * 0.001)
    got = drain(b, 0)
    layout_eof = [frame_layout(0, False, False, 1, bytes([i])).eof_bits for i in range(1, 7)]
    assert [m.data[0] for m in got] == [1, 2, 3, 4, 5, 6]  # sends at 0, 10, ..., 50 ms; 60 ms is past duration
    for k, (msg, eof) in enumerate(zip(got, layout_eof)):
        assert rel(net, msg) == pytest.approx(k * 0.010 + eof * BIT, abs=TS_TOL)
    a.shutdown(), b.shutdown()


def test_periodic_task_stop_and_shutdown_end_sending(net, pair):
    a, b = pair
    task = a.send_periodic(std(0x10), 0.01)
    assert [rel(net, b.recv(0.1)) // 0.01 for _ in range(3)] == [0, 1, 2]
    task.stop()
    assert drain(b, 0.1) == []
    a.send_periodic(std(0x11), 0.01)
    assert b.recv(0.1).arbitration_id == 0x11
    a.shutdown()  # stops the task
    assert drain(b, 0.1) == []


# --- faults ---------------------------------------------------------------------------------------------------------
def run_traffic(net, n, spacing=1e-3, payload=lambda i: i.to_bytes(2, "little")):
    """Send n frames from one bus, spaced `spacing` s apart; return (sent messages, received messages)."""
    a, b = SimBus("rig0", network=net), SimBus("rig0", network=net)
    sent, got = [], []
    for i in range(n):
        msg = std(0x100 + i % 16, payload(i))
        sent.append(msg)
        a.send(msg)
        got.extend(drain(b, spacing))
    a.shutdown(), b.shutdown()
    return sent, got


def within_binomial(count, n, p, k_sigma=4.0):
    return abs(count - n * p) <= k_sigma * math.sqrt(n * p * (1 - p))


def test_drop_rate_matches_probability():
    n, p = 2000, 0.2
    net = SimNetwork(seed=3, faults=FaultConfig(drop_probability=p))
    sent, got = run_traffic(net, n)
    stats = net.statistics()
    assert stats["dropped"] == n - len(got) and stats["frames"] == len(got)
    assert within_binomial(stats["dropped"], n, p)  # 4 sigma of Binomial(n, p)
    assert {bytes(m.data) for m in got} <= {bytes(m.data) for m in sent}


def test_undetected_corruption_flips_one_data_bit():
    n, p = 2000, 0.1
    net = SimNetwork(seed=4, faults=FaultConfig(corrupt_probability=p))
    sent, got = run_traffic(net, n)
    assert len(got) == n
    flipped = [bin(int.from_bytes(s.data, "big") ^ int.from_bytes(r.data, "big")).count("1") for s, r in zip(sent, got)]
    assert set(flipped) <= {0, 1}
    assert sum(flipped) == net.statistics()["corrupted"]
    assert within_binomial(sum(flipped), n, p)


def test_detected_corruption_gives_error_frames_and_retransmission():
    n, p = 2000, 0.1
    net = SimNetwork(seed=5, faults=FaultConfig(corrupt_probability=p, corrupt_mode="crc_error"))
    sent, got = run_traffic(net, n)
    assert [bytes(m.data) for m in got] == [bytes(m.data) for m in sent]  # every frame arrives intact
    stats = net.statistics()
    errors = stats["error_frames"]
    # each attempt fails with p: errors per frame are geometric, mean p/(1-p), variance p/(1-p)^2
    assert abs(errors - n * p / (1 - p)) <= 4 * math.sqrt(n * p) / (1 - p)
    assert stats["retransmissions"] == errors == stats["corrupted"]
    # wire time: every delivered frame's full length, plus each destroyed attempt up to its error delimiter
    bits = sum(frame_layout(m.arbitration_id, False, False, len(m.data), bytes(m.data)).total_bits for m in got)
    error_bits = [frame_layout(m.arbitration_id, False, False, 2, bytes(m.data)).crc_error_bits for m in sent]
    extra = stats["busy_s"] / BIT - bits
    assert min(error_bits) * errors - 1e-6 <= extra <= max(error_bits) * errors + 1e-6


def test_latency_and_jitter_delay_delivery():
    n, latency, jitter = 1000, 1e-3, 0.5e-3
    net = SimNetwork(seed=6, faults=FaultConfig(latency_s=latency, jitter_s=jitter))
    a, b = SimBus("rig0", network=net), SimBus("rig0", network=net)
    delays = []
    for i in range(n):
        t_send = net.time
        a.send(std(0x100, i.to_bytes(2, "little")))
        msg = b.recv(0.01)
        eof = frame_layout(0x100, False, False, 2, i.to_bytes(2, "little")).eof_bits * BIT
        delays.append(rel(net, msg) - t_send - eof)
        assert b.recv(0.01 - (net.time - t_send)) is None
    assert latency - TS_TOL <= min(delays) and max(delays) <= latency + jitter + TS_TOL
    mean_sd = jitter / math.sqrt(12 * n)  # uniform jitter: sd of the mean of n draws
    assert sum(delays) / n == pytest.approx(latency + jitter / 2, abs=4 * mean_sd + TS_TOL)
    a.shutdown(), b.shutdown()


def test_bus_off_interval_refuses_sends_and_loses_queued_frames():
    net = SimNetwork(faults=FaultConfig(bus_off=((0.1, 0.2),)), driven=True)
    a, b = SimBus("rig0", network=net), SimBus("rig0", network=net)
    a.send_periodic(std(0x50), 0.03)  # due at 0, 30, 60, 90 | 120, 150, 180 (refused) | 210, 240
    net.advance_to(0.1 - 10 * BIT)
    a.send(std(0x60, bytes(8)))  # on the wire at the onset: destroyed
    a.send(std(0x70))  # queued behind it: discarded
    net.advance_to(0.15)
    assert a.state == can.BusState.ERROR
    with pytest.raises(can.CanOperationError, match="bus-off"):
        a.send(std(0x61))
    net.advance_to(0.25)
    assert a.state == can.BusState.ACTIVE
    a.send(std(0x62))
    net.advance_to(0.26)
    ids = [(m.arbitration_id, round(rel(net, m), 2)) for m in drain(b, 0)]
    assert ids == [(0x50, 0.0), (0x50, 0.03), (0x50, 0.06), (0x50, 0.09), (0x50, 0.21), (0x50, 0.24), (0x62, 0.25)]
    stats = net.statistics()
    assert (stats["lost_bus_off"], stats["rejected_bus_off"]) == (2, 4)  # 0x60 + 0x70; 0x61 + three periodic
    assert stats["bus_off_intervals"] == [[0.1, 0.2]] and stats["bus_off_s"] == pytest.approx(0.1)
    a.shutdown(), b.shutdown()


def test_bus_load_is_busy_time_over_elapsed_time(net, pair):
    a, b = pair
    for _ in range(10):
        a.send(std(0x000))
    net.advance_to(0.01)
    stats = net.statistics()
    assert stats["frames"] == 10 and stats["bytes"] == 0
    assert stats["bus_load"] == pytest.approx(10 * 53 * BIT / 0.01, rel=1e-9)
    assert stats["channels"]["rig0"]["bus_load"] == stats["bus_load"]


# --- determinism and logs -------------------------------------------------------------------------------------------
FAULTS = FaultConfig(drop_probability=0.05, jitter_s=2e-4, corrupt_probability=0.05, corrupt_mode="crc_error")


class Collect(can.Listener):
    def __init__(self):
        self.msgs = []

    def on_message_received(self, msg):
        self.msgs.append(msg)


def logged_run(tmp_path, tag, seed=1, faults=FAULTS, n=300):
    net = SimNetwork(seed=seed, faults=faults)
    paths = {kind: tmp_path / f"{tag}.{kind}" for kind in ("asc", "plain.asc", "blf")}
    writers = [SimASCWriter(paths["asc"], net), can.ASCWriter(paths["plain.asc"]), can.BLFWriter(paths["blf"])]
    collect = Collect()
    for listener in writers + [collect]:
        net.add_listener(listener)
    a, b = SimBus("rig0", network=net), SimBus("rig0", network=net)
    a.send_periodic(ext(0x18FF0001, b"\xAA"), 0.002)
    rng = random.Random(seed)
    for i in range(n):
        a.send(std(rng.randrange(0x800), bytes(rng.randrange(256) for _ in range(rng.randrange(9)))))
        b.recv(rng.random() * 1e-3)
    a.shutdown(), b.shutdown()
    for writer in writers:
        writer.stop()
    return net, paths, collect.msgs


def same_frames(expected, read, abs_tol, error_frame_ids=True):
    """Frame for frame; ASC writes an error frame without the id of the frame it destroyed, BLF keeps it."""
    assert len(read) == len(expected)
    t0_exp, t0_read = expected[0].timestamp, read[0].timestamp
    for e, r in zip(expected, read):
        assert r.is_error_frame == e.is_error_frame
        if error_frame_ids or not e.is_error_frame:
            assert (r.arbitration_id, r.is_extended_id) == (e.arbitration_id, e.is_extended_id)
        if not e.is_error_frame:
            assert (r.dlc, bytes(r.data), r.is_remote_frame) == (e.dlc, bytes(e.data), e.is_remote_frame)
        assert r.timestamp - t0_read == pytest.approx(e.timestamp - t0_exp, abs=abs_tol)


def test_asc_and_blf_read_back_frame_for_frame(tmp_path):
    net, paths, wire = logged_run(tmp_path, "run")
    stats = net.statistics()
    assert stats["error_frames"] > 0 and stats["dropped"] > 0  # the faults did act
    assert sum(m.is_error_frame for m in wire) == stats["error_frames"]
    # ASC: 1 us, relative to the first frame
    same_frames(wire, list(can.ASCReader(paths["asc"])), abs_tol=TS_TOL, error_frame_ids=False)
    blf = list(can.BLFReader(paths["blf"]))
    same_frames(wire, blf, abs_tol=TS_TOL)  # BLF: 1 ns offsets from a ms-truncated start
    assert blf[0].timestamp == pytest.approx(wire[0].timestamp, abs=TS_TOL)  # absolute time survives in BLF


def test_same_seed_gives_byte_identical_logs_and_other_seed_does_not(tmp_path):
    net1, p1, wire1 = logged_run(tmp_path, "one")
    net2, p2, wire2 = logged_run(tmp_path, "two")
    assert p1["asc"].read_bytes() == p2["asc"].read_bytes()
    assert p1["blf"].read_bytes() == p2["blf"].read_bytes()
    # python-can's own ASCWriter puts the wall clock in its first line; everything after it is identical
    assert p1["plain.asc"].read_text().splitlines()[1:] == p2["plain.asc"].read_text().splitlines()[1:]
    assert net1.statistics() == net2.statistics()
    _, p3, _ = logged_run(tmp_path, "three", seed=2)
    assert p3["asc"].read_bytes() != p1["asc"].read_bytes()


def test_sim_asc_header_date_is_the_simulated_epoch(tmp_path):
    net = SimNetwork(epoch=1767225600.0)
    writer = SimASCWriter(tmp_path / "x.asc", net)
    writer.stop()
    first = (tmp_path / "x.asc").read_text().splitlines()[0]
    expected = can.ASCWriter._format_header_datetime(writer, datetime.fromtimestamp(1767225600.0))
    assert first == f"date {expected}"  # python-can's own writer would put datetime.now() here


def test_open_log_picks_writer_by_suffix_and_close_logs_stops_it(tmp_path, net, pair):
    a, b = pair
    net.open_log(tmp_path / "bus.blf")
    net.open_log(tmp_path / "bus.asc")
    a.send(std(0x321, b"\x01"))
    b.recv(1.0)
    net.close_logs()
    a.send(std(0x322))
    b.recv(1.0)
    assert [m.arbitration_id for m in can.BLFReader(tmp_path / "bus.blf")] == [0x321]
    assert [m.arbitration_id for m in can.ASCReader(tmp_path / "bus.asc")] == [0x321]


# --- smaller documented behaviours ----------------------------------------------------------------------------------
def test_error_frames_reach_buses_only_when_asked():
    net = SimNetwork(faults=FaultConfig(corrupt_probability=1.0, corrupt_mode="crc_error"), driven=True)
    a = SimBus("rig0", network=net)
    plain, errors = SimBus("rig0", network=net), SimBus("rig0", network=net, receive_error_frames=True)
    a.send(std(0x123, b"\x01"))
    net.advance_to(0.001)
    layout = frame_layout(0x123, False, False, 1, b"\x01")
    # attempt k starts at k * crc_error_bits (right after the last one's intermission); its error frame ends 3 bits
    # before that attempt's end; count those that end by 1 ms
    expected = sum(1 for k in range(20) if (k + 1) * layout.crc_error_bits - 3 <= 1e-3 / BIT)
    got = drain(errors, 0)
    assert plain.recv(0) is None and len(got) == net.statistics()["error_frames"] == expected == 7
    assert all(m.is_error_frame and m.arbitration_id == 0x123 for m in got)
    assert rel(net, got[0]) == pytest.approx((layout.crc_error_bits - 3) * BIT, abs=TS_TOL)
    for bus in (a, plain, errors):
        bus.shutdown()


def test_sender_order_kept_under_jitter():
    net = SimNetwork(seed=9, faults=FaultConfig(jitter_s=1e-3))
    a, b = SimBus("rig0", network=net), SimBus("rig0", network=net)
    for i in range(100):  # sent every 0.1 ms with up to 1 ms jitter: without the FIFO rule they would overtake
        a.send(std(0x100, bytes([i])))
        net.advance_to(net.time + 1e-4)
    assert [m.data[0] for m in drain(b, 0.01)] == list(range(100))
    a.shutdown(), b.shutdown()


def test_flush_tx_buffer_discards_only_frames_not_on_the_wire():
    net = SimNetwork(driven=True)
    a, other, mon = (SimBus("rig0", network=net) for _ in range(3))
    a.send(std(0x10))
    net.advance_to(10e-6)  # 0x10 is on the wire
    a.send(std(0x11))
    other.send(std(0x12))
    a.flush_tx_buffer()
    net.advance_to(0.01)
    assert [m.arbitration_id for m in drain(mon, 0)] == [0x10, 0x12]
    for bus in (a, other, mon):
        bus.shutdown()


def test_next_event_time_reports_start_completion_and_periodic():
    net = SimNetwork(driven=True)
    a, b = SimBus("rig0", network=net), SimBus("rig0", network=net)
    assert net.next_event_time() is None
    net.advance_to(0.5)
    a.send(std(0x000))
    assert net.next_event_time() == 0.5  # the frame can start now
    net.advance_to(0.5 + 1e-6)
    assert net.next_event_time() == pytest.approx(0.5 + 50 * BIT, abs=1e-12)  # its end of frame
    task = a.send_periodic(std(0x1), 0.2)
    net.advance_to(0.6)
    assert net.next_event_time() == pytest.approx(0.5 + 1e-6 + 0.2, abs=1e-12)
    task.stop()
    a.shutdown(), b.shutdown()


def test_periodic_modify_data_and_restart():
    net = SimNetwork(driven=True)
    a, b = SimBus("rig0", network=net), SimBus("rig0", network=net)
    task = a.send_periodic(std(0x5, b"\x01"), 0.01)
    net.advance_to(0.015)
    task.modify_data(std(0x5, b"\x02"))
    net.advance_to(0.025)
    task.stop()
    net.advance_to(0.1)
    task.start()  # restarts from now
    net.advance_to(0.1005)
    got = [(round(rel(net, m), 3), m.data[0]) for m in drain(b, 0)]
    assert got == [(0.0, 1), (0.01, 1), (0.02, 2), (0.1, 2)]
    task.stop()
    a.shutdown(), b.shutdown()


def test_frames_queued_before_shutdown_still_go_out_and_remote_frames_are_not_corrupted():
    net = SimNetwork(faults=FaultConfig(corrupt_probability=1.0))
    a, b = SimBus("rig0", network=net), SimBus("rig0", network=net)
    a.send(std(0x10, is_remote_frame=True, dlc=2))
    a.send(std(0x11, b"\x00"))
    a.shutdown()
    got = drain(b)
    assert [(m.arbitration_id, m.is_remote_frame, m.dlc) for m in got] == [(0x10, True, 2), (0x11, False, 1)]
    assert got[0].data == b"" and got[1].data[0].bit_count() == 1  # only the data frame had a bit flipped
    assert net.statistics()["corrupted"] == 1
    b.shutdown()


def test_infinite_timeout_waits_like_none(net, pair):
    a, b = pair
    assert b.recv(math.inf) is None and net.time == 0.0
    a.send(std(1))
    assert b.recv(math.inf).arbitration_id == 1
