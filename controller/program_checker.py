"""Targets and programs checked in a process of their own, never on the control loop.

A whole-program check costs ~0.1-1 ms an item (ruckig plans and samples every path):
far more than a period. Checked on a thread of the controller's process, it still
cost the loop: the two threads share Python's lock, and every cycle waited for it at
each of its system calls (measured on the 2-core host: a 1000-item program sent during
a cone sweep stretched the cycles it overlapped to 1-2.5 ms and missed 188-242
deadlines in 1.5 s). So the check runs in a worker process (`multiprocessing`'s
"spawn": a fresh interpreter, nothing of the parent's threads), niced below the loop;
a thread of the controller only hands jobs over the pipe and waits for the answers in
a system call, holding no lock while it waits.

At rest the program is checked from the reference as it is. While the reference moves
(a program running), the worker restores the loop's snapshot of its trajectory
generator into a generator of its own and steps it `lead_steps` ahead (a few
microseconds a step): the program is checked from where the loop's reference will be
at that step, and the loop starts it right after taking that step, comparing its own
state with the one checked from. They agree to ~1e-15 for almost every snapshot, but
not for all: the copy's ruckig plans the rest of a move afresh from the snapshot's
state, and in a move's middle or a cone's approach that plan can differ from the one
the loop's ruckig samples (seen: 10 of 330 snapshots, up to 0.13 rad). If the copy got
elsewhere, or the check came back after its step, the loop submits the job again, from
a new snapshot, with a longer lead (controller.node, MAX_CHECK_ATTEMPTS times at most).
So the cycle never checks: it only compares.

A job may also come unparsed (`rigctl run`: a payload over
`ServiceConfig.parse_motion_up_to_bytes`, 4 KiB, handed on as it came): the worker parses
it too (`rig.telemetry`,
with the [commands] limits), so that no program is decoded in the controller's
process either (decoded on a thread of its own there, a flood of malformed 1000-item
programs from four sessions still cost the loop 235-369 deadlines in 2 s).

The worker's generators know the actuators' hydraulics, so a program is also held to
`[controller] max_force_share` of the force the actuators make at the supply the
loop's generator last measured (the snapshot's `supply_pa`, from the HPU's frames; the
rated supply until one came): the refusal names the item, the point, the actuator and
both forces. An accepted program comes back as a `CheckedProgram`, its items with
their `ForceNeed`s, the lowest supply each item on needs: the loop holds the measured
supply against them every step (`TrajectoryGenerator.start_checked`), so a supply
that drops below what the rest of the program needs stops it (FORCE_INFEASIBLE).

What crosses the pipe is plain data: program items as rows of floats
(`controller.trajectory.item_row`), or the payload's bytes; a snapshot with its
program as rows; and back the state checked from, the step, the refusal (with the
field a parse error names), the items parsed and the needs (`ForceNeed.row`). The
worker ends when the pipe closes: with the controller, however the controller ends.
"""

from __future__ import annotations

import collections
import contextlib
import dataclasses
import math
import multiprocessing
import os
import queue
import threading
import time
from dataclasses import dataclass
from typing import Any

from controller.trajectory import (
    CheckedProgram,
    ForceNeed,
    TrajectoryGenerator,
    TrajectorySnapshot,
    item_from_row,
    item_row,
)
from rig import telemetry
from rig.config import RigConfig, config_from_mapping, config_to_mapping
from rig.hydraulics import hydraulic_params
from rig.model import RigModel

_NICE = 5  # below the loop (SCHED_FIFO) and the simulator; the host's own work is 0


@dataclass(frozen=True, slots=True)
class CheckJob:
    """A target or program to check off the loop.

    command: the operator's PendingCommand (None: the simulation's own program).
    items: the program's items, or () with `payload`, the command's payload unparsed
    (a target's or a program's, by `command.command`), for the worker to parse.
    snapshot: the loop's trajectory generator when the job was made. lead_steps: 0 when
    the reference is settled (the program starts from it as it is), else how many
    generator steps ahead of the snapshot the program will take over. order: the
    program's place among those sent (a later one supersedes it). epoch: the
    Controller's motion epoch when it was sent (motion stopped since: never started).
    """

    command: Any
    items: tuple
    snapshot: TrajectorySnapshot
    lead_steps: int
    order: int
    epoch: int
    attempt: int = 1
    payload: bytes | None = None


