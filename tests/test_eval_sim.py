"""``dippest eval-sim`` (dippest_jax.sim.evaluate) end to end on tiny settings: every method on
the same scenes in the kinematic world, DiPPeST driving the legged Go1, the resume after an
interruption, the oracle's paths and the statistics."""

import json

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from dippest_jax.io import checkpoint
from dippest_jax.sim import evaluate as E

TINY = [
    "--res", "64x48", "--steps", "2", "--replans", "1", "--buckets", "32", "--waypoints", "8",
    "--lk-window", "11", "--lk-levels", "2", "--oracle-cell", "0.25",
]  # fmt: skip


@pytest.fixture(scope="module")
def tiny_ckpt(tiny, tmp_path_factory):
    d = tmp_path_factory.mktemp("ck") / "tiny"
    checkpoint.save(d, *tiny)
    return str(d)


def _records(out):
    """{cell id: per-episode arrays} from a run's chunk files."""
    res = {}
    for cell in sorted((out / "chunks").iterdir()):
        parts = [np.load(f) for f in sorted(cell.glob("*.npz"))]
        res[cell.name] = {k: np.concatenate([p[k] for p in parts]) for k in E.RESULT_KEYS}
    return res


def test_eval_sim_runs_every_method_on_the_same_scenes(tiny_ckpt, tmp_path, capsys):
    """The kinematic world, all five methods on two scenes and the view study: the table, the
    results, the plot and a video a method exist, every episode ran its time or ended for a
    recorded reason, and a method run again alone meets the same scenes (same episodes).
    DiPPeST runs with the closed-loop extensions (held floor plan, odometry tracks, goal
    turn)."""
    from dippest_jax.cli import main

    out = tmp_path / "ev"
    args = (
        "eval-sim --settings static_medium --episodes 2 --chunk 2 --seconds 2 --plan-hz 5 "
        "--videos 1 --ablations view --views robot_eye --fallback floor --tracker odometry "
        "--goal-turn 0.75"
    ).split() + ["--checkpoint", tiny_ckpt, "--out", str(out), *TINY]
    assert main(args) == 0
    printed = capsys.readouterr().out
    assert "| DiPPeST |" in printed and "| oracle (exact, true map) |" in printed
    for flag in ("--fallback floor", "--tracker odometry", "--goal-turn"):
        assert f"({flag})" in printed
    res = json.loads((out / "results.json").read_text())
    assert set(res["table1"]) == set(E.METHODS)
    assert (out / "table.md").read_text().startswith("# Simulation evaluation (kinematic")
    assert (out / "view.png").stat().st_size > 0
    for m in E.METHODS:
        assert (out / "videos" / f"{m}-static_medium-0.mp4").stat().st_size > 0
    recs = _records(out)
    assert len(recs) == 5  # five methods, a chunk each (the view study's cell is Table I's)
    for r in recs.values():
        ended = r["reached"] | r["fell"] | r["failed"] | r["plan_failed"]
        assert np.all(ended | np.isclose(r["time"], 2.0, atol=1e-3))
        assert np.all(np.isfinite(r["path_length"])) and np.all(r["path_length"] > 0)
    dip = recs["dippest-static_medium-robot_eye-64x48"]
    assert np.all(dip["valid_rate"] >= 0) and np.all(np.isfinite(dip["px_var"]))
    cell = next(c for c in res["cells"] if c["method"] == "dippest")
    assert cell["valid_rate"] == pytest.approx(float(dip["valid_rate"].mean()))
    assert np.all(np.isnan(recs["line-static_medium-robot_eye-64x48"]["px_var"]))
    # the same scenes: a second run of one method gives the same episodes
    again = tmp_path / "again"
    args2 = [a if a != str(out) else str(again) for a in args]
    args2[args2.index("--ablations") + 1] = "none"
    args2[args2.index("--videos") + 1] = "0"
    args2 += ["--methods", "line"]
    assert main(args2) == 0
    r2 = _records(again)["line-static_medium-robot_eye-64x48"]
    for k in ("collided", "reached", "time", "path_length"):
        np.testing.assert_array_equal(r2[k], recs["line-static_medium-robot_eye-64x48"][k])


