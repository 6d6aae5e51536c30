"""Every benchmark still runs and prints its JSON (at its smallest size; the figures themselves
are not asserted: this machine is shared).  A refactoring once broke bench/scenario_speed.py
(it wrapped a method that had moved) and nothing noticed until the next measurement.

bench/status_polling.py is left out: it needs a 24 s run of a real daemon; bench/report_speed.py too
(two whole reports; tests/test_report.py draws through the same helper processes).
"""
from __future__ import annotations

import importlib.util
import json
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]

CASES = {
    "scenario_speed.py": (["--runs", "1", "--controllers", "pd"], lambda d: d["results"][0]["per_cycle_split"]),
    "controller_step.py": (["--steps", "5000"], lambda d: d["controllers"]["dhp"]["step_p50_us"]),
    "driver_rtt.py": (["--cycles", "2000"], lambda d: d["drivers"]["loopback"]),
    "loop_realtime.py": (["--seconds", "0.3", "--scheduler", "default", "--spin-us", "0", "--repeats", "1",
                          "--period-ms", "10"],      # 100 Hz: the smoke run is about the bench, not 1 kHz
                         lambda d: (d["default"]["miss_rate_pp_over_bare"],
                                    d["default"]["miss_rate_pp_over_bare_by_repeat"][0])),
    "driver_soak.py": (["--seconds", "0.4", "--block", "0.2"], lambda d: d["settings"]["new"]["miss_span_s"]),
    "sweep_throughput.py": (["--points", "1", "--workers", "1"],
                            lambda d: d["ratio"]),
    "plant_seeds.py": (["--fit"], lambda d: d["torque_per_u_n_m"]),
    "cli_startup.py": (["--runs", "1"], lambda d: d["import_ratio_cli_over_eager"]),
    "loop_sections.py": (["--period-ms", "10", "--seconds", "0.3", "--scheduler", "default"],
                         lambda d: d["this"]["us_per_cycle"]["ControlLoop._cycle_body"]),
    "period_tracking.py": (["--period-ms", "10", "--controllers", "pd", "--filter-hz", "50"],
                           lambda d: d["runs"][0]["e_max"]),
    "controller_side_ab.py": (["--steps", "200", "--rounds", "1", "--against", str(ROOT)],
                              lambda d: d["cycle"]["ratio"]),
}


def test_scenario_speed_against_another_tree_prints_the_ratio() -> None:
    """--against with this very tree: both medians and a ratio near 1 (not asserted: noise)."""
    proc = subprocess.run([sys.executable, str(ROOT / "bench" / "scenario_speed.py"), "--runs", "1", "--controllers",
                           "pd", "--against", str(ROOT)], cwd=ROOT, capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr[-3000:]
    result = json.loads(proc.stdout)["results"]["pd"]
    assert result["this_x_real_time"] > 0 and result["against_x_real_time"] > 0 and result["ratio"] > 0


def test_scenario_speed_refuses_a_directory_that_is_not_a_checkout(tmp_path: Path) -> None:
    proc = subprocess.run([sys.executable, str(ROOT / "bench" / "scenario_speed.py"), "--against", str(tmp_path)],
                          cwd=ROOT, capture_output=True, text=True, timeout=120)
    assert proc.returncode == 2 and "not a checkout of this project" in proc.stderr


def test_loop_sections_refuses_a_directory_that_is_not_a_checkout(tmp_path: Path) -> None:
    proc = subprocess.run([sys.executable, str(ROOT / "bench" / "loop_sections.py"), "--against", str(tmp_path)],
                          cwd=ROOT, capture_output=True, text=True, timeout=120)
    assert proc.returncode == 2 and "not a checkout of this project" in proc.stderr


def test_controller_side_ab_refuses_a_directory_that_is_not_a_checkout(tmp_path: Path) -> None:
    proc = subprocess.run([sys.executable, str(ROOT / "bench" / "controller_side_ab.py"), "--against", str(tmp_path)],
                          cwd=ROOT, capture_output=True, text=True, timeout=120)
    assert proc.returncode == 2 and "not a checkout of this project" in proc.stderr


def _plant_seeds_module():
    spec = importlib.util.spec_from_file_location("plant_seeds", ROOT / "bench" / "plant_seeds.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


@pytest.mark.parametrize("option, named", [
    (["--set", "dhp.k_d=[1.0,1.0,1.0]"], "dhp.k_d = [1.0, 1.0, 1.0]: unknown key; allowed keys: beta, gains"),
    (["--set", "dhp.gains.k_d=[3,3,3]"], "dhp.gains.k_d[0] = 3.0: out of range"),
    (["--set", "n_neurons"], "KEY=VALUE"),
    (["--seeds", "0-x"], "argument --seeds: '0-x'"),
    (["--profile", "tests"], "--profile = 'tests': a folder holding one or more of pd.yaml"),
    (["--seeds", "0-999999999999"], "at most 10000 of them"),
    (["--seeds", "1,1"], "distinct seeds"),
    (["--fit", "--set", "dhp.n_neurons=3"], "--fit takes no --set or --profile"),
])
def test_plant_seeds_refuses_a_bad_option_before_any_run(option: list[str], named: str, capsys) -> None:
    try:
        code = _plant_seeds_module().main(["--jobs", "2", *option])
    except SystemExit as exc:                    # argparse's own refusals
        code = exc.code
    out, err = capsys.readouterr()
    assert code == 2 and named in err and out == "", err


def test_plant_seeds_refuses_a_profile_file_it_would_not_read(tmp_path: Path, capsys) -> None:
    """A dhp.yml beside pd.yaml would leave the shipped DHP in force without a word."""
    (tmp_path / "pd.yaml").write_text("gains: {k_d: [1.0, 1.0, 1.0]}\n")
    (tmp_path / "dhp.yml").write_text("n_neurons: 16\n")
    assert _plant_seeds_module().main(["--profile", str(tmp_path)]) == 2
    assert "it also holds dhp.yml" in capsys.readouterr().err


def test_plant_seeds_with_workers_names_a_bad_key_instead_of_a_broken_pool() -> None:
    """The whole script, two worker processes: a bad key once came back from a worker as
    "BrokenProcessPool" (tests/test_errors_pickle.py guards the pickling); now the parent checks
    the settings before any worker starts."""
    proc = subprocess.run([sys.executable, str(ROOT / "bench" / "plant_seeds.py"), "--jobs", "2", "--set",
                           "dhp.k_d=[1.0,1.0,1.0]"], cwd=ROOT, capture_output=True, text=True, timeout=120)
    assert proc.returncode == 2 and "unknown key" in proc.stderr and "Traceback" not in proc.stderr, proc.stderr
    assert proc.stdout == ""


def test_controller_side_ab_alone_measures_this_tree() -> None:
    """Without --against: this tree's per-call medians, every section timed, no ratio."""
    proc = subprocess.run([sys.executable, str(ROOT / "bench" / "controller_side_ab.py"), "--steps", "200"],
                          cwd=ROOT, capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr[-3000:]
    figures = json.loads(proc.stdout)["per_call_p50_us"]
    assert set(figures) == {"duration_s", "load_active", "sample", "dhp_step", "cycle"}
    assert all(v > 0 for v in figures.values()) and figures["cycle"] >= figures["dhp_step"]


@pytest.mark.parametrize("script", sorted(CASES))
def test_benchmark_runs_and_prints_json(script: str) -> None:
    args, pick = CASES[script]
    proc = subprocess.run([sys.executable, str(ROOT / "bench" / script), *args], cwd=ROOT, capture_output=True,
                          text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert pick(json.loads(proc.stdout)) is not None
