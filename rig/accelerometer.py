"""The tip accelerometer: x theta'' + y''(L) in the inertial frame at the tip, plus its zero-g
offset and noise, clipped to its range (OVERRANGE) and delayed (TipAccel)."""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from sim_plant.model import PlantModel
from sim_plant.params import check_count, check_finite, check_positive

from .strain_amp import Delay


@dataclass(frozen=True)
class AccelConfig:
    """A MEMS accelerometer at the tip: zero-g offset (bias) and range as a real part has."""

    range_m_s2: float = 50.0
    noise_m_s2: float = 0.0
    bias_m_s2: float = 0.2  # zero-g offset
    latency_samples: int = 0

    def __post_init__(self) -> None:
        check_positive("range_m_s2", self.range_m_s2, "m/s^2")
        check_positive("noise_m_s2", self.noise_m_s2, "m/s^2 RMS", allow_zero=True)
        check_finite("bias_m_s2", self.bias_m_s2, "m/s^2")
        check_count("latency_samples", self.latency_samples, 0, unit="samples")


class TipAccelerometer:
    message = "TipAccel"

    def __init__(self, cfg: AccelConfig, model: PlantModel, rng: np.random.Generator):
        self.cfg = cfg
        self.map = model.output("acceleration", model.params.length_m)
        self.rng = rng
        self.delay = Delay(cfg.latency_samples)

    def sample(self, x: np.ndarray, tau: float) -> dict[str, float]:
        c = self.cfg
        a = self.map(x, tau) + c.bias_m_s2
        if c.noise_m_s2:
            a += self.rng.normal(0.0, c.noise_m_s2)
        over = abs(a) > c.range_m_s2
        a = self.delay(min(max(a, -c.range_m_s2), c.range_m_s2))  # the part's own range: it saturates and says so
        return {"TipAcceleration": a, "AccelStatus": 1 if over else 0}
