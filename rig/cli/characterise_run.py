"""Where a characterisation test runs: in lockstep in this process (`run_lockstep_test`),
live against a running controller over Zenoh (`run_live_test`), or from a recording made
before (`samples_from_recording`). Each gives the run's state samples
(`rig.characterise.Samples`); the lockstep and the live run also write them as a
recording (`run.mcap` in --out, in `rig.recording`'s format, the test's plan in its
metadata) that `--from` reads back to the same figures.

Here and not in `rig.characterise` (the ground floor, which never imports the controller,
the simulator or the roof): the lockstep harness and the client's Zenoh session are the
roof's. Imports them inside functions (start-up time: `rigctl --help`).
"""

from __future__ import annotations

import argparse
import contextlib
import itertools
import json
import queue
import sys
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

from rig.characterise.plan import Plan, plan_from_json, to_json
from rig.characterise.samples import Samples, item_of, phase_of
from rig.cli.client.common import EXIT_NO_CONTROLLER, EXIT_REFUSED, PROGRAM_TIMEOUT_S, CommandFailed
from rig.cli.usage import EXIT_USAGE
from rig.config import RigConfig

if TYPE_CHECKING:
    from rig.program import ProgramItem

PLAN_KEY = "characterise"
"""The key, in the recording's `rig` metadata record, of the test's plan (JSON)."""

APPROACH_S = 2.0
"""Per program item, on top of its own time: the approach and the stop (ruckig's
jerk-limited moves take well under a second here), the bound a run is given."""

OnSegment = Callable[[str, float], None]
"""Told each segment the run enters (its name) and the run's time (s)."""


class TestFailed(Exception):
    """The run did not complete its program (a fault, a stop): the message says why."""


def refusal(config: RigConfig, program: Sequence[ProgramItem]) -> str | None:
    """Why the trajectory generator refuses the program, naming the limit (None: it
    accepts it): checked before anything moves, as a run checks it."""
    from rig.cli.campaign_run import program_refusal

    return program_refusal(config, program)


def bound_s(plan: Plan, program: Sequence[ProgramItem]) -> float:
    """How long a run of the plan may take before it is taken for stuck."""
    nominal = plan.nominal_s() if hasattr(plan, "nominal_s") else 0.0
    holds = sum(getattr(item, "dwell_s", 0.0) for item in program)
    return nominal + holds + APPROACH_S * len(program) + 2.0


def _recording(path: Path, rig_id: str, plan: Plan, recorder: str) -> Any:
    from rig.recording import RecordingWriter

    metadata = {PLAN_KEY: to_json(plan), "recorder": recorder}
    try:
        return RecordingWriter.create(path, rig_id, overwrite=True, metadata=metadata)
    except OSError as exc:
        raise CommandFailed(EXIT_USAGE, f"cannot write {path}: {exc.strerror or exc}") from None


class _Watch:
    """Follows the segments of a run: `on_segment` at each change; `done` once the
    program has started and the reference rests in `hold` after it."""

    def __init__(self, on_segment: OnSegment | None) -> None:
        self.on_segment = on_segment
        self.last = ""
        self.started = False
        self.done = False

    def see(self, segment: str, t_s: float) -> None:
        if segment == self.last:
            return
        self.last = segment
        if item_of(segment) is not None:
            self.started = True
        elif self.started and phase_of(segment) == "hold":
            self.done = True
        if self.on_segment is not None:
            self.on_segment(segment, t_s)


def run_lockstep_test(
    config: RigConfig,
    plan: Plan,
    program: Sequence[ProgramItem],
    recording: Path | None,
    on_segment: OnSegment | None = None,
) -> Samples:
    """The program in lockstep (simulated time, seeded noise), armed automatically,
    until the reference rests after it; its samples, also written to `recording` (the
    state samples as `rigctl record` would have written them from the run's telemetry).
    TestFailed naming the fault if one latches."""
    from rig.cli.lockstep import Lockstep
    from rig.telemetry import keys, state_payload

    period = 1.0 / config.controller.rate_hz
    limit = round(bound_s(plan, program) / period)
    writer = None
    if recording is not None:
        writer = _recording(
            recording, config.zenoh.rig_id, plan, "rigctl fr/step/triangle/hold --lockstep"
        )
    state_key = keys(config.zenoh.rig_id).state
    records = []
    watch = _Watch(on_segment)
    try:
        with Lockstep(config, autostart=list(program)) as lockstep:
            for _ in range(limit):
                record = lockstep.step()
                if record is None:
                    continue
                records.append(record)
                if writer is not None:
                    ns = round(record.t_s * 1e9)
                    writer.write(state_key, state_payload(record), ns, ns)
                if record.faults:
                    raise TestFailed(f"fault at t {record.t_s:.3f} s: {'; '.join(record.faults)}")
                watch.see(record.segment, record.t_s)
                if watch.done:
                    break
            else:
                raise TestFailed(
                    f"the program did not end within {limit * period:.1f} s (at {watch.last!r})"
                )
    finally:
        if writer is not None:
            writer.close()
    return Samples.from_records(records)


