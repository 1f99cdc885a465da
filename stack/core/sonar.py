"""The HC-SR04 ring's model, shared by everything that simulates or decodes a sonar.

Two decisions live here, once:

**The schedule** (`SonarTiming`): the sonars ping one at a time, one per slot; a slot lasts
at least the longest echo (max_range and back) plus a quiet margin, and the full cycle at
least robot.toml's `[sonar] period`, so no sonar hears another's ping. At each slot boundary
the firmware (drivers/firmware/omnizen_fw/omnizen_fw.ino, `sonar_slot`) reads the beam
pinged one slot earlier and pings the next; when it has read the last beam it sends one
SONAR frame with all of them. So in a frame sent at T, beam i was pinged at
T - (count - i)·slot (`ping_offsets`). The firmware's header constants
(`drivers/codegen.py`), the simulator, the pty emulator and the driver's beam stamps all
come from `sonar_timing`.

**The incidence rule** (`nearest_echo`): a ray of the sonar's fan that meets a surface at
more than `max_incidence` from the surface normal is reflected away and hears nothing (the
Webots sonar model's rule, which the seed project used; the HC-SR04's blind spot at smooth,
oblique walls). The reading is the nearest ray that does echo; none does: no echo.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from omnizen.stack.core.robot import RangeSensorSpec

FloatArray = npt.NDArray[np.float64]

SPEED_OF_SOUND = 343.0  # m/s at 20 °C
SLOT_MARGIN_MS = 2  # quiet time after the longest echo before the next sonar pings


@dataclass(frozen=True)
class SonarTiming:
    """When a ring of sequenced sonars pings and when its frame goes out (see the module doc)."""

    echo_timeout_us: int  # longest echo the firmware waits for (max_range and back)
    slot_ms: int  # one sonar pings per slot
    count: int  # sonars in the ring

    @property
    def cycle_ms(self) -> int:
        """All sonars once: one SONAR frame per cycle."""
        return self.slot_ms * self.count

    @property
    def slot(self) -> float:
        """Slot length, s."""
        return self.slot_ms / 1000.0

    @property
    def cycle(self) -> float:
        """Cycle length (between SONAR frames), s."""
        return self.cycle_ms / 1000.0

    def ping_offsets(self) -> FloatArray:
        """Seconds before a frame is sent at which each beam of it was pinged: (count - i)·slot."""
        return self.slot * (self.count - np.arange(self.count, dtype=np.float64))

    def beam_stamps(self, frame_time: float) -> FloatArray:
        """Ping time of each beam of a frame sent at `frame_time` (s, any clock)."""
        return frame_time - self.ping_offsets()


def sonar_timing(spec: RangeSensorSpec) -> SonarTiming:
    """The schedule of a sequenced sonar ring (robot.toml `[sonar]`)."""
    if spec.count < 1 or not spec.max_range > 0:
        raise ValueError(f"sonar ring needs count >= 1 and max_range > 0, got {spec.count}, {spec.max_range}")
    timeout_us = math.ceil(2.0 * spec.max_range / SPEED_OF_SOUND * 1e6)
    slot_ms = max(math.ceil(spec.period * 1000 / spec.count), math.ceil(timeout_us / 1000) + SLOT_MARGIN_MS)
    return SonarTiming(timeout_us, slot_ms, spec.count)


def fan_offsets(spec: RangeSensorSpec) -> FloatArray:
    """Ray directions of one sensor's fan relative to its boresight, rad (evenly over the cone)."""
    if spec.fan_rays > 1:
        return np.linspace(-0.5 * spec.cone, 0.5 * spec.cone, spec.fan_rays)
    return np.zeros(1)


def incidence(directions: npt.ArrayLike, normals: npt.ArrayLike) -> FloatArray:
    """Angle between each ray and the normal of the surface it hit, in [0, pi/2] rad.

    `directions` and `normals` are (..., d) vectors of any length (the sign of the normal
    does not matter); a zero normal (no hit) gives pi/2.
    """
    v = np.asarray(directions, dtype=np.float64)
    n = np.asarray(normals, dtype=np.float64)
    if v.shape != n.shape:
        raise ValueError(f"directions {v.shape} and normals {n.shape} must have the same shape")
    norms = np.linalg.norm(v, axis=-1) * np.linalg.norm(n, axis=-1)
    with np.errstate(invalid="ignore", divide="ignore"):
        cos = np.abs(np.sum(v * n, axis=-1)) / norms
    return np.arccos(np.clip(np.where(norms > 0, cos, 0.0), 0.0, 1.0))


def nearest_echo(distances: npt.ArrayLike, incidences: npt.ArrayLike | None, max_incidence: float | None) -> float:
    """The reading of one fan: the nearest ray that echoes, inf when none does.

    `distances` (m) per ray, negative or inf for a ray that hit nothing; `incidences` (rad)
    per ray. With `max_incidence` None (an IR ranger) every hit echoes; else a hit echoes
    only when its incidence is at most `max_incidence`.
    """
    d = np.asarray(distances, dtype=np.float64)
    hit = (d >= 0) & np.isfinite(d)
    if max_incidence is not None:
        if incidences is None:
            raise ValueError("an incidence limit needs the rays' incidence angles")
        a = np.asarray(incidences, dtype=np.float64)
        if a.shape != d.shape:
            raise ValueError(f"incidences {a.shape} and distances {d.shape} must have the same shape")
        hit &= a <= max_incidence
    return float(d[hit].min()) if hit.any() else math.inf
