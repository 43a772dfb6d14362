"""The global evaluation's report: the paired table of checkpoints, the straight-line split."""

import numpy as np
import pytest

from dippest_jax.training.evaluate import paired_table


def _row(ck, valid, ratio, maps="bw"):
    return dict(
        checkpoint=ck, maps=maps, scheduler="ddim-10", inpaint=True, num_samples=1,
        valid=valid, ratio=ratio,
    )  # fmt: skip


def test_paired_table_counts_and_ratios():
    first = _row("ck/a", [True, True, False, True], [1.2, 1.4, None, 1.0])
    other = _row("ck/b", [True, False, True, True], [1.1, None, 1.3, 1.2])
    lonely = _row("ck/b", [True], [1.0], maps="colour")  # no matching setting in the first
    lines = paired_table([first, other, lonely])
    assert lines[1].startswith("Paired")
    rows = [x for x in lines if x.startswith("| a vs b")]
    assert len(rows) == 1
    cells = [c.strip() for c in rows[0].strip("|").split("|")]
    # only first solved: problem 1; only other: problem 2; both: problems 0 and 3
    assert cells[5:8] == ["1", "1", "2"]
    # both solved: first (1.2, 1.0), other (1.1, 1.2): medians 1.1 / 1.15, one of two shorter
    assert cells[8] == "1.100 / 1.150" and cells[10] == "50 %"
    assert paired_table([first]) == []


def test_straight_line_split():
    from dippest_jax.training.evaluate import straight_line_free, summarize

    free = np.ones((3, 20, 20), bool)
    free[1, :, 10] = False  # a wall across the middle column
    free[2, 5, 5] = False  # one pixel exactly on the diagonal from (0, 0) to (10, 10)
    starts = np.array([[2.0, 3.0], [2.0, 3.0], [0.0, 0.0]])
    goals = np.array([[17.0, 15.0], [17.0, 15.0], [10.0, 10.0]])
    assert straight_line_free(free, starts, goals).tolist() == [True, False, False]
    # the same segment beside the pixel is free
    assert straight_line_free(free[2:], np.array([[0.0, 2.0]]), np.array([[10.0, 12.0]]))[0]
    problems = dict(
        free=free, start=starts, goal=goals, family=np.zeros(3, int), length=np.full(3, 20.0)
    )
    s = summarize(np.array([True, True, False]), np.array([1.0, 1.5, 2.0]), problems)
    assert s["line:free"] == {"n": 1, "success": 1.0, "length_ratio": 1.0}
    assert s["line:blocked"]["n"] == 2 and s["line:blocked"]["success"] == 0.5
    assert s["line:blocked"]["length_ratio"] == 1.5


def test_encoder_probe_pieces():
    from experiments.probe_encoder import fit_probe, occupancy_grid, predict_ridge, r2

    free = np.ones((1, 4, 4), bool)
    free[0, :2, :2] = False  # top-left block all obstacle
    free[0, 3, 3] = False  # one of four pixels of the bottom-right block
    assert occupancy_grid(free, 2).tolist() == [[1.0, 0.0, 0.0, 0.25]]
    rng = np.random.default_rng(0)
    x = rng.normal(size=(300, 5)).astype(np.float32)
    y = x @ rng.normal(size=(5, 3)) + 0.5  # exactly linear: the probe recovers it
    model, _ = fit_probe(x[:200], y[:200], x[200:250], y[200:250])
    assert r2(y[250:], predict_ridge(model, x[250:]), y[:200].mean(0)) > 0.999


def test_map_ablation_pieces():
    from experiments.ablate_map import displacement, report, variant_images

    free = np.ones((3, 4, 4), bool)
    free[0, 1, 1] = False
    free[1, 2, 2] = False
    img, seed = variant_images(free, "blank")
    assert seed == 0 and img.shape == (3, 4, 4, 3) and img.dtype == np.uint8 and (img == 255).all()
    img, seed = variant_images(free, "other map")  # problem i gets problem i+1's map
    assert seed == 0 and img[0, 2, 2].tolist() == [0, 0, 0] and img[2, 1, 1].tolist() == [0, 0, 0]
    img, seed = variant_images(free, "map, other noise")
    assert seed == 1 and img[0, 1, 1].tolist() == [0, 0, 0] and (img[0, 2, 2] == 255).all()
    with pytest.raises(ValueError, match="variant"):
        variant_images(free, "noise")
    a = np.zeros((2, 3, 2))
    b = a.copy()
    b[0, :, 0] = 3.0  # every point of path 0 moved 3 px; path 1 not at all
    b[1, 2] = (3.0, 4.0)  # one point of three moved 5 px
    np.testing.assert_allclose(displacement(a, b), [3.0, 5.0 / 3])
    with pytest.raises(ValueError, match="paths"):
        displacement(a, b[:, :2])
    row = dict(
        variant="blank", num_samples=1, success=0.5, success_line_free=1.0,
        success_line_blocked=0.25, length_ratio=1.2, displacement_px=1.5,
        displacement_px_line_blocked=2.0, displacement_px_p90=4.0,
    )  # fmt: skip
    eight = {k: v for k, v in row.items() if not k.startswith("displacement")} | {"num_samples": 8}
    lines = report([row, eight])
    assert lines[2] == "| blank | 1 | 50.0 % | 100.0 % | 25.0 % | 1.20 | 1.50 | 2.00 | 4.00 |"
    assert lines[3].endswith("| - | - | - |")


