"""End-to-end protection of CAN frames: CRC-8 and the alive counter.

canest's own messages (``dbc/canest.dbc``) are protected as in AUTOSAR E2E
Profile 1, variant 1A:

* byte 0 holds a CRC-8 with the SAE J1850 polynomial 0x1D, start value 0x00
  and final XOR 0x00 (Profile 1 undoes the CRC library's 0xFF start/XOR),
  computed over the 16-bit Data ID, low byte first then high byte, followed
  by payload bytes 1..N-1. canest uses the CAN identifier as Data ID.
* the low nibble of byte 1 holds a 4-bit alive counter that the sender
  increments by one per transmission, 0..14 (15 is never sent).

:func:`crc8` is generic so the same table code also serves the common
catalogue variants (CRC-8/SAE-J1850 with 0xFF start and XOR, and the
AUTOSAR 0x2F polynomial used by VW MQB), which makes it testable against
published check values.
"""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass
from enum import IntEnum

POLY_SAE_J1850 = 0x1D
POLY_AUTOSAR_H2F = 0x2F

#: Counter range of E2E Profile 1: 0..14, 15 is reserved.
COUNTER_MODULO = 15


def _table(poly: int) -> tuple[int, ...]:
    table = []
    for byte in range(256):
        crc = byte
        for _ in range(8):
            crc = ((crc << 1) ^ poly) & 0xFF if crc & 0x80 else (crc << 1) & 0xFF
        table.append(crc)
    return tuple(table)


_TABLES: dict[int, tuple[int, ...]] = {}


def crc8(
    data: Iterable[int], poly: int = POLY_SAE_J1850, init: int = 0x00, xorout: int = 0x00
) -> int:
    """MSB-first (non-reflected) CRC-8 of ``data`` with the given parameters."""
    table = _TABLES.get(poly)
    if table is None:
        table = _TABLES[poly] = _table(poly)
    crc = init
    for byte in data:
        crc = table[crc ^ byte]
    return crc ^ xorout


_J1850 = _table(POLY_SAE_J1850)
_TABLES[POLY_SAE_J1850] = _J1850


def e2e_crc(data_id: int, payload: bytes | bytearray | memoryview) -> int:
    """canest's frame CRC: Profile 1A over the Data ID and payload bytes 1..N-1.

    ``payload`` is the whole frame (byte 0, the CRC itself, is skipped).
    The per-frame paths call :func:`e2e_crc_seeded` with the Data ID's seed.
    """
    return e2e_crc_seeded(e2e_seed(data_id), payload)


def e2e_seed(data_id: int) -> int:
    """The CRC state after the Data ID's two bytes: a per-message constant of :func:`e2e_crc`."""
    return _J1850[_J1850[data_id & 0xFF] ^ ((data_id >> 8) & 0xFF)]


def e2e_crc_seeded(seed: int, payload: bytes | bytearray | memoryview) -> int:
    """:func:`e2e_crc` from the Data ID's precomputed :func:`e2e_seed` (the tick path's form).

    An 8-byte frame is one expression over the table; other lengths loop.
    """
    t = _J1850
    if len(payload) == 8:
        p = payload
        return t[t[t[t[t[t[t[seed ^ p[1]] ^ p[2]] ^ p[3]] ^ p[4]] ^ p[5]] ^ p[6]] ^ p[7]]
    crc = seed
    for byte in payload[1:]:
        crc = t[crc ^ byte]
    return crc


def protect(data_id: int, frame: bytearray, counter: int) -> None:
    """Write ``counter`` (low nibble of byte 1) and then the CRC (byte 0) into ``frame``."""
    frame[1] = (frame[1] & 0xF0) | (counter % COUNTER_MODULO)
    frame[0] = e2e_crc(data_id, frame)


def next_counter(counter: int) -> int:
    return (counter + 1) % COUNTER_MODULO


class E2EStatus(IntEnum):
    """Result of checking one received frame, after the AUTOSAR E2E check states."""

    OK = 0
    INITIAL = 1  # first frame (or first after a resynchronisation): counter not yet judged
    REPEATED = 2  # same counter as the previous frame: sender stuck or frame duplicated
    OK_SOME_LOST = 3  # counter jumped by 2..max_delta: frames were lost, data itself fine
    WRONG_SEQUENCE = 4  # counter jumped by more than max_delta (or is 15)
    WRONG_CRC = 5


@dataclass(slots=True)
class CounterChecker:
    """Receiver-side alive counter supervision for one message.

    ``max_delta`` is the largest counter increment still accepted (E2E
    ``MaxDeltaCounter``): 1 means every frame must arrive; 2 tolerates one
    lost frame. After a wrong sequence the checker resynchronises on the
    next frame.
    """

    max_delta: int = 2
    last: int = -1

    def check(self, counter: int) -> E2EStatus:
        if counter >= COUNTER_MODULO:
            self.last = -1
            return E2EStatus.WRONG_SEQUENCE
        last = self.last
        self.last = counter
        if last < 0:
            return E2EStatus.INITIAL
        delta = (counter - last) % COUNTER_MODULO
        if delta == 0:
            return E2EStatus.REPEATED
        if delta == 1:
            return E2EStatus.OK
        if delta <= self.max_delta:
            return E2EStatus.OK_SOME_LOST
        return E2EStatus.WRONG_SEQUENCE

    def reset(self) -> None:
        self.last = -1


def check_frame(
    data_id: int, frame: bytes | bytearray, checker: CounterChecker | None
) -> E2EStatus:
    """Check the CRC and (if a checker is given) the alive counter of a frame."""
    if len(frame) < 2 or e2e_crc(data_id, frame) != frame[0]:
        return E2EStatus.WRONG_CRC
    if checker is None:
        return E2EStatus.OK
    return checker.check(frame[1] & 0x0F)