def test_eval_sim_resumes_an_interrupted_run(tiny_ckpt, tmp_path, capsys):
    """Stopped after some chunks and started again with the same arguments, a run redoes
    nothing it finished and ends with the table of a run never interrupted; other arguments on
    the same folder are refused."""
    from dippest_jax.cli import main

    def args(out, *extra):
        fixed = (
            "eval-sim --methods line,oracle --settings static_low,dynamic_low --episodes 3 "
            "--chunk 1 --seconds 1 --ablations none --videos 0"
        ).split()
        return fixed + ["--checkpoint", tiny_ckpt, "--out", str(out), *TINY, *extra]

    whole, cut = tmp_path / "whole", tmp_path / "cut"
    assert main(args(whole)) == 0
    assert main(args(cut, "--stop-after", "5")) == 0
    assert not (cut / "results.json").exists()
    files = sorted((cut / "chunks").rglob("*.npz"))
    assert len(files) == 5
    # a report of the finished chunks runs nothing and says what it holds
    assert main(args(cut, "--report-only")) == 0
    assert len(list((cut / "chunks").rglob("*.npz"))) == 5
    part = json.loads((cut / "results.json").read_text())
    assert part["partial"] == {"episodes": 5, "planned": 12}
    assert [(c["id"], c["n"], c.get("planned")) for c in part["cells"]] == [
        ("line-static_low-robot_eye-64x48", 3, None),
        ("oracle-static_low-robot_eye-64x48", 2, 3),
    ]  # the dynamic setting's cells not started
    assert part["table1"]["line"]["n"] == 3 and part["table1"]["oracle"]["n"] == 2
    assert "dCA" not in part["table1"]["line"]
    assert "**Partial**: 5 of 12 episodes" in (cut / "table.md").read_text()
    stamp = {f: f.stat().st_mtime_ns for f in files}
    assert main(args(cut)) == 0
    assert all(f.stat().st_mtime_ns == t for f, t in stamp.items())  # nothing redone
    assert len(list((cut / "chunks").rglob("*.npz"))) == 12
    a, b = _records(whole), _records(cut)
    assert a.keys() == b.keys()
    for cell in a:
        for k in E.RESULT_KEYS:
            np.testing.assert_array_equal(a[cell][k], b[cell][k])
    ta = json.loads((whole / "results.json").read_text())["table1"]
    tb = json.loads((cut / "results.json").read_text())
    assert ta == tb["table1"] and "partial" not in tb
    assert tb["device"] == E.device_name()  # every chunk records its card
    assert main(args(cut, "--seed", "1")) == 2  # another run's folder
    # a report of a folder holding no run, and local frames at another size for a network
    # that cannot take one, are refused by name before anything runs
    capsys.readouterr()
    assert main(args(tmp_path / "empty", "--report-only")) == 2
    assert "no run to report" in capsys.readouterr().err
    assert main(args(tmp_path / "x", "--local-size", "50")) == 2
    assert "--local-size" in capsys.readouterr().err


def _legged_args(methods, chunk, ckpt, out):
    return (
        f"eval-sim --world legged --methods {methods} --settings static_medium --episodes 2 "
        f"--chunk {chunk} --seconds 0.2 --plan-hz 10 --ablations none --videos 0"
    ).split() + ["--checkpoint", ckpt, "--out", str(out), *TINY]


def test_dippest_drives_the_legged_go1_in_eval_sim(tiny_ckpt, tmp_path):
    """The legged world (the shipped policy walking in MJX) with DiPPeST: the Go1 walks on plans
    from its own head camera, and the episodes end with their world's metrics (the straight
    line walks it in the slow test below)."""
    from dippest_jax.cli import main

    out = tmp_path / "legged"
    assert main(_legged_args("dippest", 2, tiny_ckpt, out)) == 0
    recs = _records(out)
    for r in recs.values():
        assert not r["failed"].any() and not r["plan_failed"].any()
        assert np.all(r["path_length"] > 0) and np.allclose(r["time"], 0.2, atol=1e-3)
    res = json.loads((out / "results.json").read_text())
    assert res["config"]["world"] == "legged" and res["table1"]["dippest"]["n"] == 2
    assert res["guidance"] is None  # the default: the paper's sampler


