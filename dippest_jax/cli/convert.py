"""``dippest convert``: a torch DiPPeR checkpoint to this library's format."""

from __future__ import annotations


def run(args) -> int:
    from dippest_jax.io import checkpoint
    from dippest_jax.io.convert import from_torch

    overrides = {}
    if args.image_size:
        overrides["image_size"] = tuple(int(v) for v in args.image_size.split(","))
    if args.n_groups:
        overrides["n_groups"] = args.n_groups
    cfg, params = from_torch(args.input, allow_pickle=args.allow_pickle, **overrides)
    checkpoint.save(
        args.output,
        cfg,
        params,
        weights_dtype="float16" if args.fp16 else "float32",
        metadata={"converted_from": str(args.input)},
    )
    parts = [p for p in ("encoder", "unet") if getattr(cfg, p) is not None]
    print(f"converted {args.input} ({' + '.join(parts)}) -> {args.output}")
    return 0


def add_parser(sub) -> None:
    cv = sub.add_parser(
        "convert", help="convert a torch DiPPeR checkpoint to this library's format"
    )
    cv.add_argument("input", help="torch file: state_dict, ModuleDict state or workspace payload")
    cv.add_argument("output", help="output checkpoint folder")
    cv.add_argument("--fp16", action="store_true", help="store weights in float16")
    cv.add_argument("--image-size", help="network input 'H,W' if not 100,100")
    cv.add_argument("--n-groups", type=int, help="U-Net GroupNorm groups if not 8")
    unpickle = "let torch unpickle objects (workspace payloads; trusted files only)"
    cv.add_argument("--allow-pickle", action="store_true", help=unpickle)
    cv.set_defaults(func=run)
