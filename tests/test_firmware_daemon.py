"""scorbotd with the scorbot-serial deployment through the real firmware in simavr: start, home,
run a trajectory, stop (the whole paper run is ``bench/firmware_cosim.py --paper``: 45 s of
real time is too long for the suite)."""
from __future__ import annotations

import os
import signal
from pathlib import Path

import numpy as np
import pytest
import yaml

from daemon.telemetry import load_run
from drivers.emulators.firmware_box import F_CPU_HZ, PWM_PERIOD_CYCLES
from support.firmware_daemon import BOX_WATCHDOG_MS, START_Q, FirmwareDaemon
from support.processes import loop_process_pid

pytestmark = [pytest.mark.firmware, pytest.mark.slow]

#: 2.6 s out of the ready pose and back, inside every limit.
TRAJECTORY = {
    "format": 1, "name": "fw-short",
    "points": {"S": list(START_Q), "G": [START_Q[0] + 0.3, START_Q[1] - 0.2, START_Q[2] - 0.2]},
    "start": "S",
    "cycle": [{"hold_s": 0.3}, {"move_to": "G", "duration_s": 1.2}, {"move_to": "S", "duration_s": 1.2}],
}


def test_scorbotd_starts_homes_and_runs_a_trajectory_through_the_firmware(tmp_path: Path) -> None:
    traj = tmp_path / "fw-short.yaml"
    traj.write_text(yaml.safe_dump(TRAJECTORY))
    d = FirmwareDaemon(tmp_path)
    try:
        code, _, err = d.ctl("start")
        assert code == 0, err
        code, _, err = d.ctl("home", "--wait")
        assert code == 0, f"{err}\n{d.log()[-3000:]}"
        status = d.status()
        assert status["homed"] == [True, True, True] and not status["faults"]
        code, out, err = d.ctl("run", str(traj), "--controller", "pd", "--wait")
        assert code == 0, f"{err}\n{d.log()[-3000:]}"
        [run_dir] = [p for p in d.run_dir.iterdir() if p.name.endswith("-fw-short-pd")]
        run = load_run(run_dir)
        assert run.result is not None and run.result["end_reason"] == "finished", run.result
        tracked = run.data["phase"] == 2
        assert tracked.sum() > 100
        # The arm followed the reference through the firmware's encoders and PWM: every joint
        # covered most of its move toward G, and the error never reached the whole move (PD lags
        # by up to 0.2 rad at the turns, on the loopback too: README; a path test, not a quality
        # index).
        s_, g = np.array(TRAJECTORY["points"]["S"]), np.array(TRAJECTORY["points"]["G"])
        travelled = np.abs(run.data["q"][tracked] - s_).max(axis=0)
        assert (travelled > 0.5 * np.abs(g - s_)).all(), travelled
        assert np.abs(run.data["e"][tracked]).max() < 0.3
        assert d.box.avr_time_s > 3.0
        code, _, err = d.ctl("stop")
        assert code == 0, err
    finally:
        exit_code = d.close()
    assert exit_code == 0, d.log()[-3000:]


def test_killing_the_loop_process_leaves_the_firmware_watchdog_to_switch_the_drives_off(tmp_path: Path) -> None:
    """docs/safety.md "The two processes": the loop process dies -> the service reports FAULT and
    exits 1, and the box's own watchdog (the firmware's, not the daemon's) takes the drive off the
    motors within its timeout of the last command.  Measured on the PWM pins, in AVR time."""
    d = FirmwareDaemon(tmp_path)
    try:
        code, _, err = d.ctl("start")
        assert code == 0, err
        box = d.box
        # Powered and holding against gravity: the H-bridges are driven.
        d.wait_until(lambda: any(off >= box.avr_cycle - 2 * PWM_PERIOD_CYCLES for off in box.pwm_off_cycle),
                     "the hold law to drive the motors", 60.0)
        os.kill(loop_process_pid(d.proc.pid), signal.SIGKILL)
        killed_cycle = box.avr_cycle
        assert d.proc.wait(timeout=60) == 1
        assert "loop_process_died" in d.log()
        window = (BOX_WATCHDOG_MS + 200) * F_CPU_HZ // 1000
        d.wait_until(lambda: box.avr_cycle > killed_cycle + window, "the box's watchdog timeout to pass", 120.0)
        now = box.avr_cycle
        # Every channel went off, no later than the watchdog timeout after the kill (the last
        # command came before it), and stayed off.
        assert all(off < now - 2 * PWM_PERIOD_CYCLES for off in box.pwm_off_cycle), (box.pwm_off_cycle, now)
        assert all(off <= killed_cycle + (BOX_WATCHDOG_MS + 5) * F_CPU_HZ // 1000 for off in box.pwm_off_cycle), \
            (box.pwm_off_cycle, killed_cycle)
        assert tuple(box.sim.applied) == (0.0, 0.0, 0.0)                      # the plant gets no drive
    finally:
        d.close()
