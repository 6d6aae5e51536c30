"""The daemon rig: a ControlLoop on the simulated clock over a loopback driver.

Shared by the daemon core's tests (state machine, faults, homing, telemetry, loop).  Every
request goes through ``ControlLoop.submit`` and is answered within the next cycles, exactly as
the socket server would see it.
"""
from __future__ import annotations

import dataclasses
from pathlib import Path
from typing import Any

import numpy as np

from controller.arm import ArmConfig
from controller.factory import ControllersConfig
from controller.trajectory import Trajectory, point_to_point
from daemon.clock import SimClock
from daemon.loop import ControlLoop, LoopConfig
from daemon.operator import OperatorReply, OperatorRequest
from daemon.safety import SafetyConfig, State
from drivers.loopback import LoopbackDriver, LoopbackOptions
from drivers.sim_arm import SimArm, SimArmOptions

#: A pose well inside every limit and away from the home switches.
POSE = (0.0, 0.4, -0.9)


class DaemonRig:
    """A loop, its loopback driver and the simulated arm, opened; call :meth:`close`."""

    def __init__(self, *, arm: ArmConfig | None = None, absolute: bool = True, initial_q: tuple = POSE,
                 run_root: Path | None = None, loop: LoopConfig | None = None,
                 safety: SafetyConfig | None = None, report_velocity: bool = True, **sim_kw: Any) -> None:
        self.arm = arm or ArmConfig()
        self.loop_config = loop or LoopConfig(gc_freeze=False)
        self.clock = SimClock(self.loop_config.period_s)
        sim = SimArmOptions(initial_q_rad=initial_q, absolute_encoders=absolute, **sim_kw)
        self.driver = LoopbackDriver(self.arm, LoopbackOptions(sim=sim, report_velocity=report_velocity),
                                     self.clock.now)
        self.loop = ControlLoop(arm=self.arm, driver=self.driver, controllers=ControllersConfig(),
                                loop=self.loop_config, safety=safety or SafetyConfig(), clock=self.clock,
                                run_root=run_root, keep_telemetry=True)
        self.loop.open()

    @property
    def sim(self) -> SimArm:
        return self.driver.sim

    @property
    def state(self) -> State:
        return self.loop.state

    def cycles(self, n: int) -> None:
        for _ in range(n):
            self.loop.run_cycle()

    def request(self, kind: str, **kw: Any) -> OperatorReply:
        """Submit and run cycles until answered (a reset takes two)."""
        fut = self.loop.submit(OperatorRequest(kind, source="test", **kw))
        for _ in range(3):
            if fut.done():
                break
            self.loop.run_cycle()
        assert fut.done(), f"{kind} not answered within 3 cycles"
        return fut.result()

    def run_until(self, predicate, limit: int) -> int:
        """Run cycles until ``predicate()``; returns the cycles taken (fails the test at ``limit``)."""
        for n in range(1, limit + 1):
            self.loop.run_cycle()
            if predicate():
                return n
        raise AssertionError(f"condition not reached within {limit} cycles; state {self.state.name}, "
                             f"faults {[f.cause for f in self.loop.status().faults]}")

    def applied(self) -> np.ndarray:
        return np.array(self.sim.applied)

    def close(self) -> None:
        self.loop.close()


def short_move(rig: DaemonRig, delta: tuple = (0.2, 0.15, -0.15), name: str = "short") -> Trajectory:
    """A validated-shape point-to-point trajectory from the rig's pose (about 2 s)."""
    q0 = np.array(rig.sim.q_true)
    t = point_to_point(q0, q0 + np.array(delta), rig.arm.limits, name=name, speed_fraction=0.8, settle_s=0.3)
    return t


def calibrate_by_hand(rig: DaemonRig, drift_rad: tuple = (0.0, 0.0, 0.0)) -> None:
    """Calibrate the incremental rig as a homing would, with a zero that drifted by ``drift_rad``."""
    rig.loop.measurement.offset = [float(q) + d for q, d in zip(rig.sim.q_true, drift_rad)]
    rig.loop.measurement.homed = [True, True, True]


def with_homing(arm: ArmConfig, **changes: Any) -> ArmConfig:
    """The arm config with some homing settings changed."""
    return dataclasses.replace(arm, homing=dataclasses.replace(arm.homing, **changes))
