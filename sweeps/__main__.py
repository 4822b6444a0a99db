"""``python -m sweeps study=<name> [...]``: the Optuna study CLI (see :mod:`sweeps.coordinator`)."""

import sys

from sweeps.coordinator import main

if __name__ == "__main__":  # the guard keeps spawn workers, which re-import this module, from re-running it
    sys.exit(main())
