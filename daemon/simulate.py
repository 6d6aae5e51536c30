"""The offline scenario: a trajectory through THE control loop on the simulated clock.

:func:`run_scenario` builds a loopback driver whose absolute encoders start at the trajectory's
start pose (no homing needed), a :class:`~daemon.loop.ControlLoop` on a
:class:`~daemon.clock.SimClock`, submits ``start`` then ``run``, and runs cycles until the run
ends.  The indices come from the recorded telemetry (``phase == 2``), exactly as
:func:`daemon.telemetry.run_indices` computes them for any run directory.

Two settings:

- nominal (``realism=False``): the article's numerical test: an ideal velocity sensor
  (``report_velocity``), no noise, no delay, the controller's model = the plant's parameters;
- ``realism=True``: the settings of :data:`REALISM` (count noise, velocity from differentiated
  counts, one cycle of actuator delay that every law compensates by predicting the state, a 20 % model
  error).
"""
from __future__ import annotations

import dataclasses
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from controller.arm import ArmConfig
from controller.factory import ControllersConfig
from controller.indices import QualityIndices, quality_indices
from controller.plants import PLANT_NAMES, PlantOptions
from controller.trajectory import Trajectory
from daemon.clock import SimClock
from daemon.loop import ControlLoop, LoopConfig
from daemon.operator import OperatorRequest
from daemon.safety import SafetyConfig, State
from daemon.telemetry import PHASE_TRAJECTORY
from drivers.loopback import LoopbackDriver, LoopbackOptions, build_options
from drivers.sim_arm import SimArmOptions


@dataclass(frozen=True)
class Realism:
    """What ``realism=True`` changes, in one place."""

    noise_counts: float = 0.5           # Gaussian encoder count noise (std)
    report_velocity: bool = False       # the loop differentiates counts (daemon/velocity.py)
    actuator_delay_cycles: int = 1      # the command takes effect one write later ...
    controller_delay_cycles: int = 1    # ... and every law knows it and predicts the state
    model_param_scale: float = 1.2      # the controller's model is 20 % off the plant


REALISM = Realism()


class ScenarioError(RuntimeError):
    """The scenario could not run to the end of its trajectory (a refusal or a fault)."""


@dataclass(frozen=True)
class ScenarioResult:
    """Outcome of :func:`run_scenario`.

    Attributes:
        indices: quality indices over the trajectory phase.
        steps: cycles the loop ran.
        sim_time_s: simulated time [s].
        wall_s: wall-clock time the run took [s].
        run_dir: the run directory (None without ``run_root``).
        data: every recorded field (see docs/architecture.md), first axis = cycle.
        end_reason: how the run ended ("finished" normally).
    """

    indices: QualityIndices
    steps: int
    sim_time_s: float
    wall_s: float
    run_dir: Path | None
    data: dict[str, np.ndarray]
    end_reason: str


def plant_options(plant: str | PlantOptions | None) -> PlantOptions:
    """``plant`` as :class:`~controller.plants.PlantOptions` (a name: its default settings;
    None: the nominal plant).

    Raises:
        ValueError: an unknown plant name, naming the known ones.
    """
    if plant is None:
        return PlantOptions()
    if isinstance(plant, PlantOptions):
        return plant
    if plant not in PLANT_NAMES:
        raise ValueError(f"unknown plant {plant!r}; known plants: {', '.join(PLANT_NAMES)}")
    return PlantOptions(name=plant)  # type: ignore[arg-type]


def deployment_plant(driver: str, driver_options: Any, name: str | None = None) -> PlantOptions:
    """The plant of a deployment's simulated arm: its loopback options' ``sim.plant`` (any other
    driver: the defaults), renamed to ``name`` when given (``scorbotctl simulate --plant``).

    Raises:
        ValueError: an unknown plant name, or options the loopback driver rejects.
    """
    base = build_options(driver_options).sim.plant if driver == "loopback" else PlantOptions()
    if name is None:
        return base
    return dataclasses.replace(base, name=plant_options(name).name)


