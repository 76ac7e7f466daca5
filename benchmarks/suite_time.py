"""Where the test suite's time goes: the CPU seconds of each test, module and tier, from a run's CPU log.

Run the suite with ``MTLS_TEST_CPU_LOG=/tmp/cpu.tsv`` (``tests/conftest.py`` appends one line per test phase: the
CPU seconds of the worker and of the processes it waited for, the wall seconds, the phase, the test id, the
pytest-xdist worker and the phase's start), then::

    python benchmarks/suite_time.py /tmp/cpu.tsv [--top 40]

CPU seconds, unlike ``--durations``' wall seconds, do not grow when other work shares the machine, and a test that
waits for another worker's shared build (``built_once``) shows its wait as wall time with little CPU. The sum of
the CPU seconds over the cores is the floor of ``make test``'s wall time. Each worker's timeline (when it started
its first test and ended its last, and the tests that ended last) shows the tail: the minutes one worker runs
alone at the end, which no cut elsewhere shortens.
"""

from __future__ import annotations

import argparse
import collections
import sys


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("log", help="the file MTLS_TEST_CPU_LOG named")
    ap.add_argument("--top", type=int, default=40, help="how many tests and modules to list (default 40)")
    ap.add_argument("--cores", type=int, default=2, help="cores the suite runs on, for the floor (default 2)")
    a = ap.parse_args(argv)
    cpu: dict[str, float] = collections.defaultdict(float)
    wall: dict[str, float] = collections.defaultdict(float)
    phase_cpu: dict[tuple[str, str], float] = collections.defaultdict(float)
    spans: dict[str, list[tuple[float, float, str]]] = collections.defaultdict(list)  # worker: (start, end, test)
    with open(a.log) as fh:
        for line in fh:
            fields = line.rstrip("\n").split("\t")
            c, w, phase, node = fields[:4]
            cpu[node] += float(c)
            wall[node] += float(w)
            phase_cpu[(node, phase)] += float(c)
            if len(fields) >= 6:  # the worker and the phase's start (logs written before they were added lack them)
                spans[fields[4]].append((float(fields[5]), float(fields[5]) + float(w), node))
    total_cpu, total_wall = sum(cpu.values()), sum(wall.values())
    print(f"{len(cpu)} tests: {total_cpu:.0f} CPU s, {total_wall:.0f} wall s summed over the workers; "
          f"floor on {a.cores} cores {total_cpu / a.cores / 60:.1f} min")
    print(f"\nslowest {a.top} tests (CPU s, wall s, of which setup CPU s):")
    for node in sorted(cpu, key=cpu.get, reverse=True)[:a.top]:  # type: ignore[arg-type]
        print(f"{cpu[node]:8.1f} {wall[node]:8.1f} {phase_cpu[(node, 'setup')]:8.1f}  {node}")
    mod_cpu: dict[str, float] = collections.defaultdict(float)
    mod_n: dict[str, int] = collections.defaultdict(int)
    for node, c in cpu.items():
        mod_cpu[node.split("::")[0]] += c
        mod_n[node.split("::")[0]] += 1
    print(f"\nslowest {a.top} modules (CPU s, tests):")
    for mod in sorted(mod_cpu, key=mod_cpu.get, reverse=True)[:a.top]:  # type: ignore[arg-type]
        print(f"{mod_cpu[mod]:8.1f} {mod_n[mod]:5d}  {mod}")
    if spans:
        _timeline(spans, a.top)
    return 0


def _timeline(spans: dict[str, list[tuple[float, float, str]]], top: int) -> None:
    """Each worker's first start, last end and busy seconds (from the run's first start), and the tests that ended
    last: the tail of the run."""
    t0 = min(s for v in spans.values() for s, _, _ in v)
    end = max(e for v in spans.values() for _, e, _ in v)
    print(f"\ntimeline (s from the first test's start; the run's tests end at {end - t0:.0f} s):")
    for worker in sorted(spans):
        v = spans[worker]
        busy = sum(e - s for s, e, _ in v)
        print(f"  {worker}: {min(s for s, _, _ in v) - t0:7.0f} -> {max(e for _, e, _ in v) - t0:7.0f} s, "
              f"busy {busy:7.0f} s")
    last = sorted(((e, s, w, n) for w, v in spans.items() for s, e, n in v), reverse=True)
    per_test: dict[tuple[str, str], tuple[float, float]] = {}
    for e, s, w, n in last:  # one line a test: its phases' first start and last end
        s0, e0 = per_test.get((w, n), (s, e))
        per_test[(w, n)] = (min(s0, s), max(e0, e))
    print(f"  the {min(top, 15)} tests that ended last (worker, start -> end s):")
    for (w, n), (s, e) in sorted(per_test.items(), key=lambda kv: kv[1][1], reverse=True)[:min(top, 15)]:
        print(f"    {w:>5} {s - t0:7.0f} -> {e - t0:7.0f}  {n}")


if __name__ == "__main__":
    sys.exit(main())
