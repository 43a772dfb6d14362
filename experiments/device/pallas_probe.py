"""Which Pallas-Triton constructs the wavefront kernel (dippest_jax.model.wave_pallas) can use on
a GPU, and what its variants cost: each probe runs in its own process (a crash ends only it)
and prints its return code and last lines.

    python experiments/device/pallas_probe.py [PROBE ...]     # default: every probe

add, gather, barrier, fori, while*, fori_cond: loop and memory forms on 256 lanes (a while loop
whose condition carries a block reduction crashed Triton on an H200, jax 0.11.2; while_where is
the form the kernel uses); wave8, wave50, wave50b: the kernel against XLA's sweeps; time_*: its
variants (warps, early stop, step costs held or loaded, lane parts) at 4,096 maps of 50x50."""

import subprocess
import sys
import textwrap

PRE = """
import jax, jax.numpy as jnp
from jax.experimental import pallas as pl
from jax.experimental.pallas import triton as plt
print(jax.__version__, jax.devices())
"""
PROBES = {
    "add": """
def k(x_ref, o_ref):
    o_ref[...] = x_ref[...] + 1.0
x = jnp.arange(256, dtype=jnp.float32)
print(pl.pallas_call(k, out_shape=jax.ShapeDtypeStruct((256,), jnp.float32))(x)[:4])
""",
    "gather": """
def k(x_ref, o_ref):
    i = jax.lax.broadcasted_iota(jnp.int32, (256,), 0)
    o_ref[i] = x_ref[(i * 7) % 256]
x = jnp.arange(256, dtype=jnp.float32)
print(pl.pallas_call(k, out_shape=jax.ShapeDtypeStruct((256,), jnp.float32))(x)[:4])
""",
    "barrier": """
def k(x_ref, o_ref):
    i = jax.lax.broadcasted_iota(jnp.int32, (256,), 0)
    o_ref[i] = x_ref[i]
    plt.debug_barrier()
    o_ref[i] = o_ref[(i + 1) % 256] + 1.0
x = jnp.arange(256, dtype=jnp.float32)
print(pl.pallas_call(k, out_shape=jax.ShapeDtypeStruct((256,), jnp.float32))(x)[:4])
""",
    "fori": """
def k(x_ref, o_ref):
    i = jax.lax.broadcasted_iota(jnp.int32, (256,), 0)
    o_ref[i] = x_ref[i]
    def body(_, v):
        plt.debug_barrier()
        w = jnp.minimum(v, o_ref[(i + 1) % 256] + 1.0)
        plt.debug_barrier()
        o_ref[i] = w
        return w
    jax.lax.fori_loop(0, 4, body, x_ref[i])
x = jnp.arange(256, dtype=jnp.float32)[::-1]
print(pl.pallas_call(k, out_shape=jax.ShapeDtypeStruct((256,), jnp.float32))(x)[:4])
""",
    "while": """
def k(x_ref, o_ref):
    i = jax.lax.broadcasted_iota(jnp.int32, (256,), 0)
    o_ref[i] = x_ref[i]
    def cond(s):
        return (s[0] < 300) & s[1]
    def body(s):
        n, _, v = s
        plt.debug_barrier()
        w = jnp.minimum(v, o_ref[(i + 1) % 256] + 1.0)
        plt.debug_barrier()
        o_ref[i] = w
        return n + 1, jnp.max((w < v).astype(jnp.int32)) > 0, w
    jax.lax.while_loop(cond, body, (jnp.int32(0), jnp.bool_(True), x_ref[i]))
x = jnp.arange(256, dtype=jnp.float32)[::-1]
print(pl.pallas_call(k, out_shape=jax.ShapeDtypeStruct((256,), jnp.float32))(x)[:4])
""",
}
WAVE = """
import numpy as np
from dippest_jax.model.networks import wavefront
from dippest_jax.model.wave_pallas import wave_sweeps
b, h, w = {b}, {h}, {w}
rng = np.random.default_rng(0)
cost = jnp.asarray(rng.uniform(0.1, 2.0, (b, h, w)).astype(np.float32))
seeds = jnp.asarray(rng.integers(0, min(h, w), (b, 2, 2)).astype(np.int32))
want = jax.jit(lambda c, s: wavefront(c, s, sweeps={n}))(cost, seeds)
got = jax.jit(lambda c, s: wavefront(c, s, sweeps={n}, impl="pallas"))(cost, seeds)
print("equal", bool(jnp.all(want == got)), float(jnp.max(jnp.abs(want - got))))
"""
PROBES["wave8"] = WAVE.format(b=2, h=8, w=8, n=32)
PROBES["wave50"] = WAVE.format(b=2, h=50, w=50, n=128)
PROBES["wave50b"] = WAVE.format(b=4096, h=50, w=50, n=128)