def samples_from_recording(path: Path) -> tuple[Samples, Plan | None]:
    """A recording's state samples (its last controller run) and the plan in its
    metadata (None: a recording of `rigctl record`, which carries none)."""
    from rig.recording import RecordingError, read_recording

    try:
        recording = read_recording(path)
    except RecordingError as exc:
        raise CommandFailed(EXIT_USAGE, f"--from: {exc}") from None
    if not len(recording.state):
        raise CommandFailed(EXIT_USAGE, f"--from: {path}: no state samples in it")
    runs = recording.state.runs()
    start, stop = runs[-1]
    text = recording.metadata.get("rig", {}).get(PLAN_KEY)
    plan = None
    if text is not None:
        try:
            plan = plan_from_json(text)
        except ValueError as exc:
            raise CommandFailed(
                EXIT_USAGE, f"--from: {path}: its {PLAN_KEY} metadata: {exc}"
            ) from None
    return Samples.from_state(recording.state.part(start, stop)), plan


def recorded_plan(
    args: argparse.Namespace,
    kind: type,
    options: Sequence[str],
    plan_of: Callable[[argparse.Namespace], Plan],
) -> tuple[Plan, Samples]:
    """--from: the recording's samples and the plan to analyse them by: the one it
    carries (a plan of `kind`; then none of the test's `options` may be given), or, for
    a recording that carries none (`rigctl record`'s), the options' (`plan_of`)."""
    from rig.characterise.plan import kind_of

    samples, recorded = samples_from_recording(args.from_file)
    if recorded is not None and not isinstance(recorded, kind):
        other = kind_of(recorded)
        raise CommandFailed(
            EXIT_USAGE,
            f"{args.command}: --from: {args.from_file} is the recording of a {other} test"
            f" (rigctl {other} --from reads it)",
        )
    if recorded is not None and any(getattr(args, o) is not None for o in options):
        given = ", ".join(f"--{o}" for o in options)
        raise CommandFailed(
            EXIT_USAGE,
            f"{args.command}: --from: {args.from_file} carries its test; give no {given} with it",
        )
    return (recorded if recorded is not None else plan_of(args)), samples


# --- live, over Zenoh ------------------------------------------------------------------

STREAM_CHECK_SAMPLES = 50
"""State samples looked at before anything moves: the stream's decimation from their seqs."""


def _ask(
    session: Any, args: argparse.Namespace, key: str, payload: bytes, timeout_s: float = 0.0
) -> tuple[bool, str]:
    """One command query, its reply waited for --timeout (or `timeout_s`, if longer):
    (ok, the reply's error)."""
    from rig.cli.client.common import POLL_S
    from rig.cli.client.session import no_reply_line, query_options, queryable_known

    deadline = time.monotonic() + max(args.timeout, timeout_s)
    if not queryable_known(session, key, deadline):
        raise CommandFailed(EXIT_NO_CONTROLLER, no_reply_line(args, key))
    replies = session.get(
        key, payload=payload, timeout=max(deadline - time.monotonic(), POLL_S),
        **query_options(session),
    )  # fmt: skip
    for reply in replies:
        raw = reply.ok.payload.to_bytes() if reply.ok is not None else reply.err.payload.to_bytes()
        try:
            body = json.loads(raw)
        except ValueError:
            return False, raw.decode("utf-8", "replace")
        if reply.ok is not None and isinstance(body, dict) and body.get("ok") is True:
            return True, ""
        return False, str(body.get("error") if isinstance(body, dict) else body)
    raise CommandFailed(EXIT_NO_CONTROLLER, no_reply_line(args, key))


def stream_decimation(seqs: Sequence[int]) -> int:
    """The state stream's decimation, from consecutive seqs: their most common step."""
    steps = [b - a for a, b in itertools.pairwise(seqs) if b > a]
    return max(set(steps), key=steps.count) if steps else 1


