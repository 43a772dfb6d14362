"""The ``policy`` locomotion mode behind the same twist interface as ``kinematic``: a trained
velocity-tracking policy (Brax PPO on :class:`mjx_env.policy.Go1Joystick`) turns the commanded
body twist into joint targets, and MJX moves the Go1.

``world = make_world(env_cfg, policy)``; ``reset(world, key)`` places the Go1 at the scene's
start pose (standing, on flat ground) and ``step(world, state, twist)`` runs one control step
(``ctrl_dt``, 0.02 s = the kinematic mode's ``dt``): the command (vx, yaw rate; vy = 0, the task's
range) goes into the observation, the policy acts, MJX integrates. ``observe(world, state)``
renders the head camera from the trunk's pose, exactly as in ``kinematic``. Episode metrics are
the kinematic mode's (collision, goal reached, time to goal, path length) plus ``fell`` (the
task's fall test), all accumulated in the state. Collision is any contact or penetration of the
Go1's trunk, leg or foot geoms with an obstacle (:mod:`mjx_env.contact`). A non-finite command
or physics state marks the environment ``failed`` and freezes it, without touching the rest of
a batch.

The obstacles are not bodies in the MJX model: the Go1 walks on the floor plane, and contact is
computed from MJX's geom poses against the scene's primitives, so that scenes stay randomised
per environment without a per-environment MJX model (obstacles do not push back).

A policy is ``policy(obs [48], key) -> (action [12], extras)``: :func:`load_policy` reads one
written by ``experiments/train_go1_policy.py`` (default: the shipped ``checkpoints/go1_policy``);
:func:`random_policy` makes an untrained one for tests. Needs brax (``pip install -e ".[policy]"``).
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from functools import partial
from pathlib import Path

import jax
import jax.numpy as jnp
from brax.envs.base import State as TaskState

from mjx_env.camera import camera_pose
from mjx_env.contact import robot_clearance, robot_spheres
from mjx_env.kinematic import EnvConfig, chunked_vmap
from mjx_env.policy import ACTION_SIZE, OBS_COMMAND, OBS_SIZE, Go1Joystick, JoystickConfig
from mjx_env.render import render
from mjx_env.scene import Scene, random_scene, scene_at
from mjx_env.world import State, initial_metrics, update_metrics

DEFAULT_POLICY = Path(__file__).resolve().parents[1] / "checkpoints" / "go1_policy"


@dataclass(frozen=True)
class World:
    env: EnvConfig
    task: Go1Joystick = field(compare=False)
    policy: object = field(compare=False)  # policy(obs, key) -> (action, extras)
    spheres: tuple = field(compare=False, default=())  # contact.robot_spheres of the Go1


# the legged mode's state is the world interface's one: ``physics`` holds the MJX physics and
# the task's bookkeeping (a brax ``State``), ``key`` the policy's PRNG key
LeggedState = State


def make_world(env_cfg: EnvConfig, policy, joystick: JoystickConfig | None = None) -> World:
    task = Go1Joystick(joystick)
    if abs(task.cfg.ctrl_dt - env_cfg.dt) > 1e-9:
        raise ValueError(
            f"env_cfg.dt: expected the policy's control step {task.cfg.ctrl_dt} s, got {env_cfg.dt}"
        )
    return World(env_cfg, task, policy, robot_spheres(task.mj_model))


def _networks(hidden):
    from brax.training.acme import running_statistics
    from brax.training.agents.ppo import networks as ppo_networks

    return ppo_networks, ppo_networks.make_ppo_networks(
        OBS_SIZE,
        ACTION_SIZE,
        preprocess_observations_fn=running_statistics.normalize,
        policy_hidden_layer_sizes=tuple(hidden),
        value_hidden_layer_sizes=tuple(hidden),
    )


def load_policy(path=None):
    """(deterministic policy, training record) from a folder of
    ``experiments/train_go1_policy.py`` (``params.pkl`` and ``config.json``); None = the shipped
    ``checkpoints/go1_policy``."""
    from brax.io import model as brax_model

    d = DEFAULT_POLICY if path is None else Path(path)
    for f in ("config.json", "params.pkl"):
        if not (d / f).is_file():
            raise FileNotFoundError(f"policy: {d / f} is missing")
    rec = json.loads((d / "config.json").read_text())
    ppo_networks, nets = _networks(rec["ppo"]["hidden"])
    params = brax_model.load_params(str(d / "params.pkl"))
    return ppo_networks.make_inference_fn(nets)(params, deterministic=True), rec


def random_policy(key, hidden=(16, 16)):
    """An untrained deterministic policy of the trained one's form (tests, plumbing)."""
    from brax.training.acme import running_statistics, specs

    ppo_networks, nets = _networks(hidden)
    norm = running_statistics.init_state(specs.Array((OBS_SIZE,), jnp.dtype("float32")))
    params = (norm, nets.policy_network.init(key), nets.value_network.init(key))
    return ppo_networks.make_inference_fn(nets)(params, deterministic=True)


