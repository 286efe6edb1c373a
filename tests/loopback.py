"""Measurements and torque through the DBC's own encoding and decoding, with no bus: the exact
quantization and clipping of the schema as sensor and actuator models for fast studies."""
from __future__ import annotations

from hal.codec import Codec, E2EReceiver
from hal.samples import ChannelSource


class CodecLoopback:
    def __init__(self, channels: list[ChannelSource], codec: Codec | None = None):
        self.codec = codec or Codec()
        self.rx = E2EReceiver(self.codec)
        self.channels = channels

    def _through(self, name: str, values: dict) -> dict:
        fid, payload = self.codec.encode(name, values)
        out = self.rx.decode(fid, payload)
        assert isinstance(out, tuple), out  # our own frame always passes E2E
        return out[1]

    def sensor(self, theta: float, thetadot: float, f: tuple[float, ...]):
        fb = self._through("MotorFeedback", {"EncoderAngle": theta, "HubVelocity": thetadot, "DriverStatus": 1})
        by_msg: dict[str, dict] = {}
        for ch, v in zip(self.channels, f):
            by_msg.setdefault(ch.message, {})[ch.signal] = v / ch.scale
        decoded = {m: self._through(m, vals) for m, vals in by_msg.items()}
        f_out = tuple(decoded[ch.message][ch.signal] * ch.scale for ch in self.channels)
        return fb["EncoderAngle"], fb["HubVelocity"], f_out

    def actuator(self, tau: float) -> float:
        return self._through("TorqueCommand", {"TorqueCmd": tau, "DriveEnable": 1})["TorqueCmd"]
