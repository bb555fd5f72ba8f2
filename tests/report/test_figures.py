"""The report's figures, made from a small set of real runs (made once per module)."""

from __future__ import annotations

import json
import shutil
import xml.etree.ElementTree as ET
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from mpq_cli.approx.prototype_tree import THESIS_RULES, PrototypeTree
from mpq_cli.domain import Dim, Domain
from mpq_cli.report import figures as F
from mpq_cli.report import snapshot as S
from mpq_cli.report.catalog import make_figures
from mpq_cli.report.kit import PLOTTED_COLUMNS, Figure
from mpq_cli.report.runs import load_runs
from mpq_cli.report.stats import mean_ci

PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"

SELLER = ["env=seller", "agent.experiences=300", "protocol.eval_every=100",
          "logger.snapshot_every=100"]
RUNS = {
    "seller_moving_s0": [*SELLER, "approx=moving", "seed=0"],
    "seller_moving_s1": [*SELLER, "approx=moving", "seed=1"],
    "seller_table_s0": [*SELLER, "approx=table", "seed=0"],
    "seller_table_s1": [*SELLER, "approx=table", "seed=1"],
    "pendulum_moving_s0": ["env=pendulum", "approx=moving", "seed=0", "agent.experiences=216",
                           "protocol.eval_episodes=2", "protocol.eval_cap=50"],
    "worm_moving_s0": ["env=worm", "approx=moving", "seed=0", "agent.experiences=20",
                       "protocol.eval_every=10", "protocol.eval_steps=5",
                       "protocol.eval_headings=1", "env.substeps_per_cycle=10"],
}
EXPECTED = {
    "learning_curves_seller", "tuples_seller", "q_function_seller",
    "learning_curves_pendulum_big", "tuples_pendulum_big", "q_function_pendulum_big",
    "learning_curves_worm", "tuples_worm", "q_function_worm", "trajectories_worm",
}


@pytest.fixture(scope="module")
def runs_dir(tmp_path_factory: pytest.TempPathFactory) -> Path:
    from hydra import compose, initialize_config_dir

    from mpq_cli.app import CONF_DIR
    from mpq_cli.config import register
    from mpq_cli.runner import run

    root = tmp_path_factory.mktemp("figure_runs")
    register()
    with initialize_config_dir(config_dir=str(CONF_DIR), version_base="1.3",
                               job_name="test_figures"):
        for name, overrides in RUNS.items():
            run(compose("config", overrides=[*overrides, "logger.progress=off"]), root / name)
    return root


def _copy(runs_dir: Path, dest: Path, names: list[str] | None = None) -> Path:
    for name in names or list(RUNS):
        shutil.copytree(runs_dir / name, dest / name)
    return dest


def _reseed(run: Path, seed: int) -> None:
    path = run / "summary.json"
    summary = json.loads(path.read_text())
    summary["seed"] = seed
    path.write_text(json.dumps(summary))


def _check_files(fig: Figure, out: Path) -> None:
    from matplotlib.image import imread

    png, svg, csv = (out / f"{fig.name}.{ext}" for ext in ("png", "svg", "csv"))
    assert fig.files == [png, svg, csv]
    data = pd.read_csv(csv)
    assert list(data.columns[:len(PLOTTED_COLUMNS)]) == list(PLOTTED_COLUMNS) and len(data)
    assert png.read_bytes()[:8] == PNG_SIGNATURE
    image = imread(png)
    assert image.ndim == 3 and image.shape[0] > 100 and image.shape[1] > 100
    root = ET.parse(svg).getroot()
    assert root.tag.rsplit("}", 1)[-1] == "svg"


