"""Inference benchmark: full DiPPeR planning calls in JAX vs the same network in torch.

    python experiments/bench_inference.py --framework jax   --out out/bench_jax.json
    python experiments/bench_inference.py --framework torch --out out/bench_torch.json
    python experiments/bench_inference.py --report out/bench_jax.json out/bench_torch.json \
        --md docs/benchmarks_inference.md

A "plan" is one problem: encode the image once, then ``steps`` U-Net evaluations and scheduler
updates on a [T=64, 2] path. JAX runs ``dippest_jax.diffusion.sampler.make_sample_fn`` (one jitted
call: lax.scan over steps, vmapped over problems); torch runs
``dippest_jax.io.torch_reference.TorchSampler`` (a Python loop over steps, eager or with the U-Net
under ``torch.compile``). Both use the same weights (``init_params(cfg, key(0))``, exported with
``dippest_jax.io.convert.to_state_dict``). Timing: compile/first call reported separately, then
warm-up and the median of repeats, each synchronised (``jax.block_until_ready`` /
``torch.cuda.synchronize``). FLOPs per plan come from XLA's cost analysis of one encoder call plus
``steps`` U-Net calls (no loops in either, so the counts are exact); MFU is against a measured bf16
matmul peak on the same card. "float32" means each framework's default float32 path with TF32
tensor cores enabled for convolutions and matmuls in both (torch: ``allow_tf32 = True``; XLA's
default precision on Hopper). Each run stops starting new cases after ``--budget`` seconds and
writes what it has.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import time
from pathlib import Path

from common import add_exec_args, exec_config

CONFIGS = {
    # the paper's network: ResNet-18 (GroupNorm) + ConditionalUnet1D(256, 512, 1024), kernel 5
    "dipper": dict(width=64, down_dims=(256, 512, 1024), kernel_size=5, step_embed_dim=256),
    # a smaller network of the size we train
    "small": dict(width=32, down_dims=(64, 128, 256), kernel_size=5, step_embed_dim=64),
    # the map-reading local design (per-waypoint local map features, floor-relative input):
    # the model of experiments/configs/dipper_local.json (JAX only)
    "local": None,
}
LOCAL_CONFIG = Path(__file__).parent / "configs" / "dipper_local.json"


def model_config(cname: str, dtype: str = "float32"):
    """The ModelConfig of benchmark network ``cname``."""
    from dippest_jax import model as M

    if CONFIGS[cname] is None:
        from dippest_jax.training.train import TrainConfig

        tc = TrainConfig.from_dict(json.loads(LOCAL_CONFIG.read_text()))
        return tc.model_config().replace(compute_dtype=dtype)
    return M.make_config(**CONFIGS[cname], compute_dtype=dtype)


SCHEDULERS = {
    "ddpm100": ("ddpm", 100),
    "ddim5": ("ddim", 5),
    "ddim10": ("ddim", 10),
    "ddim25": ("ddim", 25),
}
HORIZON = 64


def cases(args):
    """(config, scheduler, dtype, batch) in priority order, so a budget cut keeps the targets."""
    out = []
    add = lambda *c: out.append(c) if c not in out else None
    for b in (1, 1024):  # the targets first
        for s in ("ddpm100", "ddim10"):
            add("dipper", s, "float32", b)
    for b in args.batches:
        for s in ("ddim10", "ddpm100"):
            add("dipper", s, "float32", b)
    for s in ("ddim5", "ddim25"):
        for b in (1, 1024):
            add("dipper", s, "float32", b)
    for b in (1, 1024, 4096):
        for s in ("ddim10", "ddpm100"):
            add("dipper", s, "bfloat16", b)
    for b in args.batches:
        for s in ("ddim10", "ddpm100"):
            add("small", s, "float32", b)
    for b in (1, 1024):
        add("small", "ddim10", "bfloat16", b)
    for b in (1, 1024):  # beside "small", the size of the shipped checkpoints
        for s in ("ddim10", "ddpm100"):
            add("local", s, "float32", b)
    if args.cases:
        want = [tuple(c.split(":")) for c in args.cases.split(",")]
        return [(c, s, d, int(b)) for c, s, d, b in want]
    return [c for c in out if c[0] in args.configs and c[3] in args.batches]


def repeats_for(seconds: float) -> int:
    return int(min(50, max(3, 2.0 / max(seconds, 1e-4))))


def _problem(np, b, size=100, seed=0):
    rng = np.random.default_rng(seed)
    img = rng.uniform(size=(b, size, size, 3)).astype(np.float32)
    s = rng.uniform(-1, 1, (b, 2)).astype(np.float32)
    g = rng.uniform(-1, 1, (b, 2)).astype(np.float32)
    return img, s, g


def run_jax(args) -> dict:
    import jax
    import jax.numpy as jnp
    import numpy as np

    from dippest_jax import model as M
    from dippest_jax.diffusion.sampler import SamplerConfig, make_sample_fn

    dev = jax.devices()[0]
    info = {
        "framework": "jax",
        "jax": jax.__version__,
        "device": dev.device_kind,
        "platform": dev.platform,
        "python": platform.python_version(),
    }
    # measured bf16 matmul peak
    n = 8192 if dev.platform == "gpu" else 1024
    a = jax.random.normal(jax.random.key(1), (n, n), jnp.bfloat16)
    mm = jax.jit(lambda x, y: x @ y)
    mm(a, a).block_until_ready()
    ts = []
    for _ in range(10):
        t0 = time.perf_counter()
        mm(a, a).block_until_ready()
        ts.append(time.perf_counter() - t0)
    info["bf16_matmul_tflops"] = 2 * n**3 / statistics.median(ts) / 1e12
    print(
        f"device {info['device']}: bf16 matmul {info['bf16_matmul_tflops']:.0f} TFLOP/s", flush=True
    )

    params_by_cfg, flops_cache, rows = {}, {}, []
    t_start = time.perf_counter()
    for cname, sname, dtype, b in cases(args):
        if time.perf_counter() - t_start > args.budget:
            print("budget reached; stopping", flush=True)
            break
        cfg = model_config(cname, dtype)
        if cname not in params_by_cfg:
            params_by_cfg[cname] = M.init_params(cfg, jax.random.key(0))
        params = params_by_cfg[cname]
        kind, steps = SCHEDULERS[sname]
        scfg = SamplerConfig(kind, steps=steps, horizon=HORIZON, exec=exec_config(args))
        fn = make_sample_fn(cfg, scfg)
        img, s, g = (jnp.asarray(x) for x in _problem(np, b))
        keys = jax.random.split(jax.random.key(0), b)
        t0 = time.perf_counter()
        try:
            compiled = fn.jitted.lower(params, img, s, g, keys).compile()
            t_compile = time.perf_counter() - t0
            t0 = time.perf_counter()
            jax.block_until_ready(compiled(params, img, s, g, keys))
        except Exception as e:  # e.g. out of device memory at the largest batch: record, go on
            msg = f"{type(e).__name__}: {str(e).splitlines()[0][:200]}"
            print(f"jax {cname} {sname} {dtype} B={b}: failed ({msg})", flush=True)
            info.setdefault("failed", []).append(dict(case=[cname, sname, dtype, b], error=msg))
            continue
        t_first = time.perf_counter() - t0
        reps = repeats_for(t_first)
        times = []
        for r in range(reps):
            kr = jax.random.split(jax.random.key(r + 1), b)
            t0 = time.perf_counter()
            jax.block_until_ready(compiled(params, img, s, g, kr))
            times.append(time.perf_counter() - t0)
        med = statistics.median(times)
        key = (cname, dtype, b)
        if key not in flops_cache:
            flops_cache[key] = _jax_flops(cfg, params, b, jnp, jax, M)
        f_enc, f_unet = flops_cache[key]
        flops = (f_enc + steps * f_unet) / b
        row = dict(
            config=cname,
            scheduler=sname,
            dtype=dtype,
            batch=b,
            framework="jax",
            variant=_variant(args),
            conv_impl=exec_config(args).resolve(rows=b * HORIZON, n_envs=b).conv,
            compile_s=t_compile,
            median_ms=med * 1e3,
            plans_per_s=b / med,
            gflops_per_plan=flops / 1e9,
            reps=reps,
            mfu=flops * b / med / (info["bf16_matmul_tflops"] * 1e12),
        )
        rows.append(row)
        print(
            f"jax {cname:6s} {sname:7s} {dtype:8s} B={b:5d}: {med * 1e3:9.2f} ms  "
            f"{b / med:10.0f} plans/s  compile {t_compile:5.1f} s  MFU {row['mfu']:.3f}",
            flush=True,
        )
        _write(args.out, info, rows)
    return {"info": info, "rows": rows}


def _variant(args) -> str:
    """The run's execution choices away from the defaults ("" = the defaults)."""
    v = []
    if args.film_in_loop:
        v.append("film-in-loop")
    if args.conv != "auto":
        v.append(f"conv-{args.conv}")
    if args.unroll != 1:
        v.append(f"unroll-{args.unroll}")
    if args.kernels:
        v.append(f"kernels-{args.kernels}")
    if args.no_fused_tail:
        v.append("no-fused-tail")
    if os.environ.get("XLA_FLAGS"):
        v.append(f"XLA_FLAGS='{os.environ['XLA_FLAGS']}'")
    return "+".join(v)


