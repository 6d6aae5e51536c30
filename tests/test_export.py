"""scorbotctl export: MCAP read back with the mcap reader equals the recorded telemetry exactly;
CSV likewise; the channels carry JSON schemas; errors are named."""
from __future__ import annotations

import csv
import dataclasses
import io
import json
from pathlib import Path

import numpy as np
import pytest

from controller.arm import ArmConfig
from controller.factory import ControllersConfig
from controller.trajectory import point_to_point
from daemon import cli
from daemon.simulate import run_scenario
from daemon.telemetry import Run, load_run
from research.export import CHANNEL_GROUPS, ExportError, channels_of, csv_columns, export, read_mcap

ARM = ArmConfig()


@pytest.fixture(scope="module")
def run(tmp_path_factory: pytest.TempPathFactory) -> Run:
    traj = point_to_point((0.0, 0.4, -0.9), (0.2, 0.5, -1.0), ARM.limits, name="hop", speed_fraction=0.8,
                          settle_s=0.2)
    res = run_scenario(traj, "dhp", arm=ARM, controllers=ControllersConfig(), seed=2, realism=True,
                       run_root=tmp_path_factory.mktemp("runs"))
    return load_run(res.run_dir)


def assert_same(a: np.ndarray, b: np.ndarray, what: str) -> None:
    a, b = np.asarray(a), np.asarray(b)
    assert a.shape == b.shape, what
    if a.dtype.kind == "f":
        assert np.array_equal(a, b, equal_nan=True), what          # bit-for-bit, NaN where NaN
    else:
        assert np.array_equal(a, b), what


def test_mcap_round_trips_every_field_exactly(run, tmp_path):
    path = export(run, tmp_path / "run.mcap", "mcap")
    topics, meta = read_mcap(path)
    channels = channels_of(run)
    assert set(topics) == set(channels)
    assert {"/scorbot/joints/measured", "/scorbot/errors", "/scorbot/control", "/scorbot/weights"} <= set(topics)
    for topic, fields in channels.items():
        assert_same(topics[topic]["t_s"], run.data["t_s"], f"{topic} t_s")
        for f in fields:
            assert_same(topics[topic][f].astype(run.data[f].dtype), run.data[f], f"{topic} {f}")
    covered = {f for fields in channels.values() for f in fields}
    assert covered | {"t_s"} == set(run.data)                          # every field exported once
    assert meta["scorbot.header"]["controller"] == "dhp" and meta["scorbot.result"]["end_reason"] == "finished"


def test_each_channel_has_a_json_schema_that_its_messages_follow(run, tmp_path):
    from mcap.reader import make_reader

    path = export(run, tmp_path / "run.mcap", "mcap")
    with path.open("rb") as fh:
        reader = make_reader(fh)
        summary = reader.get_summary()
        assert summary is not None
        assert {c.message_encoding for c in summary.channels.values()} == {"json"}
        assert {s.encoding for s in summary.schemas.values()} == {"jsonschema"}
        n = len(run.data["t_s"])
        assert all(summary.statistics.channel_message_counts[c] == n for c in summary.channels)
        for schema, channel, message in reader.iter_messages():
            doc, body = json.loads(schema.data), json.loads(message.data)
            assert set(body) == set(doc["required"]) == set(doc["properties"])
            for key, value in body.items():
                prop = doc["properties"][key]
                if prop.get("type") == "array":
                    assert len(value) == prop["minItems"] == prop["maxItems"]
            assert doc["title"] == channel.topic
            break
        log_times = [m.log_time for _, _, m in reader.iter_messages(topics=["/scorbot/errors"])]
    assert log_times == sorted(log_times) and log_times[-1] - log_times[0] == pytest.approx(
        (run.data["t_s"][-1] - run.data["t_s"][0]) * 1e9, abs=1)


def test_non_finite_values_survive_as_named_strings(run, tmp_path):
    data = {k: v.copy() for k, v in run.data.items()}
    data["actor_error"][0] = (np.nan, np.inf, -np.inf)
    odd = dataclasses.replace(run, data=data)
    topics, _ = read_mcap(export(odd, tmp_path / "odd.mcap", "mcap"))
    got = topics["/scorbot/learning"]["actor_error"].astype(float)
    assert np.isnan(got[0, 0]) and got[0, 1] == np.inf and got[0, 2] == -np.inf
    assert_same(got, data["actor_error"], "actor_error")


def test_csv_round_trips_exactly(run, tmp_path):
    path = export(run, tmp_path / "run.csv", "csv")
    with path.open() as fh:
        rows = list(csv.reader(fh))
    header, body = rows[0], rows[1:]
    cols = csv_columns(run.data)
    assert header == [c for c, _, _ in cols] and header[:5] == ["t_s", "cycle", "state", "phase", "q_1"]
    assert len(body) == len(run.data["t_s"])
    for j, (_, field, k) in enumerate(cols):
        want = run.data[field] if k is None else run.data[field][:, k]
        got = np.array([float(r[j]) for r in body]).astype(want.dtype)
        assert_same(got, want, header[j])


def test_cli_export_refuses_to_overwrite_and_names_bad_input(run, tmp_path):
    target = tmp_path / "x.mcap"
    out, err = io.StringIO(), io.StringIO()
    assert cli.main(["export", str(run.path), "--out", str(target), "--json"], out, err) == 0, err.getvalue()
    assert json.loads(out.getvalue())["data"]["records"] == len(run.data["t_s"]) and target.exists()
    first = target.read_bytes()
    err = io.StringIO()
    assert cli.main(["export", str(run.path), "--out", str(target)], io.StringIO(), err) == 2
    assert "exists; give another --out or --force" in err.getvalue() and target.read_bytes() == first
    assert cli.main(["export", str(run.path), "--out", str(target), "--force", "--format", "csv"],
                    io.StringIO(), io.StringIO()) == 0
    assert target.read_bytes().startswith(b"t_s,cycle,")
    err = io.StringIO()
    assert cli.main(["export", str(tmp_path), "--out", str(tmp_path / "y.mcap")], io.StringIO(), err) == 1
    assert "header.json" in err.getvalue()
    assert not list(tmp_path.glob(".*.part"))
    with pytest.raises(ExportError, match="one of mcap, csv"):
        export(run, tmp_path / "z", "parquet")
    empty = dataclasses.replace(run, data={k: v[:0] for k, v in run.data.items()})
    with pytest.raises(ExportError, match="no telemetry records"):
        export(empty, tmp_path / "z.mcap", "mcap")


def test_the_channel_groups_name_real_telemetry_fields():
    from daemon.telemetry import FIELDS

    grouped = [f for fields in CHANNEL_GROUPS.values() for f in fields]
    assert len(grouped) == len(set(grouped)) and set(grouped) | {"t_s"} == set(FIELDS)


def test_a_path_that_is_not_a_run_directory_is_named_without_asking_a_daemon(tmp_path):
    err = io.StringIO()
    assert cli.main(["export", str(tmp_path / "nope"), "--socket", str(tmp_path / "no.sock")], io.StringIO(), err) == 2
    assert "is not a run directory" in err.getvalue() and "scorbotd" not in err.getvalue()
