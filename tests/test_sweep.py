"""scorbotctl sweep: the spec checked before anything runs; a 2-worker local dask cluster runs a
small spec, an interrupted sweep resumes without redoing points, a failing point is a row."""
from __future__ import annotations

import io
import json
from pathlib import Path

import pytest

from config.files import shipped
from config.schema import ConfigError
from daemon import cli
from research.sweep import (CSV_NAME, INDEX_COLUMNS, PARQUET_NAME, PointTask, SweepError, columns_of, read_rows,
                            run_point, run_sweep)
from research.sweep_spec import load_spec, parse_spec
from support.hop import write_hop

#: 6 points: PD and DHP on two seeds, and DHP with a weight bound it breaks at once (fails).
SPEC = """\
format: 1
description: test sweep
scenario: hop.yaml
seeds: 0-1
points:
  - {controller: pd}
  - {controller: dhp}
  - {controller: dhp, controllers.dhp.weight_bound: 0.000001}
"""


@pytest.fixture()
def spec_file(tmp_path: Path) -> Path:
    write_hop(tmp_path)
    path = tmp_path / "spec.yaml"
    path.write_text(SPEC)
    return path


def test_the_spec_expands_to_points_with_their_configs(spec_file):
    spec = load_spec(spec_file)
    assert len(spec.points) == 6 and len({p.point_id for p in spec.points}) == 6
    assert [(p.controller, p.seed) for p in spec.points] == [("pd", 0), ("pd", 1), ("dhp", 0), ("dhp", 1),
                                                             ("dhp", 0), ("dhp", 1)]
    assert spec.points[4].controllers.dhp.weight_bound == 1e-6 and spec.points[2].controllers.dhp.weight_bound == 100
    assert spec.points[3].loop.seed == 1
    assert spec.swept_keys == ("controller", "controllers.dhp.weight_bound")
    assert load_spec(spec_file).points[3].point_id == spec.points[3].point_id        # stable across reads
    assert {p.settings["plant"] for p in spec.points} == {"nominal"}                # the deployment's plant


def test_the_plant_is_a_swept_key(tmp_path):
    write_hop(tmp_path)
    spec = parse_spec({"scenario": "hop.yaml", "grid": {"plant": ["nominal", "h1"]}}, source="s", base_dir=tmp_path)
    assert [p.plant.name for p in spec.points] == ["nominal", "h1"] and spec.swept_keys == ("plant",)
    assert spec.points[0].point_id != spec.points[1].point_id


@pytest.mark.parametrize(("change", "match"), [
    ({"grid": {"controllers.dhp.lerning_rate_actor": [[0.1, 0.1, 0.1]]}}, r"controllers\.dhp\.lerning_rate_actor.*unknown key"),
    ({"grid": {"controllers.pd.gains.k_d": [[1.2, 1.2, 2.5]]}}, r"controllers\.pd\.gains\.k_d\[2\] = 2\.5: out of range: > 0\.0 and < 2\.0"),
    ({"grid": {"loop.period_s": [0.5]}}, r"loop\.period_s = 0\.5: out of range"),
    ({"grid": {"loop.seed": [1]}}, "give the seeds under 'seeds'"),
    ({"grid": {"safety.x": [1]}}, "a setting key"),
    ({"base": {"controller": "lqr"}}, "one of dhp, pd, mnn"),
    ({"base": {"realism": "yes"}}, "realism = 'yes': true or false"),
    ({"grid": {"plant": ["nominal", "moon"]}}, "plant = 'moon': one of nominal, h1, rigid-body"),
    ({"seeds": "5-1"}, "not a range"),
    ({"grid": {"controller": []}}, "a non-empty list"),
    ({"colour": 1}, "colour = 1: unknown key"),
    ({"points": [{"controller": "pd"}, {"controller": "pd"}]}, "repeats an earlier one"),
])
def test_a_bad_spec_is_an_error_before_anything_runs(tmp_path, change, match):
    write_hop(tmp_path)
    data = {"format": 1, "scenario": "hop.yaml", "seeds": [0], **change}
    with pytest.raises(ConfigError, match=match):
        parse_spec(data, source=str(tmp_path / "s.yaml"), base_dir=tmp_path)


def test_the_cli_refuses_a_bad_spec_with_exit_2_and_runs_nothing(tmp_path):
    write_hop(tmp_path)
    bad = tmp_path / "bad.yaml"
    bad.write_text("scenario: hop.yaml\ngrid: {controllers.mnn.learning_rate_output: [8, -1]}\n")
    out, err = io.StringIO(), io.StringIO()
    code = cli.main(["sweep", str(bad), "--out", str(tmp_path / "o")], out, err)
    assert code == 2 and "controllers.mnn.learning_rate_output = -1.0: out of range: > 0.0" in err.getvalue()
    assert "point 2" in err.getvalue() and not (tmp_path / "o").exists()


def test_the_shipped_sweep_specs_are_valid():
    specs = sorted(shipped("sweeps").glob("*.yaml"))
    assert specs
    for path in specs:
        spec = load_spec(path)
        assert spec.points and spec.swept_keys and spec.description


