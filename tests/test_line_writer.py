"""rig.console: the run's output, which never makes the loop wait for a reader, and
which a redirected file holds whole and in order."""

from __future__ import annotations

import fcntl
import logging
import os
import socket
import sys
import threading
import time
import tty

import pytest

from rig.config import load_config
from rig.console import (
    LineWriter,
    LogHandler,
    Sink,
    SiteLimit,
    Stream,
    admit,
    console_session,
    sink_of,
)
from rig.ratelimit import Bucket


def _drain(fd: int) -> bytes:
    os.set_blocking(fd, False)
    out = b""
    while True:
        try:
            chunk = os.read(fd, 1 << 16)
        except BlockingIOError:
            return out
        if not chunk:
            return out
        out += chunk


@pytest.fixture
def devnull():
    fd = os.open(os.devnull, os.O_WRONLY)
    yield fd
    os.close(fd)


def test_a_pipe_nobody_reads_drops_lines_and_never_blocks(devnull):
    read_fd, write_fd = os.pipe()
    out = LineWriter(write_fd, devnull)
    try:
        assert out.sink(Stream.OUT) is Sink.PIPE
        started = time.perf_counter()
        for _ in range(200):  # 200 kB into a 64 kB pipe nobody reads
            out.line("x" * 1000)
        # returned although the pipe is full (a blocking write would never return)
        assert time.perf_counter() - started < 5.0
        assert out.dropped > 100
        _drain(read_fd)  # the reader comes back
        out.line("after")
        tail = _drain(read_fd).decode()
        assert tail == f"({out.dropped} lines dropped: output blocked)\nafter\n"
        # the fd itself was left blocking: O_NONBLOCK is on a description of our own
        assert os.get_blocking(write_fd)
    finally:
        out.close()
        os.close(write_fd)
        os.close(read_fd)


def test_a_line_cut_short_is_followed_by_a_line_of_its_own(devnull):
    read_fd, write_fd = os.pipe()
    fcntl.fcntl(write_fd, fcntl.F_SETPIPE_SZ, 4096)  # one page
    out = LineWriter(write_fd, devnull)
    try:
        out.line("a" * 6000)  # longer than the pipe holds: 4096 bytes go, the rest not
        assert out.dropped == 1
        assert _drain(read_fd) == b"a" * 4096
        out.line("next")
        assert _drain(read_fd) == b"\n(1 line dropped: output blocked)\nnext\n"
    finally:
        out.close()
        os.close(write_fd)
        os.close(read_fd)


def test_a_file_shared_by_stdout_and_stderr_holds_every_line_in_order(tmp_path):
    # `> f 2>&1`: fds 1 and 2 share one open file description, and with it one offset,
    # which other writers of the same description (a child process) advance too
    path = tmp_path / "run.txt"
    out_fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o644)
    err_fd = os.dup(out_fd)
    out = LineWriter(out_fd, err_fd)
    try:
        assert out.sink(Stream.OUT) is Sink.FILE and out.sink(Stream.ERR) is Sink.FILE
        out.line("start-up")
        out.status("status 1")
        out.log("FAULT at t = 1.000 s: one")
        os.write(err_fd, b"a child's line\n")
        out.status("status 2")
        out.log("FAULT at t = 2.000 s: two")
        out.line("summary")
        os.write(out_fd, b"after the run\n")
    finally:
        out.close()
        os.close(out_fd)
        os.close(err_fd)
    assert path.read_text() == (
        "start-up\nstatus 1\nFAULT at t = 1.000 s: one\na child's line\nstatus 2\n"
        "FAULT at t = 2.000 s: two\nsummary\nafter the run\n"
    )
    assert out.dropped == 0


def test_a_file_gets_what_python_buffered_for_it_first(tmp_path):
    path = tmp_path / "out.txt"
    fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o644)
    buffered = open(fd, "w", closefd=False)  # noqa: SIM115 (the fd's Python stream)
    saved = sys.stdout
    sys.stdout = buffered  # the writer looks for Python's streams on its fds
    try:
        out = LineWriter(fd, fd)
    finally:
        sys.stdout = saved
    buffered.write("printed before, still in Python's buffer\n")
    out.line("through the writer")
    out.close()
    buffered.close()
    os.close(fd)
    assert path.read_text() == "printed before, still in Python's buffer\nthrough the writer\n"


