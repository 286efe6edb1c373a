"""The DBC codec: cantools compiled once, plus AUTOSAR E2E profile 2 (cantools.autosar).

Everything numeric about a frame (ID, length, scaling, range, cycle time, E2E data ID) comes from
the DBC; Python code only names messages and signals."""
from __future__ import annotations

from dataclasses import dataclass, field
from enum import Enum
from pathlib import Path

import cantools

from dbc import DBC_DIR
from firmware_model.errors import ProtocolError

DEFAULT_DBC = DBC_DIR / "flexrig.dbc"
COUNTER = "AliveCounter"
CRC = "CRC"
# A status signal whose value table has these entries (raw values outside the signal's range)
# sends them when its value does not fit, or does not exist: a receiver reads "out of range" or
# "not available", never a clipped or invented number (J1939's error / not-available indicators).
OUT_OF_RANGE = "OUT_OF_RANGE"
NOT_AVAILABLE = "NOT_AVAILABLE"


def _crc8h2f_table() -> tuple[int, ...]:
    table = []
    for b in range(256):
        c = b
        for _ in range(8):
            c = ((c << 1) ^ 0x2F) & 0xFF if c & 0x80 else (c << 1) & 0xFF
        table.append(c)
    return tuple(table)


_CRC8H2F = _crc8h2f_table()


def profile2_crc(payload: bytes, data_id: int) -> int:
    """AUTOSAR E2E profile 2 CRC (CRC-8H2F over payload[1:] then the data ID).

    Hand-written on purpose: cantools.autosar.compute_profile2_crc computes the same value through
    crccheck's bit-by-bit loop, 4.5 us a frame and three frames a firmware tick (a quarter of the
    tick budget). This table-driven form is checked equal to cantools' on random payloads
    (tests/test_codec_e2e.py)."""
    crc = 0xFF
    t = _CRC8H2F
    for byte in payload[1:]:
        crc = t[crc ^ byte]
    return t[crc ^ data_id] ^ 0xFF


class Drop(Enum):
    """Why a received frame was dropped (every drop is counted)."""

    UNKNOWN_ID = "unknown_id"
    WRONG_LENGTH = "wrong_length"
    BAD_CRC = "bad_crc"
    COUNTER_JUMP = "counter_jump"
    REPEATED = "repeated"
    UNDECODABLE = "undecodable"
    WRONG_FORMAT = "wrong_format"  # CAN FD where the message is classic CAN (or the reverse)
    REMOTE_FRAME = "remote_frame"  # a remote request at a data message's ID: no data to act on
    ERROR_FRAME = "error_frame"  # the controller's error frame (its ID carries error classes, not a message)


class CodecError(ProtocolError):
    """The DBC files cannot be combined (an ID or a name used twice); one line naming both."""


class SignalRangeError(CodecError):
    """A value does not fit its signal; one line naming the message, the signal, the value and the range."""


@dataclass(frozen=True)
class MessageSpec:
    name: str
    frame_id: int
    length: int
    data_id: int
    max_delta: int
    cycle_s: float | None  # None for event messages
    message: cantools.database.can.Message
    ranges: dict[str, tuple[float, float]]
    e2e: bool = True  # has the profile-2 CRC and AliveCounter (a vendor protocol such as ODrive's has not)
    zeros: dict[str, float] = field(default_factory=dict)  # every signal at 0: what encode() starts from
    units: dict[str, str] = field(default_factory=dict)
    markers: dict[str, frozenset[str]] = field(default_factory=dict)  # signal -> its OUT_OF_RANGE / NOT_AVAILABLE entries
    is_fd: bool = False


@dataclass
class E2EStats:
    received: int = 0
    accepted: int = 0
    ignored: int = 0  # valid DBC messages addressed to other nodes (not a drop)
    lost: int = 0  # frames missing in the counter sequence but within max delta
    dropped: dict[str, int] = field(default_factory=lambda: {d.value: 0 for d in Drop})

    @property
    def dropped_total(self) -> int:
        return sum(self.dropped.values())


