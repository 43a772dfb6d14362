"""``dippest train``: train a DiPPeR checkpoint on generated maps."""

from __future__ import annotations

import dataclasses
import json
import time
from pathlib import Path


def run(args) -> int:
    from dippest_jax.training.train import TrainConfig, tiny_train_config, train

    t0 = time.perf_counter()
    if args.config == "tiny":
        tc = tiny_train_config()
    elif args.config:
        tc = TrainConfig.from_dict(json.loads(Path(args.config).read_text()))
    else:
        tc = TrainConfig()
    if args.steps:
        tc = dataclasses.replace(tc, steps=args.steps)
    if args.init_from:
        tc = dataclasses.replace(tc, init_from=args.init_from)
    problems = None
    if args.problems_cache:
        import numpy as np

        from dippest_jax.training.data import FAMILIES, make_problems

        cache = Path(args.problems_cache)
        fields = int(tc.wants_fields())
        key = f"seed{tc.data_seed}_n{tc.n_train}_c{tc.clearance}_f{fields}_s{tc.map_size}"
        if tc.families != FAMILIES:
            key += "_" + "-".join(tc.families)
        if cache.is_file():
            with np.load(cache) as z:
                if z["key"].item() == key:
                    problems = {k: z[k] for k in z.files if k != "key"}
        if problems is None:
            from dippest_jax.training.train import _bar

            problems = make_problems(
                tc.data_seed,
                tc.n_train,
                progress=_bar("data"),
                clearance=tc.clearance,
                fields=tc.wants_fields(),
                families=tc.families,
                **tc.problem_kw(),
            )
            cache.parent.mkdir(parents=True, exist_ok=True)
            np.savez(cache, key=np.array(key), **problems)
    total = None if args.max_total_s is None else args.max_total_s - (time.perf_counter() - t0)
    state = train(
        tc,
        args.run_dir,
        problems=problems,
        max_wall_s=args.max_wall_s,
        max_total_s=total,
        resume_from=args.resume_from,
        state_out=args.state_out,
    )
    print(f"trained to step {int(state.step)}; model checkpoint in {Path(args.run_dir) / 'model'}")
    return 0


def add_parser(sub) -> None:
    tr = sub.add_parser("train", help="train a DiPPeR checkpoint on generated maps")
    tr.add_argument("--config", help="TrainConfig JSON (see experiments/configs), or 'tiny'")
    tr.add_argument("--run-dir", default="out/run", help="run folder (resumes if it has state)")
    tr.add_argument("--steps", type=int, help="override the config's step count")
    tr.add_argument(
        "--max-wall-s", type=float, help="stop (resumably) after this many seconds of training"
    )
    tr.add_argument(
        "--max-total-s",
        type=float,
        help="stop (resumably) once the command has run this long, data and compiling included",
    )
    tr.add_argument(
        "--problems-cache",
        help="an .npz file: reuse the generated training problems from it (or write it)",
    )
    tr.add_argument(
        "--init-from",
        help="warm start from this model checkpoint folder's weights (fresh optimiser)",
    )
    tr.add_argument(
        "--resume-from",
        help="continue a run from a compact state folder (written by --state-out) when the "
        "run folder holds no state of its own",
    )
    tr.add_argument(
        "--state-out",
        help="also write the final training state here as a few files under 16 MiB "
        "(params, EMA, optimiser), for --resume-from on another machine",
    )
    tr.set_defaults(func=run)