# --------------------------------------------------------------------------------- figures
def test_every_figure_is_written_as_png_and_svg(runs_dir: Path, tmp_path: Path) -> None:
    runs, problems = load_runs(runs_dir)
    assert problems == [] and len(runs) == len(RUNS)
    out = tmp_path / "figures"
    figures, problems = make_figures(runs, out)
    assert problems == []
    assert {f.name for f in figures} == EXPECTED
    for fig in figures:
        assert fig.title and fig.caption
        _check_files(fig, out)
    assert sorted(p.name for p in out.iterdir()) == sorted(
        f"{n}.{ext}" for n in EXPECTED for ext in ("png", "svg", "csv"))
    by_name = {f.name: f for f in figures}
    assert "carries its last evaluation forward" in by_name["learning_curves_pendulum_big"].caption
    assert "95% bootstrap interval" in by_name["learning_curves_seller"].caption
    assert "seed 0" in by_name["q_function_seller"].caption
    assert "the true Q* of value iteration" in by_name["q_function_seller"].caption
    assert "true Q*" not in by_name["q_function_pendulum_big"].caption
    assert "max over the 3 actions" in by_name["q_function_pendulum_big"].caption


def test_the_seller_heat_map_puts_q_star_beside_the_learned_q(runs_dir: Path,
                                                              tmp_path: Path) -> None:
    from mpq_cli.envs.seller import optimal_q
    from mpq_cli.envs.seller_market import SellerMarket
    from mpq_cli.report.figures import _oracle_q, _scale
    from mpq_cli.report.snapshot import plane_axes

    runs, _ = load_runs(_copy(runs_dir, tmp_path / "runs", ["seller_moving_s0",
                                                            "pendulum_moving_s0"]))
    seller, pendulum = sorted(runs, key=lambda r: r.env, reverse=True)
    snap = F.read_messages(seller.mcap, {"/approx/snapshot"})[0]["/approx/snapshot"][-1]
    q = S.q_from_snapshot(snap)
    axes = plane_axes(q)
    assert axes is not None
    got = _oracle_q(seller, q, axes)
    want = optimal_q(SellerMarket(), 0.7)
    assert got is not None and got.shape == (101, 101)
    np.testing.assert_allclose(got, want)
    # one colour range covers both, so equal colours mean equal values
    learned = q.grid(axes)
    lo, hi = _scale(got, learned)
    assert lo == min(got.min(), learned.min()) and hi == max(got.max(), learned.max())
    seller.config["agent"]["gamma"] = 1.0  # no infinite-horizon Q* to draw
    assert _oracle_q(seller, q, axes) is None
    psnap = F.read_messages(pendulum.mcap, {"/approx/snapshot"})[0]["/approx/snapshot"][-1]
    pq = S.q_from_snapshot(psnap)
    paxes = plane_axes(pq)
    assert paxes is not None and _oracle_q(pendulum, pq, paxes) is None


def test_no_runs_no_figures(tmp_path: Path) -> None:
    assert make_figures([], tmp_path / "out") == ([], [])
    assert not (tmp_path / "out").exists()


def test_damaged_logs_are_problems_and_other_figures_still_made(runs_dir: Path,
                                                                tmp_path: Path) -> None:
    kept = [n for n in RUNS if not n.startswith("pendulum")]
    root = _copy(runs_dir, tmp_path / "runs", kept)
    truncated = root / "seller_moving_s0"
    mcap = truncated / "run.mcap"
    data = mcap.read_bytes()
    mcap.write_bytes(data[: int(len(data) * 0.4)])
    missing = root / "worm_moving_s0"
    (missing / "run.mcap").unlink()

    runs, problems = load_runs(root)
    assert problems == [] and len(runs) == len(kept)  # summary.json is intact in both
    out = tmp_path / "figures"
    figures, problems = make_figures(runs, out)

    by_path: dict[Path, list[str]] = {}
    for p in problems:
        by_path.setdefault(p.path, []).append(p.reason)
    assert set(by_path) == {truncated, missing}
    assert any("unreadable" in r and "tuples_seller" in r and "q_function_seller" in r
               for r in by_path[truncated])
    assert any("no run.mcap" in r and "trajectories_worm" in r for r in by_path[missing])

    names = {f.name for f in figures}
    # the worm's only run has no log: its MCAP figures are not made, its learning curve is
    assert names == {n for n in EXPECTED if not n.endswith("pendulum_big")} - {
        "tuples_worm", "q_function_worm", "trajectories_worm"}
    for fig in figures:
        _check_files(fig, out)
    q_seller = next(f for f in figures if f.name == "q_function_seller")
    assert "seed 1" in q_seller.caption  # the next seed stood in


