"""`omnizen scenario --in-process --view`: the viz node runs on the in-memory bus beside the
group, outside the lockstep rounds, and sees the run (here through its MCAP output)."""

from __future__ import annotations

import io
from pathlib import Path

import pytest
from mcap.reader import make_reader

from omnizen.stack.evaluation.scenario import ScenarioOptions, ScenarioRunner
from tests.stack.viz.protowire import decode_bytes

pytestmark = pytest.mark.timeout(120)


def test_in_process_scenario_with_the_view(tmp_path: Path):
    out = tmp_path / "view.mcap"
    opts = ScenarioOptions(world="maze", behaviour="bug2", max_sim_time=3.0, wall_timeout=90.0, in_process=True,
                           view=True, view_port=0, extra_params={"viz": {"mcap_file": str(out)}})
    runner = ScenarioRunner(opts, namespace="viewscenario", log=io.StringIO())
    result = runner.run()
    assert result.sim_time_s == pytest.approx(3.0, abs=0.1)  # the rounds did not wait on the view
    with out.open("rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        assert summary is not None and summary.statistics is not None
        counts = {summary.channels[cid].topic: n for cid, n in summary.statistics.channel_message_counts.items()}
        assert {"/pose", "/tf", "/truth", "/sonar", "/ir", "/robot", "/goal"} <= counts.keys()
        assert counts["/pose"] >= 2
        last_truth = None
        for schema, _channel, message in reader.iter_messages(topics=["/truth"]):
            assert schema is not None
            last_truth = decode_bytes(schema.name, schema.data, message.data)
    assert last_truth is not None and last_truth["frame_id"] == "map"
    start = runner.world.start
    position = last_truth["pose"]["position"]
    # the robot set off from the world's start: 3 s at Bug2's speed keeps it within a metre
    assert abs(position.get("x", 0.0) - start[0]) < 1.0 and abs(position.get("y", 0.0) - start[1]) < 1.0
