"""`lander dataset`, `train`, `evaluate` and `quantize`: the hazard network's commands
(`ship-model` is in `sim.cli.ship`).

`lander train`, `lander evaluate` and `lander quantize` keep their own error form: ``error: ...`` on one
line with exit status 2 for bad input (no dataset, no torch, a bad model or option);
`lander train` exits 128 + the signal when SIGINT or SIGTERM stopped it (the checkpoint
written: the same command with ``--resume`` continues).
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

from hda.config import LONG_SIDE_RANGE_PX
from sim.cli.common import EXIT_INPUT, EXIT_OK, check_out_dir


# --------------------------------------------------------------------------- dataset
def cmd_dataset(args) -> int:
    """`lander dataset`: render training images with their truth."""
    from sim.dataset import check_arguments, generate

    size = tuple(args.size)
    check_arguments(args.n, args.scenario, args.views_per_world, args.base_seed, size, args.workers)
    check_out_dir(args.out)
    splits = generate(
        Path(args.out),
        args.n,
        args.scenario,
        args.views_per_world,
        args.base_seed,
        size=size,
        workers=args.workers,
    )
    counts = ", ".join(f"{k} {len(v['images'])}" for k, v in splits.items())
    print(f"wrote {args.out}: {counts} images")
    return EXIT_OK


def _add_dataset_parser(sub) -> None:
    s = sub.add_parser("dataset", help="render hazard-network training images with truth")
    s.add_argument("--out", required=True, help="dataset folder")
    s.add_argument("-n", type=int, required=True, help="number of images")
    s.add_argument("--scenario", default=None, help="base scenario (default: embedded defaults)")
    s.add_argument("--views-per-world", type=int, default=4, help="viewpoints per terrain")
    s.add_argument("--base-seed", type=int, default=1000, help="first terrain seed")
    s.add_argument(
        "--size",
        type=int,
        nargs=2,
        default=(1024, 768),
        metavar=("W", "H"),
        help="image size (intrinsics scale with it)",
    )
    s.add_argument(
        "--workers",
        type=int,
        default=1,
        help="processes rendering terrains side by side (the same images and labels)",
    )
    s.set_defaults(func=cmd_dataset)


# --------------------------------------------------------------------------- train
def _input_error(text: str) -> int:
    print(f"error: {text}", file=sys.stderr)
    return EXIT_INPUT


def _no_dataset(data: Path) -> str:
    return f"{data}: no splits.json (make one with `lander dataset --out {data} -n N`)"


def cmd_train(args) -> int:
    """`lander train`: exit 0 when done, 2 for bad input (no dataset, no torch, bad model)."""
    from hda.network import ModelError
    from hda.train.train import TrainingInterrupted, parse_class_scale, train

    data = Path(args.data)
    if not (data / "splits.json").is_file():
        return _input_error(_no_dataset(data))
    try:
        class_scale = parse_class_scale(args.class_scale)
    except ValueError as e:
        return _input_error(str(e))
    if args.upsample < 1 or any(c % args.upsample for c in args.crop):
        return _input_error(f"--upsample {args.upsample}: must be >= 1 and divide --crop")
    try:
        if args.evaluate:
            from hda.train.evaluate import evaluate

            print(json.dumps(evaluate(data, args.out, "test"), indent=1))
            return EXIT_OK
        minutes = args.minutes if (args.minutes or args.steps) else 30.0
        cmd = "lander train " + " ".join(sys.argv[2:]) if len(sys.argv) > 2 else ""
        rec = train(
            data,
            args.out,
            steps=args.steps,
            minutes=minutes,
            batch=args.batch,
            crop=tuple(args.crop),
            lr=args.lr,
            width=args.width,
            fpn_ch=64,
            threads=args.threads,
            seed=args.seed,
            card_dir=args.card,
            command=cmd,
            init=args.init,
            refresh_every=args.refresh_every,
            safe_w=args.safe_weight,
            hazard_w=args.hazard_weight,
            class_scale=class_scale,
            resume=args.resume,
            upsample=args.upsample,
        )
    except TrainingInterrupted as e:
        print(f"lander train: {e}; continue with the same command and --resume", file=sys.stderr)
        return 128 + e.signum
    except (ImportError, ModelError, FileNotFoundError) as e:
        return _input_error(str(e))
    print(f"trained {rec['steps']} steps in {rec['train_s']:.0f} s -> {args.out}")
    return EXIT_OK


def _add_train_parser(sub) -> None:
    ap = sub.add_parser("train", help="train the hazard network and export it to ONNX")
    ap.add_argument("--data", required=True, help="dataset folder written by `lander dataset`")
    ap.add_argument("--out", required=True, help="ONNX model to write")
    ap.add_argument("--steps", type=int, default=None, help="stop after this many steps")
    ap.add_argument(
        "--minutes",
        type=float,
        default=None,
        help="stop after this much training time (default 30 when --steps is absent)",
    )
    ap.add_argument("--batch", type=int, default=8, help="images per training step")
    ap.add_argument(
        "--crop",
        type=int,
        nargs=2,
        default=(256, 256),
        metavar=("W", "H"),
        help="random training crop [px]",
    )
    ap.add_argument("--lr", type=float, default=2e-3, help="peak learning rate (cosine decay)")
    ap.add_argument("--width", type=float, default=0.5, help="MobileNetV2 width multiplier")
    ap.add_argument("--threads", type=int, default=1, help="torch CPU threads")
    ap.add_argument("--seed", type=int, default=0, help="seed of weights, crops and batches")
    ap.add_argument(
        "--init",
        default=None,
        help="weights to start from (fine-tune): a state dict (.pt) or an exported model (.onnx)",
    )
    ap.add_argument(
        "--resume",
        action="store_true",
        help="continue the run whose checkpoint (<out>.ckpt.pt) is next to --out, with the same options",
    )
    ap.add_argument(
        "--refresh-every",
        type=int,
        default=0,
        help="every N steps add training images rendered since the start (0: never)",
    )
    ap.add_argument(
        "--upsample",
        type=int,
        default=1,
        help="train for frames enlarged by this factor (input policy: the images' long side "
        "times it; run with hda.network_long_side_px unset, the model's metadata says it)",
    )
    ap.add_argument("--safe-weight", type=float, default=1.0, help="binary safe-vs-hazard term")
    ap.add_argument("--hazard-weight", type=float, default=3.0, help="hazard pixels in that term")
    ap.add_argument(
        "--class-scale",
        action="append",
        default=[],
        metavar="CLASS=FACTOR",
        help="multiply a class's cross-entropy weight (repeatable), e.g. crater=1.5",
    )
    ap.add_argument(
        "--card",
        default=None,
        help="folder for MODEL_CARD.md and model_card.json (evaluated on the test split)",
    )
    ap.add_argument(
        "--evaluate",
        action="store_true",
        help="only evaluate --out on the test split of --data (no training)",
    )
    ap.set_defaults(func=cmd_train)


# --------------------------------------------------------------------------- evaluate
def cmd_evaluate(args) -> int:
    """`lander evaluate`: a detector's metrics on a dataset split, printed as JSON."""
    from hda.network import ModelError
    from hda.train.evaluate import evaluate

    data = Path(args.data)
    if not (data / "splits.json").is_file():
        return _input_error(_no_dataset(data))
    lo, hi = LONG_SIDE_RANGE_PX
    if args.long_side_px is not None and not lo <= args.long_side_px <= hi:
        return _input_error(f"--long-side-px {args.long_side_px}: must be {lo} to {hi}")
    try:
        res = evaluate(
            data, args.model, args.split, not args.no_classical, args.safe_bias, args.long_side_px
        )
    except (ModelError, FileNotFoundError) as e:
        return _input_error(str(e))
    print(json.dumps(res, indent=1, default=str))
    return EXIT_OK


