"""Reading a CAN log back (rig.canlog writes it): the log cut into control cycles in
the order the controller read and sent its frames, the journal beside it, the bus a
replay feeds (`ReplayBus`), and the names of the files a log is made of (`LOG_SUFFIXES`,
`journal_path`), which the writer shares.

Cycles in a log: the controller sends one SYNC per cycle (after reading its inputs),
so the inputs of cycle n are the frames that are not the controller's own (SYNC,
valve commands) the controller read between its (n-1)-th and its n-th SYNC, and its
outputs are its own frames from the n-th SYNC to the next: the cycles are cut in the
order the controller read and sent the frames. In time order a frame that arrived
between the controller's read and its SYNC (stamped before the SYNC, read in the next
cycle) comes before the SYNC; the journal says where the two orders differ (its
`order` events: `{"order": [[position in the log, the frame's place in the order the
controller read and sent them], ...]}` for each frame written ahead of one read or
sent before it; every other frame came in its turn), and `read_can_log` puts the
frames back in the controller's order. A passive logger's log on the rig's bus (no
journal, direction flags not needed) is cut in its own order: there such a frame
lands one cycle early.
"""

from __future__ import annotations

import collections
import json
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import can

from rig import journal, protocol
from rig.journal import JOURNAL_VERSION, Event

__all__ = [
    "CONTROLLER_IDS",
    "JOURNAL_SUFFIX",
    "LOG_SUFFIXES",
    "CanLog",
    "CanLogError",
    "LoggedCycle",
    "ReplayBus",
    "describe_frame",
    "handed_order",
    "journal_path",
    "read_can_log",
    "read_journal",
    "read_order",
    "same_frame",
]

LOG_SUFFIXES = (".blf", ".asc", ".log")
"""python-can writes and reads these, with direction flags (.log: candump -L format)."""
JOURNAL_SUFFIX = ".journal.jsonl"
CONTROLLER_IDS = frozenset({protocol.SYNC_ID, *protocol.VALVE_CMD_IDS.values()})
"""Frames only the controller sends: what separates one cycle's inputs from the next."""


class CanLogError(ValueError):
    """A CAN log or journal that cannot be written or read: the message says why."""


def journal_path(log_path: str | Path) -> Path:
    """The journal beside a CAN log: run.blf -> run.blf.journal.jsonl."""
    path = Path(log_path)
    return path.with_name(path.name + JOURNAL_SUFFIX)


@dataclass(slots=True)
class LoggedCycle:
    """One control cycle as the log shows it: what it read, and what it sent."""

    index: int  # 1-based: the n-th SYNC of the log
    sync_timestamp_s: float
    inputs: list[can.Message] = field(default_factory=list)
    outputs: list[can.Message] = field(default_factory=list)  # from its SYNC on
    sync_frame: int = 0
    """Where its SYNC is in the controller's order: the number of frames it read and
    sent before it (in the log's own order when there is no journal to say)."""


@dataclass(slots=True)
class CanLog:
    """A CAN log cut into cycles (`read_can_log`)."""

    path: Path
    frames: int
    cycles: list[LoggedCycle]
    cut: str | None = None
    """Why the log ends early (a cut file), or None."""
    prelude: list[can.Message] = field(default_factory=list)
    """The controller's frames before its first SYNC (a command before the first cycle)."""
    positions: list[int] | None = None
    """Where the controller's n-th frame is in the file (None: the file's own order)."""

    def cycles_before(self, frames: int) -> int:
        """How many cycles are whole in the first `frames` frames of the file (a hole in
        the log after them): those whose next cycle's SYNC is among them, and every
        frame the controller read or sent before it (its outputs and the next cycle's
        inputs), in the file's time order or not."""
        whole = frames  # the first `whole` frames in the controller's order are all there
        if self.positions is not None:
            whole = next((n for n, p in enumerate(self.positions) if p >= frames), frames)
        return max(sum(1 for c in self.cycles if c.sync_frame < whole) - 1, 0)


def read_order(events: Sequence[Event]) -> dict[int, int]:
    """The journal's `Order` events as {position in the file: place in the order the
    controller read and sent its frames}, for `read_can_log`."""
    order: dict[int, int] = {}
    for event in events:
        if isinstance(event, journal.Order):
            order.update(event.order)
    return order


