"""config.loader: shipped deployments load; each kind of bad config gives its named error;
precedence command line > environment > file > defaults; trajectories by name or path."""
from __future__ import annotations

import dataclasses
from pathlib import Path

import pytest

from config.files import shipped
from config.loader import (ServiceConfig, client_socket_path, default_run_dir, default_socket_path,
                           env_overrides, load_service_config, load_trajectory, parse_set_option,
                           shipped_trajectories)
from config.schema import ConfigError
from controller.trajectory import TrajectoryLimitError

SERVICE_FILES = sorted(shipped("service").glob("*.yaml"))
ENTRY = """\
format: 1
arm: {arm}
driver: {{name: loopback, options: {opts}}}
controllers: {{pd: {pd}}}
loop: {{period_s: 0.01}}
service: {{log_level: info}}
"""


def write_entry(tmp_path: Path, text: str | None = None, **subs: str) -> Path:
    base = {"arm": str(shipped("arm/scorbot-er4pc.yaml")), "opts": str(shipped("drivers/loopback.yaml")),
            "pd": str(shipped("controllers/pd.yaml"))}
    base.update(subs)
    path = tmp_path / "entry.yaml"
    path.write_text((text or ENTRY).format(**base))
    return path


@pytest.mark.parametrize("path", SERVICE_FILES, ids=lambda p: p.name)
def test_every_shipped_deployment_loads(path: Path) -> None:
    cfg = load_service_config(path, env={})
    assert isinstance(cfg, ServiceConfig)
    assert cfg.driver == path.stem
    assert cfg.service.socket_mode_bits == 0o660
    assert cfg.snapshot()["driver"]["name"] == cfg.driver


def test_shipped_trajectories_load_and_validate() -> None:
    cfg = load_service_config(shipped("service/loopback.yaml"), env={})
    assert "paper" in shipped_trajectories()
    traj = load_trajectory("paper", arm=cfg.arm)
    assert traj.name == "paper" and traj.duration_s == pytest.approx(45.0)


def test_relative_paths_resolve_against_the_including_file(tmp_path: Path) -> None:
    (tmp_path / "arms").mkdir()
    (tmp_path / "arms" / "a.yaml").write_text(shipped("arm/scorbot-er4pc.yaml").read_text().replace(
        "name: scorbot-er4pc", "name: my-arm"))
    entry = write_entry(tmp_path, arm="arms/a.yaml")
    elsewhere = tmp_path / "cwd"
    elsewhere.mkdir()
    with pytest.MonkeyPatch.context() as mp:
        mp.chdir(elsewhere)
        cfg = load_service_config(entry, env={})
    assert cfg.arm.name == "my-arm"
    assert cfg.sources["arm"] == str(tmp_path / "arms" / "a.yaml")


@pytest.mark.parametrize("text, key, fragment", [
    (ENTRY + "colour: red\n", "colour", "unknown key"),
    (ENTRY.replace("period_s: 0.01", "period_s: fast"), "loop.period_s", "expected a number"),
    (ENTRY.replace("period_s: 0.01", "period_s: -1.0"), "loop.period_s", "out of range"),
    (ENTRY.replace("period_s: 0.01", "perod_s: 0.01"), "loop.perod_s", "unknown key"),
    (ENTRY.replace("log_level: info", "log_level: loud"), "service.log_level", "one of"),
    (ENTRY.replace("log_level: info", "socket_mode: rw-rw----"), "service.socket_mode", "octal"),
    (ENTRY.replace("log_level: info", "socket_mode: \"0666\""), "service.socket_mode", "world-writable"),
    (ENTRY.replace("log_level: info", "socket_mode: 0662"), "service.socket_mode", "world-writable"),
    (ENTRY.replace("log_level: info", "max_clients: true"), "service.max_clients", "whole number"),
    (ENTRY.replace("name: loopback", "name: telepathy"), "driver.name", "registered drivers"),
    (ENTRY.replace("{pd: {pd}}", "{lqr: {pd}}"), "controllers.lqr", "a controller name"),
    (ENTRY.replace("format: 1", "format: 2"), "format", "one of 1"),
])
def test_each_bad_entry_names_file_key_and_rule(tmp_path: Path, text: str, key: str, fragment: str) -> None:
    entry = write_entry(tmp_path, text)
    with pytest.raises(ConfigError) as info:
        load_service_config(entry, env={})
    assert info.value.source == str(entry)
    assert info.value.key == key
    assert fragment in info.value.allowed
    assert str(entry) in str(info.value)


