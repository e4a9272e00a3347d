"""`rigctl bench service`: does a slow or stalled Zenoh subscriber cost the loop time?

Runs `rigctl run --sim` (the demo program, real time, its own process as operators run
it) several times for the same duration: with no subscriber (the baseline, twice, so
that the machine's own noise is measured in the same run), with a live subscriber to
`rig/<id>/state`, and with a stalled one (its callback sleeps). Prints, per run, the
loop's missed deadlines and its lateness and compute percentiles, as the controller
printed them, and how many samples the subscriber got. Publishing uses congestion
control DROP, so a stalled subscriber should cost samples, not deadlines.

With `--can-log`, one more run logs the bus traffic to a .blf file (`rigctl run
--can-log`): the writer thread's cost, against the same baselines.
"""

from __future__ import annotations

import re
import subprocess
import sys
import threading
import time
from dataclasses import dataclass
from pathlib import Path

TIMING_LINE = re.compile(
    r"timing: (\d+) cycles, (\d+) missed \(longest run (\d+)\); lateness p50 ([\d.]+)"
    r" p99 ([\d.]+) p99\.9 ([\d.]+) max ([\d.]+) us; compute p50 ([\d.]+) p99 ([\d.]+)"
)


@dataclass
class ServiceRun:
    case: str
    cycles: int = 0
    missed: int = 0
    longest_miss_run: int = 0
    lateness_p99_us: float = float("nan")
    compute_p50_us: float = float("nan")
    compute_p99_us: float = float("nan")
    samples_received: int = 0
    final_mode: str = ""
    error: str = ""
    faults: tuple[str, ...] = ()

    @property
    def missed_percent(self) -> float:
        total = self.cycles + self.missed
        return 100.0 * self.missed / total if total else float("nan")


def run_case(
    case: str,
    seconds: float,
    config: Path,
    subscriber_sleep_s: float | None,
    flight_dir: Path,
    extra_args: tuple[str, ...] = (),
) -> ServiceRun:
    """One controller run; subscriber_sleep_s None: no subscriber; 0: a live one;
    > 0: a callback that sleeps this long on every sample (a stalled consumer).
    extra_args: more `rigctl run` arguments (e.g. --can-log FILE)."""
    import zenoh

    from rig.config import load_config
    from rig.zenoh_session import ZenohConfig, free_loopback_endpoint, session_config

    endpoint = free_loopback_endpoint()
    command = [
        sys.executable, "-m", "rig.cli", "run", "--sim", "--duration", str(seconds),
        "--config", str(config), "--zenoh-listen", endpoint, "--flight-dir", str(flight_dir),
        *extra_args,
    ]  # fmt: skip
    process = subprocess.Popen(command, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    result = ServiceRun(case)
    session = None
    received = [0]
    if subscriber_sleep_s is not None:
        client = ZenohConfig.from_rig(load_config(config), listen=(), connect=(endpoint,))
        session = zenoh.open(session_config(client))

        def on_sample(sample: object) -> None:
            received[0] += 1
            if subscriber_sleep_s:
                time.sleep(subscriber_sleep_s)

        session.declare_subscriber("rig/tvc/state", on_sample)
    try:
        out, err = process.communicate(timeout=seconds + 120)
    except subprocess.TimeoutExpired:
        process.kill()
        out, err = process.communicate()
        result.error = "timed out"
    finally:
        if session is not None:
            # a stalled callback may hold zenoh's thread: close from a helper thread
            closer = threading.Thread(target=session.close, daemon=True)
            closer.start()
            closer.join(timeout=5.0)
    result.samples_received = received[0]
    found = TIMING_LINE.search(out)
    if found is None:
        result.error = result.error or f"no timing line (exit {process.returncode}): {err[-300:]}"
        return result
    result.cycles, result.missed, result.longest_miss_run = (int(found.group(i)) for i in (1, 2, 3))
    result.lateness_p99_us = float(found.group(5))
    result.compute_p50_us, result.compute_p99_us = float(found.group(8)), float(found.group(9))
    mode = re.search(r"final mode (\w+)", out)
    result.final_mode = mode.group(1) if mode else "?"
    result.faults = tuple(
        line.removeprefix("fault: ") for line in out.splitlines() if line.startswith("fault: ")
    )
    return result


def bench_service(
    seconds: float, config: Path, stall_s: float, flight_dir: Path, can_log: bool = False
) -> list[ServiceRun]:
    cases: list[tuple[str, float | None, tuple[str, ...]]] = [
        ("baseline (no subscriber)", None, ()),
        ("live subscriber", 0.0, ()),
        (f"stalled subscriber (sleeps {stall_s:g} s per sample)", stall_s, ()),
    ]
    if can_log:
        log = flight_dir / "bench-can-log.blf"
        cases.append(("CAN log to .blf (--can-log)", None, ("--can-log", str(log))))
    cases.append(("baseline again", None, ()))
    runs = []
    for name, sleep_s, extra in cases:
        print(f"  running: {name} ...", flush=True)
        runs.append(run_case(name, seconds, config, sleep_s, flight_dir, extra))
    return runs


def print_runs(runs: list[ServiceRun], seconds: float) -> None:
    print(f"rigctl run --sim --duration {seconds:g}, per case:")
    print(
        f"  {'case':<44} {'cycles':>7} {'missed':>7} {'missed%':>8} {'lat p99':>9}"
        f" {'cmp p50':>8} {'cmp p99':>8} {'samples':>8}  mode"
    )
    for r in runs:
        if r.error:
            print(f"  {r.case:<44} error: {r.error}")
            continue
        print(
            f"  {r.case:<44} {r.cycles:>7} {r.missed:>7} {r.missed_percent:>7.2f}%"
            f" {r.lateness_p99_us:>7.0f}us {r.compute_p50_us:>6.0f}us {r.compute_p99_us:>6.0f}us"
            f" {r.samples_received:>8}  {r.final_mode}"
        )
    for r in runs:
        for fault in r.faults:
            print(f"  {r.case}: fault {fault}")
    base = [r for r in runs if r.case.startswith("baseline") and not r.error]
    if len(base) == 2:
        noise = abs(base[0].missed_percent - base[1].missed_percent)
        print(
            f"  noise: the two baselines differ by {noise:.2f} percentage points"
            " of missed deadlines"
        )
