"""The OS side of a hard loop: what the loop's thread asks of Linux, and its report.

- `setup_realtime(config)` asks the OS for what a hard loop wants (SCHED_FIFO, CPU
  affinity, locked memory, a short GIL switch interval, 1 ns timer slack, its CPU kept
  out of idle), best effort:
  each item is tried, its outcome reported, nothing raises. `restore(report)` undoes it.
  With the loop pinned to a CPU, the process's other threads (Zenoh's, the repliers',
  the recorder's writer) are moved to the other CPUs it may use (`others_elsewhere`):
  they then neither take the loop's CPU between its cycles nor empty its caches, which
  cost it ~15-20 % of its compute time, p50 and p99, on the 2-core host.
- `[controller.realtime] idle_poll`: with the loop pinned, its CPU is kept out of idle
  between cycles by a spinner process at SCHED_IDLE on it (controller/idle_poll.py's
  `IdlePoller`, why there), as the kernel's ``idle=poll`` does for a whole host.
  Call both from the thread that runs the loop: on Linux the scheduler, the affinity and
  the timer slack belong to the calling thread, the memory lock, the switch interval and
  the garbage collector to the process.
- `freeze_gc()` / `unfreeze_gc()` keep collection pauses out of the cycles after warm-up.
- `under_sched_fifo()` tells the loop whether to spin before its deadlines.
"""

from __future__ import annotations

import contextlib
import ctypes
import enum
import errno
import gc
import logging
import os
import sys
import threading
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

from controller.idle_poll import IdlePoller, IdlePollerError
from rig.config import RealtimeConfig

logger = logging.getLogger(__name__)

_MCL_CURRENT = 1
_MCL_FUTURE = 2
_PR_SET_TIMERSLACK = 29
_PR_GET_TIMERSLACK = 30
_TIMER_SLACK_NS = 1
# Linux reports SCHED_RESET_ON_FORK or-ed into the policy; not every platform defines it.
_RESET_ON_FORK = getattr(os, "SCHED_RESET_ON_FORK", 0x40000000)


class Outcome(enum.StrEnum):
    GRANTED = "granted"  # asked for and got
    SKIPPED = "skipped"  # not asked for by the configuration
    FAILED = "failed"  # asked for and refused (or unsupported); the reason is in `detail`


@dataclass(frozen=True, slots=True)
class ItemReport:
    """The outcome of one real-time setup item."""

    name: str
    outcome: Outcome
    detail: str

    def __str__(self) -> str:
        return f"{self.name}: {self.outcome} ({self.detail})"


@dataclass(frozen=True, slots=True)
class _Saved:
    """What setup changed and how to put it back (None: not changed)."""

    native_thread_id: int
    thread_ident: int
    scheduler: tuple[int, int] | None = None  # (policy, priority)
    affinity: frozenset[int] | None = None
    others_affinity: tuple[tuple[int, frozenset[int]], ...] = ()
    """(native thread id, its affinity) of each other thread moved off the loop's CPU."""
    memory_locked: bool = False
    switch_interval_s: float | None = None
    timer_slack_ns: int | None = None
    idle_poller: IdlePoller | None = None  # running: stopped by `restore`


@dataclass(frozen=True, slots=True)
class RealtimeReport:
    """What `setup_realtime` got, item by item, and a one-line summary for humans."""

    scheduler: ItemReport
    affinity: ItemReport
    memory_lock: ItemReport
    switch_interval: ItemReport
    timer_slack: ItemReport
    idle_poll: ItemReport
    summary: str
    saved: _Saved = field(repr=False, compare=False)

    @property
    def items(self) -> tuple[ItemReport, ...]:
        return (
            self.scheduler,
            self.affinity,
            self.memory_lock,
            self.switch_interval,
            self.timer_slack,
            self.idle_poll,
        )

    @property
    def fifo(self) -> bool:
        """True when SCHED_FIFO was granted (the loop will spin before its deadlines)."""
        return self.scheduler.outcome is Outcome.GRANTED

    def as_dict(self) -> dict[str, Any]:
        """Plain data for a JSON status payload."""
        out: dict[str, Any] = {
            item.name: {"outcome": str(item.outcome), "detail": item.detail} for item in self.items
        }
        out["summary"] = self.summary
        return out


def _libc() -> ctypes.CDLL:
    return ctypes.CDLL(None, use_errno=True)


