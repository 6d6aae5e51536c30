"""The model-error profile, config/controllers/model-error (docs/controllers.md, "The model-error
profile"): K_D 1.0 for the three controllers, and DHP with 16 neurons at half the learning rates.

Its files hold only the keys that differ from the shipped ones, the rest being the dataclass
defaults; that is sound because every shipped full file equals those defaults (tested here).
bench/plant_seeds.py --profile config/controllers/model-error gives its figures over seeds 0-9 and
the held-out 10-29.  Here: the runs where the shipped (article's) settings miss a bar, and the
user's path to the profile (a deployment that names its files).
"""
from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest
import yaml

from config.files import read_yaml, shipped
from config.loader import Override, load_service_config
from config.schema import build, plain_differences, to_plain
from controller.dhp import DHPConfig
from controller.hold import HoldConfig
from controller.factory import differences_from_shipped
from controller.indices import INDEX_NAMES, TABLE1, format_comparison
from controller.mnn import MNNConfig
from controller.pd import PDConfig
from daemon.cli import run_settings_changed, settings_changed_of_result
from daemon.simulate import run_scenario

ROOT = Path(__file__).resolve().parents[1]
PROFILE = shipped("controllers/model-error")
CONFIGS = {"pd": PDConfig, "mnn": MNNConfig, "dhp": DHPConfig, "hold": HoldConfig}


def _profile_service():
    return load_service_config(None, [Override(f"controllers.{name}", str(PROFILE / f"{name}.yaml"), "test")
                                      for name in ("pd", "mnn", "dhp")])


def _changed(a, b) -> set[str]:
    """The dotted names of the fields in which dataclasses ``a`` and ``b`` differ."""
    return set(plain_differences(to_plain(a), to_plain(b)))


@pytest.mark.parametrize("name", CONFIGS)
def test_every_shipped_controller_file_equals_its_defaults(name):
    """What the profile's partial files lean on: a key they leave out is the shipped value."""
    assert build(CONFIGS[name], read_yaml(shipped(f"controllers/{name}.yaml"))) == CONFIGS[name]()


def test_the_profile_changes_the_documented_keys_and_nothing_else():
    shipped_cfg, profile = load_service_config(None).controllers, _profile_service().controllers
    assert _changed(shipped_cfg.pd, profile.pd) == {"gains.k_d"}
    assert _changed(shipped_cfg.mnn, profile.mnn) == {"gains.k_d"}
    assert _changed(shipped_cfg.dhp, profile.dhp) == {"gains.k_d", "n_neurons", "learning_rate_actor",
                                                      "learning_rate_critic"}
    assert profile.pd.gains == profile.mnn.gains == profile.dhp.gains   # one set of gains, as the article's
    assert profile.dhp.gains.k_d == (1.0, 1.0, 1.0) and profile.dhp.n_neurons == 16
    n_gamma = profile.dhp.n_neurons * profile.dhp.learning_rate_actor[0]
    assert n_gamma == shipped_cfg.dhp.n_neurons * shipped_cfg.dhp.learning_rate_actor[0]
    assert profile.hold == shipped_cfg.hold


def _within_table1(run) -> list[str]:
    return [f"{name}{j + 1} = {ours:.4g} > {paper:.4g}"
            for name in INDEX_NAMES
            for j, (ours, paper) in enumerate(zip(getattr(run.indices, name), getattr(TABLE1["dhp"], name)))
            if not ours <= paper]


@pytest.mark.slow
@pytest.mark.parametrize("plant, seed", [(None, 9), ("rigid-body", 7), ("rigid-body", 20)],
                         ids=["nominal-seed-9", "rigid-body-seed-7", "rigid-body-seed-20"])
def test_where_the_article_settings_miss_the_profile_keeps_every_index_within_table1(trajectory, plant, seed):
    """Nominal seed 9 (shipped e_max2 .0116 > .0077) and rigid-body seeds 7 and 20 (shipped: an
    encoder_freeze fault, the drive chattering; 20 is one of the held-out seeds)."""
    service = _profile_service()
    run = run_scenario(trajectory, "dhp", arm=service.arm, controllers=service.controllers, seed=seed, plant=plant)
    assert run.end_reason == "finished", run.end_reason
    assert not _within_table1(run), _within_table1(run)


