"""Params.declare_params: a config dataclass's `param` fields declared as node parameters."""

from __future__ import annotations

import subprocess
import sys
from dataclasses import dataclass

import pytest

from omnizen.stack.behaviours.bug2_node import Bug2Node
from omnizen.stack.core.robot import ROBOT_PARAM_DOC, load_robot
from omnizen.stack.estimation.fusion import EKFParams
from omnizen.stack.estimation.fusion_node import FusionNode
from omnizen.stack.runtime.bus import MemoryBus
from omnizen.stack.runtime.errors import ConfigError
from omnizen.stack.runtime.params import Params, param


@dataclass(frozen=True)
class Demo:
    gain: float = param(2.0, "output / input")
    count: int = param(3, "how many")
    mode: str = param("fast", "fast | slow")
    enabled: bool = param(True, "on or off")
    internal: float = 0.5  # no doc: not a parameter
    pair: tuple[float, float] = (1.0, 2.0)

    def __post_init__(self) -> None:
        if self.gain < 0:
            raise ValueError(f"demo: gain = {self.gain}: expected >= 0")


def test_defaults_and_docs() -> None:
    p = Params(where="node 'demo'")
    cfg = p.declare_params(Demo)
    assert cfg == Demo()
    specs = {s.name: s for s in p.describe()}
    assert set(specs) == {"gain", "count", "mode", "enabled"}  # fields without a doc are not params
    assert specs["gain"].doc == "output / input" and specs["gain"].kind is float
    assert specs["count"].kind is int and specs["enabled"].kind is bool and specs["mode"].kind is str
    assert all(s.doc for s in specs.values())


def test_overrides_and_int_to_float() -> None:
    p = Params({"gain": 4, "mode": "slow", "enabled": False}, where="node 'demo'")
    cfg = p.declare_params(Demo)
    assert cfg.gain == 4.0 and isinstance(cfg.gain, float)
    assert (cfg.mode, cfg.enabled, cfg.count) == ("slow", False, 3)
    assert p["gain"] == 4.0
    p.check_unknown()


def test_wrong_type_names_node_and_key() -> None:
    with pytest.raises(ConfigError, match=r"node 'demo': parameter 'count' = 2\.5: expected int \(how many\)"):
        Params({"count": 2.5}, where="node 'demo'").declare_params(Demo)
    with pytest.raises(ConfigError, match="parameter 'count'.*expected int"):
        Params({"count": True}, where="node 'demo'").declare_params(Demo)  # a bool is no int


def test_rejected_value_is_a_config_error_naming_the_node() -> None:
    with pytest.raises(ConfigError, match=r"^node 'demo': demo: gain = -1\.0: expected >= 0$"):
        Params({"gain": -1.0}, where="node 'demo'").declare_params(Demo)


def test_unknown_key_still_rejected() -> None:
    p = Params({"gain": 1.0, "internal": 0.1, "gian": 2.0}, where="node 'demo'")
    p.declare_params(Demo)
    with pytest.raises(ConfigError, match=r"node 'demo': unknown parameter\(s\) \['gian', 'internal'\]"):
        p.check_unknown()


def test_base_only_skip_rename_prefix() -> None:
    p = Params({"demo_rate": 5.0, "demo_count": 7}, where="node 'demo'")
    cfg = p.declare_params(
        Demo, base=Demo(gain=1.5, internal=0.9), only=("gain", "count", "mode"), skip={"mode"},
        rename={"gain": "rate"}, prefix="demo_",
    )
    assert cfg == Demo(gain=5.0, count=7, internal=0.9)
    assert [s.name for s in p.describe()] == ["demo_rate", "demo_count"]
    assert Params(where="n").declare_params(Demo, base=Demo(gain=1.5)).gain == 1.5
    p2 = Params(where="n")
    p2.declare_params(Demo, base=Demo(gain=1.5))
    assert p2.describe()[0].default == 1.5  # the base's value is the declared default


def test_programming_errors() -> None:
    with pytest.raises(TypeError, match="no field"):
        Params().declare_params(Demo, skip={"nope"})
    with pytest.raises(TypeError, match=r"Demo\.internal .*not a parameter field"):
        Params().declare_params(Demo, only=("internal",))
    with pytest.raises(TypeError, match=r"Demo\.pair .*not a parameter field"):
        Params().declare_params(Demo, only=("pair",))
    with pytest.raises(TypeError, match="not a dataclass"):
        Params().declare_params(int)


def test_format_lists_names_types_defaults_docs() -> None:
    p = Params({"gain": 3.0}, where="n")
    p.declare_params(Demo)
    lines = p.format().splitlines()
    assert lines[0].split()[:3] == ["gain", "float", "3"] and "(default 2)" in lines[0]
    assert lines[0].endswith("output / input")
    assert lines[1].split()[:3] == ["count", "int", "3"]


def test_nodes_declare_from_the_configs() -> None:
    with FusionNode(bus=MemoryBus(), params={"gate_reset_after": 5, "slip_variance": 2e-3}) as n:
        specs = {s.name: s for s in n.params.describe()}
        robot = EKFParams.from_robot(load_robot())
        assert specs["compass_variance"].default == robot.compass_variance  # robot-derived default
        assert n.ekf.params.gate_reset_after == 5 and n.ekf.params.slip_variance == 2e-3
        assert specs["robot"].doc == ROBOT_PARAM_DOC
    with Bug2Node(bus=MemoryBus(), params={"mline_speed": 0.2, "memory_age": 3}) as b:
        assert b.bug.params.speed == 0.2 and b.memory_params.max_age == 3.0
        names = [s.name for s in b.params.describe()]
        assert names.count("robot") == 1 and "speed" in names and "mline_speed" in names
        assert all(s.doc for s in b.params.describe())


def test_cli_lists_a_node_s_parameters() -> None:
    out = subprocess.run(
        [sys.executable, "-m", "omnizen.stack.cli.main", "node", "params",
         "omnizen.stack.motion.follower_node:FollowerNode", "-p", "lookahead=0.5"],
        capture_output=True, text=True, check=True, timeout=60,
    ).stdout
    rows = {line.split()[0]: line for line in out.splitlines()}
    assert "(default 0.4)" in rows["lookahead"] and "heading reference" in rows["lookahead"]
    assert rows["robot"].endswith(ROBOT_PARAM_DOC)