@dataclass(frozen=True, slots=True)
class CheckResult:
    """A checked job. items: the items checked (parsed by the worker when the job came
    unparsed), a `CheckedProgram` with their force needs when accepted; start: the
    reference state they were checked from; start_step: the generator step after which
    they take over (None: whenever the reference is at `start`, being settled);
    refusal: None when accepted, with `field` the payload's field a parse error names;
    journal_items: the items as the replay journal writes them (made off the loop),
    when the node journals."""

    job: CheckJob
    items: tuple
    start: tuple
    start_step: int | None
    refusal: str | None
    journal_items: list | None
    field: str | None = None


class ProgramChecker:
    """The worker process and the thread that talks to it (module docstring).

    Started with the node (a process takes a second or two to start: never at a
    command); `submit` queues a job, and the results come back, in order, through the
    deque `results` that the loop drains. `close` ends both.
    """

    def __init__(self, config: RigConfig, period_s: float, journal: bool = False) -> None:
        self.period_s = period_s
        self._journal = journal
        # seconds a check takes per item, learnt from accepted checks (a first guess:
        # 0.3 ms, a target's path check on this kind of host)
        self.seconds_per_item = 3e-4
        self._jobs: queue.SimpleQueue[CheckJob | None] = queue.SimpleQueue()
        self.results: collections.deque[CheckResult] = collections.deque()
        context = multiprocessing.get_context("spawn")
        self._conn, child = context.Pipe()
        self._process = context.Process(
            target=_worker,
            args=(child, config_to_mapping(config), period_s),
            name="program-checker",
            daemon=True,
        )
        self._process.start()
        child.close()
        self._ready = threading.Event()
        self._thread = threading.Thread(target=self._run, name="program-checker", daemon=True)
        self._thread.start()

    def wait_ready(self, timeout_s: float) -> bool:
        """Whether the worker has started (imported, generators built) within
        timeout_s; jobs submitted before wait in the pipe meanwhile."""
        return self._ready.wait(timeout_s)

    @property
    def pid(self) -> int | None:
        """The worker process's pid (None before it started)."""
        return self._process.pid

    def lead_steps(self, items: int) -> int:
        """Steps to plan ahead for a check of `items` items: 1.5 times the expected
        time, plus 50 ms for the hand-overs; at most 1.5 s, under a client's 2 s reply
        timeout (a longer check comes back late and is planned again, further)."""
        expected_s = min(0.05 + 1.5 * items * self.seconds_per_item, 1.5)
        return max(1, math.ceil(expected_s / self.period_s))

    def submit(self, job: CheckJob) -> None:
        self._jobs.put(job)

    def _run(self) -> None:
        with contextlib.suppress(EOFError, OSError):
            self._conn.recv()  # the worker's "ready"
            self._ready.set()
        while True:
            job = self._jobs.get()
            if job is None:
                with contextlib.suppress(OSError, ValueError):
                    self._conn.send(None)
                return
            start, start_step, journal_items = job.snapshot.current, None, None
            items, field, per_item = job.items, None, None
            try:
                self._conn.send(_job_wire(job))
                start, start_step, reason, per_item, rows, field, needs = self._conn.recv()
                if rows is not None:  # parsed there
                    items = tuple(item_from_row(row) for row in rows)
                if reason is None:  # what the loop holds the measured supply against
                    items = CheckedProgram(
                        tuple(items.items if isinstance(items, CheckedProgram) else items),
                        tuple(ForceNeed(*row) for row in needs),
                    )
            except (EOFError, OSError, ValueError) as exc:  # the worker is gone
                reason = f"internal error: the program checker is gone ({type(exc).__name__})"
            except Exception as exc:  # reported to the operator, never raised
                reason = f"internal error checking the program: {type(exc).__name__}: {exc}"
            if reason is None:
                if per_item is not None:
                    self.seconds_per_item = 0.5 * self.seconds_per_item + 0.5 * per_item
                if self._journal:
                    journal_items = telemetry.program_items(items)
            self.results.append(
                CheckResult(job, items, start, start_step, reason, journal_items, field)
            )

    def close(self, timeout_s: float = 2.0) -> None:
        self._jobs.put(None)
        self._thread.join(timeout=timeout_s)
        self._process.join(timeout=timeout_s)
        if self._process.is_alive():
            self._process.kill()
        with contextlib.suppress(OSError):
            self._conn.close()


