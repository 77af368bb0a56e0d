"""``python -m desim``: the ``desim`` command line (the same as the ``desim`` script)."""

from __future__ import annotations

import sys


def _main() -> int:
    # The command line lives in scenarios/cli.py, on top of the layers
    # (protocol <- desim <- analysis, scenarios above: docs/architecture.md). desim must
    # not import scenarios at module level: imported here, inside the function, only when
    # run as a program, so `import desim` never loads the layer above it.
    from scenarios.cli import main

    return main()


if __name__ == "__main__":
    sys.exit(_main())
