"""`lander relief-dataset` and `lander train-relief`: the site relief network's commands
(`hda.relief`; data by `sim.relief_data`, training by `hda.train.relief`)."""

from __future__ import annotations

from pathlib import Path

from sim.cli.common import EXIT_OK, check_out_dir, int_at_least
from sim.errors import InputError


def cmd_relief_dataset(args) -> int:
    """`lander relief-dataset SCENARIO -n N --out DIR`: patches with their truth; the runs
    already in DIR/runs (an interrupted command's) are kept, not rendered again."""
    from sim.scenario import load_scenario

    load_scenario(args.scenario)  # bad input before any heavy import
    out_dir = check_out_dir(args.out)
    from sim.relief_data import relief_dataset

    counts = relief_dataset(
        args.scenario,
        args.n,
        out_dir,
        args.campaign_seed,
        args.first,
        log=lambda s: print(s, flush=True),
    )
    print(
        f"wrote {out_dir / 'patches.npz'}: {counts['patches']} patches, {counts['safe']} truly safe"
    )
    return EXIT_OK


def cmd_train_relief(args) -> int:
    """`lander train-relief --data FILE... --out MODEL.onnx`."""
    for f in args.data:
        if not Path(f).is_file():
            raise InputError("--data", f, "no such file (make one with `lander relief-dataset`)")
    out = Path(args.out)
    if out.suffix != ".onnx":
        raise InputError("--out", args.out, "must name an .onnx file")
    check_out_dir(out.parent)
    from hda.train.relief import check_relief_data, train_relief

    try:
        check_relief_data(args.data)
    except ValueError as e:
        raise InputError("--data", "", f"not a relief dataset: {e}") from None
    card = train_relief(
        args.data, out, epochs=args.epochs, threads=args.threads, seed=args.seed,
        resume=args.resume, log=lambda s: print(s, flush=True),
    )  # fmt: skip
    print(f"wrote {out} (validation AUC {card['validation'].get('auc_unsafe', float('nan')):.3f})")
    return EXIT_OK


def add_parsers(sub) -> None:
    """Register `relief-dataset` and `train-relief` on `lander`'s subparsers."""
    s = sub.add_parser(
        "relief-dataset", help="render site relief patches with their footprint truth"
    )
    s.add_argument("scenario", help="scenario file (its campaign runs are rendered)")
    s.add_argument("-n", type=int_at_least(1), required=True, help="number of runs")
    s.add_argument(
        "--out", required=True, help="output folder: patches.npz, and runs/ (rerun to go on)"
    )
    s.add_argument("--campaign-seed", type=int, default=7, help="campaign seed of the runs")
    s.add_argument("--first", type=int_at_least(0), default=0, help="first run index")
    s.set_defaults(func=cmd_relief_dataset)
    t = sub.add_parser("train-relief", help="train the site relief network, export to ONNX")
    t.add_argument("--data", nargs="+", required=True, help="relief-dataset patches.npz files")
    t.add_argument("--out", required=True, help="model path (.onnx; the card beside it)")
    t.add_argument("--epochs", type=int_at_least(1), default=10, help="passes over the data")
    t.add_argument("--threads", type=int_at_least(1), default=2, help="torch threads")
    t.add_argument("--seed", type=int, default=0, help="seed of the weights and batches")
    t.add_argument("--resume", action="store_true", help="continue from the checkpoint")
    t.set_defaults(func=cmd_train_relief)
