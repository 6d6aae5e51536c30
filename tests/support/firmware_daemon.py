"""scorbotd on the scorbot-serial deployment, its port the firmware in simavr (the co-simulation).

Shared by the end-to-end test (a short trajectory) and ``bench/firmware_cosim.py`` (the paper's
trajectory).  The arm config is the shipped one with the home switches just ahead of a pose that
gravity barely moves (the upper arm near vertical), so the unpowered arm stays put while the
daemon starts, and a homing takes seconds; everything else (driver options, controllers,
limits) is the shipped scorbot-serial deployment.
"""
from __future__ import annotations

import io
import os
import signal
import subprocess
import sys
from pathlib import Path

import yaml

from config.files import read_yaml, shipped
from config.schema import build
from controller.arm import ArmConfig
from daemon import cli
from daemon.safety import SafetyConfig
from drivers.emulators.firmware_box import FirmwareBoxHandle, start_firmware_box
from drivers.sim_arm import SimArmOptions
from support.processes import wait_until

ROOT = Path(__file__).resolve().parents[2]
#: Power-up pose of the simulated arm [rad]: the upper arm near vertical, where gravity's torque
#: is small (the unpowered arm drifts about 0.01 rad in 4 s).
START_Q = (0.0, 1.5, -0.1)
#: The box watchdog the daemon sets at open [ms] (the shipped 50 ms widened: on a loaded machine
#: the daemon and the simulation both lose the CPU for hundreds of ms at a time).
BOX_WATCHDOG_MS = 1000
#: How far ahead of START_Q each home switch sits, every joint searching in +q (away from any
#: sag) [rad].
EDGE_AHEAD_RAD = 0.06


def quick_arm_data() -> dict:
    """The shipped arm YAML with the quick homing."""
    data = read_yaml(shipped("arm/scorbot-er4pc.yaml"))
    data["homing"]["search_direction"] = [1, 1, 1]
    data["homing"]["switch_edge_rad"] = [q + EDGE_AHEAD_RAD for q in START_Q]
    data["homing"]["ready_pose_rad"] = list(START_Q)
    data["homing"]["timeout_s"] = 60.0
    return data


class FirmwareDaemon:
    """The firmware box (co-simulation) and a scorbotd process using it; call :meth:`close`.

    Attributes: ``box`` (the co-simulation handle), ``socket``, ``run_dir``, ``proc``.
    """

    def __init__(self, tmp: Path, *, realtime: bool = True) -> None:
        arm_path = tmp / "arm.yaml"
        arm_path.write_text(yaml.safe_dump(quick_arm_data()))
        arm = build(ArmConfig, read_yaml(arm_path), source=str(arm_path))
        entry = read_yaml(shipped("service/scorbot-serial.yaml"))
        entry["arm"] = str(arm_path)
        entry["driver"]["options"] = str(shipped("drivers/scorbot-serial.yaml"))
        entry["controllers"] = {k: str(shipped(f"controllers/{k}.yaml")) for k in entry["controllers"]}
        # A loaded machine may miss many deadlines in a row; the test is about the path, not timing.
        entry["loop"] = {**(entry.get("loop") or {}), "overrun_fault_count": 100000}
        entry["service"] = {k: v for k, v in entry["service"].items() if k not in ("socket_group", "socket_mode")}
        entry_path = tmp / "scorbotd.yaml"
        entry_path.write_text(yaml.safe_dump(entry))
        driver = read_yaml(shipped("drivers/scorbot-serial.yaml"))
        self.box: FirmwareBoxHandle = start_firmware_box(
            arm, SimArmOptions(initial_q_rad=START_Q), realtime=realtime,
            duty_permille_per_u=float(driver["duty_permille_per_u"]))
        self.socket = tmp / "run" / "scorbotd.sock"
        self.run_dir = tmp / "runs"
        self.log_path = tmp / "scorbotd.log"
        # The reply deadline, the misses and the box watchdog are widened: on a loaded machine the
        # daemon and the simulation both lose the CPU for hundreds of ms at a time.  The driver,
        # its protocol and the firmware are the shipped ones.
        args = [sys.executable, "-m", "daemon.service", "--config", str(entry_path),
                "--socket", str(self.socket), "--run-dir", str(self.run_dir),
                "--set", f"driver.override.port={self.box.device_path}",
                "--set", "driver.override.reply_timeout_s=0.5",
                "--set", "driver.override.max_consecutive_misses=6",
                "--set", "driver.override.open_timeout_s=5.0",
                "--set", f"driver.override.watchdog_ms={BOX_WATCHDOG_MS}"]
        if "driver_miss_span_s" in SafetyConfig.__dataclass_fields__:   # the daemon's own miss tolerance
            args += ["--set", "safety.driver_miss_span_s=1.0"]
        env = {k: v for k, v in os.environ.items() if not k.startswith(("SCORBOT_", "NOTIFY_", "WATCHDOG_"))}
        self._log = open(self.log_path, "wb")
        try:
            self.proc = subprocess.Popen(args, cwd=ROOT, stdout=subprocess.DEVNULL, stderr=self._log, env=env)
            self.wait_until(self._answers_ping, "scorbotd to answer ping", 120.0)
        except BaseException:
            self.close()
            raise

    def ctl(self, *argv: str) -> tuple[int, str, str]:
        """``scorbotctl ARGV --socket ...`` in this process: (exit code, stdout, stderr)."""
        out, err = io.StringIO(), io.StringIO()
        code = cli.main([*argv, "--socket", str(self.socket)], out, err)
        return code, out.getvalue(), err.getvalue()

    def status(self) -> dict:
        with cli.Client(self.socket, timeout_s=5.0) as c:
            return c.request("status").data

    def _answers_ping(self) -> bool:
        if self.proc.poll() is not None:
            raise AssertionError(f"scorbotd exited with {self.proc.returncode}: {self.log()[-3000:]}")
        try:
            with cli.Client(self.socket, timeout_s=5.0) as c:
                return c.request("ping").ok
        except cli.DaemonUnreachable:
            return False

    def wait_until(self, cond, what: str, limit_s: float) -> None:
        wait_until(cond, what, limit_s, self.log, poll_s=0.1, log_chars=3000)

    def log(self) -> str:
        return self.log_path.read_text(errors="replace")

    def close(self) -> int | None:
        """SIGTERM scorbotd (a controlled stop), then end the co-simulation; the daemon's exit code."""
        code = None
        proc = getattr(self, "proc", None)
        try:
            if proc is not None:
                if proc.poll() is None:
                    proc.send_signal(signal.SIGTERM)
                try:
                    code = proc.wait(timeout=60)
                except subprocess.TimeoutExpired:
                    proc.kill()
                    code = proc.wait()
        finally:
            self._log.close()
            self.box.stop()
        return code
