"""Bring-up end to end (issue 11): a serial box and a CAN node on which positive duty raises the
counts (the shipped arm's encoder signs -1, -1, +1: joints 1 and 2 are wired the other way
round from the project's own emulator), driven by the real scorbotd with the deployment's
default motor direction.  ``start`` then drives joints 1 and 2 into positive feedback (a fault,
outputs off); ``scorbotctl commission --write FILE`` detects it and fixes the file; after a
restart ``start`` holds, ``home`` and a shortened paper run succeed.

The arm's home switches sit just ahead of where the unpowered arm rests (the shoulder on its
lower end stop, the elbow near its slow equilibrium), so homing takes seconds; the run is a
2.3 s trajectory in place of the paper's 45 s.  Deadlines are generous polls.
"""
from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import pytest
import yaml

from support.daemon_rig import with_homing
from support.device_daemon import DeviceDaemon, deployment
from support.rig_can import unique_channel

from config.schema import to_plain
from controller.arm import ArmConfig
from drivers.emulators.serial_box import start_emulator_thread
from drivers.sim_arm import SimArmOptions
from test_cli import ctl

pytestmark = pytest.mark.slow

REST = (0.0, -0.611, -0.2)            # where the unpowered arm rests (see the module docstring)
RAISES_COUNTS = (-1, -1, 1)
#: A shortened paper run: from the ready pose out and back (2.3 s), validated by the daemon.
SHORT_PAPER = {"format": 1, "name": "paper-short",
               "points": {"S": [0.1, -0.4, -0.5], "G": [0.3, -0.25, -0.7]}, "start": "S",
               "cycle": [{"hold_s": 0.3}, {"move_to": "G", "duration_s": 1.0}, {"move_to": "S", "duration_s": 1.0}]}


def _quick_arm(tmp_path: Path) -> tuple[ArmConfig, Path]:
    arm = with_homing(ArmConfig(), switch_edge_rad=(0.1, -0.45, -0.4), ready_pose_rad=(0.1, -0.4, -0.5),
                      timeout_s=30.0)
    path = tmp_path / "arm.yaml"
    path.write_text(yaml.safe_dump(json.loads(json.dumps(to_plain(arm))), sort_keys=False))
    return arm, path


def _bring_up(tmp_path: Path, make_daemon) -> None:
    entry = tmp_path / "scorbotd.yaml"
    traj = tmp_path / "paper-short.yaml"
    traj.write_text(yaml.safe_dump(SHORT_PAPER, sort_keys=False))
    d = make_daemon(entry)
    try:
        d.wait_until(lambda: d.status()["cycle"] > 0, "the loop's first cycle")
        # The wrong direction: the hold law pushes joints 1 and 2 away, a fault powers off.
        code, _, err = ctl(d, "start")
        assert code == 0, err
        d.wait_until(lambda: d.state() == "FAULT", "the runaway's fault")
        assert d.faults()[0]["kind"] in ("following_error", "encoder_jump", "soft_limit", "hard_limit"), d.faults()
        d.wait_until(lambda: ctl(d, "reset")[0] == 0, "an accepted reset")
        # commission detects it and --write fixes the deployment file
        code, out, err = ctl(d, "commission", "--write", str(entry))
        assert code == 0, out + err
        assert "joint(s) 1, 2 changed" in out and "-1, -1, 1" in out, out
        assert "motor_direction: [-1, -1, 1]" in entry.read_text()
        code, out, _ = ctl(d, "commission", "--joint", "2", "--json")   # machine-readable, one joint
        data = json.loads(out)["data"]
        assert code == 0 and data["written"] is None, out + json.dumps(d.faults())
        assert [r["joint"] for r in data["report"]["joints"]] == [2]
        assert data["report"]["inferred_direction"] == [1, -1, 1]   # joint 2 measured, the rest as running
    finally:
        assert d.stop() == 0, d.log()
    d = make_daemon(entry)                                      # the fixed file in force
    try:
        d.wait_until(lambda: d.status()["cycle"] > 0, "the loop's first cycle")
        code, _, err = ctl(d, "start")
        assert code == 0, err
        d.wait_until(lambda: d.state() == "ENABLED", "ENABLED")
        code, out, err = ctl(d, "home", "--wait", "--timeout", "30")
        assert code == 0, out + err
        code, out, err = ctl(d, "run", str(traj), "--wait", "--timeout", "30")
        assert code == 0, out + err
        assert d.status()["last_result"]["end_reason"] == "finished"
        assert d.state() == "ENABLED" and not d.faults()
    finally:
        assert d.stop() == 0, d.log()


def test_serial_box_where_positive_duty_raises_counts_commission_fixes_it(tmp_path: Path) -> None:
    arm, arm_path = _quick_arm(tmp_path)
    with start_emulator_thread(arm, SimArmOptions(initial_q_rad=REST, motor_direction=RAISES_COUNTS)) as box:
        def make(entry: Path) -> DeviceDaemon:
            if not entry.exists():
                deployment(entry, "scorbot-serial", {"port": box.device_path}, arm=arm_path)
            return DeviceDaemon(tmp_path, entry)

        _bring_up(tmp_path, make)


def test_can_node_where_positive_duty_raises_counts_commission_fixes_it(tmp_path, request) -> None:
    arm, arm_path = _quick_arm(tmp_path)
    channel = unique_channel(request)

    def make(entry: Path) -> DeviceDaemon:
        if not entry.exists():
            deployment(entry, "daq-can", {}, arm=arm_path)
        return DeviceDaemon(tmp_path, entry, can_channel=channel, arm=arm_path,
                            sim={"initial_q_rad": list(REST), "motor_direction": list(RAISES_COUNTS)})

    _bring_up(tmp_path, make)