def read_can_log(path: str | Path, order: Mapping[int, int] | None = None) -> CanLog:
    """Read a log written by python-can (by extension) and cut it into cycles, in the
    order the controller read and sent its frames: `order` (`read_order` of the log's
    journal) says where that is not the file's; without it, the file's own order.

    Raises CanLogError naming the file and what is wrong with it.
    """
    path = Path(path)
    if path.suffix.lower() not in LOG_SUFFIXES:
        raise CanLogError(
            f"{str(path)!r}: unknown log format {path.suffix or '(no extension)'!r};"
            f" expected one of {', '.join(LOG_SUFFIXES)}"
        )
    if not path.is_file():
        raise CanLogError(f"{str(path)!r}: no such file")
    try:
        messages, cut = _read_all(path)
    except CanLogError:
        raise
    except Exception as exc:  # python-can's readers raise all sorts on a broken file
        raise CanLogError(
            f"{str(path)!r}: not a readable {path.suffix} CAN log ({type(exc).__name__}: {exc})"
        ) from None
    positions = None
    if order:
        messages, positions = handed_order(messages, order)
    # the controller's own log marks its frames Tx: then a SYNC or valve command marked
    # Rx is another node's (a second master, a tool), an input; a passive logger marks
    # everything Rx, and then the ids alone tell
    directed = any(not m.is_rx for m in messages)
    cycles: list[LoggedCycle] = []
    pending: list[can.Message] = []
    prelude: list[can.Message] = []
    frames = 0
    for msg in messages:
        frames += 1
        own = (
            msg.arbitration_id in CONTROLLER_IDS
            and not msg.is_extended_id
            and not msg.is_error_frame
            and not (directed and msg.is_rx)
        )
        if own and msg.arbitration_id == protocol.SYNC_ID:
            cycle = LoggedCycle(len(cycles) + 1, msg.timestamp, pending, [msg], frames - 1)
            cycles.append(cycle)
            pending = []
        elif own:
            (cycles[-1].outputs if cycles else prelude).append(msg)
        else:
            pending.append(msg)  # error frames too: the controller counts them
    if not cycles:
        raise CanLogError(
            f"{str(path)!r}: {frames} frames but no SYNC (id 0x{protocol.SYNC_ID:03X}):"
            " not a log of the controller's bus"
        )
    return CanLog(path, frames, cycles, cut, prelude, positions)


def handed_order(
    messages: list[can.Message], order: Mapping[int, int]
) -> tuple[list[can.Message], list[int]]:
    """The file's messages in the controller's order, and the file position of each.

    A frame `order` names has its place; every other frame takes the next place no
    named frame has, in file order (the writer names exactly the frames written ahead
    of one handed over before them: the others came in their turn). Places of frames
    not in the file (a cut log, a batch lost) are skipped; a position named twice (past
    a lost batch) does not raise, and whatever it gives lies past the hole, where a
    replay does not go."""
    named = set(order.values())
    places = []
    free = 0
    for position in range(len(messages)):
        place = order.get(position)
        if place is None:
            while free in named:
                free += 1
            place = free
            free += 1
        places.append(place)
    positions = sorted(range(len(messages)), key=lambda p: (places[p], p))
    return [messages[p] for p in positions], positions


def _read_all(path: Path) -> tuple[list[can.Message], str | None]:
    """Every message of the log, and why reading stopped early (None: it did not).

    A log whose writer died mid-frame (a half last line, a BLF container cut short)
    is read up to the cut: that is the post-mortem's case.
    """
    messages: list[can.Message] = []
    with can.LogReader(str(path)) as reader:
        iterator = iter(reader)
        while True:
            try:
                msg = next(iterator)
            except StopIteration:
                return messages, None
            except Exception as exc:
                if not messages:
                    raise
                return messages, f"unreadable after frame {len(messages)} ({type(exc).__name__})"
            messages.append(msg)


