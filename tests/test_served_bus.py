"""The simulator's loop waits as long as it asks, not to the next whole millisecond.

`rigctl sim` serves its bus through `ServedBus.poll`, whose wait ends at the next frame
due: a transducer sample 0.2 ms after the SYNC it answers. A selector that counts whole
milliseconds (epoll; Python's EpollSelector rounds up) made that 1 ms, and the samples
reached the controller just after its next read: one SYNC late on every other cycle
(seen: 4280 late samples and 2084 predict-only cycles in an 8 s `rigctl run --sim`;
26 and 12 with the fix). These are wall-clock tests with loose bounds: a wait of at
least 1 ms is what the fault gives on every call, whatever the host's load.
"""

from __future__ import annotations

import statistics
import sys
import time

import pytest

from plant_sim.canframe_server import CanframeServer
from plant_sim.served_bus import ServedBus
from rig import protocol
from rig.cli.bus_open import open_hardware_bus
from rig.cli.sim_process import SimulatorProcess

SUB_MS_S = 2.0e-4


@pytest.mark.realtime
def test_a_wait_shorter_than_a_millisecond_is_not_rounded_up_to_one():
    """poll(0.2 ms) with nothing to do, 21 times: the median wait stays under 0.8 ms."""
    with CanframeServer() as server:
        served = ServedBus((server,))
        try:
            waits = []
            for _ in range(21):
                started = time.perf_counter()
                served.poll(SUB_MS_S)
                waits.append(time.perf_counter() - started)
        finally:
            served.close()
    assert SUB_MS_S * 0.9 <= statistics.median(waits) < 0.8e-3


@pytest.mark.realtime
def test_the_simulators_samples_answer_a_sync_within_the_cycle():
    """`rigctl sim` as `rigctl run --sim` starts it; a SYNC every 2 ms, 40 times: both
    transducer samples answering it come back (their latency_s is 0.2 ms) in under
    0.8 ms, median over the 40 SYNCs."""
    command = [sys.executable, "-m", "rig.cli", "sim", "--listen", "127.0.0.1:0"]
    sim = SimulatorProcess([*command, "--listen-canframe", "@"])
    sim.start(timeout_s=120.0)
    try:
        bus = open_hardware_bus(sim.channel)
        try:
            wanted = {protocol.TRANSDUCER_IDS[axis] for axis in protocol.Axis}
            answers = []
            for counter in range(1, 41):
                bus.drain()  # what came before this SYNC (status frames ...)
                started = time.perf_counter()
                bus.send(protocol.encode_sync(counter))
                seen: set[int] = set()
                while seen != wanted and time.perf_counter() - started < 0.05:
                    seen |= {f.arbitration_id for f in bus.drain()} & wanted
                answers.append(time.perf_counter() - started if seen == wanted else 1.0)
                time.sleep(2e-3)
        finally:
            bus.shutdown()
    finally:
        sim.stop(10.0)
    assert statistics.median(answers) < 0.8e-3, sorted(answers)[:5]