def test_errors_in_included_files_name_those_files(tmp_path: Path) -> None:
    bad_arm = tmp_path / "arm.yaml"
    bad_arm.write_text("geometry: {l2_m: -1.0}\n")
    with pytest.raises(ConfigError) as info:
        load_service_config(write_entry(tmp_path, arm=str(bad_arm)), env={})
    assert (info.value.source, info.value.key) == (str(bad_arm), "geometry.l2_m")

    bad_opts = tmp_path / "opts.yaml"
    bad_opts.write_text("report_velocty: true\n")
    with pytest.raises(ConfigError) as info:
        load_service_config(write_entry(tmp_path, opts=str(bad_opts)), env={})
    assert info.value.source == str(bad_opts) and "report_velocty" in info.value.key

    bad_pd = tmp_path / "pd.yaml"
    bad_pd.write_text("gains: {k_d: [1.0, 1.0]}\n")
    with pytest.raises(ConfigError) as info:
        load_service_config(write_entry(tmp_path, pd=str(bad_pd)), env={})
    assert (info.value.source, info.value.key) == (str(bad_pd), "gains.k_d")


def test_missing_and_broken_files_are_config_errors(tmp_path: Path) -> None:
    with pytest.raises(ConfigError, match="cannot read"):
        load_service_config(tmp_path / "nope.yaml", env={})
    with pytest.raises(ConfigError) as info:
        load_service_config(write_entry(tmp_path, arm=str(tmp_path / "gone.yaml")), env={})
    assert info.value.source == str(tmp_path / "gone.yaml")
    broken = tmp_path / "broken.yaml"
    broken.write_text("loop: [unclosed\n")
    with pytest.raises(ConfigError, match="invalid YAML"):
        load_service_config(broken, env={})


def test_precedence_cli_over_env_over_file_over_defaults(tmp_path: Path) -> None:
    entry = write_entry(tmp_path, ENTRY.replace("service: {{log_level: info}}",
                                                "service: {{log_level: warning, run_dir: file-runs}}"))
    cfg = load_service_config(entry, env={})
    assert cfg.service.log_level == "warning"                      # file over default
    assert cfg.service.run_dir == str(tmp_path / "file-runs")      # relative to the file
    assert cfg.service.max_clients == 16                           # default
    env = {"SCORBOT_LOG_LEVEL": "debug", "SCORBOT_PERIOD_S": "0.02", "SCORBOT_SOCKET": "/tmp/e.sock"}
    cfg = load_service_config(entry, env=env)
    assert (cfg.service.log_level, cfg.loop.period_s, cfg.service.socket_path) == ("debug", 0.02, "/tmp/e.sock")
    cli = [parse_set_option("loop.period_s=0.005"), parse_set_option("service.log_level=error")]
    cfg = load_service_config(entry, cli, env=env)
    assert (cfg.service.log_level, cfg.loop.period_s) == ("error", 0.005)
    assert cfg.service.socket_path == "/tmp/e.sock"                # env still beats the file


def test_config_file_from_the_environment(tmp_path: Path) -> None:
    entry = write_entry(tmp_path, ENTRY.replace("log_level: info", "log_level: error"))
    assert load_service_config(None, env={"SCORBOT_CONFIG": str(entry)}).service.log_level == "error"


