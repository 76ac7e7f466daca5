"""Where the test suite's time goes: the CPU seconds of each test, module and tier, from a run's CPU log.

Run the suite with ``MTLS_TEST_CPU_LOG=/tmp/cpu.tsv`` (``tests/conftest.py`` appends one line per test phase: the
CPU seconds of the worker and of the processes it waited for, the wall seconds, the phase and the test id), then::

    python benchmarks/suite_time.py /tmp/cpu.tsv [--top 40]

CPU seconds, unlike ``--durations``' wall seconds, do not grow when other work shares the machine, and a test that
waits for another worker's shared build (``built_once``) shows its wait as wall time with little CPU. The sum of
the CPU seconds over the cores is the floor of ``make test``'s wall time.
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
    with open(a.log) as fh:
        for line in fh:
            c, w, phase, node = line.rstrip("\n").split("\t", 3)
            cpu[node] += float(c)
            wall[node] += float(w)
            phase_cpu[(node, phase)] += float(c)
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
    return 0


if __name__ == "__main__":
    sys.exit(main())