def _jax_flops(cfg, params, b, jnp, jax, M):
    """(encoder, one U-Net call) FLOPs at batch b, from XLA's cost analysis of the lowered
    (pre-optimisation) HLO: on GPU the compiled module hides convolutions inside cuDNN custom
    calls, which cost analysis does not count, so the compiled count would be far too low."""
    img = jax.ShapeDtypeStruct((b, 100, 100, 3), jnp.float32)
    pt = jax.ShapeDtypeStruct((b, 2), jnp.float32)
    enc = jax.jit(lambda p, i, s, g: M.encode_problem(cfg, p, i, s, g)).lower(params, img, pt, pt)
    x = jax.ShapeDtypeStruct((b, HORIZON, 2), jnp.float32)
    k = jax.ShapeDtypeStruct((b,), jnp.int32)
    c = jax.ShapeDtypeStruct((b, cfg.unet.global_cond_dim), jnp.float32)
    if cfg.unet.local_dim:  # the gather of the local features counts with the U-Net call
        h, w = cfg.layout.image_size
        fmap = jax.ShapeDtypeStruct(
            (b, h // cfg.local.stride, w // cfg.local.stride, cfg.local.channels), jnp.float32
        )

        def unet(p, x, k, c, fmap):
            local = M.local_features(cfg, fmap, x)
            return M.predict_noise_from_cond(cfg, p, x, k, c, local)

        un = jax.jit(unet).lower(params, x, k, c, fmap)
    else:
        un = jax.jit(lambda p, x, k, c: M.predict_noise_from_cond(cfg, p, x, k, c))
        un = un.lower(params, x, k, c)
    get = lambda low: float((low.cost_analysis() or {}).get("flops", float("nan")))
    return get(enc), get(un)


def flops_per_plan(cname: str, sname: str) -> float:
    """FLOPs of one plan (encoder + steps U-Net calls), counted on shapes alone."""
    import jax
    import jax.numpy as jnp

    from dippest_jax import model as M

    cfg = model_config(cname)
    params = jax.eval_shape(lambda: M.init_params(cfg, jax.random.key(0)))
    f_enc, f_unet = _jax_flops(cfg, params, 1, jnp, jax, M)
    return f_enc + SCHEDULERS[sname][1] * f_unet


def run_torch(args) -> dict:
    import jax
    import numpy as np
    import torch

    from dippest_jax import model as M
    from dippest_jax.diffusion.sampler import SamplerConfig, make_sampler_scheduler
    from dippest_jax.io.convert import to_state_dict
    from dippest_jax.io.torch_reference import TorchSampler, make_torch_model

    torch.backends.cuda.matmul.allow_tf32 = True
    torch.backends.cudnn.allow_tf32 = True
    dev = torch.device("cuda" if torch.cuda.is_available() else "cpu")
    info = {
        "framework": "torch",
        "torch": torch.__version__,
        "python": platform.python_version(),
        "device": torch.cuda.get_device_name() if dev.type == "cuda" else "cpu",
    }
    sync = torch.cuda.synchronize if dev.type == "cuda" else (lambda: None)
    models, rows = {}, []
    t_start = time.perf_counter()
    for cname, sname, dtype, b in cases(args):
        for mode in args.torch_modes:
            if time.perf_counter() - t_start > args.budget:
                print("budget reached; stopping", flush=True)
                _write(args.out, info, rows)
                return {"info": info, "rows": rows}
            if mode == "compile" and (b not in (1, 1024) or sname not in ("ddpm100", "ddim10")):
                continue
            cfg = M.make_config(**CONFIGS[cname])
            if cname not in models:
                with jax.default_device(jax.devices("cpu")[0]):
                    params = M.init_params(cfg, jax.random.key(0))
                tm = make_torch_model(cfg)
                tm.load_state_dict({k: torch.tensor(v) for k, v in to_state_dict(params).items()})
                models[cname] = tm.to(dev).eval()
            tm = models[cname]
            kind, steps = SCHEDULERS[sname]
            sched = make_sampler_scheduler(SamplerConfig(kind, steps=steps, horizon=HORIZON))
            unet = tm["noise_pred_net"]
            if mode == "compile":
                unet = torch.compile(unet)
            sampler = TorchSampler(tm, cfg, sched, kind, HORIZON, dev, unet_fn=unet)
            img, s, g = (torch.tensor(x, device=dev) for x in _problem(np, b))
            ctx = (
                torch.autocast("cuda", torch.bfloat16)
                if dtype == "bfloat16"
                else torch.autocast("cuda", enabled=False)
            )
            try:
                with ctx:
                    t0 = time.perf_counter()
                    sampler(img, s, g)
                    sync()
                    t_first = time.perf_counter() - t0
                    sampler(img, s, g)  # warm-up
                    sync()
                    t0 = time.perf_counter()
                    sampler(img, s, g)
                    sync()
                    one = time.perf_counter() - t0
                    times = []
                    for _ in range(repeats_for(one)):
                        t0 = time.perf_counter()
                        sampler(img, s, g)
                        sync()
                        times.append(time.perf_counter() - t0)
            except Exception as e:  # e.g. out of memory at the largest batch: record, go on
                msg = f"{type(e).__name__}: {str(e).splitlines()[0][:200]}"
                print(f"torch-{mode} {cname} {sname} {dtype} B={b}: failed ({msg})", flush=True)
                info.setdefault("failed", []).append(
                    dict(case=[cname, sname, dtype, b, mode], error=msg)
                )
                torch.cuda.empty_cache() if dev.type == "cuda" else None
                continue
            med = statistics.median(times)
            row = dict(
                config=cname,
                scheduler=sname,
                dtype=dtype,
                batch=b,
                framework=f"torch-{mode}",
                compile_s=t_first,
                median_ms=med * 1e3,
                plans_per_s=b / med,
                reps=len(times),
            )
            rows.append(row)
            print(
                f"torch-{mode:7s} {cname:6s} {sname:7s} {dtype:8s} B={b:5d}: {med * 1e3:9.2f} ms "
                f"{b / med:10.0f} plans/s  first call {t_first:5.1f} s",
                flush=True,
            )
            _write(args.out, info, rows)
    return {"info": info, "rows": rows}


def _write(path, info, rows):
    Path(path).parent.mkdir(parents=True, exist_ok=True)
    Path(path).write_text(json.dumps({"info": info, "rows": rows}, indent=1))


def _knobs(row: dict, info: dict) -> tuple[str, str]:
    """(convolutions, other knobs) of a JAX row. Rows since the size-aware "auto" record the
    convolutions they ran (``conv_impl``); older runs record the convolutions their default meant
    (``info["conv_default"]``; runs from before ``conv_impl="auto"`` existed meant "xla") and a
    ``conv-`` token when another was asked for. ``variant`` names the knobs that differed from
    the defaults."""
    toks = [t for t in row.get("variant", "").split("+") if t]
    conv = info.get("conv_default", "xla")
    for t in toks:
        if t.startswith("conv-"):
            conv = t[len("conv-") :]
    conv = row.get("conv_impl", conv)
    return conv, "+".join(t for t in toks if not t.startswith("conv-"))


def _gpu_default_conv(batch: int) -> str:
    """The convolutions ``ExecConfig(conv="auto")`` picks on a GPU for a benchmark case."""
    from dippest_jax.exec import ExecConfig

    return ExecConfig().resolve(rows=batch * HORIZON, n_envs=batch, backend="gpu").conv


def report(paths, md_path=None, default_conv="auto") -> str:
    """Merge runs (later files win for the same case) into the markdown tables of
    docs/benchmarks.md: JAX with GEMM (matmul) and with XLA's cuDNN (xla) convolutions as two
    columns, torch alongside, ratios against ``default_conv`` ("auto": what the sampler picks
    on a GPU for the case's batch); then the other knobs."""
    runs = [json.loads(Path(p).read_text()) for p in paths]
    main_rows, knob_rows, torch_rows = {}, [], {}
    infos = {}
    for run in runs:
        info = run["info"]
        infos.setdefault(info["framework"], []).append(info)
        for r in run["rows"]:
            k = (r["config"], r["scheduler"], r["dtype"], r["batch"])
            if r["framework"] != "jax":
                torch_rows[(*k, r["framework"])] = r
                continue
            conv, other = _knobs(r, info)
            if other:
                knob_rows.append((k, conv, other, r))
            else:
                main_rows[(k, conv)] = r
    devices = sorted({i.get("device", "?") for fw in infos.values() for i in fw})
    versions = sorted({f"jax {i['jax']}" for i in infos.get("jax", []) if "jax" in i})
    versions += sorted({f"torch {i['torch']}" for i in infos.get("torch", []) if "torch" in i})
    peaks = [i["bf16_matmul_tflops"] for i in infos.get("jax", []) if "bf16_matmul_tflops" in i]
    peak = statistics.median(peaks) * 1e12 if peaks else float("nan")
    lines = [
        f"Card(s): {', '.join(devices)}; {', '.join(versions)}; measured bf16 matmul peak "
        f"{peak / 1e12:.0f} TFLOP/s (median of {len(peaks)} runs). T = {HORIZON}. Latency = "
        "median of repeats of one full planning call. JAX columns: GEMM convolutions (matmul) "
        "and XLA's cuDNN convolutions (xla); plans/s, compile, MFU and the ratios use the "
        + (
            "convolutions the sampler's default (conv_impl='auto') picks on a GPU for that batch"
            if default_conv == "auto"
            else f"{default_conv} row"
        )
        + " where measured, else the other (marked *).",
        "",
        "| config | scheduler | dtype | batch | JAX ms (matmul) | JAX ms (xla) "
        "| JAX plans/s | JAX compile s | GFLOP/plan | MFU | torch eager ms | torch.compile ms "
        "| JAX vs eager | JAX vs compile |",
        "|---|---|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|",
    ]
    flops = {}
    f = lambda x, fmt="{:.2f}": fmt.format(x) if x is not None else "-"
    cases_seen = sorted({k for k, _ in main_rows}, key=lambda k: _case_order(k))
    for k in cases_seen:
        m, x = main_rows.get((k, "matmul")), main_rows.get((k, "xla"))
        want = _gpu_default_conv(k[3]) if default_conv == "auto" else default_conv
        pick, other = (m, x) if want == "matmul" else (x, m)
        r, mark = (pick, "") if pick else (other, "*")
        if (k[0], k[1]) not in flops:
            flops[(k[0], k[1])] = flops_per_plan(k[0], k[1])
        fl = flops[(k[0], k[1])]
        mfu = fl * r["plans_per_s"] / peak
        e = torch_rows.get((*k, "torch-eager"))
        c = torch_rows.get((*k, "torch-compile"))
        lines.append(
            f"| {k[0]} | {k[1]} | {k[2]} | {k[3]} | {f(m and m['median_ms'])} "
            f"| {f(x and x['median_ms'])} | {r['plans_per_s']:.0f}{mark} "
            f"| {r['compile_s']:.1f}{mark} | {fl / 1e9:.2f} | {mfu:.3f}{mark} "
            f"| {f(e and e['median_ms'])} | {f(c and c['median_ms'])} "
            f"| {f(e and e['median_ms'] / r['median_ms'], '{:.1f}x')}{mark if e else ''} "
            f"| {f(c and c['median_ms'] / r['median_ms'], '{:.1f}x')}{mark if c else ''} |"
        )
    if knob_rows:
        lines += [
            "",
            "Other execution choices (same result up to rounding; `--film-in-loop`, "
            "`--unroll`, `--kernels`, XLA flags; rows before they were removed also measured "
            "GEMM upsampling and one-pass GroupNorm), "
            "against the same convolutions with the defaults:",
            "",
            "| config | scheduler | dtype | batch | convolutions | variant | ms | default ms |",
            "|---|---|---|---:|---|---|---:|---:|",
        ]
        for k, conv, other, r in knob_rows:
            d = main_rows.get((k, conv))
            lines.append(
                f"| {' | '.join(map(str, k))} | {conv} | {other} | {r['median_ms']:.2f} "
                f"| {f(d and d['median_ms'])} |"
            )
    text = "\n".join(lines) + "\n"
    if md_path:
        Path(md_path).write_text(text)
    return text


def _case_order(k):
    c, s, d, b = k
    return (c != "dipper", d != "float32", list(SCHEDULERS).index(s), b)


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    p.add_argument("--framework", choices=("jax", "torch"))
    p.add_argument("--out", default="out/bench_inference.json")
    p.add_argument("--configs", default="dipper,small")
    p.add_argument("--batches", default="1,8,64,512,1024,4096")
    p.add_argument("--torch-modes", default="eager,compile")
    p.add_argument("--budget", type=float, default=400.0, help="seconds before no new case starts")
    add_exec_args(p)
    p.add_argument(
        "--cases",
        default="",
        help="only these 'config:scheduler:dtype:batch' cases, comma-separated (default: all)",
    )
    p.add_argument("--report", nargs="+", help="merge JSON files into a markdown table")
    p.add_argument("--md", help="write the report table here")
    p.add_argument(
        "--report-default-conv",
        default="auto",
        choices=("auto", "xla", "matmul"),
        help="the convolutions the report's ratios use (auto: the sampler's GPU pick per batch)",
    )
    args = p.parse_args(argv)
    args.configs = args.configs.split(",")
    args.batches = [int(b) for b in args.batches.split(",")]
    args.torch_modes = args.torch_modes.split(",")
    if args.report:
        print(report(args.report, args.md, args.report_default_conv))
        return
    if args.framework is None:
        p.error("--framework or --report is required")
    os.environ.setdefault("XLA_PYTHON_CLIENT_PREALLOCATE", "false")
    (run_jax if args.framework == "jax" else run_torch)(args)


if __name__ == "__main__":
    main()
