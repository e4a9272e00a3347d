"""`rig.cli.host_steal`: the hypervisor's steal time per CPU, read from /proc/stat's
format (a written file of known figures, and this machine's own file)."""

from __future__ import annotations

import os

import pytest

from rig.cli.host_steal import PROC_STAT, read_steal, steal_between, steal_line, steal_text

TICKS = os.sysconf("SC_CLK_TCK")

# /proc/stat as Linux writes it: the total, then one line per CPU; steal is the 8th
# figure (user nice system idle iowait irq softirq steal guest guest_nice)
STAT = f"""\
cpu  4185709 34080 285950 4039119 7141 0 33374 {7 * TICKS} 0 0
cpu0 1654702 16789 117898 2476209 1396 0 17273 {3 * TICKS} 0 0
cpu1 2531007 17290 168052 1562909 5745 0 16100 {4 * TICKS} 0 0
intr 1234 0 0
ctxt 98765
btime 1765000000
"""


def test_the_steal_of_each_cpu_is_read_in_seconds(tmp_path):
    path = tmp_path / "stat"
    path.write_text(STAT)
    assert read_steal(path) == {0: 3.0, 1: 4.0}  # the total line is not a CPU


def test_no_file_or_no_steal_figure_reads_as_none(tmp_path):
    assert read_steal(tmp_path / "absent") is None
    old = tmp_path / "stat"
    old.write_text("cpu  1 2 3 4\ncpu0 1 2 3 4\n")  # a kernel that counts no steal
    assert read_steal(old) is None


def test_the_steal_between_two_readings_and_its_words():
    before, after = {0: 1.0, 1: 2.0}, {0: 1.12, 1: 2.0}
    between = steal_between(before, after)
    assert between == pytest.approx({0: 0.12, 1: 0.0})
    assert steal_text(between) == "cpu0 120 ms, cpu1 0 ms"
    assert steal_between(None, after) is None and steal_text(None) == "not counted"
    line = steal_line(between)
    assert line is not None and "cpu0 120 ms" in line and line.startswith("host: ")
    # none held: nothing to say (bare metal, or a quiet host)
    assert steal_line({0: 0.0, 1: 0.0}) is None and steal_line(None) is None


@pytest.mark.skipif(not PROC_STAT.exists(), reason="no /proc/stat: not Linux")
def test_this_machines_file_reads_one_figure_per_cpu():
    steal = read_steal()
    assert steal is not None
    assert set(steal) >= set(os.sched_getaffinity(0))
    assert all(seconds >= 0.0 for seconds in steal.values())
