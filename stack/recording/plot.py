"""A picture of a bag (`omnizen bag plot`): where the robot went, and what was said when.

Left: the last recorded map (if any) under the trajectories of the pose topics the bag has
(`sim/truth`, `state/pose`, `state/pose_map`, `odom/wheel`), each in its own frame as
recorded (no alignment). Right: a timeline, one row per topic, a tick per message, on the
stamps' clock (sim time in a simulated run, else seconds from the first message).
"""

from __future__ import annotations

from collections import defaultdict
from pathlib import Path

import numpy as np

from omnizen.stack.recording.bag import BagReader
from omnizen.stack.runtime import msgs
from omnizen.stack.runtime.errors import DecodeError

POSE_TOPICS = {"sim/truth": ("truth", "#1f77b4", "-"), "state/pose": ("fusion (odom)", "#ff7f0e", "--"),
               "state/pose_map": ("map pose", "#2ca02c", "-."), "odom/wheel": ("wheel odometry", "#7f7f7f", ":")}


def _xy(m: msgs.Message) -> tuple[float, float] | None:
    pose = getattr(m, "pose", None)
    if isinstance(pose, np.ndarray) and pose.shape == (3,):
        return float(pose[0]), float(pose[1])
    return None


def plot_bag(path: str | Path, out: str | Path, max_ticks: int = 4000) -> Path:
    """Write the picture of bag `path` to `out` (PNG); returns `out`."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    reader = BagReader(path)
    summary = reader.summary()
    sim = "clock" in summary.topics
    t0 = min((t.first_stamp if sim else t.first for t in summary.topics.values()), default=0.0)
    times: dict[str, list[float]] = defaultdict(list)
    tracks: dict[str, list[tuple[float, float]]] = defaultdict(list)
    grid: msgs.OccupancyGrid | None = None
    for m in reader.messages():
        times[m.topic].append((m.publish_time if sim else m.log_time) - t0)
        if m.topic in POSE_TOPICS or m.topic == "map":
            try:
                msg = m.decode()
            except DecodeError:
                continue
            if isinstance(msg, msgs.OccupancyGrid):
                grid = msg
            elif (point := _xy(msg)) is not None:
                tracks[m.topic].append(point)
    fig, (ax_map, ax_time) = plt.subplots(1, 2, figsize=(13, 5.5), gridspec_kw={"width_ratios": [1, 1.3]})
    if grid is not None and grid.data.size:
        h, w = grid.data.shape
        shade = np.where(grid.data < 0, 0.8, 1.0 - grid.data / 100.0)
        x0, y0 = grid.origin[0], grid.origin[1]
        ax_map.imshow(shade, cmap="gray", vmin=0, vmax=1, origin="lower",
                      extent=(x0, x0 + w * grid.resolution, y0, y0 + h * grid.resolution))
    for topic, (label, colour, style) in POSE_TOPICS.items():
        if tracks.get(topic):
            xy = np.asarray(tracks[topic])
            ax_map.plot(xy[:, 0], xy[:, 1], style, color=colour, lw=1.2, label=f"{topic}: {label}")
            ax_map.plot(*xy[-1], "o", color=colour, ms=4)
    ax_map.set_aspect("equal")
    ax_map.set_xlabel("x (m)")
    ax_map.set_ylabel("y (m)")
    ax_map.set_title("map and trajectories (each in its recorded frame)")
    if tracks:
        ax_map.legend(loc="best", fontsize=7, framealpha=0.8)
    names = sorted(times)
    for row, topic in enumerate(names):
        ts = np.asarray(times[topic])
        if len(ts) > max_ticks:  # thin dense topics: the picture shows coverage, not every tick
            ts = ts[:: len(ts) // max_ticks + 1]
        ax_time.plot(ts, np.full(len(ts), row), "|", ms=6, color=f"C{row % 10}")
    ax_time.set_yticks(range(len(names)))
    ax_time.set_yticklabels([f"{n} ({summary.topics[n].count})" for n in names], fontsize=7)
    ax_time.set_xlabel("sim time (s)" if sim else "s from the first message")
    ax_time.set_title(f"{summary.count} messages on {len(names)} topics, {summary.bytes / 1e6:.2f} MB")
    ax_time.grid(axis="x", alpha=0.3)
    fig.suptitle(f"{Path(path).name}", fontsize=10)
    fig.tight_layout()
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=110)
    plt.close(fig)
    return out