def _add_evaluate_parser(sub) -> None:
    ap = sub.add_parser(
        "evaluate",
        help="quality of the hazard network (and the classical detector) on a dataset split",
    )
    ap.add_argument("--data", required=True, help="dataset folder written by `lander dataset`")
    ap.add_argument("--model", default=None, help="ONNX model (default: the shipped one)")
    ap.add_argument(
        "--split", default="test", choices=("train", "val", "test"), help="the split to evaluate"
    )
    ap.add_argument("--no-classical", action="store_true", help="leave out the classical baseline")
    ap.add_argument("--safe-bias", type=float, default=None, help="override the operating point")
    ap.add_argument(
        "--long-side-px",
        type=int,
        default=None,
        help="run the network with the frame resized to this long side (default: the model's "
        "input policy; larger than the frame upsamples it, as hda.network_long_side_px)",
    )
    ap.set_defaults(func=cmd_evaluate)


# --------------------------------------------------------------------------- quantize
def cmd_quantize(args) -> int:
    """`lander quantize`: static INT8 quantization of a hazard model (exit 2: bad input)."""
    from hda.network import DEFAULT_MODEL, ModelError
    from hda.train.quantize import QuantizeInputError, calibration_images, quantize_model

    model = Path(args.model) if args.model else DEFAULT_MODEL
    if not model.is_file():
        return _input_error(f"{model}: hazard model not found (--model)")
    data = Path(args.data)
    if not (data / "splits.json").is_file():
        return _input_error(_no_dataset(data))
    out = Path(args.out)
    if out.is_dir() or not out.parent.is_dir():
        return _input_error(f"{out}: --out must be a file in an existing folder")
    if out.resolve() == model.resolve():
        return _input_error(f"{out}: --out would overwrite the float model")
    if args.images is not None and args.images < 1:
        return _input_error(f"--images {args.images}: must be at least 1")
    if args.card and not args.eval_data:
        return _input_error("--card needs --eval-data (a dataset with a test split)")
    if args.eval_data and not (Path(args.eval_data) / "splits.json").is_file():
        return _input_error(_no_dataset(Path(args.eval_data)))
    options = {
        "reduce_range": args.reduce_range,
        "exclude": list(args.exclude),
        "exclude_ops": list(args.exclude_op),
        "uint8_weights": list(args.uint8_weights),
    }
    try:
        if args.recipe:
            import onnx

            from hda.train.quantize import RECIPES

            try:
                recipe = RECIPES[args.recipe](onnx.load(str(model)))
            except Exception as e:  # a file that is not an ONNX model
                raise ModelError(f"cannot load hazard model {model}: {str(e)[:200]}") from None
            options["reduce_range"] = recipe["reduce_range"]
            for k in ("exclude", "exclude_ops", "uint8_weights"):
                options[k] = sorted(set(options[k]) | set(recipe[k]))
        images = calibration_images(data, args.split, args.images)
        rec = quantize_model(
            model,
            out,
            images,
            fmt=args.format,
            per_channel=not args.per_tensor,
            method=args.method,
            weight_type=args.weight_type,
            static_resize=not args.dynamic_resize,
            note=f"the {args.split} split of {data}",
            **options,
        )
    except (QuantizeInputError, ModelError) as e:
        return _input_error(str(e))
    rec["command"] = "lander " + " ".join(sys.argv[1:]) if len(sys.argv) > 1 else ""
    if args.card:
        from hda.train.evaluate import evaluate, write_quantized_card

        ev = Path(args.eval_data)
        fm = evaluate(ev, model, "test", classical=False)
        qm = evaluate(ev, out, "test", classical=False)
        metrics = {
            "float": fm["network"],
            "int8": qm["network"],
            "images": qm["images"],
            "terrain_seeds": qm["terrain_seeds"],
            "data": str(ev),
        }
        if args.latency:
            from hda.train.latency import bench_network

            rec["latency"] = bench_network(model, int8_path=out, log=print)
        print(f"wrote {write_quantized_card(args.card, out, rec, metrics)}")
    if args.record:
        Path(args.record).write_text(json.dumps(rec, indent=1))
    return EXIT_OK


