"""End-to-end protection of the frames: AUTOSAR E2E profile 1 (CRC-8 SAE J1850, data ID, counter).

Profile 1 layout used by every protected frame of this network: byte 0 is the CRC, the low nibble
of byte 1 the alive counter (0..14, wrapping; 15 is never sent and never accepted).

CRC: the SAE J1850 polynomial 0x1D. AUTOSAR's ``Crc_CalculateCRC8`` uses start value and final XOR
0xFF, but profile 1 starts it with 0xFF (which the library XORs to 0x00) and XORs the result with
0xFF again, so the profile-1 CRC is the plain polynomial with start 0x00 and no final XOR, computed
over the data ID's low byte, its high byte (``DATAID_BOTH``), then the payload bytes except the CRC
byte. :func:`crc8_sae_j1850` is the library function (check value 0x4B for ``b"123456789"``).

Receiver check (:class:`CounterCheck`, the reference of the generated C): the counter difference
``delta = (new - last) mod 15`` classifies a frame with a correct CRC as repeated (0, rejected),
ok (1 .. ``max_delta``) or jumping (> ``max_delta``, rejected; the receiver resynchronises on it so
a genuine sender is accepted again from its next frame).
"""

from __future__ import annotations

from dataclasses import dataclass

COUNTER_MODULO = 15      # profile 1: counter values 0..14
POLY = 0x1D


def _crc8_update(crc: int, data: bytes) -> int:
    for byte in data:
        crc ^= byte
        for _ in range(8):
            crc = ((crc << 1) ^ POLY) & 0xFF if crc & 0x80 else (crc << 1) & 0xFF
    return crc


def crc8_sae_j1850(data: bytes, start: int = 0xFF, xor_out: int = 0xFF) -> int:
    """CRC-8 SAE J1850 (poly 0x1D, not reflected), AUTOSAR ``Crc_CalculateCRC8`` defaults."""
    return _crc8_update(start, bytes(data)) ^ xor_out


def e2e_p01_crc(data_id: int, frame: bytes, crc_byte: int = 0) -> int:
    """Profile-1 CRC of ``frame`` (all bytes; the byte at ``crc_byte`` is skipped).

    Parameters
    ----------
    data_id : 16-bit data ID of the frame (both bytes enter the CRC, low byte first).
    frame : the payload as sent, length = DLC.
    """
    if not 0 <= data_id <= 0xFFFF:
        raise ValueError(f"data_id = {data_id!r}: allowed 0..65535")
    body = bytes(frame[:crc_byte]) + bytes(frame[crc_byte + 1:])
    return _crc8_update(0x00, bytes([data_id & 0xFF, data_id >> 8]) + body)


def protect(data_id: int, frame: bytes, counter: int) -> bytes:
    """Write ``counter`` (0..14) into the low nibble of byte 1 and the CRC into byte 0."""
    if not 0 <= counter < COUNTER_MODULO:
        raise ValueError(f"counter = {counter!r}: allowed 0..14")
    b = bytearray(frame)
    b[1] = (b[1] & 0xF0) | counter
    b[0] = e2e_p01_crc(data_id, bytes(b))
    return bytes(b)


def crc_ok(data_id: int, frame: bytes) -> bool:
    return len(frame) >= 2 and frame[0] == e2e_p01_crc(data_id, frame)


# receiver verdicts (same numbering as the C enum)
OK, REPEATED, JUMP, BAD_CRC, BAD_DLC, BAD_COUNTER_VALUE, INITIAL, BAD_VALUE = 0, 1, 2, 3, 4, 5, 6, 7


@dataclass
class CounterCheck:
    """Alive-counter supervision of one received frame (profile 1 semantics, simplified sync).

    The first frame after reset is accepted (``INITIAL``) and sets the reference.
    """

    max_delta: int = 3
    last: int | None = None

    def check(self, counter: int) -> int:
        if not 0 <= counter < COUNTER_MODULO:
            return BAD_COUNTER_VALUE
        if self.last is None:
            self.last = counter
            return INITIAL
        delta = (counter - self.last) % COUNTER_MODULO
        if delta == 0:
            return REPEATED
        self.last = counter
        return OK if delta <= self.max_delta else JUMP


def check_frame(data_id: int, frame: bytes, dlc: int, counters: CounterCheck) -> int:
    """Full receive check of one frame: DLC, CRC, counter value, counter sequence."""
    if len(frame) != dlc:
        return BAD_DLC
    if not crc_ok(data_id, frame):
        return BAD_CRC
    return counters.check(frame[1] & 0x0F)
