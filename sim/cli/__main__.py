"""``python -m sim.cli ARGS``: the same as ``lander ARGS``."""

import sys

from sim.cli.app import main

if __name__ == "__main__":
    sys.exit(main())