def test_a_pipe_gets_every_status_line_on_a_line_of_its_own(devnull):
    read_fd, write_fd = os.pipe()
    out = LineWriter(write_fd, write_fd)  # `2>&1 | ...`: one pipe for both
    try:
        out.status("t 0.50 s")
        out.status("t 1.00 s")
        out.log("FAULT at t = 1.2 s")
        out.status("t 1.50 s")
        out.line("run: done")
        assert _drain(read_fd) == b"t 0.50 s\nt 1.00 s\nFAULT at t = 1.2 s\nt 1.50 s\nrun: done\n"
    finally:
        out.close()
        os.close(write_fd)
        os.close(read_fd)


@pytest.mark.realtime
def test_a_terminal_redraws_the_status_line_and_logs_below_it():
    master, slave = os.openpty()
    tty.setraw(slave)  # no "\n" -> "\r\n" translation: the bytes as written
    out = LineWriter(slave, slave)
    try:
        assert out.sink(Stream.OUT) is Sink.TERMINAL
        out.status("t 0.50 s")
        out.status("t 1.00 s")
        out.log("FAULT at t = 1.2 s")
        out.status("t 1.50 s")
        out.line("run: done")
        out.status("t 2.00 s")
        out.close()  # ends the status line
        time.sleep(0.05)
        shown = _drain(master)
    finally:
        os.close(slave)
        os.close(master)
    assert shown == (
        b"\rt 0.50 s\rt 1.00 s\nFAULT at t = 1.2 s\n\rt 1.50 s\nrun: done\n\rt 2.00 s\n"
    )


def test_a_socket_nobody_reads_drops_lines_and_never_blocks(devnull):
    ours, theirs = socket.socketpair()
    out = LineWriter(ours.fileno(), devnull)
    try:
        assert out.sink(Stream.OUT) is Sink.SOCKET
        for _ in range(2000):  # 2 MB: more than any socket buffer
            out.line("y" * 1000)
        assert out.dropped > 0
        assert os.get_blocking(ours.fileno())  # MSG_DONTWAIT: the fd left as it was
    finally:
        out.close()
        ours.close()
        theirs.close()


def test_patience_lets_a_slow_reader_have_the_line(devnull):
    read_fd, write_fd = os.pipe()
    out = LineWriter(write_fd, devnull)
    try:
        while out.dropped == 0:  # fill the pipe
            out.line("z" * 4000)
        _drain(read_fd)
        while out.dropped == 1:
            out.line("z" * 4000)
        drained = []
        reader = threading.Timer(0.2, lambda: drained.append(_drain(read_fd)))
        reader.start()
        with out.patience(5.0):
            out.line("the summary")
        reader.join()
        rest = _drain(read_fd)
        assert (drained[0] + rest).endswith(b"the summary\n")
        assert out.dropped == 2  # the summary itself was not dropped
    finally:
        out.close()
        os.close(write_fd)
        os.close(read_fd)


def test_a_closed_fd_counts_lines_dropped_and_does_not_raise():
    fd = os.open(os.devnull, os.O_WRONLY)
    os.close(fd)  # nothing on that number now
    out = LineWriter(fd, fd)
    assert sink_of(fd) is Sink.CLOSED
    out.line("nowhere")
    out.status("nowhere")
    assert out.dropped == 2
    out.close()


def test_the_text_stream_writes_whole_lines(devnull):
    read_fd, write_fd = os.pipe()
    out = LineWriter(write_fd, devnull)
    stream = out.text_stream(Stream.OUT)
    try:
        print("one", "two", file=stream)  # print writes "one two", then "\n"
        stream.write("par")
        assert _drain(read_fd) == b"one two\n"
        stream.write("tial")
        stream.flush()
        assert _drain(read_fd) == b"partial"
        assert stream.fileno() == write_fd and not stream.isatty()
    finally:
        out.close()
        os.close(write_fd)
        os.close(read_fd)


# --- the rate limit --------------------------------------------------------------


def test_admit_lets_a_burst_through_then_the_rate_and_counts_the_rest():
    bucket = None
    passed = []
    for _ in range(10):  # ten at once: the burst (3) passes
        bucket, said = admit(bucket, 0.0, rate_per_s=2.0, burst=3)
        passed.append(said)
    assert passed == [0, 0, 0] + [None] * 7
    assert bucket == SiteLimit(Bucket(tokens=0.0, at_s=0.0), suppressed=7)
    bucket, said = admit(bucket, 0.25, 2.0, 3)  # half a token: still suppressed
    assert said is None and bucket.suppressed == 8
    bucket, said = admit(bucket, 0.5, 2.0, 3)  # a whole token: passes, says 8
    assert said == 8 and bucket.suppressed == 0
    bucket, _ = admit(bucket, 100.0, 2.0, 3)  # refilled to the burst, not beyond
    assert bucket.bucket.tokens == pytest.approx(2.0)