@pytest.mark.slow
def test_a_deployment_naming_the_profile_files_runs_it_through_scorbotctl_simulate(tmp_path: Path):
    """The user's path: a copy of the loopback deployment whose ``controllers`` name the profile
    (seed 9: the shipped files would miss e_max2, so a profile left unread fails here)."""
    entry = read_yaml(shipped("service/loopback.yaml"))
    base = shipped("service")
    entry["arm"] = str((base / entry["arm"]).resolve())                  # the copy lives elsewhere
    entry["driver"]["options"] = str((base / entry["driver"]["options"]).resolve())
    entry["controllers"] = {name: str(PROFILE / f"{name}.yaml") for name in ("pd", "mnn", "dhp")} | {
        "hold": str(shipped("controllers/hold.yaml"))}
    path = tmp_path / "model-error.yaml"
    path.write_text(yaml.safe_dump(entry, sort_keys=False))
    proc = subprocess.run([sys.executable, "-m", "daemon.cli", "simulate", "--config", str(path), "--controller",
                           "dhp", "--seed", "9", "--json", "--report", str(tmp_path / "reports")],
                          cwd=ROOT, capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    data = json.loads(proc.stdout)["data"]
    e_max = data["metrics"]["e_max"]
    assert all(ours <= paper for ours, paper in zip(e_max, TABLE1["dhp"].e_max)), e_max
    # Every comparison with Table 1 says the settings are not the article's, and which.
    assert data["settings_changed"] == PROFILE_DHP_CHANGES
    folder = Path(data["report_dir"])
    assert json.loads((folder / "report.json").read_text())["settings_changed"] == PROFILE_DHP_CHANGES
    assert "not the article's settings" in (folder / "indices.md").read_text().splitlines()[0]
    run = next((tmp_path / "reports" / "runs").iterdir())           # the recorded run, read back
    proc = subprocess.run([sys.executable, "-m", "daemon.cli", "report", str(run)], cwd=ROOT, capture_output=True,
                          text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout.rstrip().splitlines()[-1] == (
        "settings not the article's (the article's: the shipped controller files, h = 0.01 s): "
        "dhp.gains.k_d = [1.0, 1.0, 1.0], dhp.n_neurons = 16, "
        "dhp.learning_rate_actor = [0.05, 0.05, 0.05], dhp.learning_rate_critic = [0.05, 0.05, 0.05]")
    assert json.loads((folder / "indices.json").read_text())["settings_changed"] == PROFILE_DHP_CHANGES


PROFILE_DHP_CHANGES = {"dhp.gains.k_d": [1.0, 1.0, 1.0], "dhp.n_neurons": 16,
                       "dhp.learning_rate_actor": [0.05, 0.05, 0.05], "dhp.learning_rate_critic": [0.05, 0.05, 0.05]}


def test_the_settings_that_are_not_the_articles_are_found_in_a_run_header(tmp_path: Path):
    shipped_plain = to_plain(load_service_config(None).controllers)
    profile_plain = to_plain(_profile_service().controllers)
    assert differences_from_shipped(shipped_plain, "dhp") == {}
    assert differences_from_shipped(profile_plain, "dhp") == PROFILE_DHP_CHANGES
    assert differences_from_shipped(profile_plain, "pd") == {"pd.gains.k_d": [1.0, 1.0, 1.0]}
    assert differences_from_shipped(profile_plain, "homing") == {}           # not a controller
    header = {"controller": "dhp", "config": {"controllers": json.loads(json.dumps(profile_plain))}}
    assert run_settings_changed(header) == PROFILE_DHP_CHANGES               # through JSON, as recorded
    assert run_settings_changed({"controller": "dhp"}) == {}                # an old header: no snapshot
    (tmp_path / "header.json").write_text(json.dumps(header))
    assert settings_changed_of_result({"run_dir": str(tmp_path)}) == PROFILE_DHP_CHANGES   # run --wait's line
    assert settings_changed_of_result({"run_dir": str(tmp_path / "gone")}) == {}   # unreadable: no line
    assert settings_changed_of_result({"run_dir": None}) == {}
    # A 1 kHz daemon run: its period is not the article's h either (the header's own period_s).
    assert run_settings_changed({**header, "period_s": 0.001}) == {**PROFILE_DHP_CHANGES, "loop.period_s": 0.001}


@pytest.mark.parametrize("header", [
    {"controller": "dhp", "config": ["not", "a", "mapping"]},
    {"controller": "dhp", "config": {"controllers": ["dhp"]}},
    {"controller": ["dhp"], "config": {"controllers": {"dhp": 3}}},
    {"controller": "dhp", "period_s": "0.01", "config": None},
    ["a", "list"],
])
def test_a_damaged_or_old_header_gives_no_settings_line(header, tmp_path: Path):
    assert run_settings_changed(header) == {}
    (tmp_path / "header.json").write_text(json.dumps(header))
    assert settings_changed_of_result({"run_dir": str(tmp_path)}) == {}
    (tmp_path / "header.json").write_text("[" * 100_000)         # a JSON parser's recursion limit
    assert settings_changed_of_result({"run_dir": str(tmp_path)}) == {}
    assert settings_changed_of_result({"run_dir": 123}) == {}


def test_a_field_added_since_a_run_was_recorded_is_no_difference():
    """An old header lacks the fields added since (input_weight_draw came after some runs): the
    run used the default then, so the note must not call it changed."""
    plain = json.loads(json.dumps(to_plain(load_service_config(None).controllers)))
    del plain["dhp"]["input_weight_draw"]
    assert run_settings_changed({"controller": "dhp", "period_s": 0.01, "config": {"controllers": plain}}) == {}


@pytest.mark.slow
def test_only_a_controllers_own_settings_mark_its_figures(service, trajectory):
    from daemon.report import ReportContext, _figure_jobs
    from daemon.report_tables import summaries_of

    context = ReportContext(seeds=(0,), settings_changed={"dhp.n_neurons": 16})
    runs = {name: run_scenario(trajectory, name, arm=service.arm, controllers=service.controllers, seed=0)
            for name in ("pd", "dhp")}
    summaries = summaries_of({n: r.indices for n, r in runs.items()})
    labels = {job[0]: job[2][-1] for job in _figure_jobs(runs, summaries,
                                                          geometry=service.arm.geometry, title="t", context=context)}
    assert "not the article's settings" in labels["dhp-fig10-errors.png"]
    assert "not the article's settings" not in labels["pd-fig10-errors.png"]
    assert "not the article's settings" in labels["fig15-joint-errors.png"]    # both controllers' figure


def test_a_comparison_with_the_articles_settings_has_no_settings_line():
    text = format_comparison(TABLE1["dhp"], "dhp")
    assert "settings" not in text
    assert format_comparison(TABLE1["dhp"], "dhp", settings_changed={"dhp.n_neurons": 16}).endswith(
        "settings not the article's (the article's: the shipped controller files, h = 0.01 s): dhp.n_neurons = 16")