def _add_quantize_parser(sub) -> None:
    ap = sub.add_parser(
        "quantize",
        help="static INT8 quantization of the hazard network (onnxruntime), calibrated on "
        "a dataset split",
    )
    ap.add_argument("--model", default=None, help="float ONNX model (default: the shipped one)")
    ap.add_argument("--data", required=True, help="dataset folder written by `lander dataset`")
    ap.add_argument("--out", required=True, help="quantized ONNX model to write")
    ap.add_argument(
        "--split", default="train", choices=("train", "val", "test"), help="calibration split"
    )
    ap.add_argument(
        "--images", type=int, default=48, help="calibration images (spread over the split)"
    )
    ap.add_argument(
        "--recipe",
        default=None,
        choices=("avx2",),
        help="the shipped model's options (hda.train.quantize.recipe_avx2), added to the others",
    )
    ap.add_argument(
        "--format", default="qdq", choices=("qdq", "qoperator"), help="ONNX quantization format"
    )
    ap.add_argument(
        "--per-tensor",
        action="store_true",
        help="one weight scale per tensor (default: per channel)",
    )
    ap.add_argument(
        "--reduce-range",
        default="none",
        choices=("none", "all", "dense", "signed"),
        help="7-bit weights: none, all, those of every convolution but the depthwise ones, "
        "or those of the convolutions with a signed input (x86 without VNNI: U8S8 GEMM "
        "products saturate 16-bit sums)",
    )
    _add_quantize_graph_options(ap)
    ap.add_argument("--record", default=None, help="write the quantization record (JSON) here")
    ap.add_argument(
        "--eval-data",
        default=None,
        help="dataset whose test split the card compares float and INT8 on",
    )
    ap.add_argument(
        "--card",
        default=None,
        help="write MODEL_CARD_int8.md and model_card_int8.json here (needs --eval-data)",
    )
    ap.add_argument(
        "--latency", action="store_true", help="time float and INT8 for the card (idle machine)"
    )
    ap.set_defaults(func=cmd_quantize)


