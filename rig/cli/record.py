"""`rigctl record --out FILE [--duration S]`: what the rig publishes, into an MCAP file.

Subscribes to `rig/<id>/**` and to the liveliness token `rig/<id>/alive` on a Zenoh
session connected to `--zenoh-connect` (multicast scouting off, as every client), and
writes every sample as it arrives into FILE, in the format of `rig.recording` (one
channel per key, JSON with a JSON Schema per channel: Foxglove opens it as it is).

The Zenoh callbacks (zenoh's threads) only put (key, payload bytes, receive time, the
sample's Zenoh timestamp: the controller's publish time) on a queue; this thread
takes them off and writes, so a slow disk or a chunk being compressed never holds up
the reception. With nothing to connect to, it records anyway
and waits: Zenoh keeps trying the endpoint, and reconnects after a controller restart.

Ends at --duration, Ctrl-C or SIGTERM, the same way: unsubscribe, write what is still
queued, close the file (a valid MCAP file with its summary), print a report: samples
per channel, first and last seq, seqs missing (in how many gaps) and controller
restarts (seq going back), the file and its size. A write that fails (a full disk, a
device gone) ends the recording at once: the report says how many messages the file
holds (every chunk is flushed to the file when complete), and the file, without its
summary, is made whole by `--recover`.

`rigctl record --recover BROKEN --out FIXED`: no Zenoh; reads a recording whose
recorder was killed (no summary, no footer: mcap's reader refuses it) up to the cut
and writes what it holds as a complete MCAP file (`rig.recording.recover_recording`),
then prints what it recovered.

What it prints (the progress line, the reports) is rig.cli.record_report's.

Exit status: 0 recorded (or recovered) state samples; 1 writing FILE failed part way
(what was written before is in it: --recover), or the report could not be printed;
2 nothing recorded: a bad option, or a file it cannot write or that exists (without
--force), or, with --recover, a BROKEN that cannot be read; 3 no state sample arrived
(or none was in BROKEN; FILE is still written, valid and empty of state).
"""

from __future__ import annotations

import argparse
import contextlib
import json
import math
import queue
import signal
import sys
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import IO, Any

from rig import telemetry
from rig.cli.client import (
    COMMAND_TIMEOUT_S,
    CREDENTIALS,
    EXIT_CONFIG,
    EXIT_NO_CONTROLLER,
    EXIT_OK,
    EXIT_USAGE,
    CommandFailed,
    _credentials,
    _keys,
    _zenoh_message,
    add_client_options,
    guard_failures,
)
from rig.cli.record_report import (
    Progress,
    format_recovery,
    format_report,
    recovery_report,
    seq_fields,
)
from rig.cli.usage import EXIT_FAILURE, SECONDS, ExitStatus, add_command

EXIT_WRITE_FAILED = EXIT_FAILURE  # the file (or the report) could not be written to the end
PROGRESS_TTY_S = 0.5  # one line rewritten in place
PROGRESS_LOG_S = 3.0  # a line each time, when stderr is a file or a pipe
BATCH = 2000  # samples written between two looks at the clock and the stop flag

EXIT_STATUS = ExitStatus(
    (
        (EXIT_OK, "recorded (at least one state sample); with --recover: recovered some"),
        (
            EXIT_WRITE_FAILED,
            "writing FILE failed part way (a full disk): FILE holds what was written before"
            " it, without its summary (see --recover); or the report could not be printed;"
            " or --config is invalid",
        ),
        (
            EXIT_USAGE,
            "nothing recorded: a bad option, or FILE cannot be written or exists (see"
            " --force); with --recover: BROKEN cannot be read, or is not MCAP",
        ),
        (
            EXIT_NO_CONTROLLER,
            "no state sample arrived (no controller, wrong --rig-id or --zenoh-connect, or"
            " wrong user/password), or none was in BROKEN; FILE is still a valid recording",
        ),
    )
)

NOTES = f"""\
the file (MCAP: open it in Foxglove, or read it with rig.recording):
  one channel per key: rig/<id>/state (schema rig.State), rig/<id>/status
  (rig.Status), rig/<id>/alive (rig.Alive: {{"alive": true|false}} as the
  liveliness token comes and goes), any other key under rig/<id>/ (rig.Message);
  JSON messages, a JSON Schema per channel; log time = receive time; publish
  time = the controller's Zenoh timestamp (its clock at the put); sequence =
  the state's seq

recovering a recording whose recorder was killed (no summary: mcap's reader
refuses it): rigctl record --recover BROKEN.mcap --out FIXED.mcap reads BROKEN
up to the cut and writes what it holds, complete; every chunk is flushed when
complete (64 KB, or 1 s old), so a kill loses at most the chunk being filled

{CREDENTIALS}"""


