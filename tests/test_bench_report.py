"""The inference benchmark's report: rows grouped by their effective convolutions."""

from experiments.bench_inference import _knobs


def test_knobs_of_old_and_new_runs():
    old_run, new_run = {"framework": "jax"}, {"framework": "jax", "conv_default": "matmul"}
    assert _knobs({"variant": ""}, old_run) == ("xla", "")
    assert _knobs({"variant": "conv-matmul"}, old_run) == ("matmul", "")
    assert _knobs({"variant": ""}, new_run) == ("matmul", "")
    assert _knobs({"variant": "conv-xla+film-in-loop"}, new_run) == ("xla", "film-in-loop")
    flags = "XLA_FLAGS='--xla_gpu_enable_command_buffer='"
    assert _knobs({"variant": flags}, old_run) == ("xla", flags)
    # rows since the size-aware default record what they ran
    assert _knobs({"variant": "", "conv_impl": "xla"}, new_run) == ("xla", "")
    assert _knobs({"variant": "conv-matmul", "conv_impl": "matmul"}, new_run) == ("matmul", "")


def test_bench_local_parts_table():
    from experiments.bench_local import _with_conv, parts_report

    parts = [
        dict(scheduler="ddim10", dtype="float32", part="image encoder", ms=0.5, frame_ms=4.0),
        dict(scheduler="ddim10", dtype="bfloat16", lk_loop="fixed", part="all before sampling",
             ms=1.25, frame_ms=3.5, conv_impl="pallas"),
    ]  # fmt: skip
    lines = parts_report(parts).splitlines()
    assert lines[2] == "| ddim10 | - | xla | while | image encoder | 0.500 | 4.000 |"
    assert lines[3] == (
        "| ddim10 bfloat16 | pallas | xla | fixed | all before sampling | 1.250 | 3.500 |"
    )
    # what is left of the frame once the parts before sampling are taken off
    assert lines[4] == (
        "| ddim10 bfloat16 | pallas | xla | fixed | the rest (sampling, validity) | 2.250 | 3.500 |"
    )
    pal = parts_report([parts[0] | dict(lk_impl="pallas")]).splitlines()
    assert pal[2] == "| ddim10 | - | xla | pallas | image encoder | 0.500 | 4.000 |"
    # parts from before they recorded their convolutions take their frame row's
    run = {
        "rows": [dict(scheduler="ddim10", envs=1, conv_impl="matmul", knobs="encoder matmul")],
        "parts": parts[:1],
    }  # fmt: skip (session 10's first rows named the encoder in knobs)
    assert _with_conv(run)[0]["conv_impl"] == "matmul"
    assert parts_report(_with_conv(run)).splitlines()[2].startswith("| ddim10 | matmul | matmul |")


def test_bench_local_rows_name_their_knobs():
    from experiments.bench_local import report

    info = dict(device="cpu", jax="0", checkpoint="ck")
    row = dict(scheduler="ddim10", conv_impl="xla", batch_horizon="own", envs=1, ms_per_frame=4.0,
               env_frames_per_s=250.0, compile_s=1.0, speedup_vs_paper_per_env=105.0,
               target_ms=2.0)  # fmt: skip
    guided = row | dict(guidance=30.0, lk_loop="fixed", dtype="bfloat16", ms_per_frame=1.5)
    lines = report(info, [row, guided]).splitlines()
    assert (
        lines[4] == "| ddim10 | xla | xla | own | 1 | 4.00 | 250 | 1.0 | 105x | <= 2 ms: missed |"
    )
    assert lines[5].startswith("| ddim10 bfloat16, LK loop fixed, guidance 30 | xla | xla |")
    assert lines[5].endswith("| <= 2 ms: met |")
    fused = row | dict(lk_impl="pallas", conv_impl="pallas", encoder_conv_impl="matmul")
    assert (
        report(info, [fused])
        .splitlines()[4]
        .startswith("| ddim10, LK pallas | pallas | matmul | own | 1 |")
    )


def test_bench_local_rows_name_their_launch_and_xla_flags():
    from experiments.bench_local import report

    info = dict(device="cpu", jax="0", checkpoint="ck")
    row = dict(scheduler="ddim10", conv_impl="pallas", batch_horizon="own", envs=1,
               ms_per_frame=3.0, env_frames_per_s=333.0, compile_s=1.0,
               speedup_vs_paper_per_env=140.0, target_ms=2.0, knobs="launch 4:2048:2:8",
               xla_flags="--xla_gpu_graph_min_graph_size=1")  # fmt: skip
    line = report(info, [row]).splitlines()[4]
    assert line.startswith(
        "| ddim10, launch 4:2048:2:8, XLA_FLAGS=--xla_gpu_graph_min_graph_size=1 | pallas |"
    )


def test_unet_step_counts_the_fused_steps_kernels(tmp_path):
    """The fused sampler step of the shipped (64, 128, 256) network launches 54 Pallas kernels
    (39 with the old split rule); a one-level network a third of that. Counted from the jaxpr,
    so no GPU is needed."""
    import json

    from experiments.bench_unet_step import main, report

    out = tmp_path / "k.json"
    main(["--count-only", "--networks", "64,128,256;256", "--impls", "pallas", "--horizons",
          "64", "--pallas-variants", "4:2048:2:8:1:1024", "--out", str(out)])  # fmt: skip
    run = json.loads(out.read_text())
    got = {(r["network"], r["impl"]): r["kernels"] for r in run["rows"]}
    assert got == {
        ("64,128,256/k5", "pallas"): 54,
        ("64,128,256/k5", "pallas 4:2048:2:8:1:1024"): 39,
        ("256/k5", "pallas"): 18,
        ("256/k5", "pallas 4:2048:2:8:1:1024"): 18,
    }
    table = report(run["info"], run["rows"]).splitlines()
    assert table[4] == "| 64,128,256/k5 | pallas | float32 | 64 | 54 | - | - | - |"


def test_bench_scaling_reports_a_case_out_of_memory():
    import jax.errors
    import pytest

    from experiments.bench_scaling import _row, report

    def oom():
        raise jax.errors.JaxRuntimeError("RESOURCE_EXHAUSTED: Out of memory allocating 95 GiB")

    rows = [
        _row("rollout", "closed loop", 4096, 1, 4096 * 20, lambda: jax.numpy.ones(3), 1),
        _row("rollout", "closed loop", 16384, 1, 16384 * 20, oom, 1),
    ]
    assert rows[1]["error"] == "out of memory" and rows[1]["per_s"] is None
    lines = report(rows, {"devices": "1 x cpu", "jax": "x"}).splitlines()
    assert lines[4].endswith("| 100% |")
    assert lines[5] == "| rollout | closed loop | 16384 | 1 | out of memory | - | - | - |"

    def other():
        raise jax.errors.JaxRuntimeError("INTERNAL: something else")

    with pytest.raises(jax.errors.JaxRuntimeError, match="INTERNAL"):
        _row("plan", "ddim10", 8, 1, 8, other, 1)
