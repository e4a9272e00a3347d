"""The lockstep harness: controller and simulator in one process on simulated time,
over an in-process bus (`rig.lockstep_bus`, python-can's interface `rig_lockstep`):
`Lockstep`, and `run_lockstep` for a whole run. Tests and tools step it; `rigctl run
--sim --lockstep` runs it.

This module assembles controller and simulator; it imports them inside functions only
(the layout rule: rig/ is the ground floor)."""

from __future__ import annotations

import time
import uuid
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import TYPE_CHECKING

from rig.cli.run import RunResult, bus_load, journal_header, valve_balance
from rig.config import RigConfig

if TYPE_CHECKING:
    # for the checker only: rigctl's start-up (--help, the client commands) must not
    # import the controller, the simulator or python-can, which this module imports
    # where used
    import can

    from controller.ports import TelemetryPort
    from controller.recorder import FlightRecorder
    from controller.safety import SafetyConfig
    from controller.service import CycleRecord
    from plant_sim.scenario import Scenario
    from rig.canlog import CanLogWriter
    from rig.program import ProgramItem


class Lockstep:
    """Controller and simulator in one process on simulated time, over an in-process bus.

    A context manager for tests and tools: `step()` runs one control period (the
    controller's cycle, then the plant up to the next period), `run_for(s)` many;
    between steps, commands are plain calls on `controller` (or `node`). recorder: a
    `controller.recorder.FlightRecorder`, or None; one without a config hash gets this
    configuration's (`rig.config.config_hash`), as `rigctl run` gives its own.
    interface: the bus, by its python-can interface name (None: `rig_lockstep`, which
    hands frames over as raw records; `virtual`, python-can's, copies each one).
    """

    def __init__(
        self,
        config: RigConfig,
        scenario: Scenario | None = None,
        *,
        recorder: FlightRecorder | None = None,
        autostart: Sequence[ProgramItem] | None = None,
        log: Callable[[str], None] | None = None,
        safety: SafetyConfig | None = None,
        zenoh: TelemetryPort | None = None,
        can_log: str | Path | None = None,
        compiled: bool = True,
        interface: str | None = None,
    ) -> None:
        import can

        from controller.node import ControllerNode
        from controller.service import Controller
        from plant_sim.endpoints import LockstepPlant
        from plant_sim.scenario import NO_FAULTS
        from plant_sim.simulator import Simulator

        channel = f"lockstep-{uuid.uuid4().hex}"
        self.period_s = 1.0 / config.controller.rate_hz
        # compiled=False: the plain-Python plant, no numba compile (~10 s a process)
        # for tests that need wall time more than fast simulation
        self.simulator = Simulator(config, scenario or NO_FAULTS, compiled=compiled)
        from rig.lockstep_bus import INTERFACE

        # (what a third party opens to join the bus: a test's sniffer)
        self.interface = INTERFACE if interface is None else interface
        self.channel = channel
        self.plant = LockstepPlant(self.simulator, channel, self.interface)
        self.plant.__enter__()
        self.bus: can.BusABC = can.Bus(
            interface=self.interface, channel=channel, preserve_timestamps=True
        )
        self.k = 0  # before the log's clock (which reads it) is running
        self.can_log: CanLogWriter | None = None
        if can_log is not None:  # frames on simulated time: rx as the plant stamped them
            from rig.canlog import CanLogWriter, LoggedBus

            header = journal_header(config, "lockstep", scenario=getattr(scenario, "name", None))
            # one clock for the sent frames and any frame whose stamp is not finite
            self.can_log = CanLogWriter(can_log, header, clock=lambda: self.k * self.period_s)
            self.bus = LoggedBus(self.bus, self.can_log)
        self.controller = Controller(config, self.bus, safety)
        if recorder is not None and recorder.config_hash is None:
            from rig.config import config_hash

            recorder.config_hash = config_hash(config)  # its records say what ran
        self.log_lines: list[str] = []
        self.node = ControllerNode(
            self.controller,
            zenoh=zenoh,
            recorder=recorder,
            autostart=autostart,
            log=log if log is not None else self.log_lines.append,
            journal=self.can_log.event if self.can_log is not None else None,
        )

    @property
    def t_s(self) -> float:
        """The controller time of the next cycle, s."""
        return self.k * self.period_s

    def step(self) -> CycleRecord | None:
        """One period: the controller's step at t = k * period, then the plant to the next."""
        t = self.k * self.period_s
        record = self.node.step(t, self.k)
        self.k += 1
        self.plant.step_to(self.k * self.period_s)
        return record

    def run_for(
        self, seconds: float, until: Callable[[CycleRecord | None], bool] | None = None
    ) -> list[CycleRecord | None]:
        """Steps for `seconds` (or until `until(record)` is true); the records."""
        records: list[CycleRecord | None] = []
        for _ in range(round(seconds / self.period_s)):
            record = self.step()
            records.append(record)
            if until is not None and until(record):
                break
        return records

    def close(self) -> None:
        self.node.deactivate()
        self.bus.shutdown()
        self.plant.__exit__(None, None, None)
        if self.can_log is not None:
            self.can_log.close()

    def __enter__(self) -> Lockstep:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def run_lockstep(
    config: RigConfig,
    program: Sequence[ProgramItem],
    duration_s: float,
    scenario: Scenario | None = None,
    keep_records: bool = True,
    on_cycle: Callable[[CycleRecord], None] | None = None,
    log: Callable[[str], None] | None = None,
    can_log: str | Path | None = None,
    stop_at_first_fault: bool = False,
    interface: str | None = None,
) -> RunResult:
    """The simulation demo on simulated time: armed automatically, then `program`;
    `stop_at_first_fault`: end with the cycle that latched the run's first fault;
    `interface`: the lockstep bus (`Lockstep`'s; None: rig_lockstep).

    Raises ValueError when the program is refused (checked before anything runs).
    """
    from controller.node import controller_counters
    from controller.trajectory import TrajectoryGenerator
    from rig.hydraulics import hydraulic_params
    from rig.model import RigModel

    period = 1.0 / config.controller.rate_hz
    # refuse a bad program at once, not after the arming delay
    check = TrajectoryGenerator(
        RigModel.from_config(config), config.controller, period, hydraulic_params(config)
    )
    refusal = check.run_program(list(program))
    if refusal is not None:
        raise ValueError(f"program refused: {refusal}")
    result = RunResult(error_source="truth")
    start = time.perf_counter()
    with Lockstep(
        config, scenario, autostart=list(program), log=log, can_log=can_log, interface=interface
    ) as lockstep:
        simulator = lockstep.simulator
        for _ in range(round(duration_s / period)):
            actual = simulator.true_angles()
            record = lockstep.step()
            if record is not None:  # None: the cycle raised (nulled, INTERNAL_ERROR latched)
                result.add(record, actual, keep_records)
                if on_cycle is not None:
                    on_cycle(record)
            if stop_at_first_fault and lockstep.controller.fault_history:
                break
        controller = lockstep.controller
        result.faults = tuple(str(f) for f in controller.fault_history)
        result.final_mode = controller.mode.value
        result.counters = controller_counters(controller)
        result.log = list(lockstep.log_lines)
        result.bus_load = bus_load(config, controller, result.cycles * period)
        result.valve_balance = valve_balance(controller)
    result.can_log = lockstep.can_log
    result.wall_s = time.perf_counter() - start
    result.simulated_s = result.cycles * period
    return result
