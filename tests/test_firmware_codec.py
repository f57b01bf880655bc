"""The firmware's frame codec (firmware_py.frames over the generated firmware_py.codec) against cantools.

cantools is the independent reference: every message is encoded at each signal's extremes and at seeded random
values and must give the same bytes; random payloads must decode to the same values (and types); the E2E CRC must
equal cantools.autosar.end_to_end's for every data id.
"""

import random

import cantools
import pytest
from cantools.autosar.end_to_end import check_profile2_crc, compute_profile2_crc

from cosim import gen_codec
from cosim.errors import ConfigError
from firmware_py import codec, frames

DB = cantools.database.load_file(str(gen_codec.DBC_PATH))
MESSAGES = [m.name for m in DB.messages]
RANDOM_SAMPLES = 300


def _raw_bounds(sig):
    lo = round((sig.minimum - sig.offset) / sig.scale)
    hi = round((sig.maximum - sig.offset) / sig.scale)
    return lo, hi


def _physical(sig, raw):
    return sig.conversion.raw_to_scaled(raw, decode_choices=False)


def _samples(msg, rng):
    """Value dicts: all minima, all maxima, then random on-grid values and random off-grid floats in range."""
    yield {s.name: s.minimum for s in msg.signals}
    yield {s.name: s.maximum for s in msg.signals}
    for _ in range(RANDOM_SAMPLES):
        yield {s.name: _physical(s, rng.randint(*_raw_bounds(s))) for s in msg.signals}
    for _ in range(RANDOM_SAMPLES):
        # off the raw grid: exercises cantools' rounding (round half to even) against the firmware's
        yield {s.name: rng.uniform(s.minimum, s.maximum) if s.length > 1 else rng.randint(0, 1)
               for s in msg.signals}


def test_codec_file_is_generated_from_the_current_dbc():
    assert gen_codec.CODEC_PATH.read_text() == gen_codec.render(), "run python -m cosim.gen_codec"


@pytest.mark.parametrize("name", MESSAGES)
def test_layout_tables_match_the_dbc(name):
    msg = DB.get_message_by_name(name)
    frame_id, length, data_id, cycle, signals = codec.MESSAGES[name]
    assert (frame_id, length, cycle) == (msg.frame_id, msg.length, msg.cycle_time or 0)
    assert data_id == msg.dbc.attributes["E2EDataID"].value
    assert [s[0] for s in signals] == [s.name for s in msg.signals]


@pytest.mark.parametrize("name", MESSAGES)
def test_encode_is_byte_identical_to_cantools(name):
    msg = DB.get_message_by_name(name)
    rng = random.Random(f"encode-{name}")
    count = 0
    for values in _samples(msg, rng):
        expected = msg.encode(values, strict=True)
        assert bytes(frames.encode(name, values)) == expected, values
        count += 1
    assert count == 2 + 2 * RANDOM_SAMPLES


@pytest.mark.parametrize("name", MESSAGES)
def test_decode_equals_cantools_for_random_payloads(name):
    msg = DB.get_message_by_name(name)
    rng = random.Random(f"decode-{name}")
    payloads = [bytes(msg.length), b"\xff" * msg.length]
    payloads += [bytes(rng.getrandbits(8) for _ in range(msg.length)) for _ in range(RANDOM_SAMPLES)]
    for data in payloads:
        expected = msg.decode(data, decode_choices=False, scaling=True)
        got = frames.decode(name, data)
        assert got == expected, data.hex()
        assert {k: type(v) for k, v in got.items()} == {k: type(v) for k, v in expected.items()}


@pytest.mark.parametrize("name", MESSAGES)
def test_round_trip_through_cantools_both_ways(name):
    msg = DB.get_message_by_name(name)
    rng = random.Random(f"trip-{name}")
    for _ in range(50):
        values = {s.name: _physical(s, rng.randint(*_raw_bounds(s))) for s in msg.signals}
        assert msg.decode(bytes(frames.encode(name, values)), decode_choices=False) == values
        assert frames.decode(name, msg.encode(values)) == values


def test_encode_saturates_out_of_range_values_instead_of_raising():
    over = {"ClosingPressure": 1e9, "ReleasePressure": -1e9, "FaultCode": 999}
    decoded = frames.decode("HCM_Telemetry", frames.encode("HCM_Telemetry", over))
    assert decoded["ClosingPressure"] == 300000
    assert decoded["ReleasePressure"] == -120000
    assert decoded["FaultCode"] == 255


