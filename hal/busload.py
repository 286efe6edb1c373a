"""Bus load of the schema at its cycle times, with worst-case bit stuffing (classic CAN)."""
from __future__ import annotations

from .codec import Codec


def frame_bits(length: int, extended: bool = False) -> int:
    """Worst-case bits on the wire for a data frame, interframe space included.

    Stuffable part: SOF + arbitration + control + data + CRC = 34 (standard) or 54 (extended)
    + 8n bits, one stuff bit per 4 after the first; then CRC delimiter, ACK, EOF, IFS = 13 bits."""
    stuffable = (54 if extended else 34) + 8 * length
    return stuffable + (stuffable - 1) // 4 + 13


def bus_load(codec: Codec, bitrate: int, rate_scale: float = 1.0, exclude: tuple[str, ...] = (),
             cycles: dict[str, float | None] | None = None) -> dict:
    """Bits per second of every cyclic message (but those in exclude: not on this bus, e.g. the
    ones a driver profile replaces), and the total as a percent of bitrate.  cycles: a device's
    configured cycle times where they are not its DBC's (None: not sent)."""
    per = {}
    cycles = cycles or {}
    for spec in codec.by_name.values():
        cyc = cycles[spec.name] if spec.name in cycles else spec.cycle_s
        if cyc and spec.name not in exclude:
            per[spec.name] = frame_bits(spec.length, spec.message.is_extended_frame) / cyc * rate_scale
    total = sum(per.values())
    return {"bits_per_s": total, "percent": 100.0 * total / bitrate, "per_message_bits_per_s": per}
