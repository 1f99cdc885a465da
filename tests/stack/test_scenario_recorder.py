"""What the scenario runner records of a run: collisions and the closest approach, and where."""

from __future__ import annotations

import numpy as np

from omnizen.stack.evaluation.scenario import Recorder
from omnizen.stack.runtime import msgs
from omnizen.stack.runtime.testing import isolated_transport
from omnizen.stack.runtime.transport import open_session


def test_collisions_and_the_closest_approach_are_located() -> None:
    session = open_session(isolated_transport().zenoh_config())
    try:
        rec = Recorder(session, "rec", "bug2")
        for k, (x, clearance, events, points) in enumerate([
            (1.0, 0.30, 0, []),
            (1.5, 0.08, 0, []),  # closer: the closest approach so far
            (2.0, 0.0, 1, [[2.3, 1.0]]),  # a collision begins: its contact point
            (2.1, 0.0, 1, [[2.35, 1.0]]),  # the same contact goes on
            (2.5, 0.20, 1, []),
            (3.0, 0.0, 2, []),  # a second one with no contact point: where the robot was
        ]):
            truth = msgs.Truth(pose=np.array([x, 1.0, 0.0]))
            truth.header.stamp = 0.1 * k
            rec._on_truth(truth)
            rec._on_contacts(msgs.Contacts(active=1 if clearance == 0.0 else 0, events=events,
                                           points=np.array(points, dtype=float).reshape(-1, 2),
                                           clearance=clearance))
        assert rec.collision_points == [[2.3, 1.0], [3.0, 1.0]]
        assert rec.min_clearance == 0.0
        assert rec.min_clearance_at == [2.0, 1.0]  # the first time it was this close
        rec.close()
    finally:
        session.close()