def test_a_log_without_snapshots_is_a_problem(runs_dir: Path, tmp_path: Path,
                                              monkeypatch: pytest.MonkeyPatch) -> None:
    root = _copy(runs_dir, tmp_path / "runs", ["worm_moving_s0"])
    real = F.read_messages

    def without_snapshots(path: Path, topics: set[str]):  # type: ignore[no-untyped-def]
        msgs, err = real(path, topics)
        return {t: ([] if t == F.TOPIC_SNAPSHOT else v) for t, v in msgs.items()}, err

    monkeypatch.setattr(F, "read_messages", without_snapshots)
    runs, _ = load_runs(root)
    figures, problems = make_figures(runs, tmp_path / "figures")
    assert {f.name for f in figures} == {"learning_curves_worm", "tuples_worm",
                                         "trajectories_worm"}
    assert [p.path for p in problems] == [root / "worm_moving_s0"]
    assert "no Moving Prototypes snapshot" in problems[0].reason


def test_mcap_reads_are_bounded_per_series(runs_dir: Path, tmp_path: Path,
                                           monkeypatch: pytest.MonkeyPatch) -> None:
    root = tmp_path / "runs"
    for seed in range(7):
        shutil.copytree(runs_dir / "seller_moving_s0", root / f"copy_{6 - seed}")
        _reseed(root / f"copy_{6 - seed}", seed)
    read: list[Path] = []
    real = F.read_messages

    def counting(path: Path, topics: set[str]):  # type: ignore[no-untyped-def]
        read.append(path.parent)
        return real(path, topics)

    monkeypatch.setattr(F, "read_messages", counting)
    runs, _ = load_runs(root)
    figures, problems = make_figures(runs, tmp_path / "figures")
    assert problems == []
    assert {f.name for f in figures} == {"learning_curves_seller", "tuples_seller",
                                         "q_function_seller"}
    lowest = {root / f"copy_{6 - seed}" for seed in range(F.MAX_MCAP_RUNS)}
    assert set(read) == lowest
    assert "uniform sampling (7 seeds)" in (
        tmp_path / "figures" / "learning_curves_seller.svg").read_text()
    assert "seed 0" in next(f for f in figures if f.name == "q_function_seller").caption


def test_series_split_by_configuration(runs_dir: Path, tmp_path: Path) -> None:
    runs, _ = load_runs(_copy(runs_dir, tmp_path / "runs",
                              ["seller_moving_s0", "seller_moving_s1"]))
    runs[1].config["approx"]["capacity"] = 300
    series = F._series(runs)
    # one method: the labels say what differs, in words
    assert [s.label for s in series] == ["capacity 300", "capacity 400"]
    assert len({s.colour for s in series}) == 2  # two shades of the method's colour
    assert [len(s.runs) for s in series] == [1, 1]


def test_series_split_by_sampling_protocol(runs_dir: Path, tmp_path: Path) -> None:
    runs, _ = load_runs(_copy(runs_dir, tmp_path / "runs",
                              ["seller_moving_s0", "seller_moving_s1"]))
    runs[1].config["protocol"]["sampling"] = "price_sweep"
    series = F._series(runs)
    assert [s.label for s in series] == ["price_sweep sampling", "uniform sampling"]
    paneled = F._series(runs, ("protocol.sampling",))
    assert [(s.label, s.panel) for s in paneled] == [
        ("Moving Prototypes", "price_sweep sampling"), ("Moving Prototypes", "uniform sampling")]
    assert paneled[0].colour == paneled[1].colour  # one configuration, one look