class _Clock:
    def __init__(self) -> None:
        self.now = 0.0

    def __call__(self) -> float:
        return self.now


def test_the_handler_limits_a_call_site_and_says_how_many_it_suppressed(devnull):
    read_fd, write_fd = os.pipe()
    clock = _Clock()
    out = LineWriter(devnull, write_fd)
    handler = LogHandler(out, rate_per_s=2.0, burst=5, clock=clock)
    logger = logging.getLogger("can.interfaces.socketcand.test")
    logger.propagate = False
    logger.addHandler(handler)

    def connect(attempt: int) -> None:  # an f-string: every message differs, one call site
        logger.warning(f"Failed to connect to server: attempt {attempt}")

    try:
        for attempt in range(1000):
            connect(attempt)
        logger.error("another call site")
        clock.now = 1.0
        connect(1000)
        logger.info("below the level")
        lines = _drain(read_fd).decode().splitlines()
        assert lines == [
            *(
                f"WARNING can.interfaces.socketcand.test: Failed to connect to server: attempt {i}"
                for i in range(5)
            ),
            "ERROR can.interfaces.socketcand.test: another call site",
            "WARNING can.interfaces.socketcand.test: Failed to connect to server: attempt 1000"
            " (995 more like this)",
        ]
        for _ in range(10):  # a new site: 5 pass, 5 suppressed, said at close
            logger.warning("Failed to connect to server: %s", "again")
        handler.close()
        assert _drain(read_fd).decode().splitlines()[-1] == (
            "(5 more like this: WARNING can.interfaces.socketcand.test:"
            " Failed to connect to server: %s)"
        )
    finally:
        logger.removeHandler(handler)
        logger.propagate = True
        out.close()
        os.close(write_fd)
        os.close(read_fd)


def test_a_record_that_cannot_be_formatted_is_counted_not_raised(devnull):
    out = LineWriter(devnull, devnull)
    handler = LogHandler(out)
    record = logging.LogRecord("x", logging.ERROR, __file__, 1, "%d", ("not a number",), None)
    handler.handle(record)  # logging would print a traceback to stderr (blocking)
    assert handler.errors == 1
    out.close()


def test_the_session_routes_print_logging_and_last_resort_and_restores_them(capfd):
    root = logging.getLogger()
    before = (sys.stdout, sys.stderr, list(root.handlers), logging.lastResort)
    orphan = logging.getLogger("rig.test.orphan")  # reaches no handler: lastResort
    orphan.propagate = False
    try:
        with console_session() as out:
            assert isinstance(out, LineWriter)
            assert logging.lastResort is root.handlers[0]
            assert isinstance(logging.lastResort, LogHandler)
            print("printed")
            print("to stderr", file=sys.stderr)
            logging.getLogger("rig.test").warning("a warning")
            logging.getLogger("rig.test").info("an info: below the level")
            orphan.error("an orphan's error")
    finally:
        orphan.propagate = True
    assert (sys.stdout, sys.stderr, list(root.handlers), logging.lastResort) == before
    captured = capfd.readouterr()
    assert captured.out == "printed\n"
    assert captured.err == (
        "to stderr\nWARNING rig.test: a warning\nERROR rig.test.orphan: an orphan's error\n"
    )


def test_a_loop_logging_every_cycle_into_a_stuck_stderr_keeps_its_deadlines(devnull):
    """The measured failure: a log record written to a pipe nobody reads blocked the
    loop's thread. Here a 1 kHz RateLoop logs every cycle (through logging and straight
    through the writer: 100 kB, more than the 64 kB pipe holds) into a stderr pipe the
    test never reads; the loop must run its whole second. It runs in a thread so that a
    regression fails the test instead of hanging it."""
    from controller.rate_loop import RateLoop

    read_fd, write_fd = os.pipe()
    out = LineWriter(devnull, write_fd)
    handler = LogHandler(out)
    logger = logging.getLogger("rig.test.loop")
    logger.propagate = False
    logger.addHandler(handler)
    loop_log = "x" * 100

    def cycle(t_s: float, k: int) -> None:
        logger.warning("cycle %d", k)
        out.log(loop_log)

    loop = RateLoop(cycle, 1000.0, spin_margin_s=load_config().controller.realtime.spin_margin_s)
    done = []
    runner = threading.Thread(target=lambda: done.append(loop.run(duration_s=1.0)), daemon=True)
    try:
        runner.start()
        runner.join(30.0)  # a blocked loop never returns; this host's stalls take < 1 s
        assert done, "the loop did not finish: a write blocked it"
        snapshot = done[0]
        assert snapshot.cycles + snapshot.misses == 1000  # every deadline run or skipped
        assert out.dropped > 0  # the pipe did fill up: lines dropped, not deadlines
    finally:
        logger.removeHandler(handler)
        logger.propagate = True
        out.close()
        os.close(write_fd)
        os.close(read_fd)