def test_bad_override_names_the_variable_or_option(tmp_path: Path) -> None:
    entry = write_entry(tmp_path)
    with pytest.raises(ConfigError) as info:
        load_service_config(entry, env={"SCORBOT_PERIOD_S": "soon"})
    assert info.value.source == "environment variable SCORBOT_PERIOD_S" and info.value.key == "loop.period_s"
    with pytest.raises(ConfigError) as info:
        load_service_config(entry, [parse_set_option("service.max_clients=0")], env={})
    assert info.value.source == "command line --set service.max_clients"
    with pytest.raises(ConfigError, match="KEY=VALUE"):
        parse_set_option("no equals sign")


def test_env_overrides_only_for_set_variables() -> None:
    assert env_overrides({"SCORBOT_SOCKET": "", "HOME": "/root"}) == []
    [ov] = env_overrides({"SCORBOT_RUN_DIR": "/srv/runs"})
    assert (ov.key, ov.value) == ("service.run_dir", "/srv/runs")


def test_default_locations() -> None:
    assert default_socket_path({"RUNTIME_DIRECTORY": "/run/scorbot"}) == Path("/run/scorbot/scorbotd.sock")
    assert default_run_dir({"STATE_DIRECTORY": "/var/lib/scorbot"}) == Path("/var/lib/scorbot/runs")
    assert client_socket_path({"SCORBOT_SOCKET": "/x/y.sock"}) == Path("/x/y.sock")


def test_trajectory_errors_name_the_file_or_the_limit(tmp_path: Path) -> None:
    cfg = load_service_config(shipped("service/loopback.yaml"), env={})
    with pytest.raises(ConfigError, match="paper"):
        load_trajectory("no-such-name", arm=cfg.arm)
    bad = tmp_path / "t.yaml"
    bad.write_text("name: t\npoints: {A: [0, 0.4, -0.9]}\nstart: B\ncycle: [{hold_s: 1}]\n")
    with pytest.raises(ConfigError) as info:
        load_trajectory(bad, arm=cfg.arm)
    assert (info.value.source, info.value.key) == (str(bad), "start")
    fast = tmp_path / "fast.yaml"
    fast.write_text("name: fast\npoints: {A: [0, 0.4, -0.9], B: [2.0, 0.4, -0.9]}\nstart: A\n"
                    "cycle: [{move_to: B, duration_s: 1.0}]\n")
    with pytest.raises(TrajectoryLimitError) as limit:
        load_trajectory(fast, arm=cfg.arm)
    assert limit.value.joint == 1 and "move A->B" in limit.value.segment
    assert load_trajectory(fast).name == "fast"          # without an arm: parsed, not validated


def test_driver_override_merges_over_the_options_file_and_names_the_entry(tmp_path: Path) -> None:
    text = ENTRY.replace("options: {opts}}}", "options: {opts}, override: {{sim: {{watchdog_timeout_s: 0.4}}}}}}")
    cfg = load_service_config(write_entry(tmp_path, text), env={})
    assert cfg.driver_options["sim"]["watchdog_timeout_s"] == 0.4
    assert cfg.driver_options["sim"]["substeps"] == 10                    # the file's value stays
    bad = ENTRY.replace("options: {opts}}}", "options: {opts}, override: {{sim: {{watchdog_s: 0.4}}}}}}")
    entry = write_entry(tmp_path, bad)
    with pytest.raises(ConfigError) as info:
        load_service_config(entry, env={})
    assert info.value.source == str(entry) and info.value.key.startswith("driver.override.") \
        and "watchdog_s" in info.value.key


