"""Bit-level layout of a classical CAN 2.0 frame and of a CAN FD frame (ISO 11898-1:2015): what the simulated bus
needs to time a frame.

A classical frame is built as the bits a controller puts on the wire: SOF, arbitration field, control field, data
field and the CRC-15 over them, then bit stuffing over SOF..CRC, then the fixed-form tail (CRC delimiter, ACK slot,
ACK delimiter, 7 EOF bits) and the 3-bit intermission before the bus is idle. Bits are 0 = dominant, 1 = recessive.

A CAN FD frame (:func:`fd_frame_layout`) has RRS, FDF, res, BRS and ESI in place of RTR/r0, a 4-bit DLC coding 0..64
bytes (:data:`FD_LENGTHS`), dynamic stuffing over SOF..data, then a stuff-count field (3-bit Gray code of the dynamic
stuff bits mod 8 and a parity bit) and a CRC-17 (up to 16 bytes) or CRC-21 over the stuffed bits and the stuff count,
both with fixed stuff bits (one before the stuff count, then one after every 4 bits). With BRS set, the bits after
BRS through the last CRC bit go at the data bitrate (the switch points are counted as whole bits at the nominal rate:
BRS and the CRC delimiter).
"""

from dataclasses import dataclass
from functools import lru_cache

CRC15_POLY = 0x4599  # x^15 + x^14 + x^10 + x^8 + x^7 + x^4 + x^3 + 1 (ISO 11898-1, 10.4.2.6)
STUFF_RUN = 5  # after this many equal bits the transmitter inserts one complementary bit
TAIL_BITS = 1 + 1 + 1 + 7  # CRC delimiter, ACK slot, ACK delimiter, end of frame (not stuffed)
INTERMISSION_BITS = 3
ERROR_FLAG_BITS = 6  # active error flag; all receivers flag a CRC error at the same bit, so no superposition
ERROR_DELIMITER_BITS = 8
CRC_ERROR_OFFSET_BITS = 3  # a CRC error flag starts after CRC delimiter, ACK slot and ACK delimiter (ISO 11898-1 10.11)
MAX_STANDARD_ID = 0x7FF
MAX_EXTENDED_ID = 0x1FFFFFFF
FD_LENGTHS = (0, 1, 2, 3, 4, 5, 6, 7, 8, 12, 16, 20, 24, 32, 48, 64)
"""Data length in bytes of a CAN FD frame for each DLC code 0..15 (ISO 11898-1:2015, table 5)."""
FD_CRC17_POLY = 0x3685B  # x^17 + x^16 + x^14 + x^13 + x^11 + x^6 + x^4 + x^3 + x + 1
FD_CRC21_POLY = 0x302899  # x^21 + x^20 + x^13 + x^11 + x^7 + x^4 + x^3 + 1
FD_CRC17_MAX_BYTES = 16  # CRC-17 up to this data length, CRC-21 above
FIXED_STUFF_EVERY = 4  # FD: a fixed stuff bit after every 4 bits of the stuff count and CRC fields


def to_bits(value, width):
    """The `width` bits of a non-negative integer, most significant first."""
    return [(value >> (width - 1 - i)) & 1 for i in range(width)]


def crc15(bits):
    """CRC-15/CAN of a bit sequence, computed with the shift register of ISO 11898-1 (init 0, no final xor)."""
    return _crc(bits, CRC15_POLY, 15, 0)


def _crc(bits, poly, width, init):
    """The CRC shift register of ISO 11898-1 for a generator of degree `width` (no final xor)."""
    reg, top, mask = init, width - 1, (1 << width) - 1
    for bit in bits:
        feedback = bit ^ ((reg >> top) & 1)
        reg = (reg << 1) & mask
        if feedback:
            reg ^= poly
    return reg


def fd_dlc(length):
    """The DLC code (0..15) of a CAN FD data length in bytes; ValueError if no code has exactly that length."""
    try:
        return FD_LENGTHS.index(length)
    except ValueError:
        raise ValueError(f"{length} bytes: a CAN FD frame carries one of {FD_LENGTHS} bytes") from None


def stuff(bits):
    """Insert a complementary bit after every run of five equal bits; stuff bits start the next run."""
    return _stuff_phases(bits, len(bits))[0]


