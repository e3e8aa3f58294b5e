"""The `lander` command line (DESIGN.md section 6): the only place that parses arguments.

A thin layer over the package: each module registers its subcommands and turns their
arguments into typed calls of the library.

- `sim.cli.app`: the parser, `main` (the console script), signals and exit statuses;
- `sim.cli.common`: exit statuses, one-line errors, the parser class, shared arguments;
- `sim.cli.runs`: `run`, `validate`, `schema`, `render`, `replay`;
- `sim.cli.mc`: `mc run`, `mc report`;
- `sim.cli.train`: `dataset`, `train`, `evaluate`, `ship-model`;
- `sim.cli.bench`: `bench`, `shadows --validate`.

``python -m sim.cli ARGS`` is ``lander ARGS``.
"""

from sim.cli.app import build_parser, main

__all__ = ["build_parser", "main"]
