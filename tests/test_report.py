"""daemon.report on synthetic runs: every figure is a real PNG, the CSV/JSON numbers equal the inputs."""
from __future__ import annotations

import csv
import json
import subprocess
import sys
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pytest

from controller.arm import Geometry
from controller.indices import INDEX_NAMES, TABLE1, QualityIndices, quality_indices
from daemon import report

PNG_MAGIC = b"\x89PNG\r\n\x1a\n"
GEOM = Geometry()


@dataclass
class FakeRun:
    data: dict[str, np.ndarray]
    indices: QualityIndices


def synthetic_run(seed: int, n_weights: int, n: int = 900, scale: float = 0.01) -> FakeRun:
    """A 45 s run at 20 Hz: 20 approach records, the trajectory, 15 stopping records."""
    rng = np.random.default_rng(seed)
    total = n + 35
    t = np.arange(total) * 0.05
    phase = np.full(total, 2, dtype=np.int8)
    phase[:20], phase[-15:] = 1, 3
    tt = t[:, None]
    q_d = np.array([0.0, 0.4, -0.9]) + np.array([0.6, 0.2, -0.3]) * (1 - np.cos(2 * np.pi * tt / 15.0))
    e = scale * np.sin(tt * np.array([1.0, 1.7, 2.3])) + scale * 0.1 * rng.standard_normal((total, 3))
    e2 = np.gradient(e, t, axis=0)
    parts = {k: 0.1 * np.sin(tt * (1.0 + i) / 3.0 + rng.uniform(0, 6, 3)) + 0.005 * rng.standard_normal((total, 3))
             for i, k in enumerate(("U_A", "U_PD", "U_S", "U_D"))}
    u = sum(parts.values())
    data = {
        "t_s": t + 3.0, "cycle": np.arange(total), "phase": phase, "q": q_d + e, "q_d": q_d, "e": e, "e2": e2,
        "s": e2 + e, "u_ctrl": u, "u": np.clip(u, -1, 1), **parts,
        "weights": np.cumsum(0.01 * rng.standard_normal((total, n_weights)), axis=0),
        "weight_norms": np.zeros((total, 2)),
        "load": ((t >= 16.25) & (t < 23.75)) | ((t >= 31.25) & (t < 38.75)),
    }
    mask = phase == 2
    return FakeRun(data, quality_indices(data["e"][mask], data["s"][mask]))


@pytest.fixture(scope="module")
def runs() -> dict[str, FakeRun]:
    return {"dhp": synthetic_run(1, 48, scale=0.005), "pd": synthetic_run(2, 0, scale=0.1),
            "mnn": synthetic_run(3, 30, scale=0.02)}


@pytest.fixture(scope="module")
def written(runs, tmp_path_factory) -> tuple[Path, list[Path]]:
    out = tmp_path_factory.mktemp("report") / "nested" / "dir"
    return out, report.write_report(out, runs, geometry=GEOM, title="synthetic")


def test_every_figure_and_table_is_written(written):
    out, paths = written
    names = {p.name for p in paths}
    for ctrl in ("dhp", "pd", "mnn"):
        for fig in ("fig08a-path", "fig08b-operational-errors", "fig09-control", "fig10-errors"):
            assert f"{ctrl}-{fig}.png" in names
    assert "dhp-fig11-weights.png" in names and "mnn-fig11-weights.png" in names
    assert "pd-fig11-weights.png" not in names  # PD has no weights
    assert {"fig15-joint-errors.png", "fig16-filtered-errors.png", "indices.csv", "indices.json",
            "indices.md"} <= names
    assert len(paths) == len(names) == 3 * 4 + 2 + 5
    assert sorted(p.name for p in out.iterdir()) == sorted(names)


def test_figures_are_valid_non_trivial_pngs(written):
    _, paths = written
    for p in paths:
        if p.suffix != ".png":
            continue
        head = p.read_bytes()[:24]
        assert head[:8] == PNG_MAGIC, p.name
        width, height = int.from_bytes(head[16:20], "big"), int.from_bytes(head[20:24], "big")
        assert width >= 1600 and height >= 600, p.name         # 200 dpi
        assert p.stat().st_size > 20_000, p.name


def test_csv_numbers_equal_the_inputs(written, runs):
    out, _ = written
    with (out / "indices.csv").open() as fh:
        rows = list(csv.DictReader(fh))
    assert len(rows) == 3 * 12
    for row in rows:
        ctrl, index, j = row["controller"], row["index"], int(row["joint"]) - 1
        ours = getattr(runs[ctrl].indices, index)[j]
        assert float(row["ours"]) == ours  # exact: floats are written in repr form
        assert float(row["table1"]) == getattr(TABLE1[ctrl], index)[j]
        assert float(row["ratio"]) == pytest.approx(ours / getattr(TABLE1[ctrl], index)[j], rel=1e-15)
        assert row["unit"] == ("rad" if index.startswith("e") else "rad/s")
        assert float(row["min"]) == float(row["max"]) == ours and row["seeds"] == "1"  # one seed
    assert [r["controller"] for r in rows[::12]] == ["pd", "mnn", "dhp"]  # the article's order


