"""Input hashes: computed in the background or once per process, and never stale."""

import hashlib
import os

from mtls.provenance import file_sha256, hash_in_background


def test_background_and_cached_hashes_are_those_of_the_bytes(tmp_path):
    p = tmp_path / "cloud.bin"
    p.write_bytes(os.urandom(3 << 20))
    hash_in_background(p, tmp_path / "missing.bin")  # a missing file is left to the reader to report
    assert file_sha256(p) == hashlib.sha256(p.read_bytes()).hexdigest()
    assert file_sha256(p) == hashlib.sha256(p.read_bytes()).hexdigest()  # the cached result
    p.write_bytes(b"changed")  # another size and modification time: hashed again
    assert file_sha256(p) == hashlib.sha256(b"changed").hexdigest()
    st = p.stat()
    p.write_bytes(b"chanGED")  # the same size; the modification time moves on
    os.utime(p, ns=(st.st_atime_ns, st.st_mtime_ns + 1000))
    assert file_sha256(p) == hashlib.sha256(b"chanGED").hexdigest()