def test_guidance_sweep_names_bad_arguments(capsys):
    from experiments.sweep_guidance import main

    for argv, word in (
        (["--scales", "-1"], "--scales"),
        (["--samples", "0"], "--samples"),
        (["--progress", "-1"], "--progress"),
        (["--iters", "0"], "--iters"),
        (["--caps", "-1"], "--caps"),
        (["--route-noises", "nan"], "--route-noises"),
        (["--sigmas", "0"], "--sigmas"),
        (["--n", "0"], "--n"),
    ):
        with pytest.raises(SystemExit):
            main(argv)
        assert word in capsys.readouterr().err


def test_the_recorded_guidance_scale_is_the_best_at_the_fewest_samples():
    from experiments.sweep_guidance import best_scale

    row = lambda ns, scale, success, ratio: dict(  # noqa: E731
        samples=ns, scale=scale, success=success, length_ratio=ratio
    )
    rows = [
        row(1, 0.0, 0.6, 1.05),
        row(1, 5.0, 0.9, 1.10),
        row(1, 10.0, 0.9, 1.20),  # as many successes, longer paths
        row(1, 20.0, 0.0, float("nan")),
        row(8, 3.0, 0.99, 1.01),  # more samples: not compared
    ]
    assert best_scale(rows)["scale"] == 5.0
    assert best_scale(rows[3:4])["scale"] == 20.0


def test_the_steps_table_runs_every_step_count_with_inpainting_at_1_and_8_samples():
    from experiments.eval_global import STEP_TABLE, settings

    rows = settings(quick=False, steps=True)
    assert {(s, n) for s, n, _, _ in rows} == set(STEP_TABLE) and ("ddpm", 100) in STEP_TABLE
    assert all(inpaint for _, _, inpaint, _ in rows) and len(rows) == 2 * len(STEP_TABLE)
    assert settings(quick=True) == [("ddim", 10, i, n) for i in (False, True) for n in (1, 8)]


def test_the_benchmarks_take_any_step_count_of_their_rules():
    import sys
    from pathlib import Path

    sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "experiments"))
    from bench_quality import METHODS
    from common import parse_method

    assert [parse_method(m) for m in METHODS] == [
        ("ddpm", 100), ("ddim", 2), ("ddim", 5), ("ddim", 10), ("ddim", 20), ("dpm++2m", 5),
        ("dpm++2m", 10),
    ]  # fmt: skip
    assert parse_method("ddim3") == ("ddim", 3) and parse_method("ddpm50") == ("ddpm", 50)
    assert parse_method("dpm++2m-7") == ("dpm++2m", 7)
    assert parse_method("ddim-trailing4") == ("ddim-trailing", 4)
    assert parse_method("ddim-rho3-2") == ("ddim-rho3", 2)
    assert parse_method("ddim-rho2-t90-2") == ("ddim-rho2-t90", 2)
    for bad in ("ddim0", "ddim", "euler5", "ddim-3", "dpm++2m5", "ddim-rho0.5-2", "ddim-rho3"):
        assert parse_method(bad) is None, bad


def test_the_frame_trace_counts_overlapping_kernels_once_and_reads_perfetto_traces(tmp_path):
    import gzip
    import json
    import sys
    from pathlib import Path

    sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "experiments"))
    from trace_frame import busy_us, read_trace, summarise

    assert busy_us([]) == 0.0
    ev = [dict(ts=0.0, dur=10.0), dict(ts=5.0, dur=10.0), dict(ts=30.0, dur=5.0),
          dict(ts=31.0, dur=1.0)]  # fmt: skip
    assert busy_us(ev) == 20.0  # [0, 15] and [30, 35]
    trace = {"traceEvents": [
        {"ph": "M", "pid": 1, "name": "process_name", "args": {"name": "/device:GPU:0"}},
        {"ph": "M", "pid": 2, "name": "process_name", "args": {"name": "/host:CPU"}},
        {"ph": "X", "pid": 1, "tid": 0, "ts": 0.0, "dur": 4.0, "name": "fusion_1"},
        {"ph": "X", "pid": 1, "tid": 0, "ts": 10.0, "dur": 2.0, "name": "MemcpyDtoH"},
        {"ph": "X", "pid": 1, "tid": 0, "ts": 20.0, "dur": 4.0, "name": "fusion_1"},
        {"ph": "X", "pid": 2, "tid": 0, "ts": 0.0, "dur": 99.0, "name": "Execute"},
    ]}  # fmt: skip
    run = tmp_path / "plugins" / "profile" / "now"
    run.mkdir(parents=True)
    (run / "perfetto_trace.json.gz").write_bytes(gzip.compress(json.dumps(trace).encode()))
    s = summarise(read_trace(tmp_path), frames_run=2)
    assert s["where"] == "device" and s["busy_ms_per_frame"] == 5e-3
    assert (s["events_per_frame"], s["copies_per_frame"]) == (1.5, 0.5)
    assert s["top"][0] == dict(name="fusion_1", calls_per_frame=1.0, ms_per_frame=4e-3)