def test_controller_override_merges_over_the_controllers_file_and_names_the_entry(tmp_path: Path) -> None:
    """The 1 kHz recipe without a copied file: settings merged over each controller's file (its
    other settings stay), over the defaults of a controller without a file, from the file or
    from --set; a bad one names the entry file (or the option) and the override's key."""
    text = ENTRY + "controller_override: {{pd: {{gains: {{k_d: [1.0, 1.0, 1.0]}}}}, " \
                   "dhp: {{learning_rate_actor: [0.01, 0.01, 0.01]}}}}\n"
    entry = write_entry(tmp_path, text)
    cfg = load_service_config(entry, env={})
    assert cfg.controllers.pd.gains.k_d == (1.0, 1.0, 1.0)
    (tmp_path / "plain").mkdir()
    plain = load_service_config(write_entry(tmp_path / "plain"), env={}).controllers
    assert cfg.controllers.pd.gains.lambda_ == plain.pd.gains.lambda_ and plain.pd.gains.k_d == (1.2, 1.2, 1.2)
    assert cfg.controllers.pd == dataclasses.replace(plain.pd, gains=cfg.controllers.pd.gains)   # nothing else moved
    assert cfg.controllers.dhp.learning_rate_actor == (0.01, 0.01, 0.01)
    assert cfg.controllers.dhp.learning_rate_critic == (0.1, 0.1, 0.1)   # the default stays
    assert cfg.sources["controller_override"] == str(entry)
    cli = [parse_set_option("controller_override.dhp.learning_rate_critic=[0.01, 0.01, 0.01]")]
    assert load_service_config(entry, cli, env={}).controllers.dhp.learning_rate_critic == (0.01, 0.01, 0.01)
    for bad, key in (("controller_override: {{pd: {{gains: {{k_dd: 1}}}}}}", "controller_override.pd.gains"),
                     ("controller_override: {{ppd: {{}}}}", "controller_override.ppd"),
                     ("controller_override: {{pd: 3}}", "controller_override.pd"),
                     ("controller_override: [1]", "controller_override")):
        entry = write_entry(tmp_path, ENTRY + bad + "\n")
        with pytest.raises(ConfigError) as info:
            load_service_config(entry, env={})
        assert info.value.source == str(entry) and info.value.key.startswith(key), (bad, info.value)
    with pytest.raises(ConfigError) as info:
        load_service_config(write_entry(tmp_path), [parse_set_option("controller_override.dhp.gamma=7")], env={})
    assert info.value.source == "command line --set controller_override.dhp.gamma"
    assert info.value.key == "controller_override.dhp.gamma"
    # An option that creates a mapping under an unknown key: the error is on that key, and it
    # still names the option, not the entry file.
    for option, key in (("controller_override.dhp.gains.nope.x=1", "controller_override.dhp.gains.nope"),
                        ("loop.nope.x=1", "loop.nope")):
        with pytest.raises(ConfigError) as info:
            load_service_config(write_entry(tmp_path), [parse_set_option(option)], env={})
        assert info.value.source == f"command line --set {option.split('=')[0]}" and info.value.key == key, info.value