def _add_quantize_graph_options(ap) -> None:
    """`lander quantize`'s options on what is quantized and how."""
    ap.add_argument(
        "--method",
        default="minmax",
        choices=("minmax", "entropy", "percentile"),
        help="calibration",
    )
    ap.add_argument(
        "--weight-type",
        default="int8",
        choices=("int8", "uint8"),
        help="weights int8 (U8S8) or uint8 (U8U8, no AVX2 saturation)",
    )
    ap.add_argument(
        "--exclude",
        action="append",
        default=[],
        metavar="NODE",
        help="a node (by its name in the float graph) that stays float (repeatable)",
    )
    ap.add_argument(
        "--exclude-op",
        action="append",
        default=[],
        metavar="OP",
        help="an op type whose nodes stay float, e.g. Resize (repeatable)",
    )
    ap.add_argument(
        "--uint8-weights",
        action="append",
        default=[],
        metavar="NODE",
        help="a convolution whose weights are uint8 (U8U8) whatever --weight-type says "
        "(repeatable)",
    )
    ap.add_argument(
        "--dynamic-resize",
        action="store_true",
        help="keep the FPN's run-time Resize sizes (default: constant scales, checked exact)",
    )


def add_parsers(sub) -> None:
    """Register `dataset`, `train`, `evaluate` and `quantize` on `lander`'s subparsers."""
    _add_dataset_parser(sub)
    _add_train_parser(sub)
    _add_evaluate_parser(sub)
    _add_quantize_parser(sub)
