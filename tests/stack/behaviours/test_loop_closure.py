"""The loop-closure test shared by Bug2 (unreachable goal) and the wall follower (laps)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from omnizen.stack.behaviours.loop_closure import LAP, WALL_LOST, LapCounter, LoopClosure


def walk(loop: LoopClosure, points: np.ndarray) -> int | None:
    """Index of the point at which the loop closes, or None."""
    for k in range(1, len(points)):
        d = points[k] - points[k - 1]
        if loop.update(points[k], math.atan2(d[1], d[0])):
            return k
    return None


def square_laps(laps: int = 2) -> np.ndarray:
    """Points 5 cm apart round a 2 m square from (0, 0), counter-clockwise."""
    side = np.linspace(0.0, 2.0, 41)[1:]
    square = np.concatenate([
        np.c_[side, np.zeros_like(side)], np.c_[np.full_like(side, 2.0), side],
        np.c_[2.0 - side, np.full_like(side, 2.0)], np.c_[np.zeros_like(side), 2.0 - side],
    ])
    return np.concatenate([[[0.0, 0.0]], *([square] * laps)])


def circle(centre: tuple[float, float], radius: float, start: float, turns: float) -> np.ndarray:
    """Points 5 cm apart on a clockwise circle (the way a lost right-hand follower arcs)."""
    n = int(2 * math.pi * radius * turns / 0.05)
    a = start - np.linspace(0.0, 2 * math.pi * turns, n + 1)
    return np.c_[centre[0] + radius * np.cos(a), centre[1] + radius * np.sin(a)]


def lap_events(counter: LapCounter, points: np.ndarray, states: list[str]) -> list[tuple[int, str, float]]:
    """(index, event, metres walked) for each step at which the counter reported an event."""
    events = []
    for k in range(1, len(points)):
        d = points[k] - points[k - 1]
        event = counter.update(points[k], states[k], math.atan2(d[1], d[0]))
        if event is not None:
            events.append((k, event, counter.last_walk))
    return events


def count_laps(counter: LapCounter, points: np.ndarray, states: list[str]) -> list[int]:
    """Indices at which the counter completed a lap."""
    return [k for k, event, _ in lap_events(counter, points, states) if event == LAP]


def test_a_lap_round_a_square_closes_just_after_the_anchor() -> None:
    points = square_laps()
    loop = LoopClosure(anchor_after=0.5, return_radius=0.3, loop_angle=math.radians(45))
    loop.start(points[0])
    closed = walk(loop, points)
    assert closed is not None
    assert 8.0 + 0.2 < 0.05 * closed < 8.0 + 0.5 + 0.3  # one lap, back within 0.3 m of the anchor


def test_coming_back_out_of_a_dead_end_is_not_a_lap() -> None:
    out = np.c_[np.linspace(0.0, 3.0, 61), np.zeros(61)]
    back = np.c_[np.linspace(3.0, 0.0, 61), np.full(61, 0.1)]  # the other side of a thin wall
    loop = LoopClosure(anchor_after=0.5, return_radius=0.3, loop_angle=math.radians(45))
    loop.start(out[0])
    assert walk(loop, np.concatenate([out, back])) is None


def test_laps_of_a_followed_wall_are_counted_one_by_one() -> None:
    points = square_laps(laps=3)
    counter = LapCounter()
    done = count_laps(counter, points, ["follow"] * len(points))
    assert counter.laps == len(done) == 2  # the third would close past the points' end
    assert 8.0 < counter.last_walk < 8.0 + 0.5 + 0.3  # the second lap's length
    assert 8.0 < 0.05 * (done[1] - done[0]) < 8.0 + 0.5 + 0.3  # the next lap walks from the last one's end


def test_a_circle_driven_with_the_wall_lost_is_not_a_lap() -> None:
    # Along a wall for 1 m, then the wall is lost and the follower arcs round a full circle
    # (radius 0.45 m, its set distance) back through the anchor the same way, then finds
    # the wall again and goes round the 2 m square.
    along = np.c_[np.linspace(0.0, 1.0, 21), np.zeros(21)]
    arc = circle((1.0, -0.45), 0.45, math.pi / 2, 1.0)[1:]
    lap = square_laps(laps=1)[1:] + [1.0, 0.0]
    points = np.concatenate([along, arc, lap])
    states = ["follow"] * len(along) + ["lost"] * len(arc) + ["follow"] * len(lap)
    loop_only = LoopClosure()
    loop_only.start(points[0])
    assert walk(loop_only, points[: len(along) + len(arc)]) is not None  # what LoopClosure alone sees

    counter = LapCounter()
    events = lap_events(counter, points, states)
    assert [e for _, e, _ in events] == [WALL_LOST]  # the arc did not count, the lap is under way
    assert events[0][0] == len(along) and events[0][2] == pytest.approx(1.0, abs=0.06)
    assert counter.restarts == 1 and counter.walking
    more = square_laps(laps=1)[1:] + [1.0, 0.0]
    done = count_laps(counter, np.concatenate([points[-1:], more]), ["follow"] * (len(more) + 1))
    assert counter.laps == 1 and len(done) == 1  # a lap of the square from where the wall was found


def test_a_blind_pause_does_not_break_the_lap() -> None:
    points = square_laps(laps=2)
    states = ["follow"] * len(points)
    states[100:120] = ["blind"] * 20  # the robot would stand still; the walk waits
    counter = LapCounter()
    assert len(count_laps(counter, points, states)) == 1
    assert counter.restarts == 0
