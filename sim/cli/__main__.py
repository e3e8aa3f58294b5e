"""``python -m sim.cli ARGS``: the same as ``lander ARGS``."""

from sim.cli.app import console_main

if __name__ == "__main__":
    console_main()
