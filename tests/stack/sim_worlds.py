"""Small worlds for the in-process scenario tests, and running one scenario in-process."""

from __future__ import annotations

from pathlib import Path

from omnizen.sim.shapes import Box
from omnizen.sim.world import Wall, World, dump_world
from omnizen.stack.evaluation.scenario import ScenarioOptions, ScenarioResult, ScenarioRunner

Pt = tuple[float, float]


def world_file(folder: Path, world: World) -> str:
    """Write `world` as a world file in `folder`; its path, for ScenarioOptions(world=...)."""
    path = folder / f"{world.name}.toml"
    path.write_text(dump_world(world))
    return str(path)


def small_world(folder: Path, name: str, size: Pt, start: Pt, goal: Pt | None = None,
                boxes: tuple[tuple[Pt, Pt], ...] = (), walls: tuple[tuple[Pt, Pt], ...] = ()) -> str:
    """A walled world of `size` with axis-aligned boxes (centre, size) and walls (from, to)."""
    world = World(name=name, size=size, start=(start[0], start[1], 0.0), goal=goal,
                  boxes=tuple(Box(c, s) for c, s in boxes), walls=tuple(Wall(a, b) for a, b in walls))
    return world_file(folder, world)


def pen(corner: Pt, side: float) -> tuple[tuple[Pt, Pt], ...]:
    """The four walls of a closed square pen."""
    x, y = corner
    pts = [(x, y), (x + side, y), (x + side, y + side), (x, y + side)]
    return tuple((pts[k], pts[(k + 1) % 4]) for k in range(4))


def run(world: str, behaviour: str = "bug2", **kw) -> tuple[ScenarioResult, ScenarioRunner]:
    """The behaviour's group in-process (the node classes on the in-memory bus, lockstep)."""
    runner = ScenarioRunner(ScenarioOptions(world=world, behaviour=behaviour, in_process=True, **kw))
    return runner.run(), runner
