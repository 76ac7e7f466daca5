"""Mutations of seed files and the check every mutant must pass: success, or an MtlsError naming the file."""

from __future__ import annotations

import re
import resource
import signal
import time
import traceback
import tracemalloc
import warnings
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from mtls.errors import MtlsError

#: a reader may allocate this many times the file size (plus a fixed allowance) before it is a failure
MEMORY_FACTOR = 64
MEMORY_FLOOR_BYTES = 64 << 20
TIME_LIMIT_S = 10.0
EXTREMES = (0, 1, 0x7F, 0xFF, 0x7FFF, 0xFFFF, 0x7FFFFFFF, 0x80000000, 0xFFFFFFFF, 0xFFFFFFFFFFFFFFFF)


class _Timeout(BaseException):
    pass


def mutate(data: bytes, ops: list[tuple[str, int, int]]) -> bytes:
    """Apply (kind, position, value) operations; positions are taken modulo the current length."""
    b = bytearray(data)
    for kind, pos, val in ops:
        n = len(b)
        if n == 0:
            b = bytearray(bytes([val & 0xFF]))
            continue
        i = pos % n
        if kind == "flip":
            b[i] ^= 1 << (val % 8)
        elif kind == "byte":
            b[i] = val & 0xFF
        elif kind == "run":
            ln = 1 + val % 64
            b[i:i + ln] = bytes((val * 131 + k * 17) & 0xFF for k in range(ln))
        elif kind in ("u16", "u32", "u64"):
            size = {"u16": 2, "u32": 4, "u64": 8}[kind]
            x = EXTREMES[val % len(EXTREMES)] & ((1 << (8 * size)) - 1)
            b[i:i + size] = x.to_bytes(size, "little")
        elif kind == "truncate":
            del b[i:]
        elif kind == "insert":
            b[i:i] = bytes((val + k) & 0xFF for k in range(1 + val % 16))
        elif kind == "delete":
            del b[i:i + 1 + val % 32]
        elif kind == "number":  # text formats: one number (a header count, a coordinate) set to an extreme
            runs = [m.span() for m in re.finditer(rb"[0-9]+(\.[0-9]+)?", bytes(b))]
            if runs:
                lo, hi = runs[pos % len(runs)]
                big = [b"0", b"-1", b"2147483647", b"4294967296", b"1000000000000", b"99999999999999999999",
                       b"1e308", b"nan", b"-0.0", b"18446744073709551615"]
                b[lo:hi] = big[val % len(big)]
        elif kind == "digit":  # text formats: a number gets a huge, negative, NaN or garbage neighbour
            tok = [b"1e308", b"-1", b"nan", b"inf", b"99999999999999999999", b"0x1F", b"\xff", b",", b" ", b"\n"]
            b[i:i] = tok[val % len(tok)]
    return bytes(b)


@dataclass
class Outcome:
    ok: bool
    kind: str  #: "read", "error", "traceback", "timeout", "memory", "unnamed"
    detail: str
    seconds: float
    peak_bytes: int


def check_file(path: Path, reader, *, time_limit_s: float = TIME_LIMIT_S) -> Outcome:
    """Read ``path``; a pass is a return or an MtlsError naming the file, in bounded time and memory."""
    size = path.stat().st_size
    budget = MEMORY_FLOOR_BYTES + MEMORY_FACTOR * size

    def on_alarm(signum, frame):
        raise _Timeout()

    old = signal.signal(signal.SIGALRM, on_alarm)
    signal.setitimer(signal.ITIMER_REAL, time_limit_s)
    rss0 = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024
    tracemalloc.start()
    t0 = time.perf_counter()
    kind, detail = "read", ""
    caught = warnings.catch_warnings()
    caught.__enter__()
    warnings.simplefilter("error", RuntimeWarning)  # NumPy's overflow/invalid-cast warnings: values read wrong
    try:
        reader(path)
    except _Timeout:
        kind, detail = "timeout", f"more than {time_limit_s} s"
    except MtlsError as exc:
        kind, detail = "error", str(exc)
        if path.name not in detail:
            kind = "unnamed"
    except MemoryError:
        kind, detail = "memory", "MemoryError"
    except (KeyboardInterrupt, SystemExit):
        raise
    except BaseException as exc:  # noqa: BLE001 - what the fuzz test looks for (Rust panics are BaseExceptions)
        kind, detail = "traceback", f"{type(exc).__name__}: {exc}\n{traceback.format_exc(limit=-4)}"
    finally:
        caught.__exit__(None, None, None)
        signal.setitimer(signal.ITIMER_REAL, 0)
        signal.signal(signal.SIGALRM, old)
        _, peak = tracemalloc.get_traced_memory()
        tracemalloc.stop()
    dt = time.perf_counter() - t0
    grown = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024 - rss0  # native allocations (Rust, C)
    if kind in ("read", "error") and max(peak, grown) > budget:
        kind, detail = "memory", f"peak {max(peak, grown) / 1e6:.1f} MB for a {size} B file"
    return Outcome(kind in ("read", "error"), kind, detail, dt, peak)


def random_ops(rng: np.random.Generator, text: bool) -> list[tuple[str, int, int]]:
    kinds = ["flip", "byte", "run", "u16", "u32", "u64", "truncate", "insert", "delete"] + (
        ["digit", "number", "number", "number"] if text else [])
    return [(str(rng.choice(kinds)), int(rng.integers(0, 1 << 30)), int(rng.integers(0, 1 << 30)))
            for _ in range(int(rng.integers(1, 4)))]