def _os_error_text(exc: BaseException) -> str:
    if isinstance(exc, OSError) and exc.errno is not None:
        name = errno.errorcode.get(exc.errno, str(exc.errno))
        return f"{name}: {exc.strerror or os.strerror(exc.errno)}"
    if isinstance(exc, AttributeError):
        return "not supported on this platform"
    return f"{type(exc).__name__}: {exc}"


def _errno_error(what: str) -> OSError:
    code = ctypes.get_errno()
    return OSError(code, os.strerror(code), what)


def current_policy() -> int:
    """The calling thread's scheduling policy, without the reset-on-fork flag."""
    return os.sched_getscheduler(0) & ~_RESET_ON_FORK


def under_sched_fifo() -> bool:
    """True when the calling thread runs under SCHED_FIFO (False where unsupported)."""
    try:
        return current_policy() == os.SCHED_FIFO
    except (AttributeError, OSError):
        return False


def _setup_scheduler(priority: int) -> tuple[ItemReport, tuple[int, int] | None]:
    name = "sched_fifo"
    if priority == 0:
        return ItemReport(name, Outcome.SKIPPED, "priority 0: normal scheduling"), None
    try:
        previous = (current_policy(), os.sched_getparam(0).sched_priority)
        param = os.sched_param(priority)
        try:
            # Threads started later (zenoh's, python-can's) do not inherit the policy.
            os.sched_setscheduler(0, os.SCHED_FIFO | _RESET_ON_FORK, param)
            flag = ", reset on fork"
        except OSError as exc:
            if exc.errno != errno.EINVAL:
                raise
            os.sched_setscheduler(0, os.SCHED_FIFO, param)
            flag = ""
    except Exception as exc:
        reason = _os_error_text(exc)
        logger.warning("SCHED_FIFO priority %d refused (%s): normal scheduling", priority, reason)
        return ItemReport(name, Outcome.FAILED, f"{reason}; normal scheduling"), None
    return ItemReport(name, Outcome.GRANTED, f"priority {priority}{flag}"), previous


def _setup_affinity(
    cpu: int, others_elsewhere: bool
) -> tuple[ItemReport, frozenset[int] | None, tuple[tuple[int, frozenset[int]], ...]]:
    name = "affinity"
    if cpu == -1:
        return ItemReport(name, Outcome.SKIPPED, "cpu -1: left alone"), None, ()
    try:
        previous = frozenset(os.sched_getaffinity(0))
        if len(previous) < 2:
            # one CPU to run on: nothing to place apart (the shipped config's pins are
            # for hosts with two or more)
            skipped = ItemReport(name, Outcome.SKIPPED, f"cpu {cpu}: one CPU here, left alone")
            return skipped, None, ()
        os.sched_setaffinity(0, {cpu})
    except Exception as exc:
        reason = _os_error_text(exc)
        logger.warning("CPU affinity %d refused (%s): left alone", cpu, reason)
        return ItemReport(name, Outcome.FAILED, f"cpu {cpu}: {reason}"), None, ()
    rest = previous - {cpu}
    moved = _move_other_threads(rest) if others_elsewhere and rest else ()
    where = ",".join(str(c) for c in sorted(rest))
    detail = f"cpu {cpu}" + (f", its {len(moved)} other threads on cpu {where}" if moved else "")
    return ItemReport(name, Outcome.GRANTED, detail), previous, moved


def _move_other_threads(cpus: frozenset[int]) -> tuple[tuple[int, frozenset[int]], ...]:
    """Every other thread of this process onto `cpus`, best effort (a thread may end
    meanwhile, or refuse); (native id, affinity before) of each one moved."""
    me = threading.get_native_id()
    moved = []
    try:
        tids = [int(t) for t in os.listdir("/proc/self/task")]
    except OSError:
        return ()
    for tid in tids:
        if tid == me:
            continue
        try:
            before = frozenset(os.sched_getaffinity(tid))
            os.sched_setaffinity(tid, cpus)
        except OSError:
            continue
        moved.append((tid, before))
    return tuple(moved)


def _setup_memory_lock(lock_memory: bool) -> tuple[ItemReport, bool]:
    name = "mlockall"
    if not lock_memory:
        return ItemReport(name, Outcome.SKIPPED, "lock_memory false"), False
    try:
        libc = _libc()
        if libc.mlockall(_MCL_CURRENT | _MCL_FUTURE) != 0:
            raise _errno_error("mlockall")
    except Exception as exc:
        reason = _os_error_text(exc)
        logger.warning("mlockall refused (%s): memory may page", reason)
        return ItemReport(name, Outcome.FAILED, reason), False
    return ItemReport(name, Outcome.GRANTED, "current and future pages locked"), True


