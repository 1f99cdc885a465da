"""Goal identity: a goal sent again is recognised as the same goal."""

from __future__ import annotations

import math

from omnizen.stack.runtime import msgs


def test_a_goal_repeats_itself_and_nothing_else() -> None:
    g = msgs.Goal(x=1.0, y=2.0, goal_id=7)
    assert msgs.Goal(x=1.0, y=2.0, goal_id=7).repeats(g)  # NaN yaw on both
    assert not msgs.Goal(x=1.0, y=2.0, goal_id=8).repeats(g)
    assert not msgs.Goal(x=1.0, y=2.5, goal_id=7).repeats(g)
    assert not msgs.Goal(x=1.0, y=2.0, yaw=0.5, goal_id=7).repeats(g)
    assert not msgs.Goal(x=1.0, y=2.0, goal_id=7, command="stop").repeats(g)
    assert not g.repeats(None)
    assert msgs.Goal(x=1.0, y=2.0, yaw=math.pi, goal_id=7).repeats(msgs.Goal(x=1.0, y=2.0, yaw=math.pi, goal_id=7))