def test_table_4_2_batch_runs_get_figures_of_their_own() -> None:
    from mpq_cli.report.runs import Run

    def seller(label: str | None) -> Run:
        return Run(Path("/runs") / str(label), {"env": "seller", "approx": "batch", "seed": 0,
                                                 "experiment": label}, {})
    assert F.group_of(seller("table4_1")) == F.group_of(seller(None)) == ("seller", "seller")
    assert F.group_of(seller("table4_2"))[0] == F.group_of(seller("table4_2_grid"))[0] == \
        "seller_table4_2"


# ---------------------------------------------------------------------------- statistics
def test_mean_curve_carries_the_last_value_forward() -> None:
    c = F.mean_curve([[(100, 1.0), (200, 2.0), (300, 3.0)],
                      [(100, 3.0), (200, 4.0)],  # stopped early: 4.0 carried to 300
                      [(200, 6.0)]])  # first evaluated at 200: not counted at 100
    assert c.x.tolist() == [100, 200, 300]
    assert c.n.tolist() == [2, 3, 3]
    assert c.mean.tolist() == pytest.approx([2.0, 4.0, 13 / 3])
    # two seeds draw no band; three get the tables' own interval, within the values' range
    assert np.isnan(c.lo[0]) and np.isnan(c.hi[0])
    for k, values in ((1, [2.0, 4.0, 6.0]), (2, [3.0, 4.0, 6.0])):
        _, low, high = mean_ci(values)
        assert (c.lo[k], c.hi[k]) == (low, high)
        assert min(values) <= c.lo[k] < c.mean[k] < c.hi[k] <= max(values)


def test_mean_curve_bands_are_the_tables_bootstrap_at_every_x() -> None:
    rng = np.random.default_rng(3)
    seeds = [[(float(x), float(rng.uniform())) for x in range(0, 500, 50)] for _ in range(6)]
    seeds.append([(200.0, 0.5), (450.0, 0.25)])  # joins late: another set of seeds there
    c = F.mean_curve(seeds)
    for k, x in enumerate(c.x):
        values = [next(y for sx, y in reversed(s) if sx <= x) for s in seeds if s[0][0] <= x]
        mean, low, high = mean_ci(values)
        assert c.n[k] == len(values) and c.mean[k] == pytest.approx(mean)
        assert (c.lo[k], c.hi[k]) == pytest.approx((low, high))
    flat = F.mean_curve([[(1, 0.5)], [(1, 0.5)], [(1, 0.5)]])  # equal seeds: zero width
    assert (flat.lo[0], flat.hi[0]) == (0.5, 0.5)


def test_mean_curve_one_seed_has_no_band() -> None:
    c = F.mean_curve([[(10, 1.0), (20, 0.5)]])
    assert c.mean.tolist() == [1.0, 0.5]
    assert np.all(np.isnan(c.lo)) and np.all(np.isnan(c.hi))
    assert F.mean_curve([]).x.size == 0


# -------------------------------------------------------------------------- reconstruction
def _trained(domain: Domain, capacity: int, seed: int, n: int = 400) -> PrototypeTree:
    tree = PrototypeTree(domain, THESIS_RULES, capacity=capacity, merging_threshold=0.05)
    rng = np.random.default_rng(seed)
    lows, highs = domain.lows(), domain.lows() + (np.array(domain.shape) - 1) * domain.resolutions()
    for _ in range(n):
        p = rng.uniform(lows, highs)
        tree.write(p, float(np.sin(p.sum()) * 10 + rng.normal()))
    tree.check()
    assert tree.n_leaves > 10
    return tree


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_reconstruction_equals_the_tree_2d(seed: int) -> None:
    domain = Domain([Dim("s", 0.0, 30.0, 1.0)], [Dim("a", -2.0, 2.0, 0.25)])
    tree = _trained(domain, capacity=80, seed=seed)
    snap = json.loads(json.dumps(tree.snapshot()))  # as it comes out of run.mcap
    q = S.q_from_snapshot(snap)
    assert q.shape == domain.shape and len(q.leaf_lo) == tree.n_leaves
    np.testing.assert_array_equal(q.grid(), tree.grid_values())
    axes = [np.array([0, 3, 7, 29, 30]), np.array([0, 1, 15, 16])]
    np.testing.assert_array_equal(q.grid(axes), tree.grid_values()[np.ix_(*axes)])
    for i in axes[0]:
        for j in axes[1]:
            assert q.grid([np.array([i]), np.array([j])])[0, 0] == tree.value(
                (domain.state[0].coord(int(i)), domain.action[0].coord(int(j))))


