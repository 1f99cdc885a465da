"""Sharp-like IR ranger calibration: ADC counts <-> range.

The analog output of a Sharp GP2Y0A21-style ranger falls roughly as the inverse of the
distance, ``v = k / (d + d0)``. The firmware sends raw ADC counts and the host converts them,
so a recalibration never needs a reflash. The emulator uses the inverse to fake readings.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from omnizen.stack.runtime.params import param

FloatArray = npt.NDArray[np.float64]


@dataclass(frozen=True)
class IrModel:
    """v = k / (d + d0) volts at distance d (m), read by an ADC with `adc_max` at `vref`."""

    k: float = param(0.27, "IR calibration: volts = k / (d + d0), V·m")
    d0: float = param(0.0174, "IR calibration offset d0, m")
    vref: float = 5.0  # V at the ADC's full scale
    adc_max: int = 1023

    def to_range(self, adc: npt.ArrayLike) -> FloatArray:
        """Ranges (m) from ADC counts; 0 counts (no return) gives +inf."""
        v = np.asarray(adc, dtype=np.float64) * (self.vref / self.adc_max)
        with np.errstate(divide="ignore"):
            return np.where(v > 0, self.k / np.maximum(v, 1e-12) - self.d0, np.inf)

    def to_adc(self, distance: npt.ArrayLike) -> npt.NDArray[np.int64]:
        """ADC counts the sensor gives at `distance` (m), rounded and clipped to the ADC range."""
        d = np.maximum(np.asarray(distance, dtype=np.float64), 0.0)
        v = self.k / (d + self.d0)
        return np.clip(np.rint(v / self.vref * self.adc_max), 0, self.adc_max).astype(np.int64)
