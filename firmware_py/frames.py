"""Packing and unpacking of the DBC's frames, and their AUTOSAR E2E profile 2 protection.

The layouts come from `codec.py`, generated from hcm_gripper.dbc. Values are the DBC's physical values (Pa for
pressures, raw integers for enumerations), converted as cantools converts them, so a frame this module encodes is
byte-identical to `cantools` `Message.encode` of the same values (tests/test_firmware_codec.py proves it).

Differences from cantools, on purpose (firmware must not raise on its own telemetry): `encode` saturates a value
outside the signal's DBC [minimum, maximum] to that bound, and a signal missing from `values` is encoded as 0.

E2E profile 2 as `cantools.autosar.end_to_end.compute_profile2_crc(payload, data_id)` computes it: CRC-8 with
polynomial 0x2F (AUTOSAR CRC8H2F, init 0xFF, final xor 0xFF, not reflected) over bytes 1..length-1 followed by one
byte `data_id`, written in byte 0; the 4-bit counter is the low nibble of byte 1. The data id is one integer per
message (the DBC's E2EDataID attribute) for every counter value, which is what cantools' integer data-id form means.
"""

from firmware_py import codec


def _crc8_table():
    table = bytearray(256)
    for byte in range(256):
        crc = byte
        for _ in range(8):
            crc = ((crc << 1) ^ 0x2F) & 0xFF if crc & 0x80 else (crc << 1) & 0xFF
        table[byte] = crc
    return bytes(table)


_CRC8_TABLE = _crc8_table()


def crc8(data):
    """AUTOSAR CRC8H2F of `data` (bytes-like): poly 0x2F, init 0xFF, final xor 0xFF."""
    crc = 0xFF
    for byte in data:
        crc = _CRC8_TABLE[crc ^ byte]
    return crc ^ 0xFF


def e2e_crc(payload, data_id):
    """Profile 2 CRC of a payload: over payload[1:] and then the data id byte (byte 0, the CRC itself, excluded)."""
    crc = 0xFF
    for i in range(1, len(payload)):
        crc = _CRC8_TABLE[crc ^ payload[i]]
    crc = _CRC8_TABLE[crc ^ (data_id & 0xFF)]
    return crc ^ 0xFF


def _to_raw(value, scale, offset):
    """Physical -> raw integer exactly as cantools' Identity/LinearInteger/Linear conversions do."""
    if isinstance(scale, int) and isinstance(offset, int):
        quotient, remainder = divmod(value - offset, scale)
        if remainder == 0:
            return round(quotient)
        return round((value - offset) / scale)
    return round((value - offset) / scale)


def _put_bits(buf, start, length, raw):
    pos = start
    left = length
    while left > 0:
        index = pos >> 3
        shift = pos & 7
        n = 8 - shift
        if n > left:
            n = left
        mask = ((1 << n) - 1) << shift
        buf[index] = (buf[index] & ~mask & 0xFF) | ((raw << shift) & mask)
        raw >>= n
        pos += n
        left -= n


def _get_bits(data, start, length):
    raw = 0
    pos = start
    got = 0
    while got < length:
        index = pos >> 3
        shift = pos & 7
        n = 8 - shift
        if n > length - got:
            n = length - got
        raw |= ((data[index] >> shift) & ((1 << n) - 1)) << got
        pos += n
        got += n
    return raw


def encode(name, values):
    """Payload (bytearray of the message's DBC length) of message `name` from a dict of physical values."""
    frame = codec.MESSAGES[name]
    buf = bytearray(frame[1])
    for sig_name, start, length, signed, scale, offset, minimum, maximum in frame[4]:
        value = values.get(sig_name, 0)
        if value < minimum:
            value = minimum
        elif value > maximum:
            value = maximum
        raw = _to_raw(value, scale, offset)
        if signed:
            raw &= (1 << length) - 1
        _put_bits(buf, start, length, raw)
    return buf


def decode(name, data):
    """Dict of physical values of message `name` from its payload; enumerations stay raw integers.

    `data` must have the message's DBC length (`frame_length(name)`); values are not range-checked here."""
    out = {}
    for sig_name, start, length, signed, scale, offset, _min, _max in codec.MESSAGES[name][4]:
        raw = _get_bits(data, start, length)
        if signed and raw & (1 << (length - 1)):
            raw -= 1 << length
        out[sig_name] = raw * scale + offset
    return out


def in_range(name, values):
    """Name of the first signal whose value lies outside its DBC [minimum, maximum], or None."""
    for sig_name, _s, _l, _sg, _sc, _o, minimum, maximum in codec.MESSAGES[name][4]:
        value = values[sig_name]
        if value < minimum or value > maximum:
            return sig_name
    return None


def frame_id(name):
    return codec.MESSAGES[name][0]


def frame_length(name):
    return codec.MESSAGES[name][1]


def data_id(name):
    return codec.MESSAGES[name][2]


def cycle_time_ms(name):
    return codec.MESSAGES[name][3]


def protect(name, values, counter):
    """Encode `values` with E2E: Counter = counter mod 16, CRC over the rest; returns the payload."""
    values["Counter"] = counter & 0x0F
    values["CRC"] = 0
    buf = encode(name, values)
    buf[0] = e2e_crc(buf, codec.MESSAGES[name][2])
    return buf


def e2e_ok(name, data):
    """True when `data` has the message's length and its byte 0 is the profile 2 CRC of the rest."""
    frame = codec.MESSAGES[name]
    return len(data) == frame[1] and data[0] == e2e_crc(data, frame[2])


def counter_of(data):
    """The E2E profile 2 counter (low nibble of byte 1)."""
    return data[1] & 0x0F