def test_reconstruction_equals_the_tree_with_actions() -> None:
    domain = Domain([Dim("angle", -1.0, 1.0, 0.1), Dim("velocity", -3.0, 3.0, 0.25)],
                    [Dim("action", 0, 2, 1)])
    tree = _trained(domain, capacity=150, seed=3, n=600)
    q = S.q_from_snapshot(json.loads(json.dumps(tree.snapshot())))
    full = q.grid()
    np.testing.assert_array_equal(full, tree.grid_values())
    axes = S.plane_axes(q)
    assert axes is not None and [len(a) for a in axes] == [21, 25, 3]
    best = full.max(axis=2)
    for i in (0, 5, 20):
        for j in (0, 12, 24):
            state = (domain.state[0].coord(i), domain.state[1].coord(j))
            assert best[i, j] == tree.max_over_actions(state)[1]


def test_heat_map_grid_is_subsampled_to_at_most_grid_max() -> None:
    domain = Domain([Dim("x", 0.0, 500.0, 1.0)], [Dim("y", 0.0, 10.0, 1.0)])
    tree = _trained(domain, capacity=40, seed=4, n=100)
    q = S.q_from_snapshot(tree.snapshot())
    axes = S.plane_axes(q)
    assert axes is not None
    assert len(axes[0]) <= S.GRID_MAX and axes[0][0] == 0 and axes[0][-1] == 500
    assert axes[1].tolist() == list(range(11))
    np.testing.assert_array_equal(q.grid(axes), tree.grid_values()[np.ix_(*axes)])


def test_malformed_snapshots_are_value_errors() -> None:
    domain = Domain([Dim("s", 0.0, 4.0, 1.0)], [Dim("a", 0.0, 4.0, 1.0)])
    tree = _trained(domain, capacity=20, seed=5, n=60)
    good = json.loads(json.dumps(tree.snapshot()))
    q = S.q_from_snapshot(good)
    np.testing.assert_array_equal(q.grid(), tree.grid_values())
    no_corner = json.loads(json.dumps(good))
    no_corner["prototypes"] = [p for p in no_corner["prototypes"]
                               if p["point"] != [0.0, 0.0]]
    bad = [{}, {"dims": []}, {**good, "leaves": "x"}, {**good, "prototypes": [{"point": 1}]},
           {**good, "leaves": [{"low": [0.0, 0.0], "high": [9.0, 9.0]}]}, no_corner]
    for snap in bad:
        with pytest.raises(ValueError):
            S.q_from_snapshot(snap)


def test_indexed_reading_is_mcaps_own(runs_dir):
    # the report reads a finished log through its chunk and message indexes; every topic,
    # alone and together, must come out as mcap's reader gives it, in file order
    from mcap.reader import make_reader

    from mpq_cli.log import TOPIC_EVAL, TOPIC_SNAPSHOT, TOPIC_STATS, read_messages

    for name in RUNS:
        path = runs_dir / name / "run.mcap"
        with open(path, "rb") as fh:
            reader = make_reader(fh)
            assert len(reader.get_summary().chunk_indexes) > 1 or name.startswith("worm")
            everything: dict[str, list] = {}
            for _, channel, message in reader.iter_messages(log_time_order=False):
                everything.setdefault(channel.topic, []).append(json.loads(message.data))
        for topics in ({TOPIC_STATS}, {TOPIC_EVAL, TOPIC_SNAPSHOT}, set(everything)):
            got, err = read_messages(path, topics)
            assert err is None
            assert got == {t: everything.get(t, []) for t in topics}