PROBES["while_count"] = """
def k(x_ref, o_ref):
    i = jax.lax.broadcasted_iota(jnp.int32, (256,), 0)
    o_ref[i] = x_ref[i]
    def body(s):
        n, v = s
        plt.debug_barrier()
        w = jnp.minimum(v, o_ref[(i + 1) % 256] + 1.0)
        plt.debug_barrier()
        o_ref[i] = w
        return n + 1, w
    jax.lax.while_loop(lambda s: s[0] < 300, body, (jnp.int32(0), x_ref[i]))
x = jnp.arange(256, dtype=jnp.float32)[::-1]
print(pl.pallas_call(k, out_shape=jax.ShapeDtypeStruct((256,), jnp.float32))(x)[:4])
"""
PROBES["fori_cond"] = """
def k(x_ref, o_ref):
    i = jax.lax.broadcasted_iota(jnp.int32, (256,), 0)
    o_ref[i] = x_ref[i]
    def sweep(v):
        plt.debug_barrier()
        w = jnp.minimum(v, o_ref[(i + 1) % 256] + 1.0)
        plt.debug_barrier()
        o_ref[i] = w
        return jnp.max((w < v).astype(jnp.int32)), w
    def body(_, s):
        ch, v = s
        return jax.lax.cond(ch > 0, sweep, lambda v: (jnp.int32(0), v), v)
    jax.lax.fori_loop(0, 300, body, (jnp.int32(1), x_ref[i]))
x = jnp.arange(256, dtype=jnp.float32)[::-1]
print(pl.pallas_call(k, out_shape=jax.ShapeDtypeStruct((256,), jnp.float32))(x)[:4])
"""
PROBES["while_sum"] = PROBES["while"].replace(
    "jnp.max((w < v).astype(jnp.int32)) > 0", "jnp.sum((w < v).astype(jnp.int32)) > 0"
)
PROBES["while_i32"] = """
def k(x_ref, o_ref):
    i = jax.lax.broadcasted_iota(jnp.int32, (256,), 0)
    o_ref[i] = x_ref[i]
    def body(s):
        n, _, v = s
        plt.debug_barrier()
        w = jnp.minimum(v, o_ref[(i + 1) % 256] + 1.0)
        plt.debug_barrier()
        o_ref[i] = w
        return n + 1, jnp.max((w < v).astype(jnp.int32)), w
    jax.lax.while_loop(lambda s: (s[0] < 300) & (s[1] > 0), body,
                       (jnp.int32(0), jnp.int32(1), x_ref[i]))
x = jnp.arange(256, dtype=jnp.float32)[::-1]
print(pl.pallas_call(k, out_shape=jax.ShapeDtypeStruct((256,), jnp.float32))(x)[:4])
"""
TIME = """
import time, numpy as np
from functools import partial
from dippest_jax.model.networks import wavefront, FIELD_BIG, _wave_steps
from dippest_jax.model.wave_pallas import wave_sweeps
b, h, w = 4096, 50, 50
rng = np.random.default_rng(0)
cost = jnp.asarray(rng.uniform(0.1, 2.0, (b, h, w)).astype(np.float32))
seeds = jnp.asarray(rng.integers(0, 50, (b, 2, 2)).astype(np.int32))
want = jax.jit(lambda c, s: wavefront(c, s, sweeps=128))(cost, seeds)
st = jax.jit(_wave_steps)(cost)
def tm(f):
    f().block_until_ready(); t = time.perf_counter()
    for _ in range(5): r = f()
    r.block_until_ready(); return (time.perf_counter() - t) / 5 * 1e6 / b
xf = jax.jit(lambda c, s: wavefront(c, s, sweeps=128))
print("xla us/map", tm(lambda: xf(cost, seeds)))
for nw, stop, hold, parts in {warps}:
    k = jax.jit(partial(wave_sweeps, sweeps=128, big=FIELD_BIG, warps=nw, early_stop=stop,
                        hold_steps=hold, parts=parts))
    got = jnp.moveaxis(jnp.minimum(k(st, seeds), FIELD_BIG), 1, -1)
    us = tm(lambda: k(st, seeds))
    print(nw, "warps, early stop", stop, "steps held", hold, "lane parts", parts, "equal",
          bool(jnp.all(got == want)), "us/map", us, flush=True)
"""
PROBES["time_fixed"] = TIME.format(warps=[(n, False, True, 1) for n in (8, 16, 32)])
PROBES["time_stop"] = TIME.format(warps=[(n, True, True, 1) for n in (8, 16, 32)])
PROBES["time_hold"] = TIME.format(
    warps=[(16, True, True, 1)] + [(n, True, False, 1) for n in (4, 8, 16, 32)]
)
# a map's 2,500 cells in 2,048 + 512 lanes in place of 4,096 (wave_pallas.lane_parts)
PROBES["time_parts"] = TIME.format(
    warps=[(16, True, True, 1)] + [(n, True, h, 2) for n in (8, 16) for h in (True, False)]
)

