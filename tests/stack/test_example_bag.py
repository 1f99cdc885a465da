"""The shipped example bag (docs/examples/emulator_wallfollow.mcap, from the hardware stack on
the firmware emulator, wall time) replays into fusion and reproduces its recorded pose."""

from __future__ import annotations

from pathlib import Path

from omnizen.stack.evaluation.replay import replay_bag
from omnizen.stack.recording.bag import BagReader

EXAMPLE = Path(__file__).resolve().parents[2] / "docs" / "examples" / "emulator_wallfollow.mcap"


def test_the_example_bag_holds_a_hardware_run_and_replays_exactly() -> None:
    summary = BagReader(EXAMPLE).summary()
    assert "clock" not in summary.topics and "sim/truth" not in summary.topics  # the robot's view only
    assert {"sensors/encoders", "sensors/sonar", "sensors/ir", "status/driver", "cmd/wheels"} <= set(summary.topics)
    assert summary.metadata["group"]  # the group that ran, for replay
    result = replay_bag(EXAMPLE, nodes=["fusion"])
    assert result.inputs == ["sensors/encoders"]
    pose = result.topics["state/pose"]
    assert pose.recorded > 500 and pose.identical == pose.recorded == pose.replayed