@pytest.mark.parametrize("which", ["x", "y"])
def test_a_log_axis_reads_as_plain_numbers_with_no_minor_labels(which) -> None:
    from matplotlib.backends.backend_agg import FigureCanvasAgg

    from mpq_cli.report.kit import log_axis, new_figure

    fig = new_figure(5.0, 3.0)
    ax = fig.add_subplot()
    values = [30.0, 45.0, 120.0, 900.0, 2400.0]
    ax.plot(values, values)
    log_axis(ax, which)
    FigureCanvasAgg(fig).draw()
    axis = ax.xaxis if which == "x" else ax.yaxis
    lo, hi = (ax.get_xlim() if which == "x" else ax.get_ylim())
    major = [t.get_text() for t, v in zip(axis.get_ticklabels(), axis.get_majorticklocs(),
                                          strict=True) if lo <= v <= hi]
    assert major and set(major) <= {"50", "100", "200", "500", "1,000", "2,000"}
    assert not any(t.get_text() for t in axis.get_ticklabels(minor=True))


def test_a_curve_identical_to_another_is_dashed_over_it_and_says_so(runs_dir: Path,
                                                                    tmp_path: Path) -> None:
    runs, _ = load_runs(_copy(runs_dir, tmp_path / "runs", ["worm_moving_s0"]))
    twin = tmp_path / "runs" / "worm_tiles_s0"  # the same history under another method
    shutil.copytree(runs_dir / "worm_moving_s0", twin)
    summary = json.loads((twin / "summary.json").read_text())
    (twin / "summary.json").write_text(json.dumps({**summary, "approx": "tiles"}))
    runs, _ = load_runs(tmp_path / "runs")
    fig = F._learning_curves("worm", "worm", "worm", F._series(runs), tmp_path, [])
    assert fig is not None
    data = pd.read_csv(tmp_path / "learning_curves_worm.csv")
    styles = dict(zip(data["method"], data["style"], strict=False))
    assert styles == {"moving": "solid", "tiles": "overlaid dashes"}
    assert "identical to Moving Prototypes" in (tmp_path / "learning_curves_worm.svg").read_text()


def test_the_partitions_figure_sets_two_structural_rules_side_by_side(runs_dir: Path,
                                                                     tmp_path: Path) -> None:
    from hydra import compose, initialize_config_dir

    from mpq_cli.app import CONF_DIR
    from mpq_cli.config import register
    from mpq_cli.runner import run

    root = _copy(runs_dir, tmp_path / "runs", ["seller_moving_s0", "seller_table_s0"])
    register()
    with initialize_config_dir(config_dir=str(CONF_DIR), version_base="1.3",
                               job_name="test_partitions"):
        run(compose("config", overrides=[*RUNS["seller_moving_s0"], "approx.rupture=placed",
                                         "logger.progress=off"]), root / "placed")
    runs, problems = load_runs(root)
    assert problems == []
    out = tmp_path / "figures"
    figures, problems = make_figures(runs, out)
    assert problems == []
    fig = {f.name: f for f in figures}["partitions_seller"]
    _check_files(fig, out)
    assert "true Q*" in fig.caption
    data = pd.read_csv(out / "partitions_seller.csv")
    # one panel per Moving Prototypes configuration (the table has no tree), each listing
    # every leaf of that run's last snapshot
    panels = sorted(data["panel"].unique())
    assert len(panels) == 2 and all("seed 0" in p for p in panels)
    assert any("placed" in p for p in panels)
    for run_name in ("seller_moving_s0", "placed"):
        snaps = [m for m in _snapshots(root / run_name)]
        q = S.q_from_snapshot(snaps[-1])
        leaves = {(float(a), float(b), float(c), float(e)) for a, b, c, e in zip(
            q.coords(0, q.leaf_lo[:, 0]), q.coords(1, q.leaf_lo[:, 1]),
            q.coords(0, q.leaf_hi[:, 0]), q.coords(1, q.leaf_hi[:, 1]), strict=True)}
        rows = data[data["panel"].str.contains("placed") == (run_name == "placed")]
        drawn = set(zip(rows["x"], rows["mean"], rows["x_high"], rows["y_high"], strict=True))
        assert drawn == leaves


