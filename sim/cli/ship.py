"""`lander ship-model`: copy, calibrate, evaluate and document a trained hazard model, or
re-measure parts of the card of the model already shipped (`sim.ship_model`).

Bad input (a missing folder or file, a bias off the calibration curve, too few seeds) is
refused in one line naming the option, exit status 2, before anything is written.
"""

from __future__ import annotations

from pathlib import Path

from sim.cli.common import EXIT_OK
from sim.errors import InputError


def _check_ship_inputs(args) -> None:
    """Refuse bad `lander ship-model` paths and biases before anything is written."""
    from hda.network import DEFAULT_MODEL
    from hda.train.train import SAFE_BIASES

    for opt in ("--run", "--data"):
        if getattr(args, opt[2:]) is None:
            raise InputError(
                "lander ship-model",
                opt,
                "is required (unless --floors-only, --loop-only or --metrics-only)",
            )
    for opt, path, what in (
        ("--run", Path(args.run) / "model_card.json", "a `lander train --card` record"),
        ("--run", Path(args.run) / DEFAULT_MODEL.name, "the trained model"),
        ("--data", Path(args.data) / "splits.json", "a `lander dataset` folder"),
    ):
        if not path.is_file():
            raise InputError(str(path), opt, f"not found ({what})")
    if args.loop_seeds < 0:
        raise InputError(
            "lander ship-model", "--loop-seeds", f"must be >= 0, got {args.loop_seeds}"
        )
    if args.full_res_data and not (Path(args.full_res_data) / "splits.json").is_file():
        raise InputError(args.full_res_data, "--full-res-data", "not a `lander dataset` folder")
    if args.safe_bias is not None and not any(abs(args.safe_bias - b) < 1e-9 for b in SAFE_BIASES):
        raise InputError(
            "lander ship-model",
            "--safe-bias",
            f"{args.safe_bias} is not on the calibration curve ({SAFE_BIASES[0]} to "
            f"{SAFE_BIASES[-1]} in steps of {SAFE_BIASES[1] - SAFE_BIASES[0]})",
        )


def cmd_ship_model(args) -> int:
    """`lander ship-model`: bad paths are input errors (exit 2), named by option."""
    from sim.ship_model import remeasure_shipped, ship

    if args.floors_only or args.loop_only or args.metrics_only:
        if args.metrics_only and args.data is None:
            raise InputError("lander ship-model", "--data", "--metrics-only needs --data DIR")
        remeasure_shipped(
            args.dest,
            args.floors_only,
            args.loop_seeds if args.loop_only else None,
            args.threads,
            metrics_data=args.data if args.metrics_only else None,
            full_res_data=args.full_res_data if args.metrics_only else None,
        )
        return EXIT_OK
    _check_ship_inputs(args)
    ship(
        args.run,
        args.data,
        args.dest,
        args.full_res_data,
        args.notes,
        args.latency,
        args.threads,
        safe_bias=args.safe_bias,
        loop_seeds=args.loop_seeds,
    )
    return EXIT_OK


def add_parsers(sub) -> None:
    """Register `ship-model` on `lander`'s subparsers."""
    ap = sub.add_parser(
        "ship-model", help="calibrate, evaluate and ship a trained model with its card"
    )
    ap.add_argument("--run", default=None, help="`lander train --card` folder (required)")
    ap.add_argument("--data", default=None, help="dataset with val and test splits (required)")
    ap.add_argument(
        "--floors-only",
        action="store_true",
        help="only re-measure the model already in --dest on the fixed evaluation set and "
        "rewrite its quality_floors.json (after a change to the world's rendering or truth)",
    )
    ap.add_argument(
        "--loop-only",
        action="store_true",
        help="only count the top sites truly safe in the loop (--loop-seeds N) with the model "
        "already in --dest and rewrite its card's 'In the loop' table (no --run, --data)",
    )
    ap.add_argument(
        "--metrics-only",
        action="store_true",
        help="only evaluate the model already in --dest on the test split of --data (and "
        "the input policies on --full-res-data) and rewrite its card's test-split figures "
        "(no --run; after a change to the world's rendering or truth)",
    )
    ap.add_argument("--dest", default=None, help="where to ship (default: hda/models)")
    ap.add_argument("--full-res-data", default=None, help="full-resolution test renders")
    ap.add_argument("--notes", default=None, help="markdown notes for the card")
    ap.add_argument(
        "--safe-bias",
        type=float,
        default=None,
        help="fix the operating point (a bias of the validation curve) instead of the rule's",
    )
    ap.add_argument("--latency", action="store_true", help="time the network (idle machine)")
    ap.add_argument(
        "--loop-seeds",
        type=int,
        default=0,
        help="count top sites truly safe in the loop over this many seeds of each top-site "
        "scenario, network beside truth labels (20: the issue's figure; 0: skip)",
    )
    ap.add_argument("--threads", type=int, default=1, help="onnxruntime threads for evaluation")
    ap.set_defaults(func=cmd_ship_model)