def test_json_numbers_equal_the_inputs(written, runs):
    out, _ = written
    doc = json.loads((out / "indices.json").read_text())
    assert doc["title"] == "synthetic" and doc["units"]["s_max"] == "rad/s"
    for ctrl, run in runs.items():
        assert QualityIndices.from_dict(doc["controllers"][ctrl]["ours"]) == run.indices
        assert QualityIndices.from_dict(doc["controllers"][ctrl]["table1"]) == TABLE1[ctrl]


def test_figures_drawn_by_helper_processes_are_the_same_bytes_in_the_same_order(runs, tmp_path):
    summaries = report.summaries_of({n: r.indices for n, r in runs.items()})
    jobs = [j for j in report._figure_jobs(runs, summaries, geometry=GEOM, title="t", context=report.ReportContext())
            if j[0].startswith("fig1")]
    assert [j[0] for j in jobs] == ["fig15-joint-errors.png", "fig16-filtered-errors.png"]
    alone, shared = tmp_path / "alone", tmp_path / "shared"
    for d in (alone, shared):
        d.mkdir()
    one = report._draw_all(alone, jobs, workers=1)
    two = report._draw_all(shared, jobs, workers=2)          # the second figure: a helper process
    assert [p.name for p in one] == [p.name for p in two] == [j[0] for j in jobs]
    assert [p.parent for p in two] == [shared, shared]
    assert [p.read_bytes() for p in one] == [p.read_bytes() for p in two]


def test_an_error_in_a_helper_process_is_raised_in_the_caller(runs, tmp_path):
    summaries = report.summaries_of({n: r.indices for n, r in runs.items()})
    good = next(j for j in report._figure_jobs(runs, summaries, geometry=GEOM, title="t",
                                               context=report.ReportContext()) if j[0] == "fig15-joint-errors.png")
    bad = ("bad.png", report._fig_indices, (None, ("e_max",), "t"))    # drawn by the helper: share 1
    with pytest.raises(AttributeError):
        report._draw_all(tmp_path, [good, bad], workers=2)
    assert not (tmp_path / "bad.png").exists()


def test_a_controller_outside_table1_has_empty_reference_cells(tmp_path):
    indices = {"custom": synthetic_run(4, 0, n=200).indices}
    rows = list(csv.DictReader(report.write_indices_csv(tmp_path / "i.csv", indices).open()))
    assert len(rows) == 12 and {r["table1"] for r in rows} == {""} and {r["ratio"] for r in rows} == {""}
    doc = json.loads(report.write_indices_json(tmp_path / "i.json", indices).read_text())
    assert doc["controllers"]["custom"]["table1"] is None
    assert QualityIndices.from_dict(doc["controllers"]["custom"]["ours"]) == indices["custom"]


def test_only_trajectory_records_are_used():
    run = synthetic_run(5, 0, n=100)
    rec = report.trajectory_records("x", run.data)
    assert rec["q"].shape == (100, 3) and (rec["phase"] == 2).all()
    assert rec["time"][0] == 0.0 and rec["time"][-1] == pytest.approx(99 * 0.05)


def test_bad_runs_are_named(tmp_path):
    good = synthetic_run(6, 0, n=50)
    with pytest.raises(ValueError, match="at least one run"):
        report.write_report(tmp_path, {}, geometry=GEOM)
    missing = FakeRun({k: v for k, v in good.data.items() if k != "e2"}, good.indices)
    with pytest.raises(ValueError, match="run 'pd': telemetry lacks the field.s. e2"):
        report.write_report(tmp_path, {"pd": missing}, geometry=GEOM)
    idle = FakeRun({**good.data, "phase": np.zeros_like(good.data["phase"])}, good.indices)
    with pytest.raises(ValueError, match="run 'dhp': no records with phase == 2"):
        report.write_report(tmp_path, {"dhp": idle}, geometry=GEOM)
    short = FakeRun({**good.data, "q": good.data["q"][:-1]}, good.indices)
    with pytest.raises(ValueError, match="field.s. q do not have one row per cycle"):
        report.write_report(tmp_path, {"mnn": short}, geometry=GEOM)


def test_missing_matplotlib_gives_the_install_hint(monkeypatch, tmp_path):
    for mod in ("matplotlib", "matplotlib.figure", "matplotlib.backends", "matplotlib.backends.backend_agg"):
        monkeypatch.setitem(sys.modules, mod, None)
    with pytest.raises(ImportError, match=r"install the plot extra: pip install 'scorbot-dhp\[plot\]'"):
        report.write_report(tmp_path, {"pd": synthetic_run(7, 0, n=20)}, geometry=GEOM)


def test_importing_the_report_module_does_not_import_matplotlib():
    code = "import sys, daemon.report; assert 'matplotlib' not in sys.modules, 'matplotlib imported'"
    subprocess.run([sys.executable, "-c", code], check=True, cwd=Path(__file__).resolve().parents[1])