def test_crc8_is_autosar_crc8h2f():
    # CRC-8/AUTOSAR (poly 0x2F, init 0xFF, xorout 0xFF) check value from the CRC catalogue: "123456789" -> 0xDF
    assert frames.crc8(b"123456789") == 0xDF


@pytest.mark.parametrize("name", MESSAGES)
def test_e2e_crc_identical_to_cantools_for_every_data_id(name):
    length = frames.frame_length(name)
    rng = random.Random(f"e2e-{name}")
    for data_id in range(256):
        payload = bytes(rng.getrandbits(8) for _ in range(length))
        assert frames.e2e_crc(payload, data_id) == compute_profile2_crc(payload, data_id)


@pytest.mark.parametrize("name", MESSAGES)
def test_protect_gives_frames_cantools_accepts(name):
    msg = DB.get_message_by_name(name)
    data_id = msg.dbc.attributes["E2EDataID"].value
    rng = random.Random(f"protect-{name}")
    for counter in range(40):
        values = {s.name: _physical(s, rng.randint(*_raw_bounds(s))) for s in msg.signals if s.name != "CRC"}
        data = bytes(frames.protect(name, dict(values), counter))
        assert check_profile2_crc(data, data_id)
        assert frames.e2e_ok(name, data)
        assert msg.decode(data, decode_choices=False)["Counter"] == counter % 16 == frames.counter_of(data)


@pytest.mark.parametrize("name", MESSAGES)
def test_e2e_check_rejects_every_single_bit_flip_and_a_wrong_length(name):
    data = bytes(frames.protect(name, {}, 5))
    for bit in range(8 * len(data)):
        corrupted = bytearray(data)
        corrupted[bit // 8] ^= 1 << (bit % 8)
        assert not frames.e2e_ok(name, corrupted)       # a CRC-8 detects every 1-bit error
    assert not frames.e2e_ok(name, data + b"\x00")
    assert not frames.e2e_ok(name, data[:-1])


def test_another_messages_data_id_does_not_verify():
    """Masquerade: a heartbeat payload with the CRC of another data id is rejected."""
    data = bytearray(frames.protect("HCM_Heartbeat", {}, 1))
    data[0] = frames.e2e_crc(data, frames.data_id("HCM_Command"))
    assert not frames.e2e_ok("HCM_Heartbeat", data)


def test_commands_win_arbitration_over_telemetry():
    bench = [m.frame_id for m in DB.messages if "Bench" in m.senders]
    firmware = [m.frame_id for m in DB.messages if "Firmware" in m.senders]
    assert bench and firmware and max(bench) < min(firmware)
    assert DB.get_message_by_name("HCM_Command").frame_id < DB.get_message_by_name("HCM_Heartbeat").frame_id
    assert len({m.dbc.attributes["E2EDataID"].value for m in DB.messages}) == len(DB.messages)


def test_cyclic_messages_have_a_cycle_time():
    for msg in DB.messages:
        if msg.send_type == "Cyclic":
            assert msg.cycle_time and msg.cycle_time > 0, msg.name
    assert DB.get_message_by_name("HCM_Telemetry").cycle_time == 10


def test_generator_rejects_a_layout_the_firmware_cannot_pack(tmp_path):
    text = gen_codec.DBC_PATH.read_text().replace("SG_ ClosingTarget : 24|16@1+", "SG_ ClosingTarget : 31|16@0+", 1)
    bad = tmp_path / "bad.dbc"
    bad.write_text(text)
    with pytest.raises(ConfigError, match="HCM_Command.ClosingTarget"):
        gen_codec.render(bad)


def test_generator_check_mode_reports_a_stale_file(tmp_path, monkeypatch):
    stale = tmp_path / "codec.py"
    stale.write_text(gen_codec.render().replace("0x100", "0x101"))
    monkeypatch.setattr(gen_codec, "CODEC_PATH", stale)
    assert gen_codec.main(["--check"]) == 1
    stale.write_text(gen_codec.render())
    assert gen_codec.main(["--check"]) == 0


def test_generator_reports_an_unreadable_dbc_as_config_error(tmp_path):
    bad = tmp_path / "broken.dbc"
    bad.write_text(gen_codec.DBC_PATH.read_text().replace("SG_ Mode : 16|2@1+", "SG_ Mode : 23|2@1+", 1))
    with pytest.raises(ConfigError, match="broken.dbc"):
        gen_codec.render(bad)
