"""``python -m mtls ...``: the command line without ``mtls`` on PATH (the same as ``mtls ...``)."""

import sys

from mtls.cli.main import main

if __name__ == "__main__":
    sys.exit(main())