PROBES["while_mem"] = """
def k(x_ref, o_ref, f_ref):
    i = jax.lax.broadcasted_iota(jnp.int32, (256,), 0)
    o_ref[i] = x_ref[i]
    def body(s):
        n, _, v = s
        plt.debug_barrier()
        w = jnp.minimum(v, o_ref[(i + 1) % 256] + 1.0)
        plt.debug_barrier()
        o_ref[i] = w
        f_ref[i] = (w < v).astype(jnp.int32)
        plt.debug_barrier()
        ch = f_ref[0]
        for j in range(1, 8):
            ch = ch | f_ref[j * 32]
        plt.debug_barrier()
        return n + 1, ch, w
    jax.lax.while_loop(lambda s: (s[0] < 300) & (s[1] > 0), body,
                       (jnp.int32(0), jnp.int32(1), x_ref[i]))
x = jnp.arange(256, dtype=jnp.float32)[::-1]
shapes = (jax.ShapeDtypeStruct((256,), jnp.float32), jax.ShapeDtypeStruct((256,), jnp.int32))
print(pl.pallas_call(k, out_shape=shapes)(x)[0][:4])
"""
PROBES["while_where"] = """
def k(x_ref, o_ref):
    i = jax.lax.broadcasted_iota(jnp.int32, (256,), 0)
    o_ref[i] = x_ref[i]
    def body(s):
        n, v = s
        plt.debug_barrier()
        w = jnp.minimum(v, o_ref[(i + 1) % 256] + 1.0)
        plt.debug_barrier()
        o_ref[i] = w
        ch = jnp.max((w < v).astype(jnp.int32))
        return jnp.where(ch > 0, n + 1, 1000), w
    jax.lax.while_loop(lambda s: s[0] < 300, body, (jnp.int32(0), x_ref[i]))
x = jnp.arange(256, dtype=jnp.float32)[::-1]
print(pl.pallas_call(k, out_shape=jax.ShapeDtypeStruct((256,), jnp.float32))(x)[:4])
"""

names = sys.argv[1:] or list(PROBES)
for name in names:
    code = PRE + textwrap.dedent(PROBES[name])
    try:
        r = subprocess.run(
            [sys.executable, "-c", code],
            capture_output=True,
            text=True,
            timeout=150 if name.startswith("time") else 60,
        )
        rc, text = r.returncode, (r.stdout + r.stderr)
    except subprocess.TimeoutExpired as e:
        rc, text = "timeout", str(e.stdout or "") + str(e.stderr or "")
    lines = [ln for ln in text.splitlines() if ln.strip()]
    print(f"== {name}: rc {rc}")
    print("\n".join(lines[-12:]), flush=True)
