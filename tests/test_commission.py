"""scorbotctl commission's activity (issue 11) through the real loop on the loopback driver:
the inferred motor direction for arms wired both ways, refusal on an implausible response, and
the stops (e-stop, operator stop, runaway, a fault) that end it at once with the outputs off;
and --write's edit of a deployment file."""
from __future__ import annotations

import dataclasses
from pathlib import Path

import pytest

from support.daemon_rig import DaemonRig

from config.deployment_edit import set_motor_direction
from config.loader import load_service_config
from config.schema import ConfigError
from daemon.cli_format import format_commission
from daemon.commission import CommissionSettings
from daemon.safety import SafetyConfig, State

ROOT = Path(__file__).resolve().parents[1]
#: Resting on the shoulder's lower end stop (where an unpowered arm sags to), the elbow near
#: its slow equilibrium: commissioning's starting pose.
REST = (0.0, -0.611, -0.2)
RAISES_COUNTS = (-1, -1, 1)     # the shipped arm's encoder signs: positive duty raises the counts


def _rig(wiring=(1, 1, 1), settings: CommissionSettings | None = None, **kw) -> DaemonRig:
    safety = SafetyConfig(commission=settings or CommissionSettings())
    return DaemonRig(absolute=False, initial_q=REST, motor_direction=wiring, safety=safety, **kw)


def _commission(rig: DaemonRig, **kw) -> dict:
    reply = rig.request("commission", **kw)
    assert reply.ok, reply.message
    assert rig.state is State.COMMISSIONING
    rig.run_until(lambda: rig.state is not State.COMMISSIONING, 2000)
    return rig.loop.status().commission


@pytest.mark.parametrize("wiring", [(1, 1, 1), RAISES_COUNTS, (1, -1, -1)])
def test_commission_infers_the_wiring_and_ends_powered_off(wiring):
    rig = _rig(wiring)
    try:
        report = _commission(rig)
        assert report["end"] == "finished" and report["ok"]
        assert report["inferred_direction"] == list(wiring)
        assert rig.state is State.DISABLED and rig.sim.enabled == (False, False, False)
        for r in report["joints"]:
            assert r["plausible"] and r["counts"]["+"] is not None and r["counts"]["-"] is not None
            lo, hi = CommissionSettings().rate_rad_s_per_u
            assert lo <= abs(r["rate_rad_s_per_u"]) <= hi
        table = format_commission(report)
        assert "joint" in table and "finished" in table and table.count("yes") == 3
    finally:
        rig.close()


def test_one_joint_only_and_a_pulse_ends_at_the_travel_limit():
    rig = _rig(settings=CommissionSettings(pulse_u=0.5, travel_limit_rad=0.03, runaway_rad=0.3))
    try:
        report = _commission(rig, joints=(1,))
        (r,) = report["joints"]
        assert r["joint"] == 1 and r["plausible"]
        assert r["seconds"]["+"] < CommissionSettings().pulse_s      # ended by the travel limit, not the clock
        k = rig.arm.encoders.counts_per_rad[0]
        assert abs(r["counts"]["+"]) / k >= 0.03
    finally:
        rig.close()


def test_a_joint_that_does_not_move_is_refused_and_the_later_joints_are_not_pulsed():
    rig = _rig()
    try:
        rig.sim.faults.stall(2)                       # a locked rotor (or an unpowered motor)
        report = _commission(rig)
        assert report["end"].startswith("refused: joint 2: no motion") and not report["ok"]
        j1, j2, j3 = report["joints"]
        assert j1["plausible"] and not j2["plausible"] and j3["counts"]["+"] is None
        assert report["inferred_direction"] == [1, 1, 1]      # only joint 1's, which matched anyway
        assert rig.state is State.DISABLED
    finally:
        rig.close()


def _synthetic(rate_counts_s: float, settings: CommissionSettings = CommissionSettings()) -> dict:
    """Commissioning.step fed by an encoder that counts ``rate_counts_s`` per unit u (no physics)."""
    from controller.arm import ArmConfig
    from daemon.commission import Commissioning

    arm, h = ArmConfig(), 0.01
    c = Commissioning(arm, settings, (1,), (0.0, 0.0, 0.0), (0, 0, 0), 0.0)
    counts, t = 0.0, 0.0
    while not c.done:
        u = c.step(t, (counts * arm.encoders.direction[0] / arm.encoders.counts_per_rad[0], 0.0, 0.0),
                   (int(counts), 0, 0), (False, False, False))
        counts += rate_counts_s * u[0] * h
        t += h
    return c.report.to_dict()


