"""Writes ``mpq-layout.json`` beside this file: the Foxglove layout for a run's topics
(README "Watch it learn"). Each panel's settings are made with the Foxglove SDK's
``foxglove.layouts`` (pip install 'mpq[live]'), so their keys are the app's; they are put
together in the file format Foxglove's "Import from file..." reads and "Export to file..."
writes (``configById``, ``layout``: the split tree of panel ids, ``globalVariables``...).
Run it again after changing the panels: ``python docs/foxglove/make_layout.py``.
``tests/test_foxglove_layout.py`` checks that every topic and field it names is logged."""

from __future__ import annotations

import json
from pathlib import Path

import foxglove.layouts as fl

from mpq_cli import registry as R
from mpq_cli.log.partition import DISPLAY_SIZE, FRAME_ID
from mpq_cli.log.schemas import TOPIC_EVAL, TOPIC_EXPERIENCE, TOPIC_PARTITION, TOPIC_STATS

OUT = Path(__file__).with_name("mpq-layout.json")

# each environment's headline result, against experiences
EVAL = list(dict.fromkeys(spec.headline for spec in R.ENVS.values()))
STATS = ["tuples", "prototypes", "leaves", "ruptures", "merges"]


def plot(topic: str, fields: list[str]) -> fl.PlotPanel:
    """One plot of ``topic``'s ``fields``, x = the experience index."""
    return fl.PlotPanel(config=fl.PlotConfig(
        paths=[fl.PlotSeries(value=f"{topic}.{name}", label=name, enabled=True,
                             timestamp_method="receiveTime") for name in fields],
        x_axis_val="custom", x_axis_path=fl.PlotXAxisPath(value=f"{topic}.index", enabled=True),
        x_axis_label="experiences", show_legend=True))


def config(panel: fl.BasePanel, title: str) -> dict:
    """A panel's settings as the app stores them, with its title."""
    return {**json.loads(panel.to_json())["config"], "foxglove.panelTitle": title}


def layout() -> dict:
    centre = DISPLAY_SIZE / 2
    partition = fl.ThreeDeePanel(config=fl.ThreeDeeConfig(
        follow_tf=FRAME_ID, fixed_frame=FRAME_ID, follow_mode="follow-pose",
        topics={TOPIC_PARTITION: fl.BaseRendererSceneUpdateTopicSettings(visible=True)},
        camera_state=fl.ThreeDeeCameraState(  # straight down on the domain's square
            perspective=False, phi=0.0, theta_offset=0.0, distance=2.2 * DISPLAY_SIZE,
            target=(centre, centre, 0.0), target_offset=(0.0, 0.0, 0.0),
            target_orientation=(0.0, 0.0, 0.0, 1.0), fovy=45.0, near=0.5, far=5000.0)))
    panels = {
        "3D!partition": config(partition, "partition (x, y: the plane's two dimensions)"),
        "Plot!eval": config(plot(TOPIC_EVAL, EVAL), "evaluations"),
        "Plot!stats": config(plot(TOPIC_STATS, STATS), "approximator"),
        "RawMessages!experience": config(fl.RawMessagesPanel(
            config=fl.RawMessagesConfig(topic_path=TOPIC_EXPERIENCE)), "experiences"),
    }
    return {
        "configById": panels, "globalVariables": {}, "userNodes": {},
        "playbackConfig": {"speed": 1},
        "layout": {"direction": "row", "splitPercentage": 60, "first": "3D!partition",
                   "second": {"direction": "column", "splitPercentage": 33,
                              "first": "Plot!eval",
                              "second": {"direction": "column", "first": "Plot!stats",
                                         "second": "RawMessages!experience"}}},
    }


if __name__ == "__main__":
    text = json.dumps(layout(), indent=2, sort_keys=True) + "\n"
    OUT.write_text(text)
    print(f"wrote {OUT.name} ({len(text):,} bytes)")
