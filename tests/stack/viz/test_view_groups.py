"""Turning the live view on: `--view` on launch and scenario, and configs/viz.toml included."""

from __future__ import annotations

from pathlib import Path

import pytest

from omnizen.sim.world import resolve_world
from omnizen.stack.cli.main import build_parser, launch_group
from omnizen.stack.core.robot import config_path
from omnizen.stack.evaluation.scenario import ScenarioOptions, build_group
from omnizen.stack.runtime.group import load_group
from omnizen.stack.viz import DEFAULT_PORT, VIZ_NODE_CLASS, add_view, view_node


def test_the_view_is_off_by_default():
    group = build_group(ScenarioOptions(world="maze"), resolve_world("maze"), (0.0, 0.0, 0.0))
    assert view_node(group) is None


def test_scenario_view_adds_the_viz_node_and_sim_time_does_not_wait_for_it():
    opts = ScenarioOptions(world="maze", view=True, view_port=0)
    group = build_group(opts, resolve_world("maze"), (0.0, 0.0, 0.0))
    viz = view_node(group)
    assert viz is not None and viz.cls == VIZ_NODE_CLASS and not viz.required
    assert viz.params["port"] == 0
    assert viz.name not in group.nodes["sim"].params["lockstep_wait_for"]  # an observer
    assert "bug2" in group.nodes["sim"].params["lockstep_wait_for"]


def test_a_group_can_include_viz_toml(tmp_path: Path):
    group_file = tmp_path / "watched.toml"
    group_file.write_text(f'[group]\nname = "watched"\ninclude = ["{config_path("sim.toml")}", '
                          f'"{config_path("viz.toml")}"]\n')
    group = load_group(group_file)
    assert group.name == "watched" and group.use_sim_time  # the includer's and sim's, not viz.toml's
    viz = view_node(group)
    assert viz is not None and viz.params["port"] == DEFAULT_PORT and viz.params["host"] == "127.0.0.1"
    add_view(group, 9001)  # --view on a group that has it: the same node, on the port asked for
    assert [n.name for n in group.nodes.values() if n.cls == VIZ_NODE_CLASS] == ["viz"]
    assert viz.params["port"] == 9001


@pytest.mark.parametrize(("argv", "view", "port"), [
    (["launch", "configs/bug2.toml"], False, None),
    (["launch", "configs/bug2.toml", "--view"], True, None),
    (["launch", "configs/bug2.toml", "--view-port", "0"], False, 0),
])
def test_launch_flags(argv: list[str], view: bool, port: int | None):
    args = build_parser().parse_args(argv)
    assert (args.view, args.view_port) == (view, port)


def test_launch_view_adds_the_node_with_its_params():
    args = build_parser().parse_args(["launch", str(config_path("bug2.toml")), "--view-port", "0",
                                      "-p", "viz.mcap_file=run.mcap", "-p", "viz.serve=false"])
    group = launch_group(args)
    viz = view_node(group)
    assert viz is not None and viz.params == {"port": 0, "mcap_file": "run.mcap", "serve": False}
    plain = launch_group(build_parser().parse_args(["launch", str(config_path("bug2.toml"))]))
    assert view_node(plain) is None
