"""Fuzzing every reader: each mutant of a small seed file is read, or refused with an MtlsError naming it.

Mutations: bit flips, byte runs, header-sized fields set to extremes (0, 2^31 - 1, 2^32 - 1, ...),
truncations, insertions, deletions and, for text, numbers replaced by extremes and stray tokens.
Each read must end within a time limit, allocate at most a small multiple of the file size
(tracemalloc for Python and NumPy, the peak RSS for native code) and raise nothing but MtlsError.

CI runs a bounded, derandomized campaign (``MTLS_FUZZ_EXAMPLES``, 60 per format by default);
``make fuzz`` runs many more with fresh random choices.
"""

import logging
import os

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from tests.fuzz.harness import check_file, mutate
from tests.fuzz.seeds import FORMATS, TEXT_FORMATS, make_seeds

EXAMPLES = int(os.environ.get("MTLS_FUZZ_EXAMPLES", "60"))
RANDOM = os.environ.get("MTLS_FUZZ_RANDOM", "") == "1"
BINARY_OPS = ["flip", "byte", "run", "u16", "u32", "u64", "truncate", "insert", "delete"]


@pytest.fixture(scope="session")
def seeds(tmp_path_factory, realdata):
    return make_seeds(tmp_path_factory.mktemp("fuzz_seeds"), realdata)


@pytest.fixture(autouse=True)
def _quiet_logs():
    logging.disable(logging.WARNING)  # truncation warnings from thousands of mutants
    yield
    logging.disable(logging.NOTSET)


@pytest.mark.parametrize("name", FORMATS)
def test_every_seed_reads(seeds, name):
    path, reader = seeds[name]
    out = check_file(path, reader)
    assert out.kind == "read", out


def ops_for(name):
    kinds = BINARY_OPS + (["digit", "number", "number"] if name in TEXT_FORMATS else [])
    op = st.tuples(st.sampled_from(kinds), st.integers(0, 2**30), st.integers(0, 2**30))
    return st.lists(op, min_size=1, max_size=4)


@pytest.mark.parametrize("name", FORMATS)
def test_mutants_end_in_a_read_or_an_error_naming_the_file(seeds, tmp_path_factory, name):
    path, reader = seeds[name]
    data = path.read_bytes()
    folder = tmp_path_factory.mktemp(f"mutants_{name}")

    @settings(max_examples=EXAMPLES, deadline=None, derandomize=not RANDOM, database=None,
              suppress_health_check=list(HealthCheck))
    @given(ops=ops_for(name))
    def one(ops):
        mutant = folder / f"mutant{path.suffix}"
        mutant.write_bytes(mutate(data, ops))
        out = check_file(mutant, reader)
        assert out.ok, (name, ops, out.kind, out.detail)

    one()


def test_the_check_fails_what_it_should(tmp_path):
    """The harness itself: a traceback, an unnamed error, a hang and a huge allocation are all failures."""
    import numpy as np

    from mtls.errors import DataFormatError

    f = tmp_path / "f.bin"
    f.write_bytes(b"x" * 100)

    def boom(p):
        raise TypeError("a bug")

    def unnamed(p):
        raise DataFormatError("no file named here")

    def hang(p):
        while True:
            pass

    def hog(p):
        return np.ones(40_000_000)  # 320 MB for a 100-byte file

    assert check_file(f, boom).kind == "traceback"
    assert check_file(f, unnamed).kind == "unnamed"
    assert check_file(f, hang, time_limit_s=0.2).kind == "timeout"
    assert check_file(f, hog).kind == "memory"
    assert check_file(f, lambda p: None).ok