class Codec:
    """Encode and decode every message of one DBC (plus, optionally, a vendor DBC such as a motor
    driver's protocol, its IDs moved by an offset), with E2E protection where the DBC has it."""

    def __init__(self, path: Path | str = DEFAULT_DBC, extra: tuple[tuple[Path | str, int], ...] = (), drop: tuple[str, ...] = ()):
        """drop: messages of the main DBC that are not on this bus (a driver profile's replaced ones)."""
        self.path = Path(path)
        self.db = cantools.database.load_file(str(self.path), strict=True)
        if drop:
            self.db.messages[:] = [m for m in self.db.messages if m.name not in drop]
            self.db.refresh()
        for extra_path, offset in extra:
            self._merge(Path(extra_path), offset)
        self.by_name: dict[str, MessageSpec] = {}
        self.by_id: dict[int, MessageSpec] = {}
        for m in self.db.messages:
            attrs = m.dbc.attributes if m.dbc else {}
            spec = MessageSpec(
                name=m.name,
                frame_id=m.frame_id,
                length=m.length,
                data_id=int(attrs["E2EDataID"].value) if "E2EDataID" in attrs else 0,
                max_delta=int(attrs["E2EMaxDeltaCounter"].value) if "E2EMaxDeltaCounter" in attrs else 2,
                cycle_s=m.cycle_time / 1000.0 if m.cycle_time else None,
                message=m,
                ranges={s.name: (float(s.minimum), float(s.maximum)) for s in m.signals},
                e2e={CRC, COUNTER} <= {s.name for s in m.signals},
                zeros={s.name: 0 for s in m.signals},
                units={s.name: s.unit or "" for s in m.signals},
                markers={s.name: mk for s in m.signals if (mk := frozenset(map(str, (s.choices or {}).values())) & {OUT_OF_RANGE, NOT_AVAILABLE})},
                is_fd=bool(m.is_fd),
            )
            self.by_name[m.name] = spec
            self.by_id[m.frame_id] = spec
        self._tx_counter: dict[str, int] = {name: 0 for name in self.by_name}

    def _merge(self, path: Path, offset: int) -> None:
        other = cantools.database.load_file(str(path), strict=True)
        ids = {m.frame_id: m.name for m in self.db.messages}
        names = set(ids.values())
        for m in other.messages:
            fid = m.frame_id + offset
            if not 0 <= fid <= 0x7FF:
                raise CodecError(f"{path.name}: {m.name} would be at ID {fid:#x}, outside the 11-bit range")
            if fid in ids:
                raise CodecError(f"{path.name}: {m.name} at ID {fid:#05x} collides with {ids[fid]} of {self.path.name}")
            if m.name in names:
                raise CodecError(f"{path.name}: message name {m.name} is already used by {self.path.name}")
            m.frame_id = fid
            self.db.messages.append(m)
        self.db.refresh()

    def messages_for(self, node: str) -> set[str]:
        """Names of the messages `node` receives: those with a signal listing it as a receiver,
        and the signal-less commands (ODrive's Estop) of every sender but itself."""
        out = set()
        for m in self.db.messages:
            if m.signals:
                if any(node in s.receivers for s in m.signals):
                    out.add(m.name)
            elif node not in m.senders:
                out.add(m.name)
        return out

    def numbered(self, prefix: str, message: str | None = None) -> list[tuple[str, str]]:
        """(message, signal) of the signals named prefix0, prefix1, ... (one per channel: Kf,
        Accum, ZeroOffset), in number order; of one message, or of the whole DBC."""
        msgs = [self.by_name[message].message] if message else self.db.messages
        found = [(m.name, sig.name) for m in msgs for sig in m.signals if sig.name.startswith(prefix) and sig.name[len(prefix):].isdigit()]
        return sorted(found, key=lambda ms: int(ms[1][len(prefix):]))

    def spec(self, name: str) -> MessageSpec:
        return self.by_name[name]

    def signal_range(self, message: str, signal: str) -> tuple[float, float]:
        return self.by_name[message].ranges[signal]

    def resolution(self, message: str, signal: str) -> float:
        return float(self.by_name[message].message.get_signal_by_name(signal).scale)

    def set_counter(self, name: str, value: int) -> None:
        """Seed the next AliveCounter of a message (an operator resuming a sequence)."""
        self._tx_counter[name] = value & 0xF

    def check_range(self, message: str, signal: str, value: float) -> None:
        """Raise SignalRangeError unless value fits the signal (the same rule encode applies)."""
        lo, hi = self.by_name[message].ranges[signal]
        if not lo <= value <= hi:
            raise self._range_error(self.by_name[message], signal, value)

    def _range_error(self, spec: MessageSpec, signal: str, value) -> SignalRangeError:
        lo, hi = spec.ranges[signal]
        unit = spec.units.get(signal, "")
        unit = f" {unit}" if unit else ""
        return SignalRangeError(f"{spec.name}.{signal} = {value!r}{unit} is outside the signal's range [{lo:g}, {hi:g}]{unit}")

    @staticmethod
    def _marker(spec: MessageSpec, signal: str, value: float) -> str | None:
        """The value-table entry that stands for a value that does not fit (None: the signal has none)."""
        mk = spec.markers.get(signal, ())
        if value != value and NOT_AVAILABLE in mk:
            return NOT_AVAILABLE
        return OUT_OF_RANGE if OUT_OF_RANGE in mk else None

    def encode(self, name: str, values: dict[str, float], mark_out_of_range: bool = False) -> tuple[int, bytes]:
        """(frame_id, payload) with the sender's next AliveCounter and the E2E CRC.

        A value outside its signal's DBC range is refused (SignalRangeError naming the signal,
        the value and the range): nothing is clipped into range.  With mark_out_of_range, a
        signal whose value table has OUT_OF_RANGE (NOT_AVAILABLE for a non-finite value) sends
        that entry instead: status values the firmware reports but does not bound, such as V.
        Other signals are still refused."""
        spec = self.by_name[name]
        data = spec.zeros.copy()
        if spec.e2e:
            data[COUNTER] = self._tx_counter[name]
        ranges = spec.ranges
        for sig, v in values.items():
            lo, hi = ranges[sig]
            if not lo <= v <= hi:  # (the DBC's ranges are finite, so NaN and inf always land here)
                v = self._marker(spec, sig, v) if mark_out_of_range else None
                if v is None:
                    raise self._range_error(spec, sig, values[sig])
            data[sig] = v
        self._tx_counter[name] = (self._tx_counter[name] + 1) & 0xF
        # strict=False: every value was checked against its DBC range just above (with a message
        # naming the signal and the range), so cantools' own check would only repeat that work
        # (it is 60 % of the encode time).
        payload = spec.message.encode(data, scaling=True, padding=False, strict=False)
        if not spec.e2e:
            return spec.frame_id, bytes(payload)
        return spec.frame_id, bytes((profile2_crc(payload, spec.data_id),)) + payload[1:]