def run_live_test(
    args: argparse.Namespace,
    config: RigConfig,
    plan: Plan,
    program: Sequence[ProgramItem],
    recording: Path,
    on_segment: OnSegment | None = None,
    max_frequency_hz: float | None = None,
) -> Samples:
    """The program on a running controller at --zenoh-connect: the state stream
    subscribed and recorded (to `recording`), the stream's decimation checked (1, or
    it cannot be measured from: refused, saying why), armed, the program sent, followed
    until the reference rests after it; disarmed at the end, on an error and on Ctrl-C.
    The samples as the recording holds them."""
    from rig import telemetry
    from rig.cli.client.session import _connected, _keys
    from rig.cli.record import timestamp_ns

    keys = _keys(args)
    arrived: queue.SimpleQueue[tuple[bytes, int, Any]] = queue.SimpleQueue()
    now_ns = time.time_ns

    def on_sample(sample: Any) -> None:  # zenoh's thread: the bytes and the time only
        arrived.put((sample.payload.to_bytes(), now_ns(), sample.timestamp))

    writer = _recording(recording, args.rig_id, plan, f"rigctl {args.command} (live)")
    watch = _Watch(on_segment)
    seqs: list[int] = []
    faults: list[str] = []
    mode = [""]

    def drain(timeout_s: float) -> int:
        n = 0
        try:
            item = arrived.get(timeout=timeout_s)
        except queue.Empty:
            return 0
        while True:
            payload, receive, stamp = item
            publish = timestamp_ns(stamp) if stamp is not None else None
            writer.write(keys.state, payload, receive, publish)
            with contextlib.suppress(ValueError, TypeError):
                body = json.loads(payload)
                seqs.append(int(body["seq"]))
                mode[0] = str(body.get("mode", ""))
                if body.get("faults"):
                    faults[:] = [str(f) for f in body["faults"]]
                if following:  # (before the program: someone else's segments)
                    watch.see(str(body.get("segment", "")), float(body.get("t") or 0.0))
            n += 1
            try:
                item = arrived.get_nowait()
            except queue.Empty:
                return n

    armed = False
    following: list[bool] = []  # [True] once the program is accepted
    try:
        with _connected(args) as session:
            subscriber = session.declare_subscriber(keys.state, on_sample)
            try:
                deadline = time.monotonic() + args.timeout
                while len(seqs) < STREAM_CHECK_SAMPLES and time.monotonic() < deadline:
                    drain(0.05)
                if len(seqs) < STREAM_CHECK_SAMPLES:
                    raise CommandFailed(
                        EXIT_NO_CONTROLLER,
                        f"{len(seqs)} state samples on {keys.state} within {args.timeout:g} s"
                        f" (at least {STREAM_CHECK_SAMPLES} needed before anything moves)",
                    )
                decimation = stream_decimation(seqs)
                if decimation != 1:
                    rate = config.controller.rate_hz / decimation
                    raise CommandFailed(
                        EXIT_USAGE,
                        f"the state stream carries every {decimation}th cycle ([zenoh]"
                        f" state_decimation = {decimation}): {rate:g} samples/s, whose Nyquist"
                        f" frequency is {rate / 2:g} Hz; the fit needs every cycle"
                        f" (state_decimation = 1) to measure"
                        + (
                            f" up to {max_frequency_hz:g} Hz"
                            if max_frequency_hz is not None
                            else " the response"
                        )
                        + " without aliasing",
                    )
                ok, why = _ask(session, args, keys.arm, b"{}")
                if not ok:
                    raise CommandFailed(EXIT_REFUSED, f"arm refused: {why}")
                armed = True
                payload = json.dumps(telemetry.program_items(program)).encode()
                # answered once checked and started, as `rigctl program`'s
                ok, why = _ask(session, args, keys.program, payload, PROGRAM_TIMEOUT_S)
                if not ok:
                    raise CommandFailed(EXIT_REFUSED, f"program refused: {why}")
                following.append(True)
                end = time.monotonic() + bound_s(plan, program)
                while not watch.done:
                    drain(0.1)
                    if faults:
                        raise TestFailed(f"fault: {'; '.join(faults)}")
                    if watch.started and mode[0] not in ("armed", "running"):
                        raise TestFailed(f"the controller left the run (mode {mode[0]})")
                    if time.monotonic() > end:
                        raise TestFailed(f"the program did not end in time (at {watch.last!r})")
                drain(0.05)
            finally:
                if armed:
                    with contextlib.suppress(Exception):
                        _ask(session, args, keys.disarm, b"{}")
                with contextlib.suppress(Exception):
                    subscriber.undeclare()
    finally:
        writer.close()
    samples, _ = samples_from_recording(recording)
    return samples


def say(line: str) -> None:
    print(line, file=sys.stderr, flush=True)
