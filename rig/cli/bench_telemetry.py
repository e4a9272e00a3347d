"""What a state sample costs to build: `rigctl bench telemetry` prints it; never
asserted (shared, noisy machines)."""

from __future__ import annotations

import json
from collections.abc import Callable

from rig.telemetry.contract import SCHEMA_VERSION
from rig.telemetry.state import state_payload


def bench_telemetry(number: int = 20000) -> dict[str, tuple[float, float, float]]:
    """state_payload against json.dumps of the same dict, us: (mean, p50, p99) per call."""
    import enum
    import time
    from types import SimpleNamespace

    class _Mode(enum.Enum):
        RUNNING = "running"

    record = SimpleNamespace(
        seq=123456, t_s=123.456, mode=_Mode.RUNNING, segment="3 cone_sweep",
        q_meas=(0.1234567, -0.0456789), q_est=(0.12345678912, -0.0456789123),
        qd_est=(0.523456789, -1.23456789), q_ref=(0.1234, -0.0456), qd_ref=(0.52, -1.23),
        force_n=(18.2345678, -15.123456), spool=(0.123456, -0.0987654),
        d_m=(0.2481234567, 0.2479876543), faults=(),
    )  # fmt: skip

    def as_dict() -> bytes:
        r = record
        return json.dumps(
            {"v": SCHEMA_VERSION, "seq": r.seq, "t": r.t_s, "mode": r.mode.value,
             "segment": r.segment, "q_meas": r.q_meas, "q_est": r.q_est,
             "qd_est": r.qd_est, "q_ref": r.q_ref, "qd_ref": r.qd_ref, "force": r.force_n,
             "spool": r.spool, "d": r.d_m, "faults": r.faults},
            separators=(",", ":"),
        ).encode()  # fmt: skip

    def measure(call: Callable[[], object]) -> tuple[float, float, float]:
        clock = time.perf_counter_ns
        samples = []
        t0 = clock()
        for _ in range(number):
            call()
        mean = (clock() - t0) / number / 1e3
        for _ in range(number):
            a = clock()
            call()
            samples.append(clock() - a)
        samples.sort()
        return mean, samples[number // 2] / 1e3, samples[number * 99 // 100] / 1e3

    results = {
        "state_payload (orjson)": measure(lambda: state_payload(record)),
        "baseline: json.dumps of a dict": measure(as_dict),
        "baseline: empty call": measure(lambda: None),
    }
    record.q_meas = (None, 0.1)
    results["state_payload, a missing sample"] = measure(lambda: state_payload(record))
    record.q_est = (float("nan"), 0.1)
    results["state_payload, a NaN estimate"] = measure(lambda: state_payload(record))
    return results
