"""docs/foxglove/mpq-layout.json, the Foxglove layout for a run's topics: every topic and
message path it names is one our schemas declare, its split tree names exactly its panels,
and it is what docs/foxglove/make_layout.py writes."""

from __future__ import annotations

import json
import runpy
from pathlib import Path

import pytest

from mpq_cli.log import SCHEMAS, TOPIC_PARTITION
from mpq_cli.log.partition import FRAME_ID

ROOT = Path(__file__).resolve().parents[1]
LAYOUT = ROOT / "docs" / "foxglove" / "mpq-layout.json"


def _layout() -> dict:
    return json.loads(LAYOUT.read_text())


def _panels_in(node) -> list[str]:
    if isinstance(node, str):
        return [node]
    return _panels_in(node["first"]) + _panels_in(node["second"])


def _path(path: str) -> tuple[str, str]:
    """``/approx/stats.leaves`` -> (the topic, the field); the topic must be ours."""
    topic, _, field = path.partition(".")
    assert topic in SCHEMAS, path
    return topic, field


def _paths(panels: dict) -> list[str]:
    out = []
    for pid, cfg in panels.items():
        if pid.startswith("Plot!"):
            out += [p["value"] for p in cfg["paths"]] + [cfg["xAxisPath"]["value"]]
    return out


def test_every_topic_and_field_the_layout_names_is_logged():
    panels = _layout()["configById"]
    paths = _paths(panels)
    assert paths
    for path in paths:
        topic, field = _path(path)
        assert field in SCHEMAS[topic][1]["properties"], path
    raw = [cfg["topicPath"] for pid, cfg in panels.items() if pid.startswith("RawMessages!")]
    assert raw and set(raw) <= set(SCHEMAS)
    (three_d,) = [cfg for pid, cfg in panels.items() if pid.startswith("3D!")]
    assert set(three_d["topics"]) == {TOPIC_PARTITION}
    assert SCHEMAS[TOPIC_PARTITION][0] == "foxglove.SceneUpdate"  # what the 3D panel draws
    assert three_d["followTf"] == three_d["fixedFrame"] == FRAME_ID
    camera = three_d["cameraState"]
    assert camera["phi"] == 0 and camera["perspective"] is False  # straight down


def test_the_check_fails_on_a_field_no_schema_declares():
    with pytest.raises(AssertionError):
        _path("/approx/statz.leaves")
    topic, field = _path("/eval.profitt")
    assert field not in SCHEMAS[topic][1]["properties"]


def test_the_split_tree_names_exactly_the_panels():
    layout = _layout()
    assert sorted(_panels_in(layout["layout"])) == sorted(layout["configById"])
    assert {"globalVariables", "userNodes", "playbackConfig"} <= set(layout)


def test_the_file_is_what_the_script_writes():
    pytest.importorskip("foxglove.layouts", reason="the script needs pip install 'mpq[live]'")
    script = runpy.run_path(str(ROOT / "docs" / "foxglove" / "make_layout.py"))
    assert script["layout"]() == _layout()
