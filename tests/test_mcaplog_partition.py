"""``/approx/partition`` (mpq_cli/log/partition.py): real runs' partitions are Foxglove
SceneUpdates by Foxglove's own published schema, their cubes tile the plane they show, and
both writers write the same file."""

from __future__ import annotations

import json
from importlib import resources
from itertools import combinations

import jsonschema
import numpy as np
import pytest
from mcap.reader import make_reader

from mpq_cli.log import SCHEMAS, TOPIC_PARTITION, TOPIC_SNAPSHOT, ProcessRunLog, RunLog
from mpq_cli.log.partition import DISPLAY_SIZE, ENTITY_ID, FRAME_ID, VIRIDIS, partition_update

VENDORED = json.loads((resources.files("mpq_cli.log") / "foxglove_schemas"
                       / "SceneUpdate.json").read_text())


def _validator() -> jsonschema.protocols.Validator:
    cls = jsonschema.validators.validator_for(VENDORED)  # by its $schema (none: the latest)
    cls.check_schema(VENDORED)
    return cls(VENDORED)


def _run(compose_run, tmp_path, env, approx, *more):
    """A short run's partition messages, with the schema record of their channel."""
    from mpq_cli import registry as R
    from mpq_cli.runner import run

    run(compose_run(f"env={env}", f"approx={approx}", *R.ENVS[env].smoke,
                    *R.APPROXES[approx].smoke, *more, "logger.progress=off",
                    "logger.time_source=index"), tmp_path / "r")
    schemas, out = set(), []
    with open(tmp_path / "r" / "run.mcap", "rb") as fh:
        for schema, _, message in make_reader(fh).iter_messages(topics=[TOPIC_PARTITION]):
            schemas.add((schema.name, schema.encoding, schema.data))
            out.append((message.log_time, json.loads(message.data)))
    return schemas, out


def _cubes(update):
    """The leaves' cubes as (x0, y0, x1, y1) rows."""
    rows = []
    for e in update["entities"]:
        if e["id"] == ENTITY_ID:
            continue
        (c,) = e["cubes"]
        p, s = c["pose"]["position"], c["size"]
        rows.append((p["x"] - s["x"] / 2, p["y"] - s["y"] / 2,
                     p["x"] + s["x"] / 2, p["y"] + s["y"] / 2))
    return np.array(rows)


def _tiles(update):
    """The cubes cover [0, DISPLAY_SIZE]^2 exactly once: their areas add up to the square's
    and no two overlap."""
    r = _cubes(update)
    assert r[:, :2].min() == pytest.approx(0) and r[:, 2:].max() == pytest.approx(DISPLAY_SIZE)
    area = ((r[:, 2] - r[:, 0]) * (r[:, 3] - r[:, 1])).sum()
    assert area == pytest.approx(DISPLAY_SIZE ** 2, rel=1e-9)
    tol = 1e-9 * DISPLAY_SIZE
    for a, b in combinations(r, 2):
        overlap = (min(a[2], b[2]) - max(a[0], b[0]), min(a[3], b[3]) - max(a[1], b[1]))
        assert not (overlap[0] > tol and overlap[1] > tol), (a, b)


@pytest.mark.parametrize(("env", "approx", "more"), [
    ("seller", "moving", ("agent.experiences=3000",)),
    ("pendulum", "moving", ()),  # 3-D: the slice through the greedy action
    ("gridworld", "batch", ()),  # the regression tree's leaves, valued
])
def test_a_real_runs_partitions_are_foxglove_scene_updates_that_tile_the_plane(
        compose_run, tmp_path, env, approx, more):
    schemas, got = _run(compose_run, tmp_path, env, approx, *more)
    assert got, "no partition logged"
    assert len(schemas) == 1
    ((name, encoding, data),) = schemas
    assert (name, encoding) == ("foxglove.SceneUpdate", "jsonschema")
    assert json.loads(data) == VENDORED  # Foxglove's published schema, not ours
    validator = _validator()
    for log_time, update in got:
        errors = [e.message for e in validator.iter_errors(update)]
        assert not errors, errors[:3]
        stamp = update["entities"][0]["timestamp"]
        assert stamp["sec"] * 10**9 + stamp["nsec"] == log_time
        assert {e["frame_id"] for e in update["entities"]} == {FRAME_ID}
        meta = {m["key"]: m["value"] for m in update["entities"][0]["metadata"]}
        assert ("slice" in meta) == (env == "pendulum")
        _tiles(update)
    if env == "pendulum":
        assert set(json.loads(meta["slice"])) == {"action"}  # the greedy action's value


