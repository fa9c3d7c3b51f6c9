"""``lightslab`` (the console script) and ``python -m lightslab``.

The CLI imports numpy, numba, OpenCV and the rest before any command runs (seconds on a
cold machine); a Ctrl-C then lands inside an import, before the CLI's own interrupt
handling exists. This module imports nothing heavy itself, so that it can turn such a
Ctrl-C into the same one line and exit status (130) a running command gives.
"""

from __future__ import annotations

import os
import sys


def main() -> None:
    try:
        from lightslab.cli import main as cli_main
    except KeyboardInterrupt:
        sys.stderr.write("interrupted\n")
        sys.stderr.flush()
        os._exit(130)  # half-imported modules: skip the interpreter's teardown
    cli_main()


if __name__ == "__main__":
    main()