def register(sub: argparse._SubParsersAction) -> None:
    """Add `record` to rigctl's subparsers."""
    parser = add_command(
        sub,
        "record",
        help="record the rig's telemetry (state, status, liveliness) into an MCAP file",
        description=(
            "Record what the controller publishes under rig/<id>/ (state every cycle,"
            " status, the liveliness token) into an MCAP file, until --duration, Ctrl-C"
            " or SIGTERM; a progress line on stderr, a report at the end. Needs a"
            " controller (rigctl run) on Zenoh at --zenoh-connect: with none running it"
            " waits for one (and says so)."
        ),
        exits=EXIT_STATUS,
        notes=NOTES,
    )
    add_client_options(
        parser,
        COMMAND_TIMEOUT_S,
        timeout_help="say that no controller is there after S s without its liveliness"
        " token (recording goes on)",
        json_help="print the end report as one JSON object instead of lines",
    )
    parser.add_argument(
        "--out", type=Path, required=True, metavar="FILE", help="the MCAP file to write"
    )
    parser.add_argument(
        "--duration",
        type=SECONDS,
        default=None,
        metavar="S",
        help="stop after S s (default: until Ctrl-C or SIGTERM)",
    )
    parser.add_argument("--force", action="store_true", help="overwrite FILE if it exists")
    parser.add_argument(
        "--recover",
        type=Path,
        default=None,
        metavar="BROKEN",
        help="record nothing: read BROKEN (a recording whose recorder was killed) up to"
        " its cut and write what it holds as a complete MCAP file FILE",
    )
    parser.set_defaults(handler=guard_failures(cmd_record))


def cmd_record(args: argparse.Namespace) -> int:
    if args.recover is not None:
        return recover(args)
    stop = threading.Event()
    with _stop_on_signals(stop):
        return record(args, stop)


def _check_out(path: Path, force: bool) -> None:
    """FILE can be written: not a folder, not there (unless force), its folder there."""
    if path.is_dir():
        raise CommandFailed(
            EXIT_USAGE, f"record: {path} is a folder; give a file name, e.g. {path / 'run.mcap'}"
        )
    if path.exists() and not force:
        raise CommandFailed(
            EXIT_USAGE, f"record: {path} exists; not overwritten (give --force to replace it)"
        )
    if not path.parent.is_dir():
        raise CommandFailed(
            EXIT_USAGE, f"record: cannot write {path}: the folder {path.parent} does not exist"
        )


def _print_report(text: str, out: IO[str], err: IO[str]) -> bool:
    """The report on `out`; False (said on `err`) if it cannot be written there."""
    try:
        print(text, file=out, flush=True)
        return True
    except (OSError, ValueError) as exc:  # a full disk under --json > file, a closed pipe
        why = getattr(exc, "strerror", None) or exc
        with contextlib.suppress(OSError, ValueError):
            print(f"rigctl: record: the report could not be printed: {why}", file=err, flush=True)
        return False


@contextlib.contextmanager
def _stop_on_signals(stop: threading.Event):
    """SIGINT and SIGTERM set `stop` (the recording then ends cleanly) instead of
    raising in the middle of a write; the previous handlers come back after."""
    if threading.current_thread() is not threading.main_thread():
        yield  # signals reach only the main thread: the caller stops us with `stop`
        return

    def handler(signum: int, frame: Any) -> None:
        stop.set()

    previous = {sig: signal.signal(sig, handler) for sig in (signal.SIGINT, signal.SIGTERM)}
    try:
        yield
    finally:
        for sig, old in previous.items():
            signal.signal(sig, old)


@dataclass(slots=True)
class Live:
    """What a running recording has done so far, for a caller in another thread (tests).

    subscribed: set once the subscribers are declared; counts: messages written per
    topic (updated by the writing thread)."""

    subscribed: threading.Event = field(default_factory=threading.Event)
    counts: dict[str, int] = field(default_factory=dict)