def test_only_regular_files_below_the_cap_are_read(tmp_path: Path) -> None:
    import os

    from config.files import MAX_FILE_BYTES, read_yaml

    fifo = tmp_path / "t.fifo"
    os.mkfifo(fifo)                               # opening it for reading would block for ever
    big = tmp_path / "big.yaml"
    big.write_text("name: big\n" + "# padding\n" * (MAX_FILE_BYTES // 10 + 1))
    cases = [(fifo, "a FIFO"), (Path("/dev/zero"), "a character device"), (tmp_path, "a directory"),
             (big, f"limit of {MAX_FILE_BYTES} bytes")]
    for path, why in cases:
        for load in (load_trajectory, read_yaml, lambda p: load_service_config(p, env={})):
            with pytest.raises(ConfigError) as info:
                load(path)
            assert info.value.source == str(path) and why in str(info.value), (path, load)
    entry = write_entry(tmp_path, arm=str(fifo))  # an included file is checked the same way
    with pytest.raises(ConfigError) as info:
        load_service_config(entry, env={})
    assert info.value.source == str(fifo) and "a FIFO" in info.value.allowed


def test_an_unknown_top_level_key_lists_every_allowed_key(tmp_path: Path) -> None:
    entry = write_entry(tmp_path, ENTRY + "colour: red\n")
    with pytest.raises(ConfigError) as info:
        load_service_config(entry, env={})
    allowed = info.value.allowed.split("allowed keys: ")[1].split(", ")
    assert {"loop", "safety", "service", "arm", "driver", "controllers", "format", "description",
            "motor_direction", "controller_override"} == set(allowed)
    assert f"{entry}:7: colour" in str(info.value)            # the file and the line of the key


def test_a_duplicate_key_is_refused_with_both_lines(tmp_path: Path) -> None:
    entry = write_entry(tmp_path, ENTRY + "loop: {{period_s: 0.02}}\n")
    with pytest.raises(ConfigError) as info:
        load_service_config(entry, env={})
    text = str(info.value)
    assert str(entry) in text and "duplicate key 'loop'" in text and "first given at line 5" in text
    assert info.value.line == 7
    nested = write_entry(tmp_path, ENTRY.replace("{{period_s: 0.01}}", "{{period_s: 0.01, period_s: 0.02}}"))
    with pytest.raises(ConfigError, match="duplicate key 'period_s'"):
        load_service_config(nested, env={})


def test_yaml_merge_keys_are_not_duplicates() -> None:
    from config.files import parse_yaml

    assert parse_yaml("base: &b {x: 1, y: 2}\nc: {<<: *b, x: 3}\n")["c"] == {"x": 3, "y": 2}


def test_an_alias_bomb_is_refused_before_it_is_expanded(tmp_path: Path) -> None:
    from config.files import MAX_YAML_VALUES, read_yaml

    lines = ["a0: &a0 [x, x, x, x, x, x, x, x, x, x]"]
    lines += [f"a{i}: &a{i} [{', '.join([f'*a{i - 1}'] * 10)}]" for i in range(1, 9)]   # 10^9 values
    bomb = tmp_path / "bomb.yaml"
    bomb.write_text("\n".join(lines) + "\n")
    with pytest.raises(ConfigError) as info:
        read_yaml(bomb)
    assert info.value.source == str(bomb) and f"more than {MAX_YAML_VALUES} values" in info.value.allowed
    small = tmp_path / "ok.yaml"                       # a few aliases are still fine
    small.write_text("p: &p [0.0, 0.4, -0.9]\nq: *p\n")
    assert read_yaml(small)["q"] == [0.0, 0.4, -0.9]


def test_a_bad_socket_mode_names_the_key_not_the_whole_section(tmp_path: Path) -> None:
    entry = write_entry(tmp_path, ENTRY.replace("log_level: info", "log_level: info, socket_mode: \"0666\", "
                                                "max_clients: 4, reply_timeout_s: 2.0"))
    with pytest.raises(ConfigError) as info:
        load_service_config(entry, env={})
    text = str(info.value)
    assert "service.socket_mode = '0666'" in text and "max_clients" not in text and "{" not in text


def test_a_trajectory_error_names_the_file_and_line() -> None:
    path = Path(__file__).parent / "data" / "bad-unknown-key.yaml"
    with pytest.raises(ConfigError) as info:
        load_trajectory(path)
    assert str(info.value).startswith(f"{path}:8: repeats = 3: unknown key")


def test_key_line_follows_lists_and_nested_keys() -> None:
    from config.files import key_line

    text = "name: t\ncycle:\n  - {hold_s: 1}\n  - move_to: G\n    duration_s: .inf\n"
    assert key_line(text, "cycle[1].duration_s") == 5 and key_line(text, "cycle[0]") == 3
    assert key_line(text, "name") == 1 and key_line(text, "colour") is None
    assert key_line("a: [unclosed", "a") is None
