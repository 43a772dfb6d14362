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
