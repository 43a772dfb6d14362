"""Train the ``policy`` locomotion mode: Brax PPO on the MJX Go1 joystick task (flat ground).

    python experiments/train_go1_policy.py --out checkpoints/go1_policy          # GPU preset
    python experiments/train_go1_policy.py --preset tiny --out /tmp/go1_tiny     # CPU smoke run

Writes ``OUT/params.pkl`` (Brax's ``model.save_params``: observation normaliser, policy and
value networks), ``OUT/config.json`` (task config, PPO settings, steps done, wall time, devices)
and ``OUT/progress.jsonl`` (one line per evaluation: steps, eval reward, wall seconds). The
weights and the record are rewritten at every evaluation, so a run cut short keeps its latest
policy; ``--max-wall-s`` ends a run cleanly at the first evaluation past that wall time, and
``--init-from DIR`` starts from an earlier run's weights (its step count and wall time are
added to the record). The task and
its reward terms are documented in ``mjx_env/policy.py``. Evaluate with
``experiments/eval_go1_policy.py``.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import time
from pathlib import Path

import numpy as np

PRESETS = {
    # one GPU: ~100 M env steps
    "gpu": dict(
        num_timesteps=100_000_000,
        num_envs=8192,
        batch_size=256,
        num_minibatches=32,
        unroll_length=20,
        num_updates_per_batch=4,
        num_evals=12,
        num_eval_envs=256,
        learning_rate=3e-4,
        entropy_cost=1e-2,
        discounting=0.97,
        episode_length=1000,
        reward_scaling=1.0,
        hidden=(128, 128, 128, 128),
    ),
    # a CPU smoke run (seconds of training; tests)
    "tiny": dict(
        num_timesteps=160,
        num_envs=4,
        batch_size=4,
        num_minibatches=2,
        unroll_length=5,
        num_updates_per_batch=1,
        num_evals=2,
        num_eval_envs=4,
        learning_rate=3e-4,
        entropy_cost=1e-2,
        discounting=0.97,
        episode_length=20,
        reward_scaling=1.0,
        hidden=(16, 16),
    ),
}


def _jax_compat():
    """brax 0.14.2 (the newest on PyPI) still calls ``jax.device_put_replicated``, which jax
    0.10 removed; give it the documented drop-in (stack one copy per device, shard the stack)."""
    import jax
    import jax.numpy as jnp
    from jax.sharding import Mesh, NamedSharding, PartitionSpec

    def device_put_replicated(x, devices):
        devices = list(devices)
        sharding = NamedSharding(Mesh(np.array(devices), ("d",)), PartitionSpec("d"))
        stack = lambda a: jnp.stack([jnp.asarray(a)] * len(devices))
        return jax.device_put(jax.tree.map(stack, x), sharding)

    try:
        jax.device_put_replicated  # noqa: B018
    except AttributeError:
        jax.device_put_replicated = device_put_replicated


class _WallLimit(Exception):
    """Raised from Brax's per-evaluation callback to end a run at ``--max-wall-s``."""


def train(
    preset: dict,
    out: Path,
    seed: int = 0,
    max_wall_s: float | None = None,
    init_from: Path | None = None,
) -> dict:
    _jax_compat()
    import jax
    from brax.io import model as brax_model
    from brax.training.agents.ppo import networks as ppo_networks
    from brax.training.agents.ppo import train as ppo

    from mjx_env.policy import JoystickConfig, make_env

    out.mkdir(parents=True, exist_ok=True)
    p = dict(preset)
    hidden = tuple(p.pop("hidden"))
    prior = {"steps": 0, "wall_s": 0.0, "runs": []}
    restore = None
    if init_from is not None:
        rec0 = json.loads((Path(init_from) / "config.json").read_text())
        if tuple(rec0["ppo"]["hidden"]) != hidden:
            raise ValueError(
                f"init_from: {init_from} has hidden layers {rec0['ppo']['hidden']}, "
                f"this preset {list(hidden)}"
            )
        restore = brax_model.load_params(str(Path(init_from) / "params.pkl"))
        prior = {
            "steps": rec0.get("steps_total", rec0.get("steps", 0)),
            "wall_s": rec0.get("wall_s_total", rec0.get("wall_s", 0.0)),
            "runs": rec0.get("runs", []),
        }
    env = make_env(JoystickConfig())
    eval_env = make_env(JoystickConfig())
    log = (out / "progress.jsonl").open("w")
    t0 = time.perf_counter()
    done = {"steps": 0}

    def record(steps: int) -> dict:
        wall = time.perf_counter() - t0
        run = {"steps": steps, "wall_s": wall, "init_from": str(init_from) if init_from else None}
        return {
            "task": dataclasses.asdict(JoystickConfig()),
            "ppo": {**p, "hidden": list(hidden)},
            "seed": seed,
            "steps": steps,
            "wall_s": wall,
            "steps_total": prior["steps"] + steps,
            "wall_s_total": prior["wall_s"] + wall,
            "runs": [*prior["runs"], run],
            "devices": [d.device_kind for d in jax.devices()],
            "jax": jax.__version__,
        }

    def save(steps, make_policy, params):
        del make_policy
        done["steps"] = int(steps)
        brax_model.save_params(str(out / "params.pkl"), params)
        (out / "config.json").write_text(json.dumps(record(int(steps)), indent=1) + "\n")
        if max_wall_s is not None and steps > 0 and time.perf_counter() - t0 > max_wall_s:
            raise _WallLimit

    def progress(steps, metrics):
        rec = {
            "steps": int(steps),
            "eval_reward": float(metrics.get("eval/episode_reward", float("nan"))),
            "wall_s": time.perf_counter() - t0,
        }
        log.write(json.dumps(rec) + "\n")
        log.flush()
        print(
            f"steps {rec['steps']:>11,d}  eval reward {rec['eval_reward']:9.3f}  "
            f"{rec['wall_s']:7.1f} s",
            flush=True,
        )

    factory = lambda *a, **k: ppo_networks.make_ppo_networks(
        *a, **k, policy_hidden_layer_sizes=hidden, value_hidden_layer_sizes=hidden
    )
    try:  # save() runs after every evaluation, the last one included, so nothing is left
        ppo.train(
            environment=env,
            eval_env=eval_env,
            normalize_observations=True,
            action_repeat=1,
            seed=seed,
            network_factory=factory,
            progress_fn=progress,
            policy_params_fn=save,
            restore_params=restore,
            **p,
        )
    except _WallLimit:
        print(f"--max-wall-s {max_wall_s:.0f} reached after {done['steps']:,d} steps", flush=True)
    finally:
        log.close()
    return json.loads((out / "config.json").read_text())


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--preset", default="gpu", choices=sorted(PRESETS))
    ap.add_argument("--num-timesteps", type=int, help="override the preset's env steps")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--out", default="out/go1_policy")
    ap.add_argument(
        "--max-wall-s", type=float, help="end at the first evaluation past this many seconds"
    )
    ap.add_argument("--init-from", help="start from this earlier run's folder (same preset)")
    args = ap.parse_args(argv)
    preset = dict(PRESETS[args.preset])
    if args.num_timesteps:
        preset["num_timesteps"] = args.num_timesteps
    init = Path(args.init_from) if args.init_from else None
    rec = train(preset, Path(args.out), args.seed, args.max_wall_s, init)
    print(
        f"trained {rec['steps']:,d} steps in {rec['wall_s']:.0f} s "
        f"({rec['steps_total']:,d} in all) -> {args.out}"
    )


if __name__ == "__main__":
    main()
