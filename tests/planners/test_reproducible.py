"""RRT* on demand reproducible: a seed and an iteration count give the same path bit for bit."""

from __future__ import annotations

import hashlib
import subprocess
import sys

import numpy as np
import pytest

from omnizen.planners.clearance import ClearanceMap, InflationConfig
from omnizen.planners.planner import Planner, PlannerConfig
from omnizen.planners.planner_node import PlannerNode
from omnizen.planners.rrtstar import REPRODUCIBLE_ITERATIONS, RRTStarConfig, plan_rrtstar
from omnizen.planners.synthetic import random_obstacle_map
from omnizen.stack.runtime.errors import ConfigError
from omnizen.stack.runtime.testing import isolated_transport

START, GOAL = (1.0, 1.0), (9.0, 9.0)
ITERATIONS = 400
# The map seed: a field whose straight line is blocked, so RRT* has something to search.
MAP_SEED = 3

# Run in a fresh interpreter: the raw RRT* path and the facade's path, hashed.
_CHILD = f"""
import hashlib
from omnizen.planners.clearance import ClearanceMap
from omnizen.planners.clearance import InflationConfig
from omnizen.planners.planner import Planner
from omnizen.planners.planner import PlannerConfig
from omnizen.planners.rrtstar import RRTStarConfig
from omnizen.planners.rrtstar import plan_rrtstar
from omnizen.planners.synthetic import random_obstacle_map
grid = random_obstacle_map({MAP_SEED})
cfg = RRTStarConfig(iterations={ITERATIONS}, seed=int(__import__("sys").argv[1]))
raw = plan_rrtstar(ClearanceMap(grid, InflationConfig()), {START}, {GOAL}, cfg).path
planner = Planner(PlannerConfig(rrtstar=cfg, keep_shorter=False))
planner.set_map(grid)
poses = planner.plan({START}, {GOAL}).poses
print(hashlib.sha256(raw.tobytes()).hexdigest(), hashlib.sha256(poses.tobytes()).hexdigest())
"""


def _digest(a: np.ndarray) -> str:
    return hashlib.sha256(np.ascontiguousarray(a).tobytes()).hexdigest()


@pytest.fixture(scope="module")
def cmap() -> ClearanceMap:
    return ClearanceMap(random_obstacle_map(MAP_SEED), InflationConfig())


def _raw(cmap: ClearanceMap, seed: int | None, iterations: int = ITERATIONS, budget: float = 1.0):
    cfg = RRTStarConfig(iterations=iterations, seed=seed, time_budget=budget)
    res = plan_rrtstar(cmap, START, GOAL, cfg)  # no reference: the threshold is out of reach
    assert res.path is not None, res.status
    return res


def test_a_seeded_query_with_an_iteration_count_repeats_bit_for_bit(cmap):
    first = _raw(cmap, seed=7)
    assert first.iterations == ITERATIONS
    _raw(cmap, seed=None)  # other OMPL use in between does not matter: the seed restarts it
    _raw(cmap, seed=8)
    again = _raw(cmap, seed=7)
    assert again.iterations == ITERATIONS
    assert np.array_equal(first.path, again.path)
    assert first.cost == again.cost


def test_another_seed_gives_another_path(cmap):
    assert not np.array_equal(_raw(cmap, seed=7).path, _raw(cmap, seed=8).path)


def test_the_iteration_count_ends_the_search_whatever_the_time_budget(cmap):
    # A budget far too short for 400 iterations: the count, not the clock, decides.
    res = _raw(cmap, seed=7, budget=1e-3)
    assert res.iterations == ITERATIONS
    assert np.array_equal(res.path, _raw(cmap, seed=7, budget=30.0).path)


def test_the_facade_repeats_bit_for_bit():
    grid = random_obstacle_map(MAP_SEED)
    cfg = PlannerConfig(rrtstar=RRTStarConfig(iterations=ITERATIONS, seed=7), keep_shorter=False)
    planner = Planner(cfg)
    planner.set_map(grid)
    a = planner.plan(START, GOAL)
    b = planner.plan(START, GOAL)
    assert a.ok and a.algorithm == "rrtstar"
    assert np.array_equal(a.poses, b.poses)
    assert a.details["rrt_iterations"] == b.details["rrt_iterations"]


def test_separate_processes_give_the_same_path(cmap):
    raw = _raw(cmap, seed=7).path
    planner = Planner(
        PlannerConfig(rrtstar=RRTStarConfig(iterations=ITERATIONS, seed=7), keep_shorter=False)
    )
    planner.set_map(random_obstacle_map(MAP_SEED))
    poses = planner.plan(START, GOAL).poses
    expected = f"{_digest(raw)} {_digest(poses)}"
    for _ in range(2):  # two more processes, each with its own OMPL state
        child = subprocess.run(
            [sys.executable, "-c", _CHILD, "7"], capture_output=True, text=True, timeout=120
        )
        assert child.returncode == 0, child.stderr
        assert child.stdout.split("\n")[-2] == expected


def test_bad_values_are_refused():
    with pytest.raises(ValueError, match="iterations"):
        RRTStarConfig(iterations=-1)
    with pytest.raises(ValueError, match="seed"):
        RRTStarConfig(seed=-2)


def test_node_parameters():
    def config(params):
        n = PlannerNode(transport=isolated_transport(), params={"algorithm": "rrtstar", **params})
        try:
            return n.planner.config.rrtstar
        finally:
            n.close()

    assert (config({}).seed, config({}).iterations) == (None, 0)  # wall-time budget, as before
    assert (config({"seed": 3}).seed, config({"seed": 3}).iterations) == (3, REPRODUCIBLE_ITERATIONS)
    assert config({"seed": 3, "iterations": 200}).iterations == 200
    assert config({"iterations": 200}).seed is None
    with pytest.raises(ConfigError, match="iterations"):
        PlannerNode(transport=isolated_transport(), params={"iterations": -5})
