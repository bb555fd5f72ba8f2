"""Rebuilds ``partition_seller.png`` beside this file (README "Watch it learn"): the last
``/approx/partition`` message of a seller run with Moving Prototypes (defaults, seed 0),
drawn with matplotlib from the message alone, as Foxglove's 3D panel shows it from above.

    python docs/figures/partition_seller.py      # about 5 s
"""

from __future__ import annotations

import json
import subprocess
import sys
import tempfile
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
from matplotlib.colors import LinearSegmentedColormap, Normalize  # noqa: E402
from matplotlib.patches import Rectangle  # noqa: E402

from mpq_cli.log import TOPIC_PARTITION, read_messages  # noqa: E402
from mpq_cli.log.partition import DISPLAY_SIZE, ENTITY_ID, VIRIDIS  # noqa: E402

OUT = Path(__file__).with_name("partition_seller.png")


def last_partition(run_dir: Path) -> dict:
    subprocess.run([sys.executable, "-m", "mpq_cli", "run", "env=seller", "approx=moving",
                    "seed=0", "logger.time_source=index", "logger.progress=off",
                    f"hydra.run.dir={run_dir}"], check=True)
    messages, problem = read_messages(run_dir / "run.mcap", {TOPIC_PARTITION})
    if problem:
        raise SystemExit(f"{run_dir / 'run.mcap'}: {problem}")
    return messages[TOPIC_PARTITION][-1]


def draw(update: dict, out: Path) -> None:
    head = next(e for e in update["entities"] if e["id"] == ENTITY_ID)
    meta = {m["key"]: m["value"] for m in head["metadata"]}
    (x0, x1), (y0, y1) = json.loads(meta["x_range"]), json.loads(meta["y_range"])
    fig, ax = plt.subplots(figsize=(5.2, 4.4), dpi=100)
    for e in update["entities"]:
        for cube in e["cubes"]:
            p, s, c = cube["pose"]["position"], cube["size"], cube["color"]
            ax.add_patch(Rectangle((p["x"] - s["x"] / 2, p["y"] - s["y"] / 2), s["x"], s["y"],
                                   facecolor=(c["r"], c["g"], c["b"]), edgecolor="black",
                                   linewidth=0.3))
    ax.set_xlim(0, DISPLAY_SIZE)
    ax.set_ylim(0, DISPLAY_SIZE)
    ax.set_aspect("equal")
    ticks = [0, DISPLAY_SIZE / 2, DISPLAY_SIZE]  # back to the domain's own units
    ax.set_xticks(ticks, [f"{x0 + t / DISPLAY_SIZE * (x1 - x0):g}" for t in ticks])
    ax.set_yticks(ticks, [f"{y0 + t / DISPLAY_SIZE * (y1 - y0):g}" for t in ticks])
    ax.set_xlabel(meta["x"])
    ax.set_ylabel(meta["y"])
    leaves = len(update["entities"]) - 1
    ax.set_title(f"/approx/partition after {int(meta['index']):,} experiences: {leaves} leaves",
                 fontsize=9)
    vmin, vmax = json.loads(meta["value_range"])
    cmap = LinearSegmentedColormap.from_list("viridis9", VIRIDIS)
    bar = fig.colorbar(plt.cm.ScalarMappable(Normalize(vmin, vmax), cmap), ax=ax, shrink=0.85)
    bar.set_label("leaf value (mean of its corners)")
    fig.tight_layout()
    fig.savefig(out)
    plt.close(fig)


if __name__ == "__main__":
    with tempfile.TemporaryDirectory() as tmp:
        draw(last_partition(Path(tmp) / "run"), OUT)
    print(f"wrote {OUT.name} ({OUT.stat().st_size / 1024:.0f} KB)")
