"""The controller as a service: one `ControllerNode.step` per period, around the Controller.

What a step does, in order, all on the loop's thread:

1. `Controller.cycle(t, missed)`: read, estimate, trajectory, control, safety, write.
2. The Zenoh face (optional): the state sample (decimated by config), the status on
   change and at its period, then the commands received since the last step: every
   e-stop first, then at most `commands_per_cycle` others, each applied to the
   Controller and answered (`apply_command`); targets and programs are handed to the
   checker's process (`controller.program_checker`) and answered when their check is
   back and they started, or were refused. Every 100 steps, what went wrong with the evidence (a
   flight record not written, the CAN log's write errors) and the bus link going down
   or coming back are said in one line each.
3. The (optional) automatic start of `rigctl run --sim`: arm as soon as the interlocks
   pass, then run the demo program. Only in simulation: on hardware arming is always
   an operator's explicit command.
4. The flight recorder (optional) takes the cycle; when a fault latched in it, the
   last cycles are handed to the recorder's writer thread and the fault's log line
   names the file.

The journal (optional, `rigctl run --can-log`, `rig.canlog`) gets what a replay of
the CAN log needs besides the frames: the deadline of each cycle that did not follow
its predecessor, every call that changes the Controller's state between cycles (with
its outcome), and every fault. Events name the cycle they follow ("after": n, the
n-th cycle of this node) or the cycle they are ("cycle": n).

Nothing here blocks on the network or lets an exception escape into the loop.
"""

from __future__ import annotations

import contextlib
import math
import sys
import time
from collections.abc import Callable, Mapping, Sequence
from typing import Any

from controller.ports import CanLogPort, CommandPort, FlightRecorderPort, TelemetryPort
from controller.program_checker import CheckJob, CheckResult, ProgramChecker, parse_motion
from controller.safety import Mode
from controller.service import REFERENCE_MOVED, Controller, CycleRecord
from rig import telemetry
from rig.journal import Call, CycleMark, Event, FaultLatched
from rig.program import ProgramItem
from rig.telemetry import RawMotion

Log = Callable[[str], None]
Journal = Callable[[Event], None]


def _stderr(line: str) -> None:
    print(line, file=sys.stderr, flush=True)


def apply_command(controller: Controller, command: str, parsed: Any) -> str | None:
    """Carry out one operator command on `controller`; the refusal, or None when done.

    `parsed` is what `rig.telemetry`'s parsers made of the payload: None for arm,
    disarm, estop and reset, a `Target` for target, a list of items for program.
    """
    if command == "arm":
        return controller.arm()
    if command == "disarm":
        return controller.disarm()
    if command == "estop":
        controller.estop()
        return None
    if command == "reset":
        return controller.reset()
    if command == "target":
        return controller.run_program([parsed])
    if command == "program":
        return controller.run_program(list(parsed))
    return f"unknown command {command!r}"


_UNPARSED_ITEMS_GUESS = 1000  # the lead for a payload not parsed yet: a long program's
MAX_CHECK_ATTEMPTS = 4
"""How often a program sent while the reference moves is checked again when the
reference did not land where the check predicted (see ProgramChecker)."""