class E2EReceiver:
    """Receive side of E2E profile 2 for one node: length, CRC and counter checks per message.

    Counter policy (AUTOSAR's MaxDeltaCounter): delta = (counter - last) mod 16;
    0 -> repeated frame, dropped; 1..max_delta -> accepted (delta - 1 frames were lost);
    larger -> dropped as a counter jump, and the receiver resynchronises on it."""

    def __init__(self, codec: Codec, accept: set[str] | None = None):
        self.codec = codec
        self.accept = accept  # message names this node listens to (None: all in the DBC)
        self.last: dict[int, int] = {}
        self.stats = E2EStats()

    def decode(self, frame_id: int, data: bytes, is_extended: bool = False, is_fd: bool = False, is_remote: bool = False,
               is_error: bool = False) -> tuple[str, dict] | Drop | None:
        """(name, values), a Drop (counted), or None for a DBC message meant for another node.
        A frame is acted on only in the format its message is defined in: classic or FD, a data
        frame, never a remote or an error frame."""
        st = self.stats
        st.received += 1
        if is_error:
            return self._drop(Drop.ERROR_FRAME)
        spec = None if is_extended else self.codec.by_id.get(frame_id)
        if spec is None:
            return self._drop(Drop.UNKNOWN_ID)
        if self.accept is not None and spec.name not in self.accept:
            st.ignored += 1
            return None
        if is_remote:
            return self._drop(Drop.REMOTE_FRAME)
        if is_fd != spec.is_fd:
            return self._drop(Drop.WRONG_FORMAT)
        if len(data) != spec.length:
            return self._drop(Drop.WRONG_LENGTH)
        if spec.e2e:
            if data[0] != profile2_crc(data, spec.data_id):
                return self._drop(Drop.BAD_CRC)
            counter = data[1] & 0xF
            last = self.last.get(frame_id)
            self.last[frame_id] = counter
            if last is not None:
                delta = (counter - last) & 0xF
                if delta == 0:
                    return self._drop(Drop.REPEATED)
                if delta > spec.max_delta:
                    return self._drop(Drop.COUNTER_JUMP)
                st.lost += delta - 1
        try:
            values = spec.message.decode(data, decode_choices=False, scaling=True)
        except Exception:  # cantools raises several types for undecodable payloads
            return self._drop(Drop.UNDECODABLE)
        st.accepted += 1
        return spec.name, values

    def _drop(self, why: Drop) -> Drop:
        self.stats.dropped[why.value] += 1
        return why
