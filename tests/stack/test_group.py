"""Group configs: includes and overrides, start order, and precise errors for broken files."""

from __future__ import annotations

from pathlib import Path

import pytest

from omnizen.stack.core.robot import config_path
from omnizen.stack.runtime.errors import ConfigError
from omnizen.stack.runtime.group import load_group
from omnizen.stack.runtime.params import Params, parse_overrides


def write(tmp_path: Path, name: str, text: str) -> Path:
    p = tmp_path / name
    p.write_text(text)
    return p


def test_hardware_group_is_the_sim_group_with_one_node_swapped() -> None:
    sim = load_group(config_path("sim.toml"))
    hw = load_group(config_path("hardware.toml"))
    assert set(sim.nodes) - set(hw.nodes) == {"sim"}
    assert set(hw.nodes) - set(sim.nodes) == {"driver"}
    for name in set(sim.nodes) & set(hw.nodes):
        assert sim.nodes[name].cls == hw.nodes[name].cls
        assert sim.nodes[name].params == hw.nodes[name].params
    assert sim.use_sim_time and not hw.use_sim_time


@pytest.mark.parametrize("group", sorted(p.name for p in config_path(".").glob("*.toml")
                                         if p.name not in ("robot.toml", "bridge.toml")))
def test_every_shipped_group_loads_and_orders(group: str) -> None:
    g = load_group(config_path(group))
    order = [n.name for n in g.start_order()]
    for node in g.nodes.values():
        for dep in node.after:
            assert order.index(dep) < order.index(node.name)


def test_includes_merge_params_key_by_key(tmp_path: Path) -> None:
    write(tmp_path, "base.toml", '[nodes.a]\nclass = "m:A"\nparams = { x = 1, y = 2 }\n[nodes.b]\nclass = "m:B"\n')
    top = write(tmp_path, "top.toml", '[group]\ninclude = ["base.toml"]\n[nodes.a.params]\ny = 3\n'
                                       '[nodes.b]\nenabled = false\n')
    g = load_group(top, {"a": {"z": 4}})
    assert g.nodes["a"].params == {"x": 1, "y": 3, "z": 4}
    assert "b" not in g.nodes


@pytest.mark.parametrize(
    ("text", "message"),
    [
        ('[nodes.a]\nclass = "m:A"\nrestart = "sometimes"\n', "nodes.a.restart = 'sometimes': expected one of"),
        ('[nodes.a]\nclass = "nocolon"\n', "nodes.a.class = 'nocolon': expected 'package.module:ClassName'"),
        ('[nodes.a]\nclass = "m:A"\nafter = ["ghost"]\n', "nodes.a.after names unknown node(s) ['ghost']"),
        ('[nodes.a]\nclass = "m:A"\ncolour = 1\n', "nodes.a: unknown key(s) ['colour']"),
        ('[nodes.a]\nclass = "m:A"\nmax_restarts = "5"\n', "nodes.a.max_restarts: expected an integer"),
        ('[nodes.a]\n', "give exactly one of 'class'"),
        ('[nodes.a]\nclass = "m:A"\nnice = 40\n', "nodes.a.nice: expected an integer 0..19"),
        ('[nodes.a]\nclass = "m:A"\nafter = ["b"]\n[nodes.b]\nclass = "m:B"\nafter = ["a"]\n', "dependency cycle"),
        ('[group]\nnamespac = "x"\n[nodes.a]\nclass = "m:A"\n', "[group] unknown key(s) ['namespac']"),
        ('[nodes.a\n', "invalid TOML"),
        ('[group]\ninclude = ["me.toml"]\n', "include cycle"),
    ],
)
def test_broken_configs_name_file_key_and_expectation(tmp_path: Path, text: str, message: str) -> None:
    path = write(tmp_path, "me.toml", text)
    with pytest.raises(ConfigError) as err:
        load_group(path)
    assert message in str(err.value)
    assert str(path.name) in str(err.value)


def test_missing_group_file(tmp_path: Path) -> None:
    with pytest.raises(ConfigError, match="no such group file"):
        load_group(tmp_path / "nope.toml")


def test_params_reject_typos_and_wrong_types() -> None:
    p = Params({"rate": 20, "ratee": 1}, where="node 'k'")
    assert p.declare("rate", 50.0, "Hz") == 20.0  # an int is a fine float
    with pytest.raises(ConfigError, match=r"unknown parameter\(s\) \['ratee'\]"):
        p.check_unknown()
    with pytest.raises(ConfigError, match="parameter 'name' = 3: expected str"):
        Params({"name": 3}).declare("name", "x")


def test_cli_overrides_use_toml_values() -> None:
    assert parse_overrides(["a=1", "b=2.5", 'c="s"', "d=true", "e=[1, 2]", "f=bare"]) == {
        "a": 1, "b": 2.5, "c": "s", "d": True, "e": [1, 2], "f": "bare"}
    with pytest.raises(ConfigError, match="expected key=value"):
        parse_overrides(["novalue"])


def test_a_replacing_node_takes_the_included_nodes_place(tmp_path) -> None:
    from omnizen.stack.runtime.group import load_group as load

    (tmp_path / "base.toml").write_text(
        '[group]\nname = "base"\n[nodes.sim]\nclass = "m:Sim"\n'
        '[nodes.kin]\nclass = "m:Kin"\nafter = ["sim"]\n[nodes.fusion]\nclass = "m:F"\nafter = ["sim", "kin"]\n')
    (tmp_path / "robot.toml").write_text(
        '[group]\nname = "robot"\ninclude = ["base.toml"]\n[nodes.driver]\nclass = "m:Driver"\nreplaces = "sim"\n')
    group = load(tmp_path / "robot.toml")
    assert "sim" not in group.nodes
    assert [n.name for n in group.start_order()] == ["driver", "kin", "fusion"]
    assert group.nodes["fusion"].after == ["driver", "kin"]


def test_a_node_can_take_the_place_of_several(tmp_path: Path) -> None:
    write(tmp_path, "base.toml", '[nodes.map_server]\nclass = "m:M"\n[nodes.loc]\nclass = "m:L"\nafter = ["map_server"]\n'
                                 '[nodes.planner]\nclass = "m:P"\nafter = ["map_server", "loc"]\n')
    top = write(tmp_path, "top.toml", '[group]\ninclude = ["base.toml"]\n[nodes.slam]\nclass = "m:S"\n'
                                       'replaces = ["map_server", "loc", "mapper"]\n')
    group = load_group(top)
    assert set(group.nodes) == {"slam", "planner"}  # a name the group lacks (mapper) is skipped
    assert group.nodes["planner"].after == ["slam"]
    bad = write(tmp_path, "bad.toml", '[nodes.a]\nclass = "m:A"\nreplaces = ["a"]\n')
    with pytest.raises(ConfigError, match="replaces: expected the name of another node"):
        load_group(bad)


def test_every_shipped_group_runs_on_the_hardware_driver() -> None:
    from omnizen.stack.core.robot import config_path
    from omnizen.stack.runtime.group import load_group as load

    for name in ("bug2", "wallfollow", "plan", "explore", "navigate", "slam", "slam_explore", "slam_plan",
                 "slam_navigate"):
        sim, hw = load(config_path(f"{name}.toml")), load(config_path(f"hardware/{name}.toml"))
        assert set(hw.nodes) == set(sim.nodes) - {"sim"} | {"driver"}, name
        assert not hw.use_sim_time and sim.use_sim_time
        for node in hw.nodes.values():
            assert "sim" not in node.after, (name, node.name)
            if node.name != "driver":
                assert node.params == sim.nodes[node.name].params and node.cls == sim.nodes[node.name].cls
