"""The strain amplifier: gauges at locations on the beam, each at distance c from the neutral axis,
reporting surface strain c y''(x) in microstrain plus the bridge's offset and drift and noise,
quantised to the ADC step and delayed by its latency (StrainSample, two inputs)."""
from __future__ import annotations

from collections import deque
from dataclasses import dataclass

import numpy as np

from sim_plant.model import PlantModel
from sim_plant.params import check_count, check_finite, check_positive

from .injection import Injector

NOISE_BURST_USTRAIN = 100.0  # the noise-burst fault's extra RMS


class Delay:
    """A sensor's latency in samples."""

    def __init__(self, n: int):
        self.buf: deque = deque(maxlen=n + 1)

    def __call__(self, v):
        self.buf.append(v)
        return self.buf[0]


@dataclass(frozen=True)
class GaugeConfig:
    """A strain gauge on its bridge amplifier.  Like a real one it is not zero at rest: an
    installation offset (tens to hundreds of microstrain) and a slow thermal drift."""

    location_m: float = 0.0
    neutral_axis_m: float = 0.001
    adc_step_ustrain: float = 0.1
    noise_ustrain: float = 0.0
    bias_ustrain: float = 100.0  # the bridge's installation offset
    drift_ustrain_per_s: float = 0.01  # warm-up drift of bridge and amplifier (36 microstrain an hour)
    latency_samples: int = 0

    def __post_init__(self) -> None:
        check_positive("gauge location_m", self.location_m, "m", allow_zero=True)  # (its end is the beam's: the rig checks)
        check_positive("neutral_axis_m", self.neutral_axis_m, "m")
        check_positive("adc_step_ustrain", self.adc_step_ustrain, "microstrain")
        check_positive("noise_ustrain", self.noise_ustrain, "microstrain RMS", allow_zero=True)
        check_finite("bias_ustrain", self.bias_ustrain, "microstrain")
        check_finite("drift_ustrain_per_s", self.drift_ustrain_per_s, "microstrain/s")
        check_count("latency_samples", self.latency_samples, 0, unit="samples")


class StrainAmp:
    message = "StrainSample"

    def __init__(self, gauges: tuple[GaugeConfig, ...], model: PlantModel, rng: np.random.Generator):
        self.gauges = gauges
        self.maps = [model.output("strain", g.location_m) for g in gauges]
        self.signals = [f"Strain{i}" for i in range(len(gauges))]
        self.rng = rng
        self.delay = Delay(max((g.latency_samples for g in gauges), default=0))

    def sample(self, x: np.ndarray, tau: float, t: float, faults: Injector) -> dict[str, float]:
        vals = []
        burst = NOISE_BURST_USTRAIN if faults.on("noise", t, self.message) else 0.0
        for g, m in zip(self.gauges, self.maps):
            eps = g.neutral_axis_m * m(x, tau) * 1e6 + g.bias_ustrain + g.drift_ustrain_per_s * t
            sigma = g.noise_ustrain + burst
            if sigma:
                eps += self.rng.normal(0.0, sigma)
            vals.append(round(eps / g.adc_step_ustrain) * g.adc_step_ustrain)
        out = dict(zip(self.signals, self.delay(tuple(vals))))
        out["AmpStatus"] = 0  # (OVERRANGE when a reading does not fit the frame: the node's full scale)
        return out