def _setup_switch_interval(interval_s: float) -> tuple[ItemReport, float | None]:
    name = "switch_interval"
    try:
        previous = sys.getswitchinterval()
        sys.setswitchinterval(interval_s)
        got = sys.getswitchinterval()
    except Exception as exc:
        reason = _os_error_text(exc)
        logger.warning("sys.setswitchinterval(%g) refused (%s)", interval_s, reason)
        return ItemReport(name, Outcome.FAILED, reason), None
    return ItemReport(name, Outcome.GRANTED, f"{got * 1e6:g} us"), previous


def _setup_timer_slack() -> tuple[ItemReport, int | None]:
    name = "timer_slack"
    try:
        libc = _libc()
        previous = libc.prctl(_PR_GET_TIMERSLACK, 0, 0, 0, 0)
        if previous < 0:
            raise _errno_error("prctl(PR_GET_TIMERSLACK)")
        if libc.prctl(_PR_SET_TIMERSLACK, _TIMER_SLACK_NS, 0, 0, 0) != 0:
            raise _errno_error("prctl(PR_SET_TIMERSLACK)")
    except Exception as exc:
        reason = _os_error_text(exc)
        logger.warning("timer slack %d ns refused (%s)", _TIMER_SLACK_NS, reason)
        return ItemReport(name, Outcome.FAILED, reason), None
    return ItemReport(name, Outcome.GRANTED, f"{_TIMER_SLACK_NS} ns (was {previous} ns)"), previous


def _setup_idle_poll(
    idle_poll: bool, cpu: int, affinity: ItemReport
) -> tuple[ItemReport, IdlePoller | None]:
    name = "idle_poll"
    if not idle_poll:
        return ItemReport(name, Outcome.SKIPPED, "idle_poll false"), None
    if affinity.outcome is not Outcome.GRANTED:
        # unpinned, the loop may wake on any CPU: no one CPU to keep awake for it
        return ItemReport(name, Outcome.SKIPPED, "the loop is not pinned to a CPU"), None
    poller = IdlePoller(cpu)
    try:
        poller.start()
    except IdlePollerError as exc:
        logger.warning("idle poll on cpu %d refused (%s): the CPU idles", cpu, exc)
        return ItemReport(name, Outcome.FAILED, f"cpu {cpu}: {exc}"), None
    detail = f"cpu {cpu} kept out of idle: a SCHED_IDLE spinner, pid {poller.pid}"
    return ItemReport(name, Outcome.GRANTED, detail), poller


def _summary(items: tuple[ItemReport, ...], config: RealtimeConfig) -> str:
    scheduler, affinity, memory, switch, slack, idle_poll = items
    parts = []
    if scheduler.outcome is Outcome.GRANTED:
        parts.append(f"SCHED_FIFO {config.priority}")
    elif scheduler.outcome is Outcome.SKIPPED:
        parts.append("normal scheduling (not asked)")
    else:
        parts.append(f"normal scheduling (SCHED_FIFO {config.priority} refused)")
    parts.append(
        {
            Outcome.GRANTED: affinity.detail,  # the cpu, and where the other threads went
            Outcome.SKIPPED: "any cpu",
            Outcome.FAILED: f"any cpu (cpu {config.cpu} refused)",
        }[affinity.outcome]
    )
    parts.append(
        {
            Outcome.GRANTED: "memory locked",
            Outcome.SKIPPED: "memory not locked",
            Outcome.FAILED: "memory not locked (refused)",
        }[memory.outcome]
    )
    if switch.outcome is Outcome.GRANTED:
        parts.append(f"switch interval {switch.detail}")
    else:
        parts.append("switch interval unchanged (refused)")
    if slack.outcome is Outcome.GRANTED:
        parts.append(f"timer slack {_TIMER_SLACK_NS} ns")
    else:
        parts.append("timer slack unchanged (refused)")
    if idle_poll.outcome is Outcome.GRANTED:
        parts.append(f"cpu {config.cpu} kept out of idle")
    elif idle_poll.outcome is Outcome.FAILED:
        parts.append(f"cpu {config.cpu} idles (idle poll refused)")
    return "realtime: " + ", ".join(parts)


