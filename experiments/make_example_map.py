"""Regenerate the bundled example map: dippest_jax/assets/example_map.{png,json}.

    python experiments/make_example_map.py

Problem 0 of ``make_problems(seed=7, families=("rects",))``: a random-rectangles map with a
start/goal pair and its exact shortest path (stored in the JSON for reference).
"""

import json
from pathlib import Path

from dippest_jax.io.viz import save_png  # noqa: E402
from dippest_jax.training.data import make_problems, to_rgb  # noqa: E402

ASSETS = Path(__file__).resolve().parents[1] / "dippest_jax" / "assets"

if __name__ == "__main__":
    p = make_problems(7, 1, families=("rects",), min_dist=60.0, chunk=16)
    n = int(p["n_points"][0])
    save_png(ASSETS / "example_map.png", to_rgb(p["free"][0]))
    rec = {
        "start": p["start"][0].tolist(),
        "goal": p["goal"][0].tolist(),
        "optimal_length_px": float(p["length"][0]),
        "optimal_path": p["path"][0, :n].round(2).tolist(),
        "source": "experiments/make_example_map.py: make_problems(7, 1, families=('rects',))",
    }
    (ASSETS / "example_map.json").write_text(json.dumps(rec, indent=1) + "\n")
    print(f"start {rec['start']} goal {rec['goal']} optimal {rec['optimal_length_px']:.1f} px")
