"""rig.cli.run.LineWriter: terminal output that never blocks the loop."""

from __future__ import annotations

import os
import time

from rig.cli.run import LineWriter


def test_a_pipe_nobody_reads_drops_lines_and_never_blocks():
    read_fd, write_fd = os.pipe()
    stream = os.fdopen(write_fd, "w")
    out = LineWriter()
    try:
        line = "x" * 1000 + "\n"
        started = time.perf_counter()
        for _ in range(200):  # 200 kB into a 64 kB pipe nobody reads
            out.write(stream, line)
        assert time.perf_counter() - started < 1.0  # returned although the pipe is full
        assert out.dropped > 100
        drained = b""
        while True:  # the reader comes back
            os.set_blocking(read_fd, False)
            try:
                chunk = os.read(read_fd, 1 << 16)
            except BlockingIOError:
                break
            drained += chunk
        out.write(stream, "after\n")
        tail = os.read(read_fd, 1 << 16).decode()
        assert tail.startswith("\n(") and "lines dropped: output blocked" in tail
        assert tail.endswith("after\n")
        # the stream itself was left blocking (its own open file description)
        assert os.get_blocking(write_fd)
    finally:
        out.close()
        stream.close()
        os.close(read_fd)