def record(
    args: argparse.Namespace,
    stop: threading.Event,
    *,
    out: IO[str] | None = None,
    err: IO[str] | None = None,
    live: Live | None = None,
) -> int:
    """Record until --duration or `stop`; the exit status. Prints the report on `out`
    (default stdout), progress and notes on `err` (default stderr)."""
    from rig.cli.client import apply_client_defaults
    from rig.recording import RecordingWriter

    out = out if out is not None else sys.stdout
    problem = apply_client_defaults(args)  # (done already when called through rigctl)
    if problem is not None:
        print(f"rigctl: {problem}", file=err if err is not None else sys.stderr)
        return EXIT_CONFIG  # an invalid config, as every rigctl command says it
    err = err if err is not None else sys.stderr
    keys = _keys(args)
    path: Path = args.out
    started = time.time()
    metadata = {
        "endpoint": args.zenoh_connect,
        "started_utc": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime(started)),
        "recorder": "rigctl record",
    }
    _check_out(path, args.force)
    # the session before the file: a bad endpoint must not cost an existing file (--force)
    session = _open_session(args)
    try:
        try:
            writer = RecordingWriter.create(
                path, args.rig_id, overwrite=args.force, metadata=metadata
            )
        except FileExistsError:  # created meanwhile by someone else
            raise CommandFailed(EXIT_USAGE, f"record: {path} exists; not overwritten") from None
        except OSError as exc:
            raise CommandFailed(
                EXIT_USAGE, f"record: cannot write {path}: {exc.strerror or exc}"
            ) from None
        recorder = _Recorder(args, keys, writer, session, stop, err, live or Live())
        recorder.run()
    finally:
        with contextlib.suppress(Exception):
            session.close()
    try:
        size = path.stat().st_size
    except OSError:
        size = 0
    report = recorder.report(path, size)
    printed = _print_report(json.dumps(report) if args.json else format_report(report), out, err)
    if recorder.write_error is not None:
        print(
            f"rigctl: record: writing {path} failed: {recorder.write_error}; it holds the"
            f" {writer.flushed} messages written before, without its summary: rigctl record"
            f" --recover {path} --out FIXED.mcap makes it whole",
            file=err,
            flush=True,
        )
        return EXIT_WRITE_FAILED
    if not printed:
        return EXIT_WRITE_FAILED
    if not writer.counts.get(keys.state):
        print(f"rigctl: record: {_no_samples(args, keys)}", file=err, flush=True)
        return EXIT_NO_CONTROLLER
    return EXIT_OK


def recover(
    args: argparse.Namespace, *, out: IO[str] | None = None, err: IO[str] | None = None
) -> int:
    """`--recover BROKEN --out FILE`: BROKEN's messages, up to its cut, into FILE
    (complete); the report on `out`, notes on `err`; the exit status."""
    from rig.recording import RecordingError, recover_recording

    out = out if out is not None else sys.stdout
    err = err if err is not None else sys.stderr
    if args.duration is not None:
        raise CommandFailed(
            EXIT_USAGE, "record: --recover reads a file and records nothing: no --duration"
        )
    path: Path = args.out
    _check_out(path, args.force)
    try:
        recovery = recover_recording(args.recover, path, overwrite=args.force)
    except RecordingError as exc:
        raise CommandFailed(EXIT_USAGE, f"record: --recover: {exc}") from None
    except FileExistsError:  # created meanwhile by someone else
        raise CommandFailed(EXIT_USAGE, f"record: {path} exists; not overwritten") from None
    except OSError as exc:
        raise CommandFailed(
            EXIT_USAGE, f"record: --recover: cannot write {path}: {exc.strerror or exc} (removed)"
        ) from None
    report = recovery_report(recovery)
    text = json.dumps(report) if args.json else format_recovery(report)
    if not _print_report(text, out, err):
        return EXIT_WRITE_FAILED
    if not recovery.state_samples:
        print(f"rigctl: record: no state samples in {args.recover}", file=err, flush=True)
        return EXIT_NO_CONTROLLER
    return EXIT_OK


def _no_samples(args: argparse.Namespace, keys: telemetry.Keys) -> str:
    return (
        f"no samples received on {keys.state}: no controller with rig id {args.rig_id!r}"
        f" at {args.zenoh_connect} (is rigctl run going? wrong --rig-id, --zenoh-connect"
        " or user/password?)"
    )


