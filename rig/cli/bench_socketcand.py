"""The socketcand server's round trip: plant -> python-can client -> plant.

`rigctl bench socketcand` serves the plant side with
`plant_sim.socketcand.SocketcandServer` on loopback and runs python-can's own
``socketcand`` client in a separate process that echoes every frame back (id + 1);
it prints the round trip's p50, p90, p99 and maximum over 500 rounds (20 warm-up
rounds left out) and the server's counters. Figures printed, never asserted.
"""

from __future__ import annotations

import time

import can

from plant_sim.socketcand import SocketcandServer

_ECHO_CLIENT = """
import sys, can
bus = can.Bus(interface="socketcand", host=sys.argv[1], port=int(sys.argv[2]),
              channel="can0", tcp_tune=True)
try:
    while True:
        msg = bus.recv(timeout=2.0)
        if msg is None:
            break
        bus.send(can.Message(arbitration_id=msg.arbitration_id + 1, data=msg.data,
                             is_extended_id=False))
finally:
    bus.shutdown()
"""


def bench_socketcand(rounds: int = 500) -> None:
    """Round trips plant -> python-can client (separate process) -> plant; prints p50/p99."""
    import statistics
    import subprocess
    import sys

    with SocketcandServer("127.0.0.1", 0) as server:
        proc = subprocess.Popen([sys.executable, "-c", _ECHO_CLIENT, server.host, str(server.port)])
        try:
            if not server.wait_for_clients(1, timeout=20.0):
                raise SystemExit("echo client did not connect")
            rtts: list[float] = []
            for i in range(rounds + 20):
                msg = can.Message(arbitration_id=0x100, data=i.to_bytes(4, "little"))
                t0 = time.perf_counter()
                server.send(msg)
                got: list[can.Message] = []
                deadline = t0 + 1.0
                while not got and time.perf_counter() < deadline:
                    got = server.receive_pending()
                    if not got:
                        time.sleep(0)  # let the server thread have the GIL
                t1 = time.perf_counter()
                if not got:
                    raise SystemExit(f"round {i}: no echo within 1 s")
                if i >= 20:  # warm-up excluded
                    rtts.append((t1 - t0) * 1e6)
            rtts.sort()
            q = statistics.quantiles(rtts, n=100, method="inclusive")
            print(
                f"socketcand round trip plant->client->plant, {len(rtts)} rounds: "
                f"p50 {q[49]:.0f} us, p90 {q[89]:.0f} us, p99 {q[98]:.0f} us, "
                f"max {rtts[-1]:.0f} us"
            )
            print(server.stats())
        finally:
            proc.wait(timeout=10)
