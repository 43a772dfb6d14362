"""Check the JAX exact planner's optimal costs against networkx's Dijkstra on many maps.

    python experiments/verify_shortest.py --n 1000 --out docs/results/verify_shortest.json

networkx searches an 8-connected grid graph without corner cutting (built here independently of
``dippest_jax.training.data.shortest``); a problem matches when the costs agree to 1e-4 relative.
"""

import argparse
import json
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    p.add_argument("--n", type=int, default=1000)
    p.add_argument("--seed", type=int, default=2024)
    p.add_argument("--out", default="out/verify_shortest.json")
    args = p.parse_args(argv)

    from dippest_jax.training.data import FAMILIES, make_problems
    from tests.test_data import networkx_cost

    t0 = time.perf_counter()
    probs = make_problems(args.seed, args.n)
    mism, worst = [], 0.0
    for i in range(args.n):
        ref = networkx_cost(
            probs["free"][i], probs["start"][i].astype(int), probs["goal"][i].astype(int)
        )
        rel = abs(float(probs["length"][i]) - ref) / ref
        worst = max(worst, rel)
        if rel > 1e-4:
            mism.append(i)
        if (i + 1) % 100 == 0:
            print(f"{i + 1}/{args.n} checked, {len(mism)} mismatches", flush=True)
    fams = {f: int((probs["family"] == k).sum()) for k, f in enumerate(FAMILIES)}
    rec = {
        "n": args.n,
        "seed": args.seed,
        "mismatches": mism,
        "max_rel_error": worst,
        "families": fams,
        "wall_s": time.perf_counter() - t0,
    }
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    Path(args.out).write_text(json.dumps(rec, indent=1))
    print(f"{args.n} problems ({fams}): {len(mism)} mismatches, max rel. error {worst:.2e}")
    return 1 if mism else 0


if __name__ == "__main__":
    sys.exit(main())
