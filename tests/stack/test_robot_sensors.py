"""robot.toml says which sensors the robot has, and a run uses only the set it names."""

from __future__ import annotations

import tomllib

import pytest

from omnizen.sim.sim_node import SimNode
from omnizen.stack.core.robot import SENSOR_NAMES, config_path, load_robot, parse_robot
from omnizen.stack.runtime import msgs
from omnizen.stack.runtime.errors import ConfigError
from omnizen.stack.runtime.testing import Probe

SPEC = load_robot()


def test_the_sbu_robot_has_encoders_sonar_and_ir_and_nothing_else() -> None:
    assert SPEC.resolve_sensors() == ("encoders", "sonar", "ir")
    assert SPEC.on_robot(SPEC.resolve_sensors())
    assert SPEC.fitted["gps"] == "simulator" and SPEC.fitted["compass"] == "add-on"
    assert SPEC.fitted["lidar"] == "add-on"
    assert not SPEC.on_robot(SPEC.resolve_sensors("webots"))


@pytest.mark.parametrize(("choice", "expected"), [
    ("robot+lidar", ("encoders", "sonar", "ir", "lidar")),
    ("lidar", ("encoders", "sonar", "ir", "lidar")),
    ("webots", ("encoders", "sonar", "ir", "compass", "gps")),
    ("encoders,sonar", ("encoders", "sonar")),
    (" robot + compass ", ("encoders", "sonar", "ir", "compass")),
])
def test_sets_and_sums_resolve_in_a_fixed_order(choice: str, expected: tuple[str, ...]) -> None:
    assert SPEC.resolve_sensors(choice) == expected


def test_an_unknown_sensor_names_the_known_ones() -> None:
    with pytest.raises(ConfigError, match="unknown set or sensor 'sonr'.*robot"):
        SPEC.resolve_sensors("robot+sonr")


def test_a_robot_file_must_say_where_each_sensor_is_fitted() -> None:
    doc = tomllib.loads(config_path("robot.toml").read_text())
    del doc["gps"]["fitted"]
    with pytest.raises(ConfigError, match=r"\[gps\] fitted"):
        parse_robot(doc)
    doc = tomllib.loads(config_path("robot.toml").read_text())
    doc["sensors"]["sets"]["odd"] = ["encoders", "radar"]
    with pytest.raises(ConfigError, match="odd"):
        parse_robot(doc)
    assert set(SENSOR_NAMES) == {n for members in SPEC.sensor_sets.values() for n in members}


@pytest.mark.parametrize(("choice", "heard", "silent"), [
    ("", {"sensors/encoders", "sensors/sonar", "sensors/ir"}, {"sensors/gps", "sensors/compass", "sensors/scan"}),
    ("webots", {"sensors/gps", "sensors/compass"}, {"sensors/scan"}),
    ("robot+lidar", {"sensors/scan"}, {"sensors/gps", "sensors/compass"}),
])
def test_the_simulator_publishes_only_the_runs_sensors(probe: Probe, choice: str, heard: set[str],
                                                       silent: set[str]) -> None:
    topics = ["sensors/encoders", "sensors/sonar", "sensors/ir", "sensors/gps", "sensors/compass",
              "sensors/scan", "sim/truth"]
    records = {t: probe.record(t) for t in topics}
    sim = SimNode(bus=probe.network.bus(), ns=probe.ns, params={"world": "empty"}, use_sim_time=True,
                  sensors=choice)
    try:
        sim.publish_readings(sim.sim.step(0.5))
    finally:
        sim.close()
    assert all(records[t] for t in heard | {"sim/truth"}), {t: len(v) for t, v in records.items()}
    assert not any(records[t] for t in silent)
    assert all(isinstance(m, msgs.Message) for m in records["sensors/sonar"])
