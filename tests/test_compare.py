"""scorbotctl compare: every figure and table, and numbers equal to simulate's for the same settings."""
from __future__ import annotations

import csv
import io
import json
from pathlib import Path

import pytest

from controller.indices import QualityIndices
from daemon import cli
from research.compare import CompareUsageError, parse_controllers, parse_seeds
from support.hop import write_hop

pytestmark = pytest.mark.slow


def run_cli(*argv: str) -> tuple[int, str, str]:
    out, err = io.StringIO(), io.StringIO()
    return cli.main(list(argv), out, err), out.getvalue(), err.getvalue()


@pytest.fixture(scope="module")
def hop(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return write_hop(tmp_path_factory.mktemp("traj"))


@pytest.fixture(scope="module")
def compared(hop: Path, tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, dict]:
    out = tmp_path_factory.mktemp("cmp")
    code, text, err = run_cli("compare", "--scenario", str(hop), "--controllers", "dhp,pd,mnn", "--seeds", "0-1",
                              "--realism", "--report", str(out), "--json")
    assert code == 0, err
    return out, json.loads(text)["data"]


def test_compare_writes_every_figure_and_table(compared):
    out, doc = compared
    folder = Path(doc["report_dir"])
    assert folder.parent == out and folder.name == "pd-mnn-dhp-realism-seeds0-1"
    names = {p.name for p in folder.iterdir()}
    for ctrl in ("pd", "mnn", "dhp"):
        for fig in ("fig08a-path", "fig08b-operational-errors", "fig09-control", "fig10-errors"):
            assert f"{ctrl}-{fig}.png" in names
    assert {"mnn-fig11-weights.png", "dhp-fig11-weights.png", "fig15-joint-errors.png", "fig16-filtered-errors.png",
            "indices.csv", "indices.json", "indices.md", "report.json"} <= names
    page = (out / "index.html").read_text()
    assert all(f"{folder.name}/{n}" in page for n in names if n.endswith(".png"))
    assert "scorbotctl compare --scenario" in page and "--seeds 0-1 --realism" in page
    md = (folder / "indices.md").read_text()
    assert "realism, seeds 0-1" in md and md.count("median of 2 seeds") == 3 * 4


def test_compare_numbers_equal_simulate_for_the_same_settings(compared, hop):
    out, doc = compared
    folder = Path(doc["report_dir"])
    saved = json.loads((folder / "indices.json").read_text())["controllers"]
    with (folder / "indices.csv").open() as fh:
        rows = list(csv.DictReader(fh))
    assert [r["controller"] for r in rows[::12]] == ["pd", "mnn", "dhp"]
    for ctrl in ("pd", "mnn", "dhp"):
        per_seed = []
        for seed in (0, 1):
            code, text, err = run_cli("simulate", "--scenario", str(hop), "--controller", ctrl, "--seed", str(seed),
                                      "--realism", "--json")
            assert code == 0, err
            sim = QualityIndices.from_dict(json.loads(text)["data"]["metrics"])
            assert QualityIndices.from_dict(saved[ctrl]["seeds"][str(seed)]) == sim          # exact
            assert QualityIndices.from_dict(doc["indices"][ctrl]["seeds"][str(seed)]) == sim
            per_seed.append(sim)
        assert per_seed[0] != per_seed[1]                     # the seeds do differ (noise, weights)
        for row in (r for r in rows if r["controller"] == ctrl):
            a, b = (getattr(q, row["index"])[int(row["joint"]) - 1] for q in per_seed)
            assert float(row["min"]) == min(a, b) and float(row["max"]) == max(a, b)
            assert float(row["ours"]) == (a + b) / 2         # the median of two
            assert row["seeds"] == "2"


def test_a_second_compare_into_the_same_folder_keeps_the_first(compared, hop):
    out, doc = compared
    first = Path(doc["report_dir"])
    before = {n: (first / n).read_bytes() for n in ("fig15-joint-errors.png", "fig16-filtered-errors.png",
                                                     "indices.csv")}
    code, text, err = run_cli("compare", "--scenario", str(hop), "--controllers", "pd", "--seeds", "0",
                              "--report", str(out), "--json")
    assert code == 0, err
    second = Path(json.loads(text)["data"]["report_dir"])
    assert second != first and second.name == "pd-nominal-seed0"
    assert {n: (first / n).read_bytes() for n in before} == before
    page = (out / "index.html").read_text()
    assert first.name in page and second.name in page


def test_compare_on_another_plant_equals_simulate_on_it(hop, tmp_path):
    code, text, err = run_cli("compare", "--scenario", str(hop), "--controllers", "mnn", "--plant", "h1",
                              "--report", str(tmp_path), "--json")
    assert code == 0, err
    doc = json.loads(text)["data"]
    assert doc["plant"] == "h1" and Path(doc["report_dir"]).name == "mnn-nominal-plant-h1-seed0"
    code, sim_text, err = run_cli("simulate", "--scenario", str(hop), "--controller", "mnn", "--plant", "h1", "--json")
    assert code == 0, err
    assert QualityIndices.from_dict(doc["indices"]["mnn"]["seeds"]["0"]) == \
        QualityIndices.from_dict(json.loads(sim_text)["data"]["metrics"])
    assert "plant h1" in (Path(doc["report_dir"]) / "indices.md").read_text()
    code, _, err = run_cli("compare", "--plant", "moon")
    assert code == 2 and "moon" in err


def test_usage_errors_name_what_is_allowed():
    assert parse_seeds("0-2,7") == (0, 1, 2, 7) and parse_seeds("4") == (4,)
    for bad, why in (("3-1", "not a range"), ("x", "whole numbers"), ("1,1", "twice"), ("-1", "whole numbers")):
        with pytest.raises(CompareUsageError, match=why):
            parse_seeds(bad)
    assert parse_controllers("dhp,pd") == ("pd", "dhp")
    with pytest.raises(CompareUsageError, match="'lqr' is not one"):
        parse_controllers("pd,lqr")
    code, _, err = run_cli("compare", "--seeds", "9-2")
    assert code == 2 and "--seeds '9-2'" in err
    code, _, err = run_cli("compare", "--controllers", "pd,pd")
    assert code == 2 and "listed twice" in err