class ControllerNode:
    """The loop body: a Controller with its Zenoh face, flight recorder and autostart.

    zenoh: a started `controller.zenoh_service.ZenohService`, or None.
    recorder: a `controller.recorder.FlightRecorder`, or None.
    autostart: a program to arm for and run as soon as arming is allowed ([]: arm and
    hold; simulation only: the caller decides), or None.
    timing: returns the loop's timing figures for the status message (cheap enough at
    the status period, not every cycle).
    log: where fault lines and notices go (stderr by default).
    journal: takes the replay journal's events (module docstring), or None.
    check_off_loop: targets and programs checked by the checker's process (real time;
    `close()` ends it), or at once on the loop (lockstep, replay: no deadline to miss).
    commands_per_cycle: commands applied per step besides e-stops (each e-stop is
    applied at once, before anything else); the rest wait for the next steps (None: the
    config's `[commands] max_per_cycle`).
    can_log: the run's `rig.canlog.CanLogWriter`, or None: its write errors are said
    when they happen (a log line, the status's `evidence`).
    """

    def __init__(
        self,
        controller: Controller,
        *,
        zenoh: TelemetryPort | None = None,
        recorder: FlightRecorderPort | None = None,
        autostart: Sequence[ProgramItem] | None = None,
        timing: Callable[[], Mapping[str, float]] | None = None,
        log: Log = _stderr,
        monotonic: Callable[[], float] = time.monotonic,
        check_off_loop: bool = False,
        journal: Journal | None = None,
        commands_per_cycle: int | None = None,
        can_log: CanLogPort | None = None,
    ) -> None:
        if commands_per_cycle is None:  # the config's [commands] max_per_cycle
            commands_per_cycle = controller.config.commands.max_per_cycle
        if type(commands_per_cycle) is not int or commands_per_cycle < 1:
            raise ValueError(f"commands_per_cycle = {commands_per_cycle!r}: expected an int >= 1")
        self.controller = controller
        self.journal = journal
        self.cycles = 0
        """Cycles stepped (the n of the journal's events)."""
        # real time: targets and programs are checked by a process; lockstep: at once
        self.checker = (
            ProgramChecker(controller.config, controller.period_s, journal=journal is not None)
            if check_off_loop
            else None
        )
        self._waiting: list[CheckResult] = []  # checked, to start after a later step
        self._programs_sent = 0  # the order of the next program handed to the checker
        self._latest_started = -1  # the order of the last one that started
        self.commands_per_cycle = commands_per_cycle
        self.can_log = can_log
        self.zenoh = zenoh
        self.recorder = recorder
        self.timing = timing
        self.log = log
        self.monotonic = monotonic
        # without Zenoh (lockstep) the rig is still the config's, as its flight records say
        self.rig_id = zenoh.keys.rig_id if zenoh is not None else controller.config.zenoh.rig_id
        self._autostart = list(autostart) if autostart is not None else None
        self._autostart_refusal: str | None = None
        self._autostart_logged_s = -math.inf
        self._last_k: int | None = None
        self.flight_records: list[str] = []
        """Paths of the flight records written in this run (one per fault cycle)."""
        self.flight_records_failed: list[dict[str, str]] = []
        """{"path", "error"} of each flight record that could not be written."""
        self.can_log_errors: list[str] = []
        """The CAN log's write errors as they were reported (the first 20)."""
        self._can_log_error_count = 0
        self._link_down = False  # as last said in the log
        self.commands_applied = 0
        self.commands_refused = 0
        self.last_record: CycleRecord | None = None

    # --- the step -------------------------------------------------------------------

    def step(self, t_s: float, k: int, lateness_us: float = math.nan) -> CycleRecord | None:
        """Deadline k at controller time t_s (s); lateness_us: wake time - deadline.

        Never raises: an exception (a bug) nulls the spools and latches INTERNAL_ERROR,
        with a flight record; the service keeps answering. None when that happened.
        """
        try:
            return self._step(t_s, k, lateness_us)
        except Exception as exc:
            controller = self.controller
            # the bus itself may have failed: then the valve nodes' timeout nulls them
            with contextlib.suppress(Exception):
                controller.deactivate()
            cause = f"{type(exc).__name__}: {exc}"
            fault = controller.internal_fault(cause)
            self._journal_call("internal_fault", None, cause=cause)
            if fault is not None:
                self._report_faults(t_s, (fault,))
            return None

    def _step(self, t_s: float, k: int, lateness_us: float) -> CycleRecord:
        started_ns = time.perf_counter_ns()
        last_k = self._last_k
        missed = k - last_k - 1 if last_k is not None else 0
        self._last_k = k
        self.cycles += 1
        if self.journal is not None and (missed != 0 or last_k is None or self.cycles % 1000 == 0):
            # the deadline and time of a cycle that does not follow the one before (and
            # of every 1000th: a log cut short is then found to be, to the second)
            self.journal(CycleMark(self.cycles, k, t_s))
        controller = self.controller
        record = controller.cycle(t_s, missed if missed > 0 else 0)
        self.last_record = record
        zenoh = self.zenoh
        if zenoh is not None:
            cycle_us = (time.perf_counter_ns() - started_ns) * 1e-3  # (only Zenoh says it)
            zenoh.publish_state(record, lateness_us, cycle_us)
            self._publish_status(record)
            # every e-stop first, then a bounded number of the others (the rest wait)
            for command in zenoh.take_commands(self.commands_per_cycle):
                self._serve(command)
        checker = self.checker
        if checker is not None:
            while checker.results:
                self._take_check(checker.results.popleft())
            if self._waiting:
                self._start_waiting()
        if self.cycles % 100 == 0:  # every 0.1 s at 1 kHz: cheap enough, soon enough
            self._report_evidence(t_s)
        if self._autostart is not None and k % 10 == 0:
            # every 10th cycle: a refused arm() formats its reasons, and arming waits
            # for 100 healthy cycles anyway
            self._try_autostart(t_s)
        recorder = self.recorder
        if recorder is not None:
            compute_us = (time.perf_counter_ns() - started_ns) * 1e-3
            recorder.record(record, lateness_us, compute_us)
        decision = controller.last_decision
        if decision.new_faults:
            self._report_faults(t_s, decision.new_faults)
        return record

    # --- commands -----------------------------------------------------------------

    def _serve(self, command: CommandPort) -> None:
        controller = self.controller
        name = command.command
        if self.checker is not None and name in ("target", "program"):
            refusal = controller.motion_refusal()
            if refusal is None:
                parsed = command.parsed
                if isinstance(parsed, RawMotion):  # the checker's process parses it
                    self._submit_check(command, (), parsed.payload)
                else:
                    items = (parsed,) if name == "target" else tuple(parsed)
                    self._submit_check(command, items)
                return  # answered when the check is done (_take_check)
        else:
            parsed = command.parsed
            if isinstance(parsed, RawMotion):  # no checker process here (lockstep): parse
                parsed = parse_motion(parsed.payload, name, controller.config)
                if isinstance(parsed, telemetry.CommandError):
                    reason = telemetry.named_reason(name, parsed.reason)
                    self._answer(command, reason, parsed.field)
                    return
                parsed = parsed[0] if name == "target" else parsed
            refusal = self.apply(name, parsed)
        self._answer(command, refusal)

    def _submit_check(
        self, command: CommandPort | None, items: tuple, payload: bytes | None = None
    ) -> None:
        """Hand a new program (its items, or its payload unparsed) to the checker."""
        order = self._programs_sent
        self._programs_sent += 1
        self._check_again(command, items, order, self.controller.motion_epoch, 1, 0, payload)

    def _check_again(
        self,
        command: CommandPort | None,  # None: the simulation's own program (autostart)
        items: tuple,
        order: int,
        epoch: int,
        attempt: int,
        lead_steps: int,
        payload: bytes | None = None,
    ) -> None:
        """Hand a program to the checker with a snapshot of the reference: settled, it is
        checked from there; moving, from `lead_steps` ahead (at least its estimate; an
        unparsed payload's as for a program of 1000 items)."""
        checker = self.checker
        assert checker is not None
        snapshot = self.controller.trajectory.snapshot()
        size = len(items) if payload is None else _UNPARSED_ITEMS_GUESS
        lead = 0 if snapshot.settled else max(lead_steps, checker.lead_steps(size))
        checker.submit(CheckJob(command, items, snapshot, lead, order, epoch, attempt, payload))

    def apply(self, name: str, parsed: Any) -> str | None:
        """`apply_command` on the controller, journaled; an exception is the refusal."""
        try:
            refusal = apply_command(self.controller, name, parsed)
        except Exception as exc:  # never into the loop; the operator gets the reason
            refusal = f"internal error {type(exc).__name__}: {exc}"
        if name == "target":
            self._journal_call("program", refusal, items=telemetry.program_items([parsed]))
        elif name == "program":
            self._journal_call("program", refusal, items=telemetry.program_items(parsed))
        else:
            self._journal_call(name, refusal)
        return refusal

    def start_checked(
        self, items: Sequence, start: tuple, journal_items: list | None = None
    ) -> str | None:
        """`Controller.start_checked_program`, journaled unless the reference had moved
        (then nothing changed: REFERENCE_MOVED comes back and the caller checks again);
        an exception is the refusal. journal_items: `telemetry.program_items(items)`
        made beforehand (off the loop), or None to make it here."""
        try:
            refusal = self.controller.start_checked_program(items, start)
        except Exception as exc:
            refusal = f"internal error {type(exc).__name__}: {exc}"
        if refusal is not REFERENCE_MOVED and self.journal is not None:
            if journal_items is None:
                journal_items = telemetry.program_items(items)
            self._journal_call("start_checked", refusal, items=journal_items, start=start)
        return refusal

    def deactivate(self) -> None:
        """Spools to null (`Controller.deactivate`), journaled: a run's last frames."""
        self.controller.deactivate()
        self._journal_call("deactivate", None)

    def _journal_call(self, name: str, refusal: str | None, **fields: Any) -> None:
        if self.journal is not None:
            self.journal(Call(self.cycles, name, refusal, fields))

    def _take_check(self, result: CheckResult) -> None:
        """A check came back: refused, started now, or waiting for its step."""
        refusal = result.refusal or self._outdated(result.job)
        if refusal is not None:
            self._answer(result.job.command, refusal, result.field)
            return
        generator = self.controller.trajectory
        step = result.start_step
        if (
            step is not None
            and generator.course == result.job.snapshot.course
            and generator.steps < step
        ):
            self._waiting.append(result)
            return
        self._try_start(result)

    def _outdated(self, job: CheckJob) -> str | None:
        """Why a checked program must not start any more, or None.

        Sent before motion stopped (a fault, a stop, a disarm, an e-stop): it was meant
        for a rig that is gone, even if the rig was armed again meanwhile. Sent before
        a program that already started: superseded (programs take over in the order
        they were sent, however long each one's check took)."""
        if job.epoch != self.controller.motion_epoch:
            return "motion stopped since the program was sent (ARMED/RUNNING left); send it again"
        if job.order < self._latest_started:
            return "superseded by a program sent after it"
        return None

    def _start_waiting(self) -> None:
        """Start the checked programs whose step has come (after this cycle's step);
        answer those that may not start any more (motion stopped) at once."""
        generator = self.controller.trajectory
        steps, course = generator.steps, generator.course
        due: list[CheckResult] = []
        keep: list[CheckResult] = []
        stopped = self.controller.motion_refusal() is not None
        for result in self._waiting:
            late = result.job.snapshot.course != course or steps >= result.start_step
            (due if late or stopped else keep).append(result)
        if due:
            self._waiting = keep
            for result in due:
                self._try_start(result)

    def _try_start(self, result: CheckResult) -> None:
        job = result.job
        refusal = self._outdated(job)
        if refusal is None:
            refusal = self.start_checked(result.items, result.start, result.journal_items)
            if refusal is None:
                self._latest_started = max(self._latest_started, job.order)
            if refusal is not REFERENCE_MOVED:
                self._answer(job.command, refusal)
                return
            # the reference is not where the check planned it: plan again, further ahead
            refusal = self.controller.motion_refusal()
            if refusal is None and job.attempt >= MAX_CHECK_ATTEMPTS:
                refusal = (
                    f"the reference kept moving on while the program was checked"
                    f" ({job.attempt} checks); send it again (at rest it starts at once)"
                )
        if refusal is not None:
            self._answer(job.command, refusal)
            return
        generator = self.controller.trajectory
        same_course = generator.course == job.snapshot.course
        taken = generator.steps - job.snapshot.steps if same_course else job.lead_steps
        lead = 2 * max(taken, job.lead_steps)
        self._check_again(job.command, result.items, job.order, job.epoch, job.attempt + 1, lead)

    def _answer(
        self, command: CommandPort | None, refusal: str | None, field: str | None = None
    ) -> None:
        controller = self.controller
        if command is None:  # the simulation's own program (autostart)
            if refusal is None:
                self.log("simulation: program started")
            else:
                self.log(f"simulation autostart: the program was refused: {refusal}")
            return
        note = getattr(command, "note", None)
        mode = controller.mode.value
        if refusal is None:
            self.commands_applied += 1
            if note:
                command.reply_ok(command=command.command, mode=mode, warning=note)
            else:
                command.reply_ok(command=command.command, mode=mode)
            self.log(f"command {command.command}: ok (mode {mode})" + (f"; {note}" if note else ""))
        else:
            self.commands_refused += 1
            where = {} if field is None else {"field": field}
            command.reply_error(refusal, command=command.command, mode=mode, **where)
            self.log(f"command {command.command} refused: {refusal}")
        # a command may change the mode: say so now, not at the next period
        self._publish_status(self.last_record, force=True)

    def _try_autostart(self, t_s: float) -> None:
        controller = self.controller
        mode = controller.mode
        if mode in (Mode.FAULT, Mode.ESTOP):
            self.log("simulation autostart abandoned: " + "; ".join(controller.faults))
            self._autostart = None
            return
        if mode is Mode.INIT:
            return
        refusal = self.apply("arm", None) if mode is Mode.IDLE else None
        if refusal is None:
            program, self._autostart = self._autostart, None
            if not program:
                self.log(f"simulation: armed automatically at t = {t_s:.3f} s, holding")
                return
            if self.checker is not None:  # checked off the loop, started when done
                self._submit_check(None, tuple(program))
                self.log(f"simulation: armed automatically at t = {t_s:.3f} s")
                return
            refusal = self.apply("program", program)
            if refusal is not None:
                self.log(f"simulation autostart: the demo program was refused: {refusal}")
            else:
                self.log(f"simulation: armed automatically at t = {t_s:.3f} s, program started")
            return
        # arming waits for the interlocks (e.g. 100 healthy cycles): say why, once a second
        now = self.monotonic()
        if refusal != self._autostart_refusal and now - self._autostart_logged_s > 1.0:
            if t_s > 1.0:
                self.log(f"simulation autostart: arming refused: {refusal}")
            self._autostart_refusal = refusal
            self._autostart_logged_s = now

    # --- status and faults -------------------------------------------------------

    def _report_evidence(self, t_s: float) -> None:
        """Say what went wrong with the evidence when it happens, in one line each, and
        keep it for the status: flight records the recorder could not write, the CAN
        log's write errors; and the bus link going down and coming back."""
        recorder = self.recorder
        if recorder is not None:
            for outcome in recorder.take_outcomes():
                if outcome.error is None:
                    self.flight_records.append(str(outcome.path))
                else:
                    self.flight_records_failed.append(
                        {"path": str(outcome.path), "error": outcome.error}
                    )
                    self.log(f"flight record {outcome.path} NOT written: {outcome.error}")
        can_log = self.can_log
        if can_log is not None:
            errors = can_log.take_errors()
            if errors:
                self._can_log_error_count += len(errors)
                room = 20 - len(self.can_log_errors)
                self.can_log_errors.extend(errors[: max(room, 0)])
                for error in errors:  # each names the log, what failed, the frames lost
                    self.log(f"{error} (t = {t_s:.3f} s)")
        down = self.controller.link_error is not None
        if down != self._link_down:
            self._link_down = down
            self.log(_link_line(self.controller, down))

    def close(self) -> None:
        if self.checker is not None:
            self.checker.close()

    def status_payload(self, record: CycleRecord | None) -> bytes:
        controller = self.controller
        timing = dict(self.timing()) if self.timing is not None else {}
        counters = controller_counters(controller)
        return telemetry.status_payload(
            controller.mode,
            controller.faults,
            timing,
            rig_id=self.rig_id,
            seq=record.seq if record is not None else 0,
            t=record.t_s if record is not None else 0.0,
            stopping=controller.safety.stopping,
            faults_since_start=[str(f) for f in controller.fault_history[-20:]],
            counters=counters,
            flight_records=self.flight_records[-5:],
            bus={"link": "lost" if controller.link_error else "up",
                 "link_error": controller.link_error},
            evidence=self._evidence(),
        )  # fmt: skip

    def _evidence(self) -> dict[str, Any]:
        """What the status says of the evidence: records that failed, the CAN log."""
        out: dict[str, Any] = {"flight_records_failed": self.flight_records_failed[-5:]}
        can_log = self.can_log
        if can_log is not None:
            out["can_log"] = {
                "path": str(can_log.path),
                "frames": can_log.frames,
                "lost": can_log.lost,
                "errors": self._can_log_error_count,
                "first_error": self.can_log_errors[0] if self.can_log_errors else None,
            }
        return out

    def _publish_status(self, record: CycleRecord | None, force: bool = False) -> None:
        zenoh = self.zenoh
        controller = self.controller
        safety = controller.safety
        key = (safety.mode, controller.faults, safety.stopping)
        if not (force or zenoh.status_wanted(key)):
            return
        zenoh.publish_status(self.status_payload(record), force=force, key=key)

    def _report_faults(self, t_s: float, faults: tuple) -> None:
        if self.journal is not None:
            for fault in faults:
                self.journal(
                    FaultLatched(
                        self.cycles, t_s, str(fault), fault.kind.value, fault.reaction.value
                    )
                )
        where = ""
        recorder = self.recorder
        if recorder is not None:
            first = faults[0]
            try:
                # written by the recorder's thread: whether it was is said when it is
                # known (_report_evidence), and only records written are listed
                path = recorder.dump_async(first.kind.value, t_s)
                where = f"; flight record {path}"
            except Exception as exc:  # a full disk must not take the loop down
                error = f"{type(exc).__name__}: {exc}"
                where = f"; flight record not written ({error})"
                self.flight_records_failed.append({"path": "", "error": error})
        for fault in faults:
            self.log(
                f"FAULT at t = {t_s:.3f} s: {fault} -> {fault.reaction.value}"
                f" (mode {self.controller.mode.value}){where}"
            )


def _link_line(controller: Controller, down: bool) -> str:
    if down:
        return f"bus link lost: {controller.link_error}; the transport reconnects by itself"
    return f"bus link back ({controller.io.link_errors} failed reads since the start)"


def controller_counters(controller: Controller) -> dict[str, int]:
    """Estimator and bus counts, for the status message and the run's summary."""
    est, io = controller.estimator, controller.io
    return {
        "fused": est.fused,
        "outliers_rejected": est.rejected,
        "predict_only_cycles": est.predict_only_cycles,
        "reacquired": est.reacquired,
        "bad_frames": sum(io.frame_faults.values()),
        "frames_rejected": sum(io.rejected.values()),
        "frames_lost": sum(io.lost_frames.values()),
        "late_samples_used": io.late_samples,
        "late_pressures_used": io.late_pressures,
        "e2e_errors": io.e2e_errors,
        "bus_errors": io.bus_errors,
        "link_errors": io.link_errors,
        "foreign_frames": io.foreign_frames,
    }