@pytest.mark.slow
def test_two_workers_run_resume_after_an_interruption_and_record_a_failing_point(spec_file, tmp_path):
    spec = load_spec(spec_file)
    out = tmp_path / "out"
    first: list[str] = []

    def interrupt_after_two(row):
        first.append(row["point_id"])
        if len(first) == 2:
            raise KeyboardInterrupt        # as Ctrl-C while the results come in

    with pytest.raises(KeyboardInterrupt):
        run_sweep(spec, out, workers=2, on_row=interrupt_after_two)
    columns = columns_of(spec)
    kept = read_rows(out / CSV_NAME, columns)
    assert [r["point_id"] for r in kept] == first
    import pyarrow.parquet as pq

    assert pq.read_table(out / PARQUET_NAME).column("point_id").to_pylist() == first   # written on the way out
    csv_before = (out / CSV_NAME).read_text()

    second: list[str] = []
    seen = []
    outcome = run_sweep(spec, out, workers=2, on_row=lambda r: second.append(r["point_id"]),
                        progress=lambda done, total, failed: seen.append((done, total)))
    assert outcome.skipped == 2 and outcome.ran == 4 and outcome.total == 6
    assert not set(first) & set(second) and set(first) | set(second) == {p.point_id for p in spec.points}
    assert seen[0] == (2, 6) and seen[-1] == (6, 6)
    assert (out / CSV_NAME).read_text().startswith(csv_before)           # the first rows are untouched
    rows = {r["point_id"]: r for r in read_rows(out / CSV_NAME, columns)}
    assert len(rows) == 6
    for p in spec.points:
        r = rows[p.point_id]
        assert (r["controller"], r["seed"]) == (p.controller, p.seed)
        if p.controllers.dhp.weight_bound < 1 and p.controller == "dhp":
            assert "controller_diverged" in r["error"] and all(r[c] is None for c in INDEX_COLUMNS)
        else:
            assert r["error"] is None and all(r[c] > 0 for c in INDEX_COLUMNS) and r["wall_s"] > 0
    assert outcome.failed == sum(1 for p in spec.points[4:] if p.point_id in second)
    table = pq.read_table(out / PARQUET_NAME)
    assert table.num_rows == 6 and table.schema.field("e_max_1").type == "double"
    assert table.schema.field("seed").type == "int64"
    by_id = dict(zip(table.column("point_id").to_pylist(), table.column("e_max_3").to_pylist()))
    assert all(by_id[i] == rows[i]["e_max_3"] for i in rows)         # Parquet and CSV agree exactly
    assert {f.name for f in outcome.figures} == {"summary-controller.png", "summary-controllers.dhp.weight_bound.png"}
    # a third run has nothing to do; a point run in this process gives the cluster's numbers
    again = run_sweep(spec, out, workers=0)
    assert (again.skipped, again.ran) == (6, 0)
    direct = run_point(PointTask(spec.points[3], spec.trajectory, spec.scenario, spec.arm))
    assert all(direct[c] == rows[spec.points[3].point_id][c] for c in INDEX_COLUMNS)


def test_another_specs_folder_and_a_bad_scheduler_are_refused(spec_file, tmp_path):
    spec = load_spec(spec_file)
    one = run_sweep(parse_spec({"scenario": "hop.yaml", "seeds": [1], "base": {"controller": "pd"}},
                               source="s", base_dir=spec_file.parent), tmp_path / "a", workers=0)
    assert (one.total, one.ran, one.failed) == (1, 1, 0)
    doc = json.loads((tmp_path / "a" / "sweep.json").read_text())
    assert doc["points"] == 1 and doc["rows"] == 1
    with pytest.raises(SweepError, match="other columns"):
        run_sweep(spec, tmp_path / "a", workers=0)
    with pytest.raises(SweepError, match="tcp://HOST:PORT"):
        run_sweep(spec, tmp_path / "b", scheduler="localhost:8786")
    with pytest.raises(SweepError, match="tcp://HOST:PORT"):
        run_sweep(spec, tmp_path / "b", scheduler="tcp://localhost:99999")      # no such TCP port
    with pytest.raises(SweepError, match="no dask scheduler answers at tcp://127.0.0.1:9"):
        run_sweep(spec, tmp_path / "c", scheduler="tcp://127.0.0.1:9")     # loopback, nothing listens


@pytest.mark.slow
def test_ctrl_c_keeps_the_rows_says_how_to_resume_and_prints_no_traceback(tmp_path):
    """A real SIGINT to the whole process group (as a terminal's Ctrl-C): the workers ignore it,
    scorbotctl cancels, closes the cluster, keeps the finished rows and exits 1."""
    import os
    import signal
    import subprocess
    import sys
    import time

    write_hop(tmp_path)
    spec = tmp_path / "many.yaml"
    spec.write_text("scenario: hop.yaml\nseeds: 0-19\nbase: {controller: pd}\n")
    out = tmp_path / "out"
    proc = subprocess.Popen([sys.executable, "-m", "daemon.cli", "sweep", str(spec), "--out", str(out),
                             "--workers", "1"], cwd=Path(__file__).resolve().parents[1], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, start_new_session=True,
                            preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))
    csv_path = out / CSV_NAME
    deadline = time.monotonic() + 600
    while time.monotonic() < deadline and proc.poll() is None:
        if csv_path.exists() and len(csv_path.read_text().splitlines()) >= 2:      # header + one point
            break
        time.sleep(0.05)
    os.killpg(proc.pid, signal.SIGINT)
    _, err = proc.communicate(timeout=300)
    assert proc.returncode == 1, err
    assert "sweep interrupted" in err and "run the same command again to resume" in err
    assert "Traceback" not in err and "KeyboardInterrupt" not in err
    kept = len(csv_path.read_text().splitlines()) - 1
    assert 1 <= kept < 20
