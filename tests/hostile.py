"""Run one hostile-input case in a child process with a timeout and a memory cap.

``run_isolated(func, *args, timeout_s=..., memory_bytes=..., **kwargs)`` calls ``func`` (a
module-level function, so it pickles by name) in a child forked from a multiprocessing
forkserver (the heavy imports happen once, each case then starts in milliseconds) and returns
an ``Outcome``: what it returned, what it raised, or that it hung (killed after ``timeout_s``)
or crashed (killed by a signal, e.g. an abort). The child's address space is capped with
``resource.setrlimit(RLIMIT_AS)`` at what it already maps plus ``memory_bytes``, so a runaway
allocation fails with MemoryError (or kills the child) instead of swapping the machine.

Use it for any input a hostile user could give (files, arguments, checkpoints):

    outcome = run_isolated(check_case, str(root))
    assert outcome.status == "returned", outcome.describe()
"""

from __future__ import annotations

import ctypes
import multiprocessing
import os
import resource
import struct
import sys
import time
import traceback
import zlib
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

DEFAULT_TIMEOUT_S = 30.0
DEFAULT_MEMORY_BYTES = 2 * 2**30  # on top of what the child maps when it starts
PRELOAD = ["numpy", "cv2", "yaml", "fashionnet.data", "fashionnet.data.check"]
_KILL_GRACE_S = 5.0


@dataclass(frozen=True)
class Outcome:
    """What a case did: status is "returned", "raised", "timeout" or "crashed"."""

    status: str
    value: Any = None
    error_type: str = ""  # qualified name of the exception's class when status == "raised"
    message: str = ""  # str() of the exception
    attributes: dict = field(default_factory=dict)  # the exception's public attributes
    traceback: str = ""
    exitcode: int | None = None
    seconds: float = 0.0

    def raised(self, name: str) -> bool:
        """Whether the case raised an exception whose class is called ``name``."""
        return self.status == "raised" and self.error_type.rsplit(".", 1)[-1] == name

    def describe(self) -> str:
        """One paragraph for assertion messages."""
        head = f"{self.status} after {self.seconds:.1f} s (exit code {self.exitcode})"
        if self.status == "returned":
            return f"{head}: {self.value!r}"[:4000]
        if self.status == "raised":
            return f"{head}: {self.error_type}: {self.message}\n{self.traceback}"[:4000]
        return head


def _address_space_bytes() -> int:
    with open("/proc/self/status", encoding="ascii") as status:
        for line in status:
            if line.startswith("VmSize:"):
                return int(line.split()[1]) * 1024
    raise OSError("no VmSize in /proc/self/status")


#: glibc's mallopt parameter for the number of malloc arenas
M_ARENA_MAX = -8


def _one_malloc_arena() -> None:
    """Keep every thread of the child on glibc's main malloc arena: each thread arena reserves
    64 MiB of address space, which RLIMIT_AS counts, so whether worker threads (rayon) made
    their own arenas decided whether a case fit its cap (a 512 MiB output grew the address
    space by 725 MiB with arenas, 528 MiB without). No-op off glibc."""
    mallopt = getattr(ctypes.CDLL(None), "mallopt", None)
    if mallopt is not None:
        mallopt(M_ARENA_MAX, 1)


def _cap_memory(memory_bytes: int | None) -> None:
    resource.setrlimit(resource.RLIMIT_CORE, (0, 0))
    if memory_bytes is not None and sys.platform.startswith("linux"):
        _one_malloc_arena()
        soft = _address_space_bytes() + memory_bytes
        hard = resource.getrlimit(resource.RLIMIT_AS)[1]
        if hard != resource.RLIM_INFINITY:
            soft = min(soft, hard)
        resource.setrlimit(resource.RLIMIT_AS, (soft, hard))


def _attributes(error: BaseException) -> dict:
    out = {}
    for key, value in vars(error).items():
        if not key.startswith("_") and isinstance(value, str | int | float | bool | type(None)):
            out[key] = value
    return out


def _child(connection, memory_bytes, environ, func, args, kwargs) -> None:
    os.environ.update(environ)
    _cap_memory(memory_bytes)
    try:
        value = func(*args, **kwargs)
        report = ("returned", value)
    except BaseException as error:  # noqa: BLE001 - the case reports everything it raised
        kind = type(error)
        report = (
            "raised",
            f"{kind.__module__}.{kind.__qualname__}",
            str(error),
            _attributes(error),
            traceback.format_exc(),
        )
    try:
        connection.send(report)
    except Exception as error:  # noqa: BLE001 - an unpicklable result is reported as such
        connection.send(("raised", "hostile.UnpicklableResult", repr(error), {}, ""))
    connection.close()


def _context(module: str):
    context = multiprocessing.get_context("forkserver")
    context.set_forkserver_preload([*PRELOAD, module])  # only acts before the server starts
    return context


def run_isolated(
    func: Callable,
    *args,
    timeout_s: float = DEFAULT_TIMEOUT_S,
    memory_bytes: int | None = DEFAULT_MEMORY_BYTES,
    environ: dict[str, str] | None = None,
    **kwargs,
) -> Outcome:
    """Run ``func(*args, **kwargs)`` in a capped child; see the module docstring.

    ``environ`` is set in the child before the call (children fork from the server, so they
    do not see environment changes the test process made after the server started).
    """
    context = _context(func.__module__)
    receive, send = context.Pipe(duplex=False)
    child_args = (send, memory_bytes, dict(environ or {}), func, args, kwargs)
    process = context.Process(target=_child, args=child_args)
    start = time.perf_counter()
    process.start()
    send.close()
    if not receive.poll(timeout_s):
        process.kill()
        process.join(_KILL_GRACE_S)
        return Outcome("timeout", exitcode=process.exitcode, seconds=time.perf_counter() - start)
    try:
        report = receive.recv()
    except EOFError:  # the child died before reporting
        report = None
    seconds = time.perf_counter() - start
    process.join(_KILL_GRACE_S)
    if process.is_alive():
        process.kill()
        process.join(_KILL_GRACE_S)
    if report is None:
        return Outcome("crashed", exitcode=process.exitcode, seconds=seconds)
    if report[0] == "returned":
        return Outcome("returned", value=report[1], exitcode=process.exitcode, seconds=seconds)
    _, error_type, message, attributes, trace = report
    return Outcome(
        "raised", error_type=error_type, message=message, attributes=attributes,
        traceback=trace, exitcode=process.exitcode, seconds=seconds,
    )  # fmt: skip


def png_header(width: int, height: int) -> bytes:
    """A PNG whose IHDR declares width x height RGB (with a tiny IDAT)."""

    def chunk(kind: bytes, data: bytes) -> bytes:
        body = kind + data
        return struct.pack(">I", len(data)) + body + struct.pack(">I", zlib.crc32(body))

    ihdr = struct.pack(">IIBBBBB", width, height, 8, 2, 0, 0, 0)
    idat = zlib.compress(b"\0" * 64)
    return b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", ihdr) + chunk(b"IDAT", idat) + chunk(b"IEND", b"")