def _yaw(quat):
    w, x, y, z = quat
    return jnp.arctan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))


def _pose(ts: TaskState):
    q = ts.pipeline_state.qpos
    return jnp.stack([q[0], q[1], _yaw(q[3:7])])


def reset(world: World, key, scene: Scene | None = None) -> LeggedState:
    k_scene, k_task, key = jax.random.split(key, 3)
    scene = random_scene(world.env.scene, k_scene) if scene is None else scene
    ts = world.task.reset(k_task, command=jnp.zeros(3), base_pose=scene.start)
    return State(_pose(ts), scene, jnp.zeros(()), initial_metrics(), jnp.array(False), ts, key)


def step(world: World, state: LeggedState, twist) -> LeggedState:
    """One control step under the body twist (vx, vy, wz); vy is ignored (the task commands
    vx and the yaw rate only) and both are clipped to the task's training ranges."""
    c = world.task.cfg
    twist = jnp.asarray(twist, jnp.float32)
    bad_cmd = ~jnp.all(jnp.isfinite(twist))
    cmd = jnp.stack(
        [jnp.clip(twist[0], *c.vx_range), jnp.zeros(()), jnp.clip(twist[2], *c.yaw_range)]
    )
    cmd = jnp.where(bad_cmd, 0.0, cmd)
    key, k_act = jax.random.split(state.key)
    ts = state.physics
    ts = ts.replace(obs=ts.obs.at[OBS_COMMAND].set(cmd), info={**ts.info, "command": cmd})
    action, _ = world.policy(ts.obs, k_act)
    nxt = world.task.step(ts, action)
    q = nxt.pipeline_state.qpos
    bad = bad_cmd | ~jnp.all(jnp.isfinite(q)) | ~jnp.all(jnp.isfinite(nxt.pipeline_state.qvel))
    frozen = state.done | bad
    # a frozen environment keeps its last state (its physics is not advanced past a failure)
    nxt = jax.tree.map(lambda a, b: jnp.where(frozen, a, b), state.physics, nxt)
    pose = jnp.where(frozen, state.pose, _pose(nxt))
    t = state.time + jnp.where(frozen, 0.0, world.env.dt)
    fell = ~frozen & (nxt.done > 0)
    d = nxt.pipeline_state
    hit = robot_clearance(world.spheres, d.geom_xpos, d.geom_xmat, scene_at(state.scene, t)) < 0
    at_goal = jnp.linalg.norm(pose[:2] - state.scene.goal) <= world.env.goal_tol
    m = update_metrics(
        state.metrics, pose=pose, prev_pose=state.pose, t=t, hit=hit, at_goal=at_goal, bad=bad,
        fell=fell,
    )  # fmt: skip
    return state.replace(
        physics=nxt,
        pose=pose,
        time=t,
        metrics=m,
        done=state.done | m["reached"] | bad | m["fell"] | (t >= world.env.max_time),
        key=key,
    )


def head_camera_pose(world: World, state: State):
    """The head camera's world pose (R, t) from the trunk's pose and height."""
    q = state.physics.pipeline_state.qpos
    base = jnp.array([state.pose[0], state.pose[1], q[2]])
    return camera_pose(base, state.pose[2], world.env.camera_mount, world.env.camera_pitch_deg)


def observe(world: World, state: LeggedState):
    """Head camera (rgb [H, W, 3] uint8, depth [H, W] float32) from the trunk's pose."""
    pose = head_camera_pose(world, state)
    scene = scene_at(state.scene, state.time)
    return render(world.env.camera, pose, scene, goal_radius=world.env.scene.goal_radius)


def make_batched(world: World, render_chunk: int | None = 1024):
    """(reset_fn(keys [E]), step_fn(states, twists [E, 3]), observe_fn(states)): jit + vmap.

    ``observe_fn`` renders ``render_chunk`` environments at a time, as
    :func:`mjx_env.kinematic.make_batched` does (None: all at once)."""
    return (
        jax.jit(jax.vmap(partial(reset, world))),
        jax.jit(jax.vmap(partial(step, world))),
        jax.jit(chunked_vmap(partial(observe, world), render_chunk)),
    )
