"""What `rigctl record` prints (rig.cli.record): its progress line on stderr
(`Progress`), its end report (`format_report`, of `_Recorder.report`'s data) and the
report of a `--recover` (`recovery_report`, `format_recovery`); `seq_fields`, a state
topic's seq counts as the reports' JSON has them."""

from __future__ import annotations

import contextlib
import os
from typing import IO, TYPE_CHECKING, Any

if TYPE_CHECKING:
    from rig.recording import Recovery, SeqReport


def recovery_report(recovery: Recovery) -> dict[str, Any]:
    """What `recover_recording` did, as plain data (printed, or JSON with --json)."""
    seq = recovery.seq
    return {
        "recovered_from": str(recovery.source),
        "file": str(recovery.out),
        "bytes": recovery.out_bytes,
        "complete": recovery.complete,
        "cut": recovery.cut,
        "kept_bytes": recovery.kept_bytes,
        "source_bytes": recovery.source_bytes,
        "schemas": recovery.schemas,
        "channels": recovery.channels,
        "metadata": recovery.metadata,
        "messages": dict(recovery.messages),
        "state_topic": recovery.state_topic,
        "samples": recovery.state_samples,
        "seq": seq_fields(seq),
    }


def seq_fields(seq: SeqReport) -> dict[str, Any]:
    """A `rig.recording.SeqReport` as the reports' JSON has it."""
    return {
        "first": seq.first,
        "last": seq.last,
        "missing": seq.missing,
        "gaps": seq.gaps,
        "restarts": seq.restarts,
        "duplicates": seq.duplicates,
        "runs": [
            {"first": r.first, "last": r.last, "samples": r.samples, "missing": r.missing,
             "gaps": r.gaps}
            for r in seq.runs
        ],
    }  # fmt: skip


def format_recovery(report: dict[str, Any]) -> str:
    """The recovery report (`recovery_report`) as a few lines."""
    messages: dict[str, int] = report["messages"]
    total = sum(messages.values())
    source, file = report["recovered_from"], report["file"]
    if report["complete"]:
        head = (
            f"copied {total} messages of {source} into {file} ({_size(report['bytes'])}):"
            f" {source} was complete (it has its summary); nothing to recover"
        )
    else:
        head = (
            f"recovered {total} messages of {source} into {file} ({_size(report['bytes'])});"
            f" {report['kept_bytes']} of its {report['source_bytes']} bytes kept"
            f" ({report['cut']})"
        )
    lines = [head]
    width = max([len(t) for t in messages] or [0])
    seq = report["seq"]
    for topic, n in messages.items():
        if topic == report["state_topic"] and seq["first"] is not None:
            missing = f"{seq['missing']} missing" if seq["missing"] else "none missing"
            lines.append(
                f"  {topic:<{width}}  {n:>7} samples, seq {seq['first']} .. {seq['last']},"
                f" {missing}"
            )
        else:
            lines.append(f"  {topic:<{width}}  {n:>7} {'message' if n == 1 else 'messages'}")
    lines.append(
        f"  {_count(report['schemas'], 'schema')}, {_count(report['channels'], 'channel')},"
        f" {_count(report['metadata'], 'metadata record')}; readable by any MCAP reader now"
    )
    return "\n".join(lines)


def format_report(report: dict[str, Any]) -> str:
    """The end report (`_Recorder.report`) as a few lines."""
    samples = report["samples"]
    lines = [
        f"recorded {report['seconds']:.1f} s: {samples} state samples"
        f" ({report['rate_per_s']:.1f}/s) into {report['file']} ({_size(report['bytes'])})"
    ]
    messages: dict[str, int] = report["messages"]
    state_topic = report["state_topic"]
    width = max([len(t) for t in messages] + [len(state_topic)])
    seq = report["seq"]
    if samples:
        runs = seq["runs"]
        if len(runs) == 1:
            lines.append(f"  {state_topic:<{width}}  {samples:>7} samples, {_run(runs[0])}")
        else:
            restarts = seq["restarts"]
            lines.append(
                f"  {state_topic:<{width}}  {samples:>7} samples in {len(runs)} controller runs"
                f" ({restarts} restart{'s' if restarts > 1 else ''}: seq went back;"
                " not counted as gaps):"
            )
            for i, run in enumerate(runs, 1):
                lines.append(f"    run {i}: {run['samples']} samples, {_run(run)}")
        if seq["duplicates"]:
            lines.append(f"    {seq['duplicates']} duplicate seq(s) (not counted)")
    else:
        lines.append(f"  {state_topic:<{width}}  no samples received")
    for topic, n in messages.items():
        if topic == state_topic:
            continue
        if topic.endswith("/alive"):
            end = "there" if report["alive_at_end"] else "gone"
            what = ("event" if n == 1 else "events") + f" (the controller {end} at the end)"
        else:
            what = "message" if n == 1 else "messages"
        lines.append(f"  {topic:<{width}}  {n:>7} {what}")
    for topic, n in report["not_written"].items():
        lines.append(f"  {topic:<{width}}  {n:>7} not written: not a JSON object")
    if report.get("write_error"):
        total = sum(messages.values())
        lines.append(
            f"  writing failed: {report['write_error']}: {report['messages_in_file']} of the"
            f" {total} messages above are in the file (no summary: rigctl record --recover);"
            f" {report['not_written_after_error']} arrived after it, not written"
        )
    return "\n".join(lines)


def _count(n: int, what: str) -> str:
    return f"{n} {what}" + ("" if n == 1 else "s")


def _run(run: dict[str, Any]) -> str:
    text = f"seq {run['first']} .. {run['last']}, "
    if not run["missing"]:
        return text + "none missing"
    gaps = run["gaps"]
    return text + f"{run['missing']} missing in {gaps} gap{'s' if gaps > 1 else ''}"


def _size(n: int) -> str:
    for unit, scale in (("MB", 1e6), ("kB", 1e3)):
        if n >= scale:
            return f"{n / scale:.1f} {unit}"
    return f"{n} bytes"


class Progress:
    """The progress line on stderr: rewritten in place (\\r) on a terminal, otherwise a
    line each time; notes go on lines of their own."""

    def __init__(self, stream: IO[str]) -> None:
        self.stream = stream
        isatty = getattr(stream, "isatty", None)
        self.tty = bool(isatty and isatty()) and os.environ.get("TERM") != "dumb"
        self._shown = 0  # width of the line now on the terminal

    def update(self, text: str) -> None:
        line = f"rigctl record: {text}"
        if self.tty:
            pad = max(self._shown - len(line), 0)
            self._write("\r" + line + " " * pad)
            self._shown = len(line)
        else:
            self._write(line + "\n")

    def note(self, text: str) -> None:
        self._clear()
        self._write(f"rigctl record: {text}\n")

    def end(self) -> None:
        self._clear()

    def _clear(self) -> None:
        if self._shown:
            self._write("\r" + " " * self._shown + "\r")
            self._shown = 0

    def _write(self, text: str) -> None:
        with contextlib.suppress(OSError, ValueError):
            self.stream.write(text)
            self.stream.flush()
