"""rig.cli.run.LineWriter: terminal output that never blocks the loop."""

from __future__ import annotations

import threading
import time

from rig.cli.run import LineWriter


class _PausedTerminal:
    """A stream whose write blocks until released (a terminal after Ctrl-S)."""

    def __init__(self) -> None:
        self.released = threading.Event()
        self.text: list[str] = []

    def write(self, text: str) -> None:
        self.released.wait()
        self.text.append(text)

    def flush(self) -> None:
        pass


def test_a_blocked_terminal_drops_lines_and_never_blocks_the_writer():
    terminal = _PausedTerminal()
    out = LineWriter(max_pending=50)
    started = time.perf_counter()
    for i in range(300):
        out.write(terminal, f"line {i}\n")
    elapsed = time.perf_counter() - started
    assert elapsed < 1.0  # 300 calls returned although nothing could be written
    assert out.dropped >= 300 - 51
    terminal.released.set()
    out.close()
    written = "".join(terminal.text)
    assert "line 0\n" in written and "lines dropped: output blocked" in written
    assert "line 299\n" not in written  # dropped, and counted instead