def scenario_driver(trajectory: Trajectory, arm: ArmConfig, *, seed: int, realism: bool,
                    clock: SimClock, plant: str | PlantOptions | None = None,
                    differenced_velocity: bool | None = None) -> LoopbackDriver:
    """The loopback driver of a scenario: absolute encoders at the trajectory's start pose, the
    simulated arm's plant ``plant`` (see :func:`plant_options`); ``differenced_velocity``: the
    loop differentiates counts (True) or the plant's velocity is measured (False); None: as
    ``realism`` says."""
    sim = SimArmOptions(initial_q_rad=tuple(float(v) for v in trajectory.start_q), absolute_encoders=True,  # type: ignore[arg-type]
                        noise_counts=REALISM.noise_counts if realism else 0.0, seed=seed,
                        plant=plant_options(plant))
    if differenced_velocity is None:
        report = REALISM.report_velocity if realism else True
    else:
        report = not differenced_velocity
    options = LoopbackOptions(sim=sim, report_velocity=report,
                              actuator_delay_cycles=REALISM.actuator_delay_cycles if realism else 0)
    return LoopbackDriver(arm, options, clock.now)


def run_scenario(trajectory: Trajectory, controller: str, *, arm: ArmConfig, controllers: ControllersConfig,
                 seed: int = 0, realism: bool = False, run_root: Path | None = None,
                 loop: LoopConfig | None = None, safety: SafetyConfig | None = None,
                 config_snapshot: dict[str, Any] | None = None,
                 plant: str | PlantOptions | None = None,
                 differenced_velocity: bool | None = None) -> ScenarioResult:
    """Run ``trajectory`` with ``controller`` through the control loop on the simulated clock,
    the simulated arm being ``plant`` (a name of :data:`~controller.plants.PLANT_NAMES` or its
    options; None: ``nominal``, the controllers' model); ``differenced_velocity`` as
    :func:`scenario_driver` (None: the plant's velocity, or with ``realism`` differenced counts).

    Raises:
        ValueError: an unknown controller or plant name.
        ScenarioError: the loop refused the run or the run ended before the trajectory did
            (a fault, named with its cause).
    """
    base = loop or LoopConfig()
    loop_cfg = dataclasses.replace(base, seed=seed)
    if realism:
        loop_cfg = dataclasses.replace(loop_cfg, model_param_scale=REALISM.model_param_scale,
                                       controller_delay_cycles=REALISM.controller_delay_cycles)
    safety = safety or SafetyConfig()
    clock = SimClock(loop_cfg.period_s)
    driver = scenario_driver(trajectory, arm, seed=seed, realism=realism, clock=clock, plant=plant,
                             differenced_velocity=differenced_velocity)
    cl = ControlLoop(arm=arm, driver=driver, controllers=controllers, loop=loop_cfg, safety=safety, clock=clock,
                     run_root=run_root, config_snapshot=config_snapshot, keep_telemetry=True,
                     realism=dataclasses.asdict(REALISM) if realism else None)
    wall0 = time.perf_counter()
    cl.open()
    try:
        start = cl.submit(OperatorRequest("start", source="simulate"))
        cl.run_cycle()
        reply = start.result(timeout=0)
        if not reply.ok:
            raise ScenarioError(f"start refused: {reply.message}")
        run = cl.submit(OperatorRequest("run", trajectory=trajectory, controller=controller, source="simulate"))
        if run.done() and not run.result().ok:
            raise ValueError(run.result().message)
        cl.run_cycle()
        reply = run.result(timeout=0)
        if not reply.ok:
            raise ScenarioError(f"run refused: {reply.message}")
        limit = int((trajectory.duration_s + 120.0) / loop_cfg.period_s)
        for _ in range(limit):
            cl.run_cycle()
            if not cl.published_run():    # status().run is None, without building the status
                break
        session = cl.last_session
        cl.drain_telemetry()
    finally:
        cl.close()
    wall = time.perf_counter() - wall0
    assert session is not None
    result = session.result or {}
    reason = str(result.get("end_reason", "unknown"))
    data = session.data()
    if reason != "finished":
        faults = "; ".join(f"{f['kind']}: {f['cause']}" for f in result.get("faults", []))
        raise ScenarioError(f"the run ended with {reason!r}" + (f" ({faults})" if faults else "")
                            + f"; final state {cl.state.name}")
    sel = data["phase"] == PHASE_TRAJECTORY
    return ScenarioResult(quality_indices(data["e"][sel], data["s"][sel]), cl.cycle_count, clock.now(), wall,
                          session.run_dir, data, reason)


__all__ = ["REALISM", "Realism", "ScenarioError", "ScenarioResult", "deployment_plant", "plant_options", "run_scenario", "scenario_driver",
           "State"]