def arbitration_bits(arbitration_id, is_extended, is_remote):
    """The bits after SOF that take part in arbitration, as a tuple: lower compares as higher priority.

    Standard: 11-bit id, RTR. Extended: 11-bit base id, SRR (recessive), IDE (recessive), 18-bit id extension, RTR.
    Standard frames also send IDE dominant right after RTR; it is added so that a standard frame beats an extended
    one with the same base id even when the standard frame is a remote frame.
    """
    rtr = 1 if is_remote else 0
    return tuple(_id_bits(arbitration_id, is_extended) + ([rtr] if is_extended else [rtr, 0]))


def _id_bits(arbitration_id, is_extended):
    """The identifier field after SOF: the 11-bit id, or the 11-bit base id, SRR and IDE (recessive) and the 18-bit
    extension."""
    if not is_extended:
        return to_bits(arbitration_id, 11)
    return to_bits(arbitration_id >> 18, 11) + [1, 1] + to_bits(arbitration_id & 0x3FFFF, 18)


def unstuffed_bits(arbitration_id, is_extended, is_remote, dlc, data):
    """SOF through the end of the data field, before CRC and stuffing."""
    rtr = 1 if is_remote else 0
    # then RTR, r0 and r1 (extended) or RTR, IDE and r0 (standard): three bits, all dominant but RTR, either way
    head = [0] + _id_bits(arbitration_id, is_extended) + [rtr, 0, 0]
    payload = [] if is_remote else [b for byte in data for b in to_bits(byte, 8)]
    return head + to_bits(dlc, 4) + payload


@dataclass(frozen=True)
class FrameLayout:
    """Bit counts of one frame on the wire. Times follow as counts times the bit time 1/bitrate."""

    crc: int  # CRC-15 field value
    unstuffed_bits: int  # SOF..CRC before stuffing
    stuff_bits: int  # stuff bits inserted in SOF..CRC
    eof_bits: int  # SOF through the last EOF bit: the receive timestamp is taken here
    total_bits: int  # eof_bits plus intermission: the bus is idle again after these
    crc_error_bits: int  # a frame destroyed by a CRC error, through error flag, error delimiter and intermission
    data_phase_bits: int = 0  # of those, the bits sent at the data bitrate (CAN FD with BRS; 0 otherwise)

    @property
    def stuffed_bits(self):
        """SOF..CRC as transmitted, stuff bits included."""
        return self.unstuffed_bits + self.stuff_bits


@lru_cache(maxsize=4096)
def frame_layout(arbitration_id, is_extended, is_remote, dlc, data):
    """Layout of a classical CAN frame. `data` is a bytes object of `dlc` bytes (empty for a remote frame).

    The bits of :func:`unstuffed_bits` as one integer, its CRC-15 a byte at a time and the stuff bits counted on its
    binary digits: the numbers of ``crc15`` and ``stuff`` over bit lists (tests/test_simbus.py holds them equal), in
    a third of their time or less (a new payload costs this at every frame start)."""
    if is_extended:
        value, n = ((arbitration_id >> 18) << 20) | (0b11 << 18) | (arbitration_id & 0x3FFFF), 1 + 31
    else:
        value, n = arbitration_id, 1 + 11                  # SOF is the leading dominant bit: counted in n only
    value, n = (((value << 3) | (0b100 if is_remote else 0)) << 4) | dlc, n + 3 + 4     # RTR and two dominant bits
    if data and not is_remote:
        value, n = (value << 8 * len(data)) | int.from_bytes(data, "big"), n + 8 * len(data)
    crc = _crc15_of_int(value, n)
    return _layout(crc, n + 15, n + 15 + _stuff_count(format((value << 15) | crc, f"0{n + 15}b")))


def _crc15_table():
    table = []
    for byte in range(256):
        reg = byte << 7
        for _ in range(8):
            reg = ((reg << 1) & 0x7FFF) ^ (CRC15_POLY if reg & 0x4000 else 0)
        table.append(reg)
    return tuple(table)


_CRC15_TABLE = _crc15_table()


