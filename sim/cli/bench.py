"""`lander bench WHAT` (the numbers of README.md) and `lander shadows --validate` (the
cast-shadow accuracy table)."""

from __future__ import annotations

from sim.cli.common import EXIT_OK

BENCH_NAMES = ("render", "guidance", "hda", "loop", "mc")  # `sim.bench.BENCHES`, unimported


def cmd_bench(args) -> int:
    """`lander bench WHAT`: run one benchmark."""
    from sim.bench import run_bench

    return run_bench(args.what, args.scenario, args.repeats)


def cmd_shadows(args) -> int:
    """`lander shadows --validate`: the shadow march against a brute-force ray cast."""
    if not args.validate:
        args.print_help()
        return EXIT_OK
    from sim.world.shadows import validate

    validate(args.scenario, azimuths_deg=args.azimuth)
    return EXIT_OK


def add_parsers(sub) -> None:
    """Register `bench` and `shadows` on `lander`'s subparsers."""
    s = sub.add_parser("bench", help="benchmarks (numbers for README.md)")
    s.add_argument("what", choices=BENCH_NAMES, help="what to measure")
    s.add_argument("--scenario", default=None, help="scenario (default scenarios/nominal.yaml)")
    s.add_argument("--repeats", type=int, default=None, help="repetitions (bench-specific)")
    s.set_defaults(func=cmd_bench)

    s = sub.add_parser(
        "shadows",
        help="validate the cast shadows against a brute-force ray cast",
        description="With --validate: shadow area and IoU of the shadow march (and of the "
        "former rotate-sweep) against a brute-force ray cast on a scenario's fine terrain, "
        "with each method's cost, then the shadow length of a cone and a cap on flat "
        "ground (sim.world.shadows.validate).",
    )
    s.add_argument("--validate", action="store_true", help="print the validation table")
    s.add_argument(
        "--scenario", default="scenarios/nominal.yaml", help="scenario whose fine terrain to shadow"
    )
    s.add_argument("--azimuth", type=float, nargs="+", default=[90.0], help="sun azimuths (deg)")
    s.set_defaults(func=cmd_shadows, print_help=s.print_help)
