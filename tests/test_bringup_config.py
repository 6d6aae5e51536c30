"""The bring-up settings in the shipped files (issue 11): the real-arm deployments run on
SCHED_FIFO with locked memory and the unit grants both; the deployment's motor_direction
overrides the arm file's and is checked; reply deadlines come from the period by default."""
from __future__ import annotations

import configparser
from pathlib import Path

import pytest

from config.loader import load_service_config
from config.schema import ConfigError
from drivers.registry import create_driver

ROOT = Path(__file__).resolve().parents[1]
REAL_ARM = ("scorbot-serial", "daq-can")


def _unit_limits() -> dict[str, str]:
    parser = configparser.ConfigParser(strict=False, interpolation=None)
    parser.optionxform = str          # systemd keys are case-sensitive
    parser.read_string("\n".join(ln for ln in (ROOT / "systemd" / "scorbotd.service").read_text().splitlines()
                                 if not ln.startswith(("DeviceAllow", "SystemCallFilter"))))
    return dict(parser["Service"])


@pytest.mark.parametrize("name", REAL_ARM)
def test_real_arm_configs_ask_for_sched_fifo_and_locked_memory_that_the_unit_grants(name):
    cfg = load_service_config(ROOT / "config" / "service" / f"{name}.yaml")
    limits = _unit_limits()
    assert cfg.loop.lock_memory and limits["LimitMEMLOCK"] == "infinity"
    assert cfg.loop.realtime_priority is not None
    assert 1 <= cfg.loop.realtime_priority <= int(limits["LimitRTPRIO"])


@pytest.mark.parametrize("name", REAL_ARM)
def test_real_arm_drivers_derive_their_deadline_from_the_period(name):
    cfg = load_service_config(ROOT / "config" / "service" / f"{name}.yaml")
    driver = create_driver(cfg.driver, cfg.arm, cfg.driver_options)
    driver.set_cycle_period(cfg.loop.period_s)
    assert "derived from the period" in driver.timeout_settings()


def test_the_deployments_motor_direction_overrides_the_arm_file(tmp_path: Path):
    entry = (ROOT / "config" / "service" / "loopback.yaml").read_text().replace("../", str(ROOT / "config") + "/")
    path = tmp_path / "d.yaml"
    path.write_text(entry + "motor_direction: [-1, -1, 1]\n")
    cfg = load_service_config(path)
    assert cfg.arm.motors.direction == (-1, -1, 1) and cfg.sources["motor_direction"] == str(path)
    assert load_service_config(ROOT / "config" / "service" / "loopback.yaml").arm.motors.direction == (1, 1, 1)
    path.write_text(entry + "motor_direction: [-1, 0, 1]\n")
    with pytest.raises(ConfigError, match="motor_direction"):
        load_service_config(path)
