"""Bit-level layout of a classical CAN 2.0 frame (ISO 11898-1): what the simulated bus needs to time a frame.

A frame is built as the bits a controller puts on the wire: SOF, arbitration field, control field, data field and
the CRC-15 over them, then bit stuffing over SOF..CRC, then the fixed-form tail (CRC delimiter, ACK slot, ACK
delimiter, 7 EOF bits) and the 3-bit intermission before the bus is idle. Bits are 0 = dominant, 1 = recessive.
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


def to_bits(value, width):
    """The `width` bits of a non-negative integer, most significant first."""
    return [(value >> (width - 1 - i)) & 1 for i in range(width)]


def crc15(bits):
    """CRC-15/CAN of a bit sequence, computed with the shift register of ISO 11898-1 (init 0, no final xor)."""
    reg = 0
    for bit in bits:
        feedback = bit ^ ((reg >> 14) & 1)
        reg = (reg << 1) & 0x7FFF
        if feedback:
            reg ^= CRC15_POLY
    return reg


def stuff(bits):
    """Insert a complementary bit after every run of five equal bits; stuff bits start the next run."""
    out = []
    run_bit, run_len = None, 0
    for bit in bits:
        out.append(bit)
        if bit == run_bit:
            run_len += 1
        else:
            run_bit, run_len = bit, 1
        if run_len == STUFF_RUN:
            out.append(1 - bit)
            run_bit, run_len = 1 - bit, 1
    return out


def arbitration_bits(arbitration_id, is_extended, is_remote):
    """The bits after SOF that take part in arbitration, as a tuple: lower compares as higher priority.

    Standard: 11-bit id, RTR. Extended: 11-bit base id, SRR (recessive), IDE (recessive), 18-bit id extension, RTR.
    Standard frames also send IDE dominant right after RTR; it is added so that a standard frame beats an extended
    one with the same base id even when the standard frame is a remote frame.
    """
    rtr = 1 if is_remote else 0
    if not is_extended:
        return tuple(to_bits(arbitration_id, 11) + [rtr, 0])
    base, ext = arbitration_id >> 18, arbitration_id & 0x3FFFF
    return tuple(to_bits(base, 11) + [1, 1] + to_bits(ext, 18) + [rtr])


def unstuffed_bits(arbitration_id, is_extended, is_remote, dlc, data):
    """SOF through the end of the data field, before CRC and stuffing."""
    rtr = 1 if is_remote else 0
    if is_extended:
        base, ext = arbitration_id >> 18, arbitration_id & 0x3FFFF
        head = [0] + to_bits(base, 11) + [1, 1] + to_bits(ext, 18) + [rtr, 0, 0]  # SRR, IDE, ext, RTR, r1, r0
    else:
        head = [0] + to_bits(arbitration_id, 11) + [rtr, 0, 0]  # RTR, IDE, r0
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

    @property
    def stuffed_bits(self):
        """SOF..CRC as transmitted, stuff bits included."""
        return self.unstuffed_bits + self.stuff_bits


@lru_cache(maxsize=4096)
def frame_layout(arbitration_id, is_extended, is_remote, dlc, data):
    """Layout of a classical CAN frame. `data` is a bytes object of `dlc` bytes (empty for a remote frame)."""
    body = unstuffed_bits(arbitration_id, is_extended, is_remote, dlc, data)
    crc = crc15(body)
    head = body + to_bits(crc, 15)
    n_stuff = len(stuff(head)) - len(head)
    eof = len(head) + n_stuff + TAIL_BITS
    destroyed = len(head) + n_stuff + CRC_ERROR_OFFSET_BITS + ERROR_FLAG_BITS + ERROR_DELIMITER_BITS
    return FrameLayout(crc, len(head), n_stuff, eof, eof + INTERMISSION_BITS, destroyed + INTERMISSION_BITS)


def worst_case_bits(n_bytes, is_extended):
    """Upper bound on frame length including intermission (Davis et al. 2007, Real-Time Systems 35, eq. 1).

    g + 8 s + 13 + floor((g + 8 s - 1) / 4), with g = 34 (standard) or 54 (extended) stuffable control bits.
    """
    g = 54 if is_extended else 34
    return g + 8 * n_bytes + 13 + (g + 8 * n_bytes - 1) // 4
