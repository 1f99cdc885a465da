"""docs/foxglove_layout.json: valid JSON in Foxglove's layout format, naming the view's topics."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

from omnizen.stack.runtime.bus import MemoryNetwork
from omnizen.stack.viz.viz_node import VizNode

LAYOUT = Path(__file__).resolve().parents[3] / "docs" / "foxglove_layout.json"


def panels(node: Any) -> list[str]:
    """The panel ids in a layout's split tree."""
    if isinstance(node, str):
        return [node]
    return panels(node["first"]) + panels(node["second"])


def test_layout_has_a_config_for_each_panel_and_the_three_panels_asked_for():
    layout = json.loads(LAYOUT.read_text())
    ids = panels(layout["layout"])
    assert set(ids) == set(layout["configById"])
    assert sorted(i.split("!")[0] for i in ids) == ["3D", "Plot", "RawMessages"]


def test_the_3d_panel_shows_every_topic_the_node_serves(tmp_path: Path):
    layout = json.loads(LAYOUT.read_text())
    three_d = layout["configById"]["3D!omnizen"]
    assert three_d["followTf"] in ("base_link", "map")
    viz = VizNode(bus=MemoryNetwork().bus(), params={"serve": False, "mcap_file": str(tmp_path / "x.mcap")})
    try:
        served = {channel.topic() for channel in viz.channels.values()} | {"/truth"}
    finally:
        viz.close()
    shown = {topic for topic, settings in three_d["topics"].items() if settings["visible"]}
    assert served <= shown
    assert three_d["topics"]["/map"]["colorField"] == "shade"  # the Grid field drawn (scene module)
    plotted = [p["value"].split(".")[0] for p in layout["configById"]["Plot!pose"]["paths"]]
    assert "/pose" in plotted and "/truth" in plotted