def test_the_tiling_check_fails_on_an_overlap(compose_run, tmp_path):
    """The check above can fail: a leaf drawn twice, or one left out."""
    _, got = _run(compose_run, tmp_path, "seller", "moving", "agent.experiences=500")
    update = got[-1][1]
    twice = {**update, "entities": update["entities"] + update["entities"][-1:]}
    with pytest.raises(AssertionError):
        _tiles(twice)
    with pytest.raises(AssertionError):
        _tiles({**update, "entities": update["entities"][:-1]})


def _snapshot():
    """A real Moving Prototypes snapshot of the seller's domain after some learning."""
    from mpq_cli.approx.moving import MovingConfig, MovingPrototypes
    from mpq_cli.domain import Dim, Domain

    domain = Domain(state=[Dim("competitor_price", 0, 100, 1)],
                    action=[Dim("price", 0, 100, 1)])
    agent = MovingPrototypes(domain, MovingConfig(capacity=100), alpha=0.5, gamma=0.7)
    rng = np.random.default_rng(0)
    for _ in range(300):
        s, a = rng.integers(0, 101, 2)
        agent.learn(state=[s], action=[a], reward=float(a * (100 - a)),
                    next_state=[min(s, a)], terminal=False)
    return agent.snapshot()


def test_a_leaf_knows_its_box_value_and_prototypes():
    snap = {**_snapshot(), "index": 7}
    update = partition_update(snap, 7)
    leaves = [e for e in update["entities"] if e["id"] != ENTITY_ID]
    assert len(leaves) == len(snap["leaves"])
    protos = np.array([p["point"] for p in snap["prototypes"]])
    for e in leaves:
        meta = {m["key"]: m["value"] for m in e["metadata"]}
        lo, hi = np.array(json.loads(meta["low"])), np.array(json.loads(meta["high"]))
        inside = ((protos >= lo) & (protos <= hi)).all(axis=1).sum()
        assert int(meta["prototypes"]) == inside >= 4  # its corners at least
    values = [float(m["value"]) for e in leaves for m in e["metadata"] if m["key"] == "value"]
    colours = {json.dumps(e["cubes"][0]["color"]) for e in leaves}
    assert len(colours) > 1 and min(values) < max(values)
    assert partition_update({"approx": "table", "index": 0}, 0) is None  # no leaf boxes


def _messages(path):
    with open(path, "rb") as fh:
        return [(c.topic, s.name, s.data, m.log_time, m.data)
                for s, c, m in make_reader(fh).iter_messages(log_time_order=False)]


def test_both_writers_write_the_same_partition_bytes(tmp_path):
    snap = _snapshot()
    got = []
    for writer in (RunLog, ProcessRunLog):
        path = tmp_path / f"{writer.__name__}.mcap"
        with writer(path, time_source="index") as log:
            log.snapshot(5, snap)
            log.snapshot(9, snap)
        got.append(_messages(path))
    assert [m[0] for m in got[0]] == [TOPIC_SNAPSHOT, TOPIC_PARTITION] * 2
    assert [m[3] for m in got[0]] == [5, 5, 9, 9]
    assert got[1] == got[0]


def test_the_colours_are_matplotlibs_viridis():
    import matplotlib

    cmap = matplotlib.colormaps["viridis"]
    for t, rgb in zip(np.linspace(0, 1, len(VIRIDIS)), VIRIDIS, strict=True):
        assert np.allclose(cmap(t)[:3], rgb, atol=1e-6)


def test_the_topic_is_registered_with_foxglove_s_schema():
    assert SCHEMAS[TOPIC_PARTITION] == ("foxglove.SceneUpdate", VENDORED)