def _open_session(args: argparse.Namespace) -> Any:
    """A Zenoh session to --zenoh-connect that does not wait for the connection.

    rig.cli.client._connected gives up after --timeout without a connection, as a
    command should; a recorder waits for the controller instead, and Zenoh keeps trying
    the endpoint (and reconnects after a restart), so the session is opened here.
    """
    import zenoh

    from rig.cli.client import _tls_root_ca, open_watching_session

    user, password = _credentials(args)
    endpoint = args.zenoh_connect
    try:
        return open_watching_session(
            endpoint, args.rig_id, user, password, tls_root_ca=_tls_root_ca(args)
        )
    except ValueError as exc:
        raise CommandFailed(EXIT_USAGE, f"record: {exc}") from None
    except zenoh.ZError as exc:
        raise CommandFailed(
            EXIT_USAGE, f"cannot open a Zenoh session to {endpoint}: {_zenoh_message(exc)}"
        ) from None


class _Recorder:
    """The subscribers, the queue and the writing loop of one recording."""

    def __init__(
        self,
        args: argparse.Namespace,
        keys: telemetry.Keys,
        writer: Any,
        session: Any,
        stop: threading.Event,
        err: IO[str],
        live: Live,
    ) -> None:
        self.args = args
        self.keys = keys
        self.writer = writer
        self.session = session
        self.stop = stop
        self.live = live
        # (key or None for a liveliness event, payload or alive, receive ns, Zenoh
        # timestamp or None)
        self.items: queue.SimpleQueue[tuple[str | None, Any, int, Any]] = queue.SimpleQueue()
        self.progress = Progress(err)
        self.alive = False
        self.alive_seen = False
        self.waiting_said = False
        self.started = time.monotonic()
        self.ended = self.started
        self.absent_since = self.started  # when the token was last missing from view
        self.write_error: str | None = None
        """Why writing the file failed (then the recording ended), or None."""
        self.not_written = 0  # samples that arrived after the write failed

    def run(self) -> None:
        import zenoh

        items = self.items
        put = zenoh.SampleKind.PUT
        now_ns = time.time_ns

        # zenoh's threads: take the bytes, the time and the sample's Zenoh timestamp
        # (converted by this thread), nothing else
        def on_sample(sample: Any) -> None:
            if sample.kind == put:
                items.put(
                    (str(sample.key_expr), sample.payload.to_bytes(), now_ns(), sample.timestamp)
                )

        def on_token(sample: Any) -> None:
            items.put((None, sample.kind == put, now_ns(), None))

        keys = self.keys
        entities = [
            self.session.declare_subscriber(f"{keys.prefix}/**", on_sample),
            self.session.liveliness().declare_subscriber(keys.alive, on_token, history=True),
        ]  # kept referenced: zenoh undeclares an entity whose Python object is freed
        self.progress.note(
            f"recording {keys.prefix}/** from {self.args.zenoh_connect} into {self.args.out}"
            + (f" for {self.args.duration:g} s" if self.args.duration else " until Ctrl-C")
        )
        self.live.subscribed.set()
        try:
            self._loop()
        finally:
            for entity in entities:
                with contextlib.suppress(Exception):
                    entity.undeclare()
            self.ended = time.monotonic()
            self._drain(limit=None)  # what arrived before the undeclaration
            if self.write_error is None:
                self._writing(self.writer.close)
            else:  # no summary to write after a failed write: the file ends where it failed
                self.writer.abandon()
            self.live.counts.update(self.writer.counts)
            self.progress.end()

    def _writing(self, write: Any, *args: Any) -> Any:
        """A call to the writer; a failure (a full disk) ends the recording, said once."""
        if self.write_error is not None:
            self.not_written += 1
            return None
        try:
            return write(*args)
        except Exception as exc:  # OSError above all; the file ends here either way
            self.write_error = getattr(exc, "strerror", None) or f"{type(exc).__name__}: {exc}"
            self.stop.set()
            self.progress.note(
                f"writing {self.args.out} failed: {self.write_error}; recording stopped"
            )
            return None

    def _loop(self) -> None:
        duration = self.args.duration
        deadline = self.started + duration if duration else math.inf
        interval = PROGRESS_TTY_S if self.progress.tty else PROGRESS_LOG_S
        next_progress = self.started + interval
        counted = (self.started, 0)
        while not self.stop.is_set():
            now = time.monotonic()
            if now >= deadline:
                break
            try:
                first = self.items.get(timeout=max(min(0.1, deadline - now), 0.0))
            except queue.Empty:
                first = None
            if first is not None:
                self._handle(first)
                self._drain(limit=BATCH)
                self.live.counts.update(self.writer.counts)
            # a chunk that fills slowly goes to the file all the same: what a kill keeps
            self._writing(self.writer.flush_if_due, time.time_ns())
            now = time.monotonic()
            self._say_waiting(now)
            if now >= next_progress:
                samples = self.writer.counts.get(self.keys.state, 0)
                rate = (samples - counted[1]) / max(now - counted[0], 1e-9)
                counted = (now, samples)
                self.progress.update(self._progress_line(now, samples, rate))
                next_progress = now + interval

    def _drain(self, limit: int | None) -> None:
        get = self.items.get_nowait
        n = 0
        while limit is None or n < limit:
            try:
                item = get()
            except queue.Empty:
                return
            self._handle(item)
            n += 1

    def _handle(self, item: tuple[str | None, Any, int, Any]) -> None:
        key, value, receive_ns, stamp = item
        if key is not None:
            publish_ns = timestamp_ns(stamp) if stamp is not None else None
            self._writing(self.writer.write, key, value, receive_ns, publish_ns)
            return
        alive = bool(value)
        self._writing(self.writer.write_alive, alive, receive_ns)
        if alive == self.alive:
            return
        self.alive = alive
        if alive:
            self.alive_seen = True
            if self.waiting_said:
                self.progress.note(f"{self.keys.alive}: the controller is there; recording")
            self.waiting_said = False
        else:
            self.absent_since = time.monotonic()
            self.progress.note(
                f"{self.keys.alive}: the controller is gone (liveliness token withdrawn);"
                " still recording, waiting for it"
            )
            self.waiting_said = True

    def _say_waiting(self, now: float) -> None:
        if self.alive or self.waiting_said or now - self.absent_since < self.args.timeout:
            return
        if self.writer.counts.get(self.keys.state):
            return  # samples flow: a controller is there, its token just not seen (yet)
        self.waiting_said = True
        where = self.args.zenoh_connect
        if self._connected():
            why = f"connected to {where}, but no controller with rig id {self.args.rig_id!r}"
        else:
            why = f"nothing at {where} yet; Zenoh keeps trying"
        self.progress.note(f"waiting for {self.keys.alive} … ({why})")

    def _connected(self) -> bool:
        try:
            info = self.session.info
            return bool(list(info.peers_zid()) or list(info.routers_zid()))
        except Exception:
            return False

    def _progress_line(self, now: float, samples: int, rate: float) -> str:
        elapsed = now - self.started
        if not self.alive and not samples:
            return f"waiting for {self.keys.alive} … {elapsed:.0f} s"
        seq = self.writer.seq
        line = (
            f"{samples} samples, {rate:.0f}/s, {seq.missing} missing in {seq.gaps} gaps,"
            f" {elapsed:.0f} s"
        )
        restarts = seq.restarts
        if restarts:
            line += f", {restarts} restart" + ("s" if restarts > 1 else "")
        if not self.alive:
            line += " (controller gone)"
        backlog = self.items.qsize()
        if backlog > BATCH:
            line += f", {backlog} queued"
        return line

    def report(self, path: Path, size: int) -> dict[str, Any]:
        """The end report as plain data (printed as lines, or as JSON with --json)."""
        writer = self.writer
        seq = writer.seq.report()
        elapsed = self.ended - self.started
        samples = writer.counts.get(self.keys.state, 0)
        return {
            "file": str(path),
            "bytes": size,
            "seconds": round(elapsed, 3),
            "state_topic": self.keys.state,
            "samples": samples,
            "rate_per_s": round(samples / elapsed, 1) if elapsed > 0 else 0.0,
            "messages": dict(writer.counts),
            "not_written": dict(writer.skipped),
            "seq": seq_fields(seq),
            "alive_events": writer.counts.get(self.keys.alive, 0),
            "alive_at_end": self.alive,
            "messages_in_file": writer.flushed,
            "write_error": self.write_error,
            "not_written_after_error": self.not_written,
        }


def timestamp_ns(stamp: Any) -> int | None:
    """A Zenoh timestamp (`zenoh.Timestamp`: the publisher's clock at the put, an NTP64
    time since the Unix epoch) as ns since the epoch; None if it cannot be read (then
    the sample's publish time is its receive time)."""
    try:
        return int(stamp.get_time_as_ntp64().as_nanos())
    except Exception:  # a zenoh without NTP64.as_nanos, or not a timestamp
        return None