def _snapshots(run: Path) -> list[dict]:
    from mpq_cli.log import TOPIC_SNAPSHOT, read_messages

    msgs, err = read_messages(run / "run.mcap", {TOPIC_SNAPSHOT})
    assert err is None
    return sorted((m for m in msgs[TOPIC_SNAPSHOT] if m.get("approx") == "moving"),
                  key=lambda m: m["index"])


def test_configurations_under_different_protocols_are_not_set_side_by_side(
        runs_dir: Path, tmp_path: Path) -> None:
    from hydra import compose, initialize_config_dir

    from mpq_cli.app import CONF_DIR
    from mpq_cli.config import register
    from mpq_cli.runner import run

    # one Moving Prototypes configuration per sampling protocol: each is its own panel, and
    # the partitions figure compares configurations within a panel only
    root = _copy(runs_dir, tmp_path / "runs", ["seller_moving_s0"])
    register()
    with initialize_config_dir(config_dir=str(CONF_DIR), version_base="1.3",
                               job_name="test_partitions_panels"):
        run(compose("config", overrides=[*RUNS["seller_moving_s0"],
                                         "protocol.sampling=price_sweep",
                                         "logger.progress=off"]), root / "sweep")
    runs, _ = load_runs(root)
    figures, problems = make_figures(runs, tmp_path / "figures")
    assert problems == []
    names = {f.name for f in figures}
    assert "q_function_seller" in names and "partitions_seller" not in names


def test_the_figures_drawn_in_forked_processes_are_the_ones_drawn_here(
        runs_dir: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    # with two cores the groups' figures are drawn in forked processes: the same files byte
    # for byte, the same figures in the same order, and the same problems (a damaged log)
    import sys

    from mpq_cli import workers
    from mpq_cli.report import figures as F

    if not sys.platform.startswith("linux"):
        pytest.skip("the figures are drawn in forked processes where fork is the default")
    kept = [n for n in RUNS if not n.startswith("pendulum")]
    root = _copy(runs_dir, tmp_path / "runs", kept)
    mcap = root / "seller_moving_s0" / "run.mcap"
    mcap.write_bytes(mcap.read_bytes()[: len(mcap.read_bytes()) * 2 // 5])
    runs, _ = load_runs(root)
    beside = F._drawn_beside
    forked = []
    monkeypatch.setattr(F, "_drawn_beside", lambda *a: forked.append(beside(*a)) or forked[-1])
    made = {}
    for cores in (1, 2):
        monkeypatch.setattr(workers, "usable_cores", lambda cores=cores: cores)
        out = tmp_path / f"on{cores}"
        figures, problems = F.group_figures(runs, out)
        made[cores] = ([(f.name, f.title, f.caption, [p.relative_to(out) for p in f.files])
                        for f in figures], [(p.path, p.reason) for p in problems],
                       {p.relative_to(out): p.read_bytes() for p in sorted(out.rglob("*"))})
    assert forked == [False, True]
    assert made[1][1] and any("unreadable" in reason for _, reason in made[1][1])
    assert made[1][0] == made[2][0] and made[1][1] == made[2][1]
    assert made[1][2].keys() == made[2][2].keys()
    for name, data in made[1][2].items():
        assert made[2][2][name] == data, name
