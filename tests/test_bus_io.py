"""controller.bus_io: which samples a cycle's read keeps, over a python-can virtual bus."""

from __future__ import annotations

import uuid

import can
import pytest

from controller.bus_io import BusIO
from rig import protocol
from rig.protocol import Axis, TransducerSample, TransducerStatus


@pytest.fixture
def buses():
    channel = f"busio-{uuid.uuid4().hex}"
    with (
        can.Bus(interface="virtual", channel=channel) as ours,
        can.Bus(interface="virtual", channel=channel) as node,
    ):
        yield BusIO(ours), node


def sample(axis: Axis, angle: float, counter: int, sync: int) -> can.Message:
    return protocol.encode(TransducerSample(axis, angle, TransducerStatus.OK, counter, sync))


def test_a_sample_one_sync_late_is_kept_apart_older_ones_are_dropped(buses):
    io, node = buses
    io.last_sync_counter = 10
    node.send(sample(Axis.ALPHA, 0.01, 1, 9))  # one SYNC late: usable, one period older
    node.send(sample(Axis.BETA, 0.02, 1, 8))  # two late: dropped
    inbox = io.read()
    assert Axis.ALPHA not in inbox.samples and inbox.late[Axis.ALPHA].angle_rad == pytest.approx(
        0.01, abs=1e-4
    )
    assert Axis.BETA not in inbox.samples and Axis.BETA not in inbox.late
    assert io.late_samples == 1
    assert io.rejected["BETA: stale sample (answers an older SYNC)"] == 1
    assert io.e2e_errors == 0  # late is a timing matter, not corruption


def test_a_fresh_sample_wins_over_a_late_one(buses):
    io, node = buses
    io.last_sync_counter = 0  # the previous SYNC wraps to 255
    node.send(sample(Axis.ALPHA, 0.01, 1, 255))
    node.send(sample(Axis.ALPHA, 0.02, 2, 0))
    inbox = io.read()
    assert inbox.samples[Axis.ALPHA].sync_counter == 0 and Axis.ALPHA not in inbox.late
    # and once fresh, a late one read after it in the same cycle is not kept
    node.send(sample(Axis.BETA, 0.03, 1, 0))
    node.send(sample(Axis.BETA, 0.04, 2, 255))
    inbox = io.read()
    assert inbox.samples[Axis.BETA].angle_rad == pytest.approx(0.03, abs=1e-4)
    assert Axis.BETA not in inbox.late


class _BrokenBus(can.BusABC):
    """A bus whose socket died (socketcand daemon gone): send and recv raise OSError."""

    def __init__(self) -> None:
        super().__init__(channel="broken")

    def send(self, msg, timeout=None):
        raise BrokenPipeError(32, "Broken pipe")

    def _recv_internal(self, timeout):
        raise ConnectionResetError(104, "Connection reset by peer")


def test_a_dead_socket_is_counted_never_raised():
    io = BusIO(_BrokenBus())
    inbox = io.read()
    assert inbox.frames == 0 and io.frame_faults["bus error"] == 1
    io.write([sample(Axis.ALPHA, 0.0, 0, 0)])
    assert io.send_errors == 1
