"""Per-frame and per-tick checks of the inputs: E2E, DLC, range, freshness, plausibility.

Frame checks run when a frame arrives (:class:`E2ECheck` per message);
freshness and the cross-wheel plausibility run once per tick on the latest
values (:class:`WheelPlausibility`). Everything here is pure computation on
numbers handed in: no clock is read, so the live loop and the offline replay
judge the same frames the same way.

End-to-end protection schemes, selected per message by ``e2e`` in
``[inputs.messages.NAME]``:

``canest``
    canest's own (AUTOSAR E2E Profile 1A style): CRC-8 poly 0x1D over the
    CAN ID and bytes 1..7 in byte 0, 4-bit alive counter 0..14 in byte 1.
``counter``
    an alive counter only, in any signal (``counter_signal``), counting
    modulo 2^length. For buses whose CRC algorithm is not (yet) known to
    canest: repeats and jumps are still caught.
``toyota``
    Toyota's byte-sum checksum in the last byte (no counter).
``vw-mqb``
    VW MQB's CRC-8 (poly 0x2F with a per-message Data ID byte) in byte 0
    and the 4-bit alive counter in byte 1 (only for messages whose Data ID
    table is known: :data:`canest.can.checksums.VW_MQB_DATA_IDS`).
``none``
    no protection: timeout, range and plausibility checks only.

A scheme is one :class:`E2EScheme` entry of :data:`E2E_SCHEMES`: what it
needs from the message (counter, checksum signal and their placement) and
its checker factory. The mapping compiler checks the placement against the
DBC at start-up.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from enum import IntEnum
from typing import Protocol

from canest.can.checksums import VW_MQB_DATA_IDS, toyota_checksum, vw_mqb_crc
from canest.can.e2e import CounterChecker, E2EStatus, e2e_crc_seeded, e2e_seed
from canest.service.codec import SignalCodec


class FrameVerdict(IntEnum):
    """What the E2E check says about one frame."""

    OK = 0
    #: accepted; the counter shows lost frames in between, or this is the first frame
    OK_LOST = 1
    #: dropped: same counter as the previous frame (sender stuck or duplicate)
    REPEATED = 2
    #: dropped: counter jumped too far; the checker resynchronises on the next frame
    WRONG_SEQUENCE = 3
    #: dropped: checksum wrong
    WRONG_CRC = 4

    @property
    def accepted(self) -> bool:
        return self <= FrameVerdict.OK_LOST


class E2ECheck(Protocol):
    def check(self, data: bytes | bytearray, payload_le: int, payload_be: int) -> FrameVerdict: ...

    def reset(self) -> None: ...


_FROM_E2E = {
    E2EStatus.OK: FrameVerdict.OK,
    E2EStatus.INITIAL: FrameVerdict.OK,
    E2EStatus.OK_SOME_LOST: FrameVerdict.OK_LOST,
    E2EStatus.REPEATED: FrameVerdict.REPEATED,
    E2EStatus.WRONG_SEQUENCE: FrameVerdict.WRONG_SEQUENCE,
    E2EStatus.WRONG_CRC: FrameVerdict.WRONG_CRC,
}


class NoE2E:
    """No protection on this message."""

    __slots__ = ()

    def check(self, data: bytes | bytearray, payload_le: int, payload_be: int) -> FrameVerdict:
        return FrameVerdict.OK

    def reset(self) -> None:
        pass


class CanestE2E:
    """canest's CRC-8 + alive counter (:mod:`canest.can.e2e`), Data ID = CAN ID."""

    __slots__ = ("_seed", "counter", "data_id")

    def __init__(self, data_id: int, max_delta: int) -> None:
        self.data_id = data_id
        self._seed = e2e_seed(data_id)
        self.counter = CounterChecker(max_delta=max_delta)

    def check(self, data: bytes | bytearray, payload_le: int, payload_be: int) -> FrameVerdict:
        if len(data) < 2 or e2e_crc_seeded(self._seed, data) != data[0]:
            return FrameVerdict.WRONG_CRC
        return _FROM_E2E[self.counter.check(data[1] & 0x0F)]

    def reset(self) -> None:
        self.counter.reset()


