"""How long the hypervisor kept each CPU of this machine from running: steal time.

In a virtual machine, a virtual CPU that wants to run may be held by the host while it
runs another guest or its own work; Linux counts that time per CPU as *steal* (the 8th
figure of each `cpuN` line of /proc/stat, in USER_HZ ticks; `top`'s "st"). A held CPU
stops everything on it, a SCHED_FIFO thread included, so on such a host a real-time
run can miss deadlines, or see its simulator's frames stop for a while, for reasons
that are the host's, not the rig's. The benchmarks and `rigctl run`'s summary report
the steal during what they measured, beside their own figures, to tell the two apart.

On bare metal (or without /proc/stat) there is none to report: `read_steal` gives
None where the file cannot be read, and zeros where the kernel counts none.
"""

from __future__ import annotations

import os
from collections.abc import Mapping
from pathlib import Path

PROC_STAT = Path("/proc/stat")
_STEAL_FIELD = 8  # cpuN user nice system idle iowait irq softirq steal ...


def read_steal(path: Path = PROC_STAT) -> dict[int, float] | None:
    """Each CPU's steal time since boot (s), by CPU number; None if `path` is unreadable
    or holds no per-CPU line with a steal figure (not Linux, or a kernel without it)."""
    try:
        text = path.read_text()
    except OSError:
        return None
    ticks_per_s = os.sysconf("SC_CLK_TCK") if hasattr(os, "sysconf") else 100
    steal: dict[int, float] = {}
    for line in text.splitlines():
        name, *figures = line.split()
        if not name.startswith("cpu") or name == "cpu" or len(figures) < _STEAL_FIELD:
            continue
        try:
            steal[int(name[3:])] = int(figures[_STEAL_FIELD - 1]) / ticks_per_s
        except ValueError:
            continue
    return steal or None


def steal_between(
    before: Mapping[int, float] | None, after: Mapping[int, float] | None
) -> dict[int, float] | None:
    """The steal per CPU (s) between two readings; None if either is missing."""
    if before is None or after is None:
        return None
    return {cpu: after[cpu] - before.get(cpu, 0.0) for cpu in sorted(after)}


def steal_text(steal: Mapping[int, float] | None) -> str:
    """ "cpu0 120 ms, cpu1 0 ms", or "not counted" (no reading)."""
    if steal is None:
        return "not counted"
    return ", ".join(f"cpu{cpu} {seconds * 1e3:.0f} ms" for cpu, seconds in steal.items())


def steal_line(steal: Mapping[int, float] | None) -> str | None:
    """A summary's line on the steal during a run, or None when there was none."""
    if not steal or not any(seconds > 0.0 for seconds in steal.values()):
        return None
    return (
        f"host: the hypervisor held this machine's CPUs during the run ({steal_text(steal)}"
        " of steal time, /proc/stat): stalls of the host, which stop every thread on"
        " that CPU, the simulator's and the controller's included"
    )
