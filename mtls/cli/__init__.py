"""The ``mtls`` command line: one module per command, each only parsing and calling the library.

Importing this package (before NumPy is imported) turns off NumPy's transparent-huge-page advice
where the kernel answers it by compacting memory synchronously (``defrag`` set to ``madvise`` or
``always``, the usual default): every large array's first touch then stalls. On the 2-core machine
of the README's benchmarks a 35 M-point ``mtls detect`` spent 11-13 s in the kernel with the advice
and 6-7.5 s without (wall 21-24 s against 16-18 s). ``NUMPY_MADVISE_HUGEPAGE`` set by the user wins.
"""

import os


def _avoid_compaction_stalls(policy_file: str = "/sys/kernel/mm/transparent_hugepage/defrag") -> None:
    if "NUMPY_MADVISE_HUGEPAGE" in os.environ:
        return
    try:
        with open(policy_file, encoding="ascii") as fh:
            policy = fh.read()
    except OSError:
        return
    if "[madvise]" in policy or "[always]" in policy:
        os.environ["NUMPY_MADVISE_HUGEPAGE"] = "0"


_avoid_compaction_stalls()
