"""scorbotd with the scorbot-serial deployment through the real firmware in simavr: start, home,
run a trajectory, stop (the whole paper run is ``bench/firmware_cosim.py --paper``: 45 s of
real time is too long for the suite)."""
from __future__ import annotations

from pathlib import Path

import pytest
import yaml

from daemon.telemetry import load_run
from support.firmware_daemon import START_Q, FirmwareDaemon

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
        # The arm followed the reference through the firmware's encoders and PWM (a PD run on
        # a simulation that may run slower than the wall clock: a loose bound, not a quality index).
        assert abs(run.data["e"][tracked]).max() < 0.2
        assert d.box.avr_time_s > 3.0
        code, _, err = d.ctl("stop")
        assert code == 0, err
    finally:
        exit_code = d.close()
    assert exit_code == 0, d.log()[-3000:]
