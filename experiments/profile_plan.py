"""Where a batch planning call's time goes: each part of ``Planner.plan`` timed alone.

    python experiments/profile_plan.py --checkpoint checkpoints/dipper_wave_fast100 \
        --batch 4096 --steps 2 --out out/profile_plan.json

On the same held-out problems as ``bench_quality.py`` (``make_problems(seed=1000000)``, repeated
to the batch, inputs on the device), each part jitted alone and timed as the median of
synchronised calls after a compile: the scoring masks computed on the device, the guidance's
cost maps, the encoder with its local head and wavefront (as the sampler calls it), the same
with one wavefront sweep (the encoder's own cost; also with GEMM convolutions and in bfloat16),
the wavefront alone on the encoder's costs
(with the planner's early stop, without, and as one Pallas kernel a map), and the whole plan
with the checkpoint's guidance, without, and with the Pallas wavefront. The JSON's ``checks``
compare the Pallas wavefront's fields and plans with XLA's. Prints a table (ms a call, us a map)
and writes the JSON and a bar chart beside it (``--report JSON`` redraws the chart). Meaningful
on a GPU; a CPU run (``--batch 8``) checks that it runs.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np
from common import add_common_args, add_exec_args, exec_config, median_time, run_info


def parts(planner, imgs, st, go, steps: int, ex) -> dict:
    """(name -> a no-argument function returning device arrays: each part of the plan alone;
    checks, a dict the functions of the third item fill: the Pallas wavefront's fields and
    plans against XLA's)."""
    from functools import partial

    import jax
    import jax.numpy as jnp

    from dippest_jax.diffusion.guidance import obstacle_cost
    from dippest_jax.diffusion.sampler import with_exec_dtype
    from dippest_jax.model.api import encode_problem, pixels_to_net
    from dippest_jax.model.networks import wavefront
    from dippest_jax.planning.planner import prepare_images
    from dippest_jax.planning.validity import default_free_masks

    cfg, g = planner.cfg, planner.guidance
    exr = ex.resolve(n_envs=imgs.shape[0])
    hw = imgs.shape[1:3]

    def encoder(pl, x=exr):
        c = with_exec_dtype(pl.cfg, x)

        @jax.jit
        def run(imgs, st, go):
            img = prepare_images(pl.cfg, imgs)
            s, e = pixels_to_net(pl.cfg, st, hw), pixels_to_net(pl.cfg, go, hw)
            return encode_problem(c, pl.params, img, s, e, x.encoder_conv, with_fields=True,
                                  with_costs=True, wave_check=x.wave_check,
                                  wave_impl=x.wave_impl)  # fmt: skip

        return run

    out, checks, checks_to_run = {}, {}, []
    masks = jax.jit(partial(default_free_masks, cfg))
    out["scoring masks"] = lambda: masks(imgs, st, go)
    free = masks(imgs, st, go)
    if g.on:
        ref = max(cfg.layout.image_size)
        cost_fn = jax.jit(jax.vmap(lambda f: obstacle_cost(f, g.sigmas, ref)))
        out["guidance cost maps"] = lambda: cost_fn(free)
    enc = encoder(planner)
    out["encoder, head and wavefront"] = lambda: enc(imgs, st, go)
    if cfg.local is not None and cfg.local.propagate:
        one = encoder(planner.at_size(max(cfg.layout.image_size), propagate=1))
        out["encoder and head (1 sweep)"] = lambda: one(imgs, st, go)
        p1 = planner.at_size(max(cfg.layout.image_size), propagate=1)
        for label, x in (
            ("GEMM convolutions", exr.replace(encoder_conv="matmul")),
            ("bfloat16", exr.replace(dtype="bfloat16")),
        ):
            if x != exr:
                e1 = encoder(p1, x)
                out[f"encoder and head (1 sweep), {label}"] = lambda e1=e1: e1(imgs, st, go)
        *_, (cost, seeds) = enc(imgs, st, go)
        n = cfg.local.propagate
        for impl, check in [("xla", c) for c in sorted({exr.wave_check, 0}, reverse=True)] + [
            ("pallas", 0)
        ]:
            w = jax.jit(partial(wavefront, sweeps=n, check=check, impl=impl))
            name = f"wavefront alone, {n} sweeps, " + (
                "Pallas" if impl == "pallas" else f"check {check}"
            )
            out[name] = lambda w=w: w(cost, seeds)
        if jax.default_backend() == "gpu":  # the kernel's launch: warps a program
            from dippest_jax.model.networks import FIELD_BIG, _wave_steps
            from dippest_jax.model.wave_pallas import wave_sweeps

            steps_ = jax.jit(_wave_steps)(cost)
            variants = [(nw, {}, "") for nw in (4, 8, 16, 32)] + [
                (16, dict(early_stop=False), ", every sweep"),
                (16, dict(hold_steps=False), ", steps loaded"),
                (16, dict(parts=2), ", two lane parts"),
            ]
            for nw, kw_, label in variants:
                k = jax.jit(partial(wave_sweeps, sweeps=n, big=FIELD_BIG, warps=nw, **kw_))
                out[f"the Pallas sweeps alone, {nw} warps{label}"] = lambda k=k: k(steps_, seeds)

        def check_fields():
            want = jax.jit(partial(wavefront, sweeps=n, check=exr.wave_check))(cost, seeds)
            got = jax.jit(partial(wavefront, sweeps=n, impl="pallas"))(cost, seeds)
            checks["pallas_wavefront_max_abs_diff"] = float(jnp.max(jnp.abs(want - got)))
            checks["pallas_wavefront_equal"] = bool(jnp.all(want == got))

        checks_to_run.append(check_fields)
    kw = dict(steps=steps, exec=ex)
    if g.on:
        out[f"plan, DDIM-{steps}, guided"] = lambda: (
            planner.plan(imgs, st, go, jax.random.key(1), **kw).paths
        )
    out[f"plan, DDIM-{steps}, unguided"] = lambda: (
        planner.plan(imgs, st, go, jax.random.key(1), guidance=0.0, **kw).paths
    )
    if cfg.local is not None and cfg.local.propagate:  # the plan with the other wavefront
        other = "xla" if ex.resolve().wave_impl == "pallas" else "pallas"
        kp = dict(steps=steps, exec=ex.replace(wave_impl=other))
        label = "Pallas" if other == "pallas" else "XLA"
        name = f"plan, DDIM-{steps}, {'guided' if g.on else 'unguided'}, {label} wavefront"
        out[name] = lambda: planner.plan(imgs, st, go, jax.random.key(1), **kp).paths

        def check_plans():
            a = planner.plan(imgs, st, go, jax.random.key(1), **kw).paths
            b = planner.plan(imgs, st, go, jax.random.key(1), **kp).paths
            checks["pallas_plan_max_abs_diff_px"] = float(jnp.max(jnp.abs(a - b)))

        checks_to_run.append(check_plans)
    return out, checks, checks_to_run


def profile_png(info: dict, rows: list[dict], path, target_us: float = 10.0) -> None:
    """A horizontal bar a part (us a map), the speed-up kit's target as a dashed line, as PNG."""
    import cv2

    rows = [r for r in rows if "us_per_map" in r]
    if not rows:
        return
    w, lh, x0 = 900, 26, 330
    h = 70 + lh * len(rows) + 30
    img = np.full((h, w, 3), 255, np.uint8)
    font = cv2.FONT_HERSHEY_SIMPLEX
    top = max(target_us * 1.2, max(r["us_per_map"] for r in rows) * 1.1)
    px = lambda v: int(x0 + (w - x0 - 40) * v / top)
    title = f"{Path(info.get('checkpoint') or '').name}, batch {info.get('batch')}: us a map"
    sub = f"{info.get('device')}, jax {info.get('jax')}, {info.get('date')}"
    cv2.putText(img, title, (10, 24), font, 0.6, (0, 0, 0), 1, cv2.LINE_AA)
    cv2.putText(img, sub, (10, 46), font, 0.45, (90, 90, 90), 1, cv2.LINE_AA)
    for i, r in enumerate(rows):
        y = 64 + i * lh
        colour = (60, 60, 200) if r["part"].startswith("plan") else (200, 120, 40)
        cv2.rectangle(img, (x0, y), (px(r["us_per_map"]), y + lh - 8), colour, -1)
        cv2.putText(img, r["part"][:44], (10, y + 13), font, 0.42, (0, 0, 0), 1, cv2.LINE_AA)
        cv2.putText(img, f"{r['us_per_map']:.1f}", (px(r["us_per_map"]) + 6, y + 13), font,
                    0.42, (0, 0, 0), 1, cv2.LINE_AA)  # fmt: skip
    xt = px(target_us)
    for y in range(58, h - 30, 8):
        cv2.line(img, (xt, y), (xt, y + 4), (0, 0, 0), 1)
    cv2.putText(img, f"target {target_us:g} us", (xt - 40, h - 12), font, 0.42, (0, 0, 0), 1,
                cv2.LINE_AA)  # fmt: skip
    cv2.imwrite(str(path), img)


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    add_common_args(p, "out/profile_plan.json", reps=10)
    p.add_argument("--batch", type=int, default=4096, help="maps a call")
    p.add_argument("--steps", type=int, default=2, help="DDIM steps of the whole plan")
    p.add_argument("--n", type=int, default=200, help="held-out problems, repeated to the batch")
    p.add_argument("--report", help="draw the PNG of this JSON (beside it) and stop")
    add_exec_args(p)
    args = p.parse_args(argv)
    if args.report:
        run = json.loads(Path(args.report).read_text())
        profile_png(run["info"], run["rows"], Path(args.report).with_suffix(".png"))
        print(f"-> {Path(args.report).with_suffix('.png')}")
        return
    if args.batch < 1 or args.steps < 1:
        p.error(f"--batch and --steps: expected >= 1, got {args.batch} and {args.steps}")
    import jax

    from dippest_jax.planning.planner import load_planner
    from dippest_jax.training.data import make_problems, to_rgb

    ex = exec_config(args)
    planner = load_planner(args.checkpoint)
    pr = make_problems(10**6, args.n)
    idx = np.arange(args.batch) % args.n
    imgs, st, go = jax.device_put(
        (np.stack([to_rgb(f) for f in pr["free"][idx]]), pr["start"][idx], pr["goal"][idx])
    )
    info = run_info(planner.source, batch=args.batch, steps=args.steps)
    rows, t0 = [], time.perf_counter()
    fns, checks, checks_to_run = parts(planner, imgs, st, go, args.steps, ex)
    info["checks"] = checks
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    # the Pallas parts and the checks last, the JSON written after each part: a kernel that
    # takes the process down leaves the XLA rows
    order = sorted(fns, key=lambda name: "Pallas" in name)
    for name in order:
        fn = fns[name]
        if time.perf_counter() - t0 > args.budget:
            print("budget reached; stopping", flush=True)
            break
        try:
            s = median_time(fn, args.reps)
        except Exception as e:
            print(f"{name}: failed: {repr(e)[:800]}", flush=True)
            rows.append(dict(part=name, error=repr(e)[:800]))
            continue
        rows.append(dict(part=name, ms=s * 1e3, us_per_map=s * 1e6 / args.batch))
        print(f"{name:44s} {s * 1e3:9.2f} ms {s * 1e6 / args.batch:8.2f} us a map", flush=True)
        Path(args.out).write_text(json.dumps({"info": info, "rows": rows}, indent=1))
    for fn in checks_to_run:
        try:
            fn()
        except Exception as e:  # a kernel that does not compile: the other parts still ran
            checks.setdefault("errors", []).append(repr(e)[:800])
    print("checks:", json.dumps(checks), flush=True)
    Path(args.out).write_text(json.dumps({"info": info, "rows": rows}, indent=1))
    profile_png(info, rows, Path(args.out).with_suffix(".png"))
    print(f"\nCard: {info['device']}; jax {info['jax']}; {info['date']}; {planner.source}, "
          f"batch {args.batch}\n\n| part | ms a call | us a map |\n|---|---:|---:|")  # fmt: skip
    for r in rows:
        if "error" in r:
            print(f"| {r['part']} | failed | |")
        else:
            print(f"| {r['part']} | {r['ms']:.2f} | {r['us_per_map']:.2f} |")


if __name__ == "__main__":
    main()