def test_index_rows_cover_every_index_and_joint(runs):
    rows = report.index_rows({"dhp": runs["dhp"].indices})
    assert [(r["index"], r["joint"]) for r in rows] == [(i, j) for i in INDEX_NAMES for j in (1, 2, 3)]


# ------------------------------------------------------------------------------ seeds, folders, index.html

def summary_of(seed_runs: dict[int, FakeRun]) -> report.IndexSummary:
    return report.IndexSummary(tuple(seed_runs), tuple(r.indices for r in seed_runs.values()))


def test_seed_spread_is_the_median_and_range_of_the_seeds(tmp_path, runs):
    seeds = {s: synthetic_run(10 + s, 0, n=200, scale=0.01 * (1 + s)) for s in (0, 1, 2)}
    summaries = {"pd": summary_of(seeds)}
    stack = np.stack([r.indices.values() for r in seeds.values()])
    rows = list(csv.DictReader(report.write_indices_csv(tmp_path / "i.csv", summaries).open()))
    for row in rows:
        i, j = INDEX_NAMES.index(row["index"]), int(row["joint"]) - 1
        assert float(row["ours"]) == np.median(stack[:, i, j])
        assert float(row["min"]) == stack[:, i, j].min() and float(row["max"]) == stack[:, i, j].max()
        assert row["seeds"] == "3"
    doc = json.loads(report.write_indices_json(tmp_path / "i.json", summaries).read_text())
    for s, run in seeds.items():
        assert QualityIndices.from_dict(doc["controllers"]["pd"]["seeds"][str(s)]) == run.indices
    from daemon.report_tables import write_indices_markdown

    md = write_indices_markdown(tmp_path / "i.md", summaries).read_text()
    assert "median of 3 seeds" in md and f"{np.median(stack[:, 0, 0]):.4g} [{stack[:, 0, 0].min():.4g}," in md


def test_context_names_realism_plant_and_seeds():
    ctx = report.ReportContext(realism=True, seeds=(0, 1, 2, 3), plant="heavy")
    assert ctx.describe() == "realism, plant heavy, seed 0"
    assert ctx.describe(all_seeds=True) == "realism, plant heavy, seeds 0-3"
    assert report.ReportContext(realism=False, seeds=(4, 7)).describe(all_seeds=True) == "nominal, seeds 4, 7"
    assert report.ReportContext().describe() == ""


def test_a_second_report_into_the_same_folder_keeps_the_first(tmp_path):
    from daemon.report_index import publish_report

    one, two = synthetic_run(20, 0, n=120), synthetic_run(21, 0, n=120, scale=0.03)
    first, _ = publish_report(tmp_path, "dhp-nominal-seed0", {"dhp": one}, geometry=GEOM,
                              title="one", command="scorbotctl simulate --controller dhp --report X")
    before = {p.name: p.read_bytes() for p in first.iterdir()}
    second, _ = publish_report(tmp_path, "dhp-nominal-seed0", {"dhp": two}, geometry=GEOM,
                               title="two", command="scorbotctl report R --out X")
    assert second != first and second.name == "dhp-nominal-seed0-2"
    assert {p.name: p.read_bytes() for p in first.iterdir()} == before  # Figs 15-16, indices.csv untouched
    assert (second / "indices.csv").read_bytes() != before["indices.csv"]
    page = (tmp_path / "index.html").read_text()
    for folder in (first, second):
        for f in json.loads((folder / "report.json").read_text())["files"]:
            if f.endswith(".png"):
                assert f'src="{folder.name}/{f}"' in page
    assert "scorbotctl simulate --controller dhp --report X" in page and "scorbotctl report R --out X" in page
    assert page.index("one") < page.index("two")             # oldest first


def test_a_failed_report_leaves_no_half_folder(tmp_path):
    from daemon.report_index import publish_report

    good = synthetic_run(8, 0, n=50)
    idle = FakeRun({**good.data, "phase": np.zeros_like(good.data["phase"])}, good.indices)
    with pytest.raises(ValueError, match="no records with phase == 2"):
        publish_report(tmp_path, "x", {"pd": idle}, geometry=GEOM, title="t", command="c")
    assert list(tmp_path.iterdir()) == []


def test_report_names_are_safe_and_say_what_they_hold():
    from daemon.report_index import report_name

    assert report_name(["pd", "mnn", "dhp"], realism=True, seeds=range(10)) == "pd-mnn-dhp-realism-seeds0-9"
    assert report_name(["dhp"], realism=False, seeds=[3], plant="a/b c") == "dhp-nominal-plant-a_b_c-seed3"
    assert report_name(["dhp"], realism=None, seeds=[1, 5]) == "dhp-seeds1_5"


def test_running_mean_keeps_length_and_averages():
    v = np.array([[0.0], [3.0], [0.0], [3.0]])
    out = report.running_mean(v, 2)
    assert out.shape == v.shape and np.allclose(out[1:, 0], 1.5)
    assert np.array_equal(report.running_mean(v, 1), v)