def setup_realtime(config: RealtimeConfig, others_elsewhere: bool = True) -> RealtimeReport:
    """Ask for each real-time item the configuration wants; report what was granted.

    Never raises: every refusal is caught, logged once and reported. Thread-scoped items
    (scheduler, affinity, timer slack) apply to the calling thread: call this from the
    loop's thread, after warm-up allocations if memory is locked. others_elsewhere:
    with the loop pinned, move the process's other threads (those alive now; threads
    they start inherit it) to the other CPUs (the module docstring).
    """
    # The slack first: Linux keeps none for real-time threads, and the value to restore
    # is the one the thread had under normal scheduling.
    slack, saved_slack = _setup_timer_slack()
    scheduler, saved_scheduler = _setup_scheduler(config.priority)
    affinity, saved_affinity, others = _setup_affinity(config.cpu, others_elsewhere)
    # before the memory lock: the spinner's fork and exec then copy no locked pages
    idle_poll, poller = _setup_idle_poll(config.idle_poll, config.cpu, affinity)
    memory, locked = _setup_memory_lock(config.lock_memory)
    switch, saved_switch = _setup_switch_interval(config.switch_interval_s)
    items = (scheduler, affinity, memory, switch, slack, idle_poll)
    saved = _Saved(
        native_thread_id=threading.get_native_id(),
        thread_ident=threading.get_ident(),
        scheduler=saved_scheduler,
        affinity=saved_affinity,
        others_affinity=others,
        memory_locked=locked,
        switch_interval_s=saved_switch,
        timer_slack_ns=saved_slack,
        idle_poller=poller,
    )
    report = RealtimeReport(*items, summary=_summary(items, config), saved=saved)
    logger.info("%s", report.summary)
    return report


def freeze_gc() -> None:
    """After warm-up: collect once, move every object to the permanent generation, and
    stop the cyclic collector, so that no collection pause lands inside a cycle."""
    gc.collect()
    gc.freeze()
    gc.disable()


def unfreeze_gc() -> None:
    """Undo `freeze_gc`: frozen objects become collectable again and the collector runs."""
    gc.unfreeze()
    gc.enable()


def restore(report: RealtimeReport) -> None:
    """Undo what `setup_realtime` (and `freeze_gc`) did, as far as it can; never raises.

    The scheduler and the affinity are put back on the thread that asked for them (by its
    native id, so this may run on another thread while that one is alive); the timer slack
    only when called from that thread (it dies with the thread anyway).
    """
    saved = report.saved
    tid = 0 if saved.thread_ident == threading.get_ident() else saved.native_thread_id
    steps: list[tuple[str, Callable[[], None]]] = []
    if saved.idle_poller is not None:
        steps.append(("idle poll", saved.idle_poller.stop))  # first: the CPU is freed
    if saved.scheduler is not None:
        policy, priority = saved.scheduler
        steps.append(
            ("scheduler", lambda: os.sched_setscheduler(tid, policy, os.sched_param(priority)))
        )
    if saved.affinity is not None:
        affinity = saved.affinity
        steps.append(("affinity", lambda: os.sched_setaffinity(tid, affinity)))
    if saved.others_affinity:

        def others_back() -> None:
            for other, before in saved.others_affinity:
                with contextlib.suppress(OSError):  # it may have ended since
                    os.sched_setaffinity(other, before)

        steps.append(("other threads' affinity", others_back))
    if saved.memory_locked:

        def unlock() -> None:
            if _libc().munlockall() != 0:
                raise _errno_error("munlockall")

        steps.append(("mlockall", unlock))
    if saved.switch_interval_s is not None:
        interval = saved.switch_interval_s
        steps.append(("switch_interval", lambda: sys.setswitchinterval(interval)))
    if saved.timer_slack_ns is not None and tid == 0:
        slack_ns = saved.timer_slack_ns

        def reset_slack() -> None:
            if _libc().prctl(_PR_SET_TIMERSLACK, slack_ns, 0, 0, 0) != 0:
                raise _errno_error("prctl(PR_SET_TIMERSLACK)")

        steps.append(("timer_slack", reset_slack))
    steps.append(("gc", unfreeze_gc))
    for name, step in steps:
        try:
            step()
        except Exception as exc:
            logger.warning("could not restore %s: %s", name, _os_error_text(exc))