@pytest.mark.slow
def test_a_legged_go1_of_a_batch_of_two_walks_as_it_walks_alone(tiny_ckpt, tmp_path):
    """The legged world's episodes two at once and one at a time end alike (DiPPeST's batched
    step is test_dippest.py's; the kinematic world's, test_kinematic_env.py's)."""
    from dippest_jax.cli import main

    cell = "line-static_medium-robot_eye-64x48"
    for chunk in (2, 1):
        assert main(_legged_args("line", chunk, tiny_ckpt, tmp_path / f"c{chunk}")) == 0
    a, b = _records(tmp_path / "c2")[cell], _records(tmp_path / "c1")[cell]
    for k in ("collided", "reached", "fell", "time"):
        np.testing.assert_array_equal(a[k], b[k])
    np.testing.assert_allclose(a["path_length"], b["path_length"], rtol=1e-4, atol=1e-5)


def test_oracle_plans_around_an_obstacle_on_the_line():
    """The oracle's path on the true occupancy leaves the straight line where a box blocks it,
    keeps the robot's radius off the box, and ends at the goal."""
    from mjx_env.kinematic import EnvConfig, obstacle_clearance, reset
    from mjx_env.scene import BOX

    env_cfg = EnvConfig()
    env = reset(env_cfg, jax.random.key(0))
    sc = env.scene
    k = sc.kind.shape[0]
    box = jnp.zeros(k, bool).at[0].set(True)
    scene = sc.replace(
        kind=jnp.where(box, BOX, sc.kind),
        pos=sc.pos.at[0].set(jnp.array([2.5, 0.0, 0.3])),
        size=sc.size.at[0].set(jnp.array([0.3, 0.6, 0.3])),
        active=box,
        vel=jnp.zeros_like(sc.vel),
        goal=jnp.array([5.0, 0.0]),
    )
    env = env.replace(scene=scene)
    path = np.asarray(jax.jit(lambda e: E.oracle_path(E.OracleConfig(), env_cfg, e, 128))(env))
    assert np.linalg.norm(path[-1] - [5.0, 0.0]) < 0.15
    clear = jax.vmap(lambda p: obstacle_clearance(scene, p))(jnp.asarray(path))
    assert float(clear.min()) > env_cfg.robot_radius - 0.1  # the grid's half cell
    assert np.abs(path[:, 1]).max() > 0.6  # around the box, not through it


def test_dwa_sees_a_box_in_the_depth_image_and_turns_around_it():
    """The dynamic window approach: the box's depth pixels become obstacle points on its front
    face (the floor's do not) and enter the memory first, the chosen arc keeps the robot's
    radius off the box, and with the box gone the arc heads straight for the goal at full
    speed."""
    from dippest_jax.sim import dwa as D
    from mjx_env import world as W
    from mjx_env.kinematic import EnvConfig, obstacle_clearance, reset
    from mjx_env.scene import BOX

    cfg = EnvConfig()
    sc = reset(cfg, jax.random.key(0)).scene
    box = jnp.zeros(sc.kind.shape[0], bool).at[0].set(True)
    scene = sc.replace(
        kind=jnp.where(box, BOX, sc.kind),
        pos=sc.pos.at[0].set(jnp.array([1.5, 0.0, 0.3])),
        size=sc.size.at[0].set(jnp.array([0.3, 0.5, 0.3])),  # half extents: the face at x = 1.2
        active=box,
        vel=jnp.zeros_like(sc.vel),
        goal=jnp.array([5.0, 0.0]),
    )
    dc = D.DWAConfig()

    @jax.jit
    def frame(scene):
        env = reset(cfg, jax.random.key(0), scene).replace(pose=jnp.zeros(3))
        _, depth = W.observe(cfg, env)
        pose = W.camera_pose(cfg, env)
        pts, used = D.obstacle_points(dc, cfg.camera, pose, depth)
        mem = D.empty_memory(dc, cfg.camera)
        xy, mem = D.dwa_path(dc, cfg.camera, pose, depth, env.pose[:2], 0.0, scene.goal, 0.25, 64,
                             mem)  # fmt: skip
        # the memory keeps this frame's points first and forgets the oldest
        assert mem.shape == (dc.memory, D.n_points(dc, cfg.camera), 2)
        return pts, used, xy, mem

    pts, used, xy, mem = (np.asarray(a) for a in frame(scene))
    np.testing.assert_array_equal(mem[0], pts)
    assert np.all(mem[1:] == D.FAR)
    seen = pts[used]
    assert len(seen) > 50
    np.testing.assert_allclose(seen[:, 0], 1.2, atol=0.02)
    assert np.abs(seen[:, 1]).max() <= 0.5 + 0.02
    np.testing.assert_allclose(xy[0], [0.0, 0.0], atol=1e-6)
    clear = jax.vmap(lambda q: obstacle_clearance(scene, q))(jnp.asarray(xy))
    assert float(clear.min()) > cfg.robot_radius
    assert abs(xy[-1, 1]) > 0.3  # turned away from the line
    _, used, xy, _ = (np.asarray(a) for a in frame(scene.replace(active=jnp.zeros_like(box))))
    assert not used.any()
    np.testing.assert_allclose(xy[-1], [dc.v_max * dc.horizon, 0.0], atol=1e-4)
    with pytest.raises(ValueError, match="dwa.n_w"):
        D.DWAConfig(n_w=0)