class CounterOnly:
    """An alive counter in any signal, counting modulo 2^length."""

    __slots__ = ("codec", "last", "max_delta", "modulo")

    def __init__(self, codec: SignalCodec, max_delta: int) -> None:
        self.codec = codec
        self.modulo = 1 << codec.length
        self.max_delta = max_delta
        self.last = -1

    def check(self, data: bytes | bytearray, payload_le: int, payload_be: int) -> FrameVerdict:
        counter = self.codec.raw(payload_le, payload_be) % self.modulo
        last, self.last = self.last, counter
        if last < 0:
            return FrameVerdict.OK
        delta = (counter - last) % self.modulo
        if delta == 0:
            return FrameVerdict.REPEATED
        if delta == 1:
            return FrameVerdict.OK
        if delta <= self.max_delta:
            return FrameVerdict.OK_LOST
        return FrameVerdict.WRONG_SEQUENCE

    def reset(self) -> None:
        self.last = -1


class ToyotaChecksum:
    """Toyota's byte-sum checksum in the last byte (:func:`canest.can.checksums.toyota_checksum`)."""

    __slots__ = ("frame_id",)

    def __init__(self, frame_id: int) -> None:
        self.frame_id = frame_id

    def check(self, data: bytes | bytearray, payload_le: int, payload_be: int) -> FrameVerdict:
        if not data or toyota_checksum(self.frame_id, data) != data[-1]:
            return FrameVerdict.WRONG_CRC
        return FrameVerdict.OK

    def reset(self) -> None:
        pass


class VwMqbE2E:
    """VW MQB's CRC-8 (poly 0x2F + per-message Data ID) in byte 0 and its alive counter."""

    __slots__ = ("counter", "frame_id")

    def __init__(self, frame_id: int, counter: SignalCodec, max_delta: int) -> None:
        self.frame_id = frame_id
        self.counter = CounterOnly(counter, max_delta)

    def check(self, data: bytes | bytearray, payload_le: int, payload_be: int) -> FrameVerdict:
        if len(data) < 2 or vw_mqb_crc(self.frame_id, data) != data[0]:
            return FrameVerdict.WRONG_CRC
        return self.counter.check(data, payload_le, payload_be)

    def reset(self) -> None:
        self.counter.reset()


@dataclass(frozen=True, slots=True)
class E2ESetup:
    """What a scheme needs to know about one message (resolved from the DBC at start-up)."""

    frame_id: int
    #: the message's length in bytes
    length: int
    max_delta: int
    counter: SignalCodec | None = None
    checksum: SignalCodec | None = None


@dataclass(frozen=True, slots=True)
class E2EScheme:
    """One end-to-end protection scheme: what it needs from the message, and its checker."""

    name: str
    description: str
    #: needs an alive counter signal (``counter_signal``)
    needs_counter: bool
    #: needs a checksum signal (``checksum_signal``)
    needs_checksum: bool
    make: Callable[[E2ESetup], E2ECheck]
    #: why this message cannot carry the scheme ("" if it can)
    layout_problem: Callable[[E2ESetup], str]


def _whole_byte(codec: SignalCodec | None, byte: int, length: int) -> bool:
    """The signal is exactly byte ``byte`` of a ``length``-byte payload."""
    if codec is None or codec.length != 8:
        return False
    # SignalCodec.shift counts from the LSB of the payload read little-endian (Intel) or
    # big-endian (Motorola); byte b is bits 8b..8b+7 LE, or 8(length-1-b).. BE
    expected = 8 * byte if not codec.big_endian else 8 * (length - 1 - byte)
    return codec.shift == expected


def _counter_at(codec: SignalCodec | None, start_bit: int, length: int) -> bool:
    return (
        codec is not None
        and not codec.big_endian
        and codec.shift == start_bit
        and codec.length == length
    )


def _canest_problem(s: E2ESetup) -> str:
    if _whole_byte(s.checksum, 0, s.length) and _counter_at(s.counter, 8, 4):
        return ""
    return "needs <message>_CRC in byte 0 and <message>_Counter in the low nibble of byte 1"


def _toyota_problem(s: E2ESetup) -> str:
    if _whole_byte(s.checksum, s.length - 1, s.length):
        return ""
    return "needs the checksum signal to be the whole last byte (Toyota: CHECKSUM 63|8@0+)"


def _vw_problem(s: E2ESetup) -> str:
    if not (_whole_byte(s.checksum, 0, s.length) and _counter_at(s.counter, 8, 4)):
        return "needs the CRC in byte 0 and a 4-bit counter in the low nibble of byte 1"
    if s.frame_id not in VW_MQB_DATA_IDS:
        known = ", ".join(f"0x{i:X}" for i in sorted(VW_MQB_DATA_IDS))
        return (
            f"has no known Data ID table for 0x{s.frame_id:X} (known: {known}); "
            "use e2e = 'counter' for it"
        )
    return ""


