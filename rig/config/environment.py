"""This machine's checks of a configuration (`rigctl check-config`, `rigctl run`): the
files it names are readable, the flight recorder fits in memory."""

from __future__ import annotations

import os
import stat
from collections.abc import Callable

from rig.config.fields import ConfigIssue
from rig.config.schema import RigConfig

# --- this machine ---------------------------------------------------------------
# Checked by `rigctl check-config` and `rigctl run`, not by every load: a journal
# replayed on another machine carries its configuration, not that machine's files.

#: bytes of one flight-recorder row: controller.recorder's packed numpy row (23
#: columns); tests/test_config_environment.py holds the two equal
RECORDER_BYTES_PER_ROW = 167
#: the recorder preallocates (and touches) its ring and one spare a dump copies into
RECORDER_BUFFERS = 2

_FILE_KEYS = ("dictionary_file", "tls_certificate_file", "tls_private_key_file", "tls_root_ca_file")
_PEM_MARKERS = {
    "tls_certificate_file": "-----BEGIN CERTIFICATE-----",
    "tls_root_ca_file": "-----BEGIN CERTIFICATE-----",
    "tls_private_key_file": "PRIVATE KEY-----",
}
_SECRET_FILES = (
    ("dictionary_file", "the passwords"),
    ("tls_private_key_file", "the controller's private key"),
)
_PEM_READ_LIMIT = 1 << 20  # a certificate chain is kilobytes; never read a huge file whole


def recorder_buffer_bytes(capacity_cycles: int) -> int:
    """The memory the flight recorder preallocates for `capacity_cycles` rows."""
    return RECORDER_BUFFERS * RECORDER_BYTES_PER_ROW * capacity_cycles


def physical_memory_bytes() -> int | None:
    """This machine's physical memory, or None where the OS does not say."""
    try:
        return os.sysconf("SC_PHYS_PAGES") * os.sysconf("SC_PAGE_SIZE")
    except (AttributeError, ValueError, OSError):
        return None


def environment_issues(
    config: RigConfig, *, memory: Callable[[], int | None] = physical_memory_bytes
) -> list[ConfigIssue]:
    """What makes `config` unusable on this machine, every problem at once.

    The zenoh files that are set (dictionary_file, tls_*) must be readable regular
    files, the TLS ones PEM of the right kind; the flight recorder's buffers must fit
    in half of the physical memory (`memory()`: this machine's; None, unknown: not
    checked).
    """
    issues: list[ConfigIssue] = []
    for name in _FILE_KEYS:
        path = getattr(config.zenoh, name)
        if path:
            problem = file_problem(path, _PEM_MARKERS.get(name))
            if problem is not None:
                issues.append(ConfigIssue(f"zenoh.{name}", path, problem))
    memory_bytes = memory()
    capacity = config.recorder.capacity_cycles
    needed = recorder_buffer_bytes(capacity)
    if memory_bytes is not None and needed > memory_bytes // 2:
        most = memory_bytes // 2 // (RECORDER_BUFFERS * RECORDER_BYTES_PER_ROW)
        issues.append(
            ConfigIssue(
                "recorder.capacity_cycles",
                capacity,
                f"at most {most} cycles here: the flight recorder preallocates {needed} bytes"
                f" ({_format_bytes(needed)}: {RECORDER_BUFFERS} buffers of"
                f" {RECORDER_BYTES_PER_ROW} bytes a cycle), more than half of this machine's"
                f" {_format_bytes(memory_bytes)} of physical memory",
            )
        )
    return issues


def environment_notes(config: RigConfig) -> list[str]:
    """Legal on this machine but worth the operator's eye: a secret file that other
    users may read or write, operators that the dictionary file does not list."""
    found = []
    for name, holds in _SECRET_FILES:
        path = getattr(config.zenoh, name)
        try:
            mode = os.stat(path).st_mode if path else 0
        except (OSError, ValueError):
            continue  # environment_issues reports it
        exposed = mode & 0o066
        if stat.S_ISREG(mode) and exposed:
            found.append(
                f"zenoh.{name} = {path!r} (mode {stat.S_IMODE(mode):#o}) is"
                f" {_exposure(exposed)}: it holds {holds} (chmod 600)"
            )
    path = config.zenoh.dictionary_file
    users = _dictionary_users(path) if path else None
    unknown = [u for u in config.zenoh.operators if users is not None and u not in users]
    if unknown:
        found.append(
            f"zenoh.operators {unknown} are not in dictionary_file = {path!r}: they cannot log in"
        )
    return found


def file_problem(path: str, pem_marker: str | None) -> str | None:
    """What keeps `path` from being used as a readable file (None: nothing)."""
    try:
        if not stat.S_ISREG(os.stat(path).st_mode):
            return "a readable file (not a regular file)"  # a FIFO would block the open
        with open(path, "rb") as file:
            head = file.read(_PEM_READ_LIMIT) if pem_marker else b""
    except OSError as exc:
        return f"a readable file ({exc.strerror})"
    except ValueError as exc:  # a NUL in the path
        return f"a readable file ({exc})"
    if pem_marker is not None and pem_marker.encode() not in head:
        return f"a PEM file with a '{pem_marker}' block (none in the file)"
    return None


def _dictionary_users(path: str) -> set[str] | None:
    """The user names of a zenoh dictionary file (lines user:password), or None."""
    try:
        with open(path, "rb") as file:
            text = file.read(_PEM_READ_LIMIT).decode("utf-8", errors="replace")
    except (OSError, ValueError):
        return None
    return {line.partition(":")[0].strip() for line in text.splitlines() if ":" in line}


def _exposure(bits: int) -> str:
    who = [
        f"{verb} by {whom}"
        for verb, whom, bit in (
            ("readable", "group", 0o040),
            ("writable", "group", 0o020),
            ("readable", "others", 0o004),
            ("writable", "others", 0o002),
        )
        if bits & bit
    ]
    return ", ".join(who)


def _format_bytes(count: int) -> str:
    """A byte count for people: 16700000000000 -> '15.2 TiB'."""
    units = ("B", "KiB", "MiB", "GiB", "TiB", "PiB")
    power = 0
    while power + 1 < len(units) and count >= 1024 ** (power + 1):
        power += 1
    return f"{count} B" if power == 0 else f"{count / 1024**power:.1f} {units[power]}"