def test_statistics():
    lo, hi = E.wilson(8, 10)
    assert 0.44 < lo < 0.5 and 0.94 < hi < 0.97  # the textbook Wilson interval of 8 / 10
    assert E.wilson(0, 5)[0] == 0.0 and E.wilson(5, 5)[1] == 1.0
    rec = {k: np.zeros(4) for k in E.RESULT_KEYS}
    rec["collided"] = np.array([1, 0, 0, 0])
    rec["reached"] = np.array([1, 1, 0, 0])
    rec["px_var"] = np.array([0.01, 0.1, 0.2, 0.45])  # 2, 20, 40, 90 %
    rec["valid_rate"] = np.array([1.0, 0.5, 0.0, 0.5])
    s = E.summarise(rec)
    assert s["ca"] == 0.75 and s["gr"] == 0.5 and s["msr"] == pytest.approx(0.625)
    assert s["valid_rate"] == 0.5  # the share of frames with a valid local plan
    assert s["sr"] == 0.25  # reached without a collision: episode 1 only
    bins = E.roi_bins(rec)
    assert [b["n"] for b in bins] == [1, 0, 1, 1, 0, 1]


def test_the_command_lines_names_are_the_worlds():
    """dippest_jax.sim.names (what the parser reads without importing the simulation) lists the
    world's scene presets and camera views."""
    from dippest_jax.sim import names
    from mjx_env.registry import CAMERA_VIEWS
    from mjx_env.scene import PRESETS

    assert names.SETTINGS == tuple(PRESETS) and names.VIEWS == tuple(CAMERA_VIEWS)


def test_eval_config_errors_name_the_argument():
    with pytest.raises(ValueError, match="methods"):
        E.SimEvalConfig(methods=("dippest", "rrt"))
    with pytest.raises(ValueError, match="world"):
        E.SimEvalConfig(world="wheeled")
    with pytest.raises(ValueError, match="episodes"):
        E.SimEvalConfig(episodes=0)
    with pytest.raises(ValueError, match="sizes"):
        E.SimEvalConfig(sizes=((100,),))
    with pytest.raises(ValueError, match="margin"):
        E.SimEvalConfig(margin=-0.3)
    with pytest.raises(ValueError, match="fallback"):
        E.PlannerKnobs(fallback="wait")
    with pytest.raises(ValueError, match="guidance"):
        E.PlannerKnobs(global_guidance="some")
    with pytest.raises(ValueError, match="check_region"):
        E.PlannerKnobs(check_region="image")
    cfg = E.SimEvalConfig()
    cells = cfg.cells()
    # DiPPeST on the ablation setting at the robot's eye is shared by Table I and two studies
    assert sum(cells.values()) == 6 * len(E.METHODS) * 1024 + 256 + 2 * 256 + 2 * 256
    assert cfg.chunk_for(E.Cell("dippest", "static_low", resolution=(1280, 720))) == 2