def read_journal(path: str | Path) -> list[Event]:
    """The journal's events (`rig.journal`), its `Header` first; CanLogError naming the
    line if one is broken (`rig.journal.problem`).

    A last line cut short (the run died while writing it) is dropped, not an error.
    """
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8")
    except OSError as exc:
        raise CanLogError(f"{str(path)!r}: {exc.strerror or exc}") from None
    except UnicodeDecodeError as exc:
        raise CanLogError(f"{str(path)!r}: not a UTF-8 text journal ({exc.reason})") from None
    lines = text.split("\n")
    events: list[Event] = []
    for number, line in enumerate(lines, 1):
        if not line.strip():
            continue
        try:
            event = json.loads(line)
        except ValueError as exc:
            if number == len(lines) and not text.endswith("\n"):
                break  # cut short by the end of the run
            raise CanLogError(f"{str(path)!r} line {number}: not JSON ({exc})") from None
        if not events:
            version = event.get("journal") if isinstance(event, dict) else None
            if isinstance(version, int) and not isinstance(version, bool):
                if version != JOURNAL_VERSION:
                    raise CanLogError(
                        f"{str(path)!r}: a journal of format version {version}; this"
                        f" rigctl reads version {JOURNAL_VERSION} (written by"
                        f" {'a newer' if version > JOURNAL_VERSION else 'an older'} rigctl:"
                        " replay it with the rigctl that wrote it)"
                    )
            else:
                raise CanLogError(
                    f"{str(path)!r}: not a journal of version {JOURNAL_VERSION}"
                    f" (first line {lines[0][:80]!r})"
                )
            events.append(journal.decode_header(event))
            continue
        problem = journal.problem(event)
        if problem is not None:
            raise CanLogError(f"{str(path)!r} line {number}: {problem}: {line[:120]!r}")
        events.append(journal.decode(event))
    if not events:
        raise CanLogError(
            f"{str(path)!r}: not a journal of version {JOURNAL_VERSION} (first line"
            f" {lines[0][:80]!r})"
        )
    return events


class ReplayBus(can.BusABC):
    """A `can.BusABC` fed one cycle's inputs at a time; what is sent is kept.

    The controller reads it as any bus: `load(frames)` before a cycle, then its read
    drains them; `take_sent()` returns what it sent since the last call. Sends whose
    index (from 0) is in `failing` raise, as they did in the run. `recv_failures`
    maps a count of sends to the text of a read that failed after that many (the
    journal's recv_failed events; several texts: it failed more than once there): a
    read after that many sends, once this cycle's loaded inputs are read, raises
    `can.CanOperationError(text)`, once per text. The frames the run read before the
    failure were the cycle's inputs; those after it come with the next cycle.
    """

    def __init__(
        self,
        failing: frozenset[int] = frozenset(),
        recv_failures: Mapping[int, str | Sequence[str]] | None = None,
    ) -> None:
        super().__init__(channel="replay")
        self.channel_info = "replay of a CAN log"
        self._inputs: collections.deque[can.Message] = collections.deque()
        self._sent: list[can.Message] = []
        self._failing = failing
        self._recv_failures = {
            int(count): collections.deque([texts] if isinstance(texts, str) else texts)
            for count, texts in (recv_failures or {}).items()
        }
        self._tx_count = 0

    def load(self, frames: list[can.Message]) -> None:
        self._inputs.extend(frames)

    def take_sent(self) -> list[can.Message]:
        sent, self._sent = self._sent, []
        return sent

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        index = self._tx_count
        self._tx_count += 1
        self._sent.append(msg)
        if index in self._failing:
            raise can.CanOperationError("send failed in the run (journal)")

    def _recv_internal(self, timeout: float | None) -> tuple[can.Message | None, bool]:
        if self._inputs:
            return self._inputs.popleft(), True
        failures = self._recv_failures.get(self._tx_count)
        if failures:
            raise can.CanOperationError(failures.popleft())
        return None, True


def same_frame(a: can.Message, b: can.Message) -> bool:
    """Identical on the bus: id, id kind, length and bytes (not timestamp or channel)."""
    return (
        a.arbitration_id == b.arbitration_id
        and a.is_extended_id == b.is_extended_id
        and a.is_error_frame == b.is_error_frame
        and a.dlc == b.dlc
        and bytes(a.data) == bytes(b.data)
    )


def describe_frame(frame: can.Message) -> str:
    """A frame as an engineer reads it: name, id, bytes."""
    name = protocol.message_name(frame.arbitration_id) or "unknown"
    return f"{name} 0x{frame.arbitration_id:03X} [{bytes(frame.data).hex(' ').upper()}]"