# --- a thread stuck in a write ---------------------------------------------------------


class _StalledDisk:
    """Python's own buffered stream for a file, whose flush hangs in `stuck_thread` as a
    write to a stalled disk would: the writer flushes it first, under its lock (a file
    is written blocking: O_NONBLOCK means nothing to a regular file)."""

    def __init__(self, fd: int) -> None:
        self.fd = fd
        self.stuck_thread: threading.Thread | None = None
        self.stuck = threading.Event()
        self.release = threading.Event()

    def fileno(self) -> int:
        return self.fd

    def flush(self) -> None:
        if threading.current_thread() is self.stuck_thread:
            self.stuck.set()
            self.release.wait(30.0)


def _in_thread(call, timeout_s: float = 10.0) -> bool:
    """Runs `call` in a daemon thread; whether it returned within timeout_s (a call that
    waits for a lock fails the test instead of hanging it)."""
    done = []
    runner = threading.Thread(target=lambda: done.append(call()), daemon=True)
    runner.start()
    runner.join(timeout_s)
    return bool(done)


def test_no_line_waits_for_a_thread_stuck_in_a_write(tmp_path):
    """A library logs from its own thread into a log file on a stalled disk: that thread
    holds the writer's lock (in the write) and the log handler's (around emit). The
    loop's status line and its log record must not wait for either: dropped, counted,
    said with the next line that gets through; within `patience`, a line waits."""
    path = tmp_path / "run.txt"
    fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o644)
    disk = _StalledDisk(fd)
    saved = sys.stdout
    sys.stdout = disk  # the writer finds Python's streams on its fds when it is made
    try:
        out = LineWriter(fd, fd)
    finally:
        sys.stdout = saved
    handler = LogHandler(out)
    logger = logging.getLogger("rig.test.stalled")
    logger.propagate = False
    logger.addHandler(handler)
    library = threading.Thread(
        target=lambda: logging.getLogger("rig.test.stalled").warning("a library's record"),
        daemon=True,
    )
    disk.stuck_thread = library
    try:
        library.start()
        assert disk.stuck.wait(10.0)  # in its write: both locks held
        # the loop's thread: its status line (the writer's lock) and a log record (the
        # handler's lock) return at once, dropped
        assert _in_thread(lambda: out.status("t 0.50 s")), "the status line waited"
        assert _in_thread(lambda: logger.error("the loop's record")), "the log record waited"
        assert _in_thread(lambda: out.log("FAULT at t = 0.6 s")), "the log line waited"
        assert out.contended == 3
        assert out.dropped == 0  # (nothing was refused by a reader)
        # within patience a line waits for the lock, here until the stuck write ends
        threading.Timer(0.2, disk.release.set).start()
        with out.patience(10.0):
            out.line("the summary")
        library.join(10.0)
        assert not library.is_alive()
        out.log("after")
    finally:
        disk.release.set()
        logger.removeHandler(handler)
        logger.propagate = True
        out.close()
        os.close(fd)
    assert path.read_text() == (
        "WARNING rig.test.stalled: a library's record\n"
        "(1 line dropped: another thread was writing)\nthe summary\n"
        "(2 lines dropped: another thread was writing)\nafter\n"
    )


def test_the_note_says_lines_refused_by_the_reader_and_lines_lost_to_a_busy_writer():
    from rig.console import _dropped_note

    assert _dropped_note(0, 0) == ""
    assert _dropped_note(1, 0) == "(1 line dropped: output blocked)\n"
    assert _dropped_note(0, 2) == "(2 lines dropped: another thread was writing)\n"
    assert _dropped_note(3, 1) == (
        "(3 lines dropped: output blocked; 1 line dropped: another thread was writing)\n"
    )
