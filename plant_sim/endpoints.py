"""The two ways the simulator meets a controller, both over the real CAN frames.

- `LockstepPlant`: in the same process, on an in-process bus (`rig.lockstep_bus`, the
  python-can interface ``rig_lockstep``, by default; any python-can interface by name,
  python-can's ``virtual`` too), stepped by the caller on simulated time:
  deterministic (seeded noise, no wall clock anywhere) and as fast as the computer
  allows. On a bus that moves raw `struct can_frame` records (`drain_raw`, `send_raw`,
  as ``rig_lockstep``'s does) the simulator's record path is used: no `can.Message`.
- `serve_realtime`: in its own process, behind its servers on loopback (socketcand,
  and `struct can_frame` records for `rigctl run --sim`), on the wall clock:
  `rigctl sim --listen 127.0.0.1:PORT [--listen-canframe ADDRESS]`.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable

import can

from plant_sim.simulator import Simulator
from rig.lockstep_bus import INTERFACE as LOCKSTEP_INTERFACE


class LockstepPlant:
    """The simulator on a bus channel in this process, advanced by `step_to`.

    The controller opens its own `can.Bus(interface=interface, channel=...,
    preserve_timestamps=True)` on the same channel; frames carry simulated time.
    interface: python-can's name of the bus (``rig_lockstep``, the default, or
    ``virtual``, python-can's, which copies every frame: the bench's baseline).
    """

    def __init__(
        self, simulator: Simulator, channel: str, interface: str = LOCKSTEP_INTERFACE
    ) -> None:
        self.simulator = simulator
        self.interface = interface
        self.bus = can.Bus(interface=interface, channel=channel, preserve_timestamps=True)
        # a bus of raw records (rig_lockstep's): the simulator's record path, bound once
        drain_raw = getattr(self.bus, "drain_raw", None)
        send_raw = getattr(self.bus, "send_raw", None)
        both = drain_raw is not None and send_raw is not None
        self._raw = (drain_raw, send_raw) if both else None

    def step_to(self, t_s: float) -> int:
        """Hand the plant every frame on the bus, advance it to t_s, send its frames.

        Frames waiting on the bus were sent at or before the current plant time (the
        caller steps plant and controller alternately), so the plant handles them now.
        Returns the number of frames the plant sent.
        """
        simulator = self.simulator
        if self._raw is not None:
            drain_raw, send_raw = self._raw
            simulator.receive_raw(drain_raw())
            records, stamps = simulator.advance_raw(t_s)
            if stamps:
                send_raw(records, stamps)
            return len(stamps)
        while (frame := self.bus.recv(timeout=0.0)) is not None:
            simulator.receive(frame)
        frames = simulator.advance_to(t_s)
        for frame in frames:
            self.bus.send(frame)
        return len(frames)

    def close(self) -> None:
        self.bus.shutdown()

    def __enter__(self) -> LockstepPlant:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def serve_realtime(
    simulator: Simulator,
    receive_pending: Callable[[], list[can.Message]],
    send_many: Callable[[list[can.Message]], object],
    stop: threading.Event,
    period_s: float = 1e-3,
    duration_s: float | None = None,
    wait_for_frames: Callable[[float], object] | None = None,
) -> None:
    """Run the simulator on the wall clock until `stop` is set (or duration_s passes).

    It wakes at least every period, when a frame arrives (with `wait_for_frames`, which
    may also be a single-threaded server's `poll`, serving its sockets meanwhile), and
    when a frame already decided on is due (a transducer sample `latency_s` after its
    SYNC): it hands the plant what the bus brought, advances the physics to the wall
    clock and sends what the nodes produced, time-stamped with wall time. Reacting to
    the SYNC at once is what lets the samples reach the controller within its cycle.
    If the computer falls behind, the plant catches up in one larger advance (the
    physics keeps its fixed step); it never runs ahead of the wall clock.
    """
    start = time.monotonic()
    wall_offset = time.time() - start
    next_tick = start
    while not stop.is_set():
        now = time.monotonic() - start
        if duration_s is not None and now >= duration_s:
            break
        frames = []
        for frame in receive_pending():
            # each frame acts at the moment it arrived, even if this loop woke late: a
            # command that came in time must not be taken for a timeout
            arrived = min(max(frame.timestamp - wall_offset - start, simulator.t_s), now)
            frames += simulator.advance_to(arrived)
            simulator.receive(frame)
        frames += simulator.advance_to(now)
        for frame in frames:
            frame.timestamp = frame.timestamp + start + wall_offset
        if frames:
            send_many(frames)
        if time.monotonic() >= next_tick:
            next_tick += period_s
            if next_tick < time.monotonic():
                next_tick = time.monotonic() + period_s  # behind: no catching up of ticks
        wake = min(next_tick, start + simulator.next_frame_due_s())
        delay = wake - time.monotonic()
        if delay <= 0:
            continue
        if wait_for_frames is not None:
            wait_for_frames(delay)
        else:
            time.sleep(delay)