def test_motion_of_the_wrong_size_is_refused():
    # 80 counts/s per u on a joint of 8130 counts/rad: 0.01 rad/s per u, an encoder channel dead
    # or counts_per_rad far too large; 1.2e5 counts/s per u (15 rad/s per u): counts_per_rad far too small.
    for rate in (80.0, 1.2e5):
        report = _synthetic(rate, CommissionSettings(min_counts=1))
        assert report["end"].startswith("refused: joint 1") and "outside the plausible" in report["end"], report
    assert _synthetic(8130.0)["ok"]                           # 1 rad/s per u: plausible


def test_an_estop_during_commissioning_ends_it_at_once_outputs_off():
    rig = _rig()
    try:
        assert rig.request("commission").ok
        rig.cycles(40)                                  # into joint 1's first pulse
        assert rig.sim.applied != (0.0, 0.0, 0.0)
        rig.sim.faults.press_estop()
        rig.cycles(1)
        assert rig.state is State.ESTOP and rig.sim.applied == (0.0, 0.0, 0.0)
        assert rig.loop.status().commission["end"].startswith("aborted: estop_input")
    finally:
        rig.close()


def test_an_operator_stop_ends_it_at_once_and_powers_off():
    rig = _rig()
    try:
        assert rig.request("commission").ok
        rig.cycles(40)
        assert rig.request("stop").ok
        assert rig.state is State.DISABLED and rig.sim.enabled == (False, False, False)
        assert "operator stop" in rig.loop.status().commission["end"]
    finally:
        rig.close()


def test_a_joint_running_past_runaway_rad_ends_it_at_once():
    rig = _rig(settings=CommissionSettings(pulse_u=0.5, travel_limit_rad=0.1, runaway_rad=0.11))
    try:
        report = _commission(rig, joints=(1,))        # the pulse ends at 0.1 rad; it coasts on past 0.11
        assert report["end"].startswith("aborted: joint 1 moved") and rig.state is State.DISABLED
    finally:
        rig.close()


def test_a_fault_while_commissioning_powers_off_without_a_controlled_stop():
    rig = _rig()
    try:
        assert rig.request("commission").ok
        rig.cycles(40)
        rig.sim.faults.jump(1, 5000)                  # an encoder jump: category 0
        rig.cycles(1)
        assert rig.state is State.FAULT and rig.sim.applied == (0.0, 0.0, 0.0)
        assert rig.loop.status().commission["end"].startswith("aborted: encoder_jump")
    finally:
        rig.close()


def test_commission_is_refused_unless_disabled():
    rig = _rig()
    try:
        assert rig.request("start").ok
        reply = rig.request("commission")
        assert reply.code == "refused" and "DISABLED" in reply.message
    finally:
        rig.close()


# --------------------------------------------------------------------------- --write

def _entry(tmp_path: Path, extra: str = "") -> Path:
    text = (ROOT / "config" / "service" / "scorbot-serial.yaml").read_text().replace("../", str(ROOT / "config") + "/")
    path = tmp_path / "scorbotd.yaml"
    path.write_text(text + extra)
    return path


def test_write_takes_up_the_commented_key_keeps_the_comments_and_loads(tmp_path: Path):
    path = _entry(tmp_path)
    assert "# motor_direction:" in path.read_text()
    old, new = set_motor_direction(path, (-1, -1, 1))
    assert (old, new) == (None, (-1, -1, 1))
    text = path.read_text()
    assert "motor_direction: [-1, -1, 1]" in text and "# Deployment: the real arm" in text
    assert load_service_config(path).arm.motors.direction == (-1, -1, 1)
    assert set_motor_direction(path, (1, -1, 1)) == ((-1, -1, 1), (1, -1, 1))
    assert text.count("motor_direction") == path.read_text().count("motor_direction")   # replaced, not added


def test_write_appends_the_key_when_absent_and_refuses_what_would_not_load(tmp_path: Path):
    path = tmp_path / "d.yaml"
    path.write_text(_entry(tmp_path).read_text().replace("# motor_direction", "# (none)"))
    set_motor_direction(path, (1, 1, -1))
    assert load_service_config(path).arm.motors.direction == (1, 1, -1)
    with pytest.raises(ConfigError, match="motor_direction"):
        set_motor_direction(path, (1, 0, 1))
    arm_file = tmp_path / "arm.yaml"
    arm_file.write_text("name: x\n")
    with pytest.raises(ConfigError, match="deployment"):
        set_motor_direction(arm_file, (1, 1, 1))
    assert load_service_config(path).arm.motors.direction == (1, 1, -1)      # left as it was