def _job_wire(job: CheckJob) -> tuple:
    """What the worker needs of a job, as plain data (module docstring)."""
    snapshot = job.snapshot
    program = tuple(item_row(item) for item in snapshot.program)
    cone = None if snapshot.cone is None else item_row(snapshot.cone)
    bare = dataclasses.replace(snapshot, program=(), cone=None)
    rows = tuple(item_row(item) for item in job.items)
    kind = None if job.payload is None else job.command.command
    return rows, job.payload, kind, bare, program, cone, job.lead_steps


def _worker(conn: Any, config_mapping: dict, period_s: float) -> None:
    """The worker process: checks jobs until the pipe closes (or says None)."""
    with contextlib.suppress(OSError):
        os.nice(_NICE)
    config = config_from_mapping(config_mapping)
    model = RigModel.from_config(config)
    hydraulics = hydraulic_params(config)
    checker = TrajectoryGenerator(model, config.controller, period_s, hydraulics)
    ahead = TrajectoryGenerator(model, config.controller, period_s, hydraulics)
    try:
        conn.send("ready")
    except (EOFError, OSError):
        return
    while True:
        try:
            wire = conn.recv()
        except (EOFError, OSError):
            return  # the controller is gone
        if wire is None:
            return
        rows, payload, kind, bare, program, cone, lead_steps = wire
        start, start_step, per_item, parsed_rows, field = bare.current, None, None, None, None
        needs: tuple = ()
        try:
            if payload is None:
                items = tuple(item_from_row(row) for row in rows)
            else:
                parsed = parse_motion(payload, kind, config)
                if isinstance(parsed, telemetry.CommandError):
                    reason = telemetry.named_reason(kind, parsed.reason)
                    conn.send((start, None, reason, None, None, parsed.field, ()))
                    continue
                items = tuple(parsed)
                parsed_rows = tuple(item_row(item) for item in items)
            snapshot = dataclasses.replace(
                bare,
                program=tuple(item_from_row(row) for row in program),
                cone=None if cone is None else item_from_row(cone),
            )
            if lead_steps > 0:
                ahead.restore(snapshot)
                start_step = snapshot.steps + lead_steps
                while ahead.steps < start_step:
                    ahead.step()
                start = ahead.current_state()
            # at the supply the loop measured (a loop without a measurement yet, or
            # without the hydraulics, has none: the checker's rated supply)
            supply = bare.supply_pa if bare.supply_measured else None
            started = time.perf_counter()
            planned = checker.plan_program(items, start, supply, measured=bare.supply_measured)
            if isinstance(planned, CheckedProgram):
                reason = None
                needs = tuple(need.row() for need in planned.needs)
                # a whole check: what an item costs (a refusal stops early)
                per_item = (time.perf_counter() - started) / len(items)
            else:
                reason = str(planned)
        except Exception as exc:  # reported to the operator, never raised
            reason = f"internal error checking the program: {type(exc).__name__}: {exc}"
        try:
            conn.send((start, start_step, reason, per_item, parsed_rows, field, needs))
        except (EOFError, OSError):
            return


def parse_motion(payload: bytes, kind: str, config: RigConfig) -> list | telemetry.CommandError:
    """A target's (`kind` "target") or a program's payload as items, with the
    [commands] limits; the CommandError that names what is wrong."""
    limit = config.commands.max_payload_bytes
    if kind == "target":
        target = telemetry.parse_target(payload, max_bytes=limit)
        return target if isinstance(target, telemetry.CommandError) else [target]
    return telemetry.parse_program(
        payload, max_items=config.commands.max_program_items, max_bytes=limit
    )