def _crc15_of_int(value, n_bits):
    """:func:`crc15` of the ``n_bits`` of ``value``, most significant first, a byte at a time (zero bits in front
    of a message leave the all-zero register as it is, so it is padded to whole bytes at its start)."""
    reg = 0
    for byte in value.to_bytes((n_bits + 7) // 8, "big"):
        reg = ((reg << 8) & 0x7FFF) ^ _CRC15_TABLE[(reg >> 7) ^ byte]
    return reg


def _stuff_count(bits):
    """How many stuff bits :func:`stuff` inserts into ``bits``, a string of '0' and '1'."""
    count, run_bit, run_len = 0, "", 0
    for bit in bits:
        if bit != run_bit:
            run_bit, run_len = bit, 1
        else:
            run_len += 1
            if run_len == STUFF_RUN:
                count += 1
                run_bit, run_len = "1" if bit == "0" else "0", 1
    return count


def _layout(crc, unstuffed, transmitted, data_phase=0):
    """The FrameLayout of a frame whose SOF..CRC is ``unstuffed`` bits before stuffing and ``transmitted`` on the
    wire: the fixed-form tail, the intermission and a CRC error's flag follow from there."""
    eof = transmitted + TAIL_BITS
    destroyed = transmitted + CRC_ERROR_OFFSET_BITS + ERROR_FLAG_BITS + ERROR_DELIMITER_BITS
    return FrameLayout(crc, unstuffed, transmitted - unstuffed, eof, eof + INTERMISSION_BITS,
                       destroyed + INTERMISSION_BITS, data_phase)


def worst_case_bits(n_bytes, is_extended):
    """Upper bound on frame length including intermission (Davis et al. 2007, Real-Time Systems 35, eq. 1).

    g + 8 s + 13 + floor((g + 8 s - 1) / 4), with g = 34 (standard) or 54 (extended) stuffable control bits.
    """
    g = 54 if is_extended else 34
    return g + 8 * n_bytes + 13 + (g + 8 * n_bytes - 1) // 4


def fd_unstuffed_bits(arbitration_id, is_extended, bitrate_switch, error_state_indicator, data):
    """SOF through the end of the data field of a CAN FD frame, before stuffing; and the index of the BRS bit."""
    brs, esi = int(bool(bitrate_switch)), int(bool(error_state_indicator))
    # then RRS, FDF, res (extended) or RRS, IDE, FDF, res (standard)
    head = [0] + _id_bits(arbitration_id, is_extended) + ([0, 1, 0] if is_extended else [0, 0, 1, 0])
    brs_index = len(head)
    head += [brs, esi] + to_bits(fd_dlc(len(data)), 4)
    return head + [b for byte in data for b in to_bits(byte, 8)], brs_index


def _stuff_phases(bits, brs_index):
    """Dynamic stuffing as :func:`stuff`, returning (stuffed bits, how many of them come after the BRS bit)."""
    out, after = [], 0
    run_bit, run_len = None, 0
    for i, bit in enumerate(bits):
        out.append(bit)
        after += i > brs_index
        if bit == run_bit:
            run_len += 1
        else:
            run_bit, run_len = bit, 1
        if run_len == STUFF_RUN:
            out.append(1 - bit)
            after += i >= brs_index
            run_bit, run_len = 1 - bit, 1
    return out, after


def _with_fixed_stuff(bits, previous):
    """The stuff count and CRC fields with a fixed stuff bit (the complement of the bit before it) before the first
    bit and after every FIXED_STUFF_EVERY bits."""
    out = []
    for i, bit in enumerate(bits):
        if i % FIXED_STUFF_EVERY == 0:
            out.append(1 - (out[-1] if out else previous))
        out.append(bit)
    return out


@lru_cache(maxsize=4096)
def fd_frame_layout(arbitration_id, is_extended, bitrate_switch, error_state_indicator, data):
    """Layout of a CAN FD frame carrying `data` (bytes, a length of :data:`FD_LENGTHS`). Bit counts as for
    :func:`frame_layout`; ``data_phase_bits`` of them go at the data bitrate when `bitrate_switch` is set.

    ``unstuffed_bits`` counts SOF..data, stuff count and CRC; ``stuff_bits`` both the dynamic and the fixed stuff bits.
    """
    body, brs_index = fd_unstuffed_bits(arbitration_id, is_extended, bitrate_switch, error_state_indicator, data)
    stuffed, after_brs = _stuff_phases(body, brs_index)
    n_dynamic = len(stuffed) - len(body)
    count = n_dynamic % 8
    gray = count ^ (count >> 1)
    stuff_count = to_bits(gray, 3) + [sum(to_bits(gray, 3)) % 2]  # even parity over the Gray code
    width, poly = (17, FD_CRC17_POLY) if len(data) <= FD_CRC17_MAX_BYTES else (21, FD_CRC21_POLY)
    crc = _crc(stuffed + stuff_count, poly, width, 1 << (width - 1))  # ISO: register starts 1 followed by zeros
    tail = _with_fixed_stuff(stuff_count + to_bits(crc, width), stuffed[-1])
    data_phase = after_brs + len(tail) if bitrate_switch else 0
    return _layout(crc, len(body) + len(stuff_count) + width, len(stuffed) + len(tail), data_phase)
