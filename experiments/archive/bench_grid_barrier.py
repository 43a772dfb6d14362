"""Grid-barrier probe: what one device-wide barrier costs inside a Pallas (Triton) kernel, against
one kernel launch per stage, and whether programs see each other's stores after it.

The fused U-Net step (``dippest_jax.model.fused``) is ~39 kernels a step at one environment,
each a stage that needs every program of the stage before it. A persistent kernel would run the
stages in one launch and separate them by grid barriers instead. This measures the trade:

* ``barrier``: one kernel of P programs running N stages; at each stage every program reads a
  row that another program wrote at the stage before, writes its own row, then waits at a grid
  barrier (an atomic counter, polled). P must not exceed what the card runs at once (its SM
  count is the cap here), or the programs that wait would starve the ones they wait for.
* ``launch``: the same N stages as N kernels of P programs in one jitted function (what the
  fused step does today).

Every row also checks the values: after N stages every row holds N when no program read a
stale row. Needs a GPU (the Pallas interpreter runs programs one after another, so a barrier
would wait forever)::

    python experiments/bench_grid_barrier.py --programs 16,64,128 --stages 2000 \
        --out out/bench_grid_barrier.json
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
import time
from functools import partial
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

WIDTH = 128  # floats in a program's row (an activation tile's worth)


def barrier_kernel(cnt_ref, buf_ref, _cnt_out, buf_out, *, stages: int, p: int, poll: str):
    """``stages`` exchange stages, each ended by a grid barrier (buffers aliased in place)."""
    import jax
    import jax.numpy as jnp
    from jax.experimental import pallas as pl
    from jax.experimental.pallas import triton as pltriton

    del buf_ref, _cnt_out  # the aliased outputs are the same memory
    pid = pl.program_id(0)
    src = jax.lax.rem(pid + 1, p)

    def read_count():
        if poll == "atomic":
            return pltriton.atomic_add(cnt_ref, (0,), jnp.int32(0))
        return jnp.max(pltriton.load(cnt_ref.at[pl.ds(0, 16)], volatile=True))

    def stage(i, carry):
        rd = jax.lax.rem(i, 2)
        row = buf_out[rd, src, :]
        buf_out[1 - rd, pid, :] = row + 1.0
        pltriton.debug_barrier()  # every thread's store issued before the arrival
        pltriton.atomic_add(cnt_ref, (0,), jnp.int32(1))
        target = (i + 1) * p
        jax.lax.while_loop(lambda v: v < target, lambda _: read_count(), read_count())
        pltriton.debug_barrier()
        return carry

    jax.lax.fori_loop(0, stages, stage, jnp.int32(0))


def launch_kernel(buf_ref, o_ref, *, p: int):
    from jax.experimental import pallas as pl

    pid = pl.program_id(0)
    src = (pid + 1) % p
    o_ref[pl.ds(pid, 1), :] = buf_ref[pl.ds(src, 1), :] + 1.0


def make(kind: str, p: int, stages: int, poll: str):
    import jax
    import jax.numpy as jnp
    from jax.experimental import pallas as pl
    from jax.experimental.pallas import triton as pltriton

    if kind == "barrier":
        kern = partial(barrier_kernel, stages=stages, p=p, poll=poll)
        call = pl.pallas_call(
            kern,
            grid=(p,),
            out_shape=(
                jax.ShapeDtypeStruct((16,), jnp.int32),
                jax.ShapeDtypeStruct((2, p, WIDTH), jnp.float32),
            ),
            input_output_aliases={0: 0, 1: 1},
            compiler_params=pltriton.CompilerParams(num_warps=4, num_stages=1),
        )

        def run():
            cnt = jnp.zeros((16,), jnp.int32)
            buf = jnp.zeros((2, p, WIDTH), jnp.float32)
            return call(cnt, buf)[1][stages % 2]

    else:
        call = pl.pallas_call(
            partial(launch_kernel, p=p),
            grid=(p,),
            out_shape=jax.ShapeDtypeStruct((p, WIDTH), jnp.float32),
            compiler_params=pltriton.CompilerParams(num_warps=4, num_stages=1),
        )

        def run():
            buf = jnp.zeros((p, WIDTH), jnp.float32)
            for _ in range(stages):  # a straight chain, as the fused step's kernels are
                buf = call(buf)
            return buf

    return jax.jit(run)


def report(res: dict) -> None:
    print(
        f"Card: {res['device']} ({res['sms']} SMs); jax {res['jax']}; "
        f"rows of {res['width']} floats."
    )
    print()
    print("| stages as | programs | waiters poll with | stages | us / stage | values ok |")
    print("|---|---:|---|---:|---:|---|")
    for r in res["rows"]:
        kind = "kernels" if r["kind"] == "launch" else "grid barriers"
        poll = {"-": "-", "atomic": "atomic add of 0", "volatile": "volatile load"}[r["poll"]]
        print(
            f"| {kind} | {r['programs']} | {poll} | {r['stages']} | {r['us_per_stage']:.2f} "
            f"| {'yes' if r['values_ok'] else 'NO'} |"
        )


def main(argv=None):
    ap = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    ap.add_argument("--programs", default="16,64,128", help="comma-separated program counts P")
    ap.add_argument("--stages", type=int, default=2000, help="stages per barrier kernel")
    ap.add_argument("--launch-stages", type=int, default=200, help="stages (kernels) per chain")
    ap.add_argument("--poll", default="atomic,volatile", help="how waiters read the counter")
    ap.add_argument("--reps", type=int, default=20)
    ap.add_argument("--out", default="out/bench_grid_barrier.json")
    ap.add_argument("--report", help="print the table of this JSON file and stop")
    a = ap.parse_args(argv)
    if a.report:
        report(json.loads(Path(a.report).read_text()))
        return

    import jax
    import numpy as np

    if jax.default_backend() != "gpu":
        sys.exit(
            "bench_grid_barrier: needs a GPU (a grid barrier cannot run in Pallas' interpreter)"
        )
    dev = jax.devices()[0]
    sms = int(getattr(dev, "core_count", 0) or 0)
    progs = [int(x) for x in a.programs.split(",")]
    if sms and max(progs) > sms:
        sys.exit(f"--programs: at most the card's {sms} SMs at once, got {max(progs)}")
    cases = [("launch", p, a.launch_stages, "-") for p in progs]
    cases += [("barrier", p, a.stages, poll) for p in progs for poll in a.poll.split(",")]
    rows = []
    print(f"{dev.device_kind}, {sms} SMs")
    print(f"{'kind':<8} {'P':>4} {'poll':<9} {'stages':>6} {'us/stage':>9} {'values ok':>9}")
    for kind, p, n, poll in cases:
        f = make(kind, p, n, poll)
        t0 = time.perf_counter()
        out = np.asarray(jax.block_until_ready(f()))
        compile_s = time.perf_counter() - t0
        ok = bool(np.all(out == n))
        times = []
        for _ in range(a.reps):
            t0 = time.perf_counter()
            jax.block_until_ready(f())
            times.append(time.perf_counter() - t0)
        us = statistics.median(times) / n * 1e6
        row = dict(kind=kind, programs=p, poll=poll, stages=n, us_per_stage=us, values_ok=ok)
        row.update(compile_s=compile_s, min_value=float(out.min()), max_value=float(out.max()))
        rows.append(row)
        print(f"{kind:<8} {p:>4} {poll:<9} {n:>6} {us:>9.2f} {str(ok):>9}")
    res = dict(device=dev.device_kind, sms=sms, jax=jax.__version__, width=WIDTH, rows=rows)
    Path(a.out).parent.mkdir(parents=True, exist_ok=True)
    Path(a.out).write_text(json.dumps(res, indent=1))
    print(f"wrote {a.out}")


if __name__ == "__main__":
    main()