def _no_problem(s: E2ESetup) -> str:
    return ""


def _make_canest(s: E2ESetup) -> E2ECheck:
    return CanestE2E(s.frame_id, s.max_delta)


def _make_counter(s: E2ESetup) -> E2ECheck:
    assert s.counter is not None  # the mapping compiler resolves the counter signal
    return CounterOnly(s.counter, s.max_delta)


def _make_toyota(s: E2ESetup) -> E2ECheck:
    return ToyotaChecksum(s.frame_id)


def _make_vw(s: E2ESetup) -> E2ECheck:
    assert s.counter is not None
    return VwMqbE2E(s.frame_id, s.counter, s.max_delta)


def _make_none(s: E2ESetup) -> E2ECheck:
    return NoE2E()


#: scheme name -> scheme; a new scheme is one entry here
E2E_SCHEMES: dict[str, E2EScheme] = {
    scheme.name: scheme
    for scheme in (
        E2EScheme(
            "canest",
            "CRC-8 (0x1D) over the CAN ID and bytes 1..7 in byte 0, counter 0..14",
            True,
            True,
            _make_canest,
            _canest_problem,
        ),
        E2EScheme(
            "counter",
            "alive counter only, modulo 2^length",
            True,
            False,
            _make_counter,
            _no_problem,
        ),
        E2EScheme(
            "toyota",
            "Toyota byte sum (payload + length + ID bytes) in the last byte",
            False,
            True,
            _make_toyota,
            _toyota_problem,
        ),
        E2EScheme(
            "vw-mqb",
            "VW MQB CRC-8 (0x2F, per-message Data ID) in byte 0, counter 0..15",
            True,
            True,
            _make_vw,
            _vw_problem,
        ),
        E2EScheme("none", "no protection", False, False, _make_none, _no_problem),
    )
}


def make_e2e_check(scheme: str, setup: E2ESetup) -> E2ECheck:
    return E2E_SCHEMES[scheme].make(setup)


class WheelPlausibility:
    """Cross-check of the four wheel speeds, debounced.

    A wheel is implausible when it differs from the median of the valid
    wheels by more than ``tolerance_mps + tolerance_rel · |median|`` for
    longer than ``debounce_s``: a wheel spinning up at launch or locking for
    an ABS cycle is physical and short; a sensor stuck at zero while the car
    moves is not. At least three valid wheels are needed to judge.
    """

    __slots__ = ("_since", "debounce_s", "tolerance_mps", "tolerance_rel")

    def __init__(self, tolerance_mps: float, tolerance_rel: float, debounce_s: float) -> None:
        self.tolerance_mps = tolerance_mps
        self.tolerance_rel = tolerance_rel
        self.debounce_s = debounce_s
        self._since: list[float | None] = [None, None, None, None]

    def check(self, speeds_mps: list[float], valid: list[bool], t_s: float) -> list[bool]:
        """Per wheel: True when implausible at time ``t_s``."""
        since = self._since
        if valid[0] and valid[1] and valid[2] and valid[3]:  # the usual case, every tick
            _, second, third, _ = sorted(speeds_mps)
            median = 0.5 * (second + third)
        else:
            values = sorted(v for v, ok in zip(speeds_mps, valid, strict=True) if ok)
            n = len(values)
            if n < 3:
                since[:] = [None, None, None, None]
                return [False, False, False, False]
            median = values[n // 2] if n % 2 else 0.5 * (values[n // 2 - 1] + values[n // 2])
        limit = self.tolerance_mps + self.tolerance_rel * abs(median)
        result = [False, False, False, False]
        for i in range(4):
            if valid[i] and abs(speeds_mps[i] - median) > limit:
                start = since[i]
                if start is None:
                    since[i] = start = t_s
                result[i] = t_s - start >= self.debounce_s
            elif since[i] is not None:
                since[i] = None
        return result

    def reset(self) -> None:
        self._since = [None, None, None, None]

    def save(self) -> list[float | None]:
        """The debounce state, for :meth:`restore` (a dry run of the check)."""
        return self._since[:]

    def restore(self, saved: list[float | None]) -> None:
        self._since = saved
