"""The ``policy`` locomotion mode: a velocity-tracking ("joystick") Go1 task on flat ground in MJX,
for training a policy with Brax PPO (``experiments/train_go1_policy.py``). Needs brax
(``pip install -e ".[policy]"``).

The policy sees a 48-d observation and outputs 12 joint-position offsets (scaled by
``action_scale``) around the standing pose; the PD position actuators of ``assets/go1.xml`` turn
them into torques within the published limits. One control step is ``ctrl_dt`` (0.02 s, i.e. 5
physics steps of 4 ms).

Observation (body frame where it says so): base linear velocity (3, body), gyro (3, body),
gravity direction (3, body), command (vx, vy, yaw rate), joint angles minus the standing pose
(12), joint velocities (12), previous action (12).

Reward terms (weights in :class:`JoystickConfig`; each term is multiplied by ``ctrl_dt``):

* ``tracking_lin_vel``: exp(-|v_xy,body - cmd_xy|^2 / sigma), sigma = 0.25;
* ``tracking_ang_vel``: exp(-(w_z - cmd_yaw)^2 / sigma);
* ``lin_vel_z`` (-): v_z^2; ``ang_vel_xy`` (-): |w_xy|^2; ``orientation`` (-): |g_xy,body|^2;
* ``torques`` (-): |tau|^2; ``action_rate`` (-): |a - a_prev|^2;
* ``feet_air_time`` (+): sum over feet of (air time - 0.1 s) at touchdown, while commanded to move;
* ``termination`` (-): 1 when the episode ends by a fall.

A fall: the trunk's up axis tilts below cos(60 deg) or the trunk drops below 0.15 m.
Commands are drawn per episode: vx in [-0.5, 1.0] m/s, vy = 0, yaw rate in [-1, 1] rad/s.
"""

from __future__ import annotations

from dataclasses import dataclass

import jax
import jax.numpy as jnp
import numpy as np
from brax.envs.base import Env, State
from brax.math import inv_rotate
from mujoco import mjx

from mjx_env.go1 import LEGS, STAND_JOINTS, load_go1_model

OBS_SIZE = 48
OBS_COMMAND = slice(9, 12)  # where the command (vx, vy, yaw rate) sits in the observation
ACTION_SIZE = 12


@dataclass(frozen=True)
class JoystickConfig:
    ctrl_dt: float = 0.02
    action_scale: float = 0.3
    vx_range: tuple[float, float] = (-0.5, 1.0)
    yaw_range: tuple[float, float] = (-1.0, 1.0)
    tracking_sigma: float = 0.25
    w_tracking_lin_vel: float = 1.5
    w_tracking_ang_vel: float = 0.8
    w_lin_vel_z: float = -2.0
    w_ang_vel_xy: float = -0.05
    w_orientation: float = -5.0
    w_torques: float = -2e-4
    w_action_rate: float = -0.01
    w_feet_air_time: float = 0.2
    w_termination: float = -1.0
    fall_height: float = 0.15
    fall_cos_tilt: float = 0.5


class Go1Joystick(Env):
    """The Go1 velocity-tracking task as a Brax ``Env`` (``reset(rng)``, ``step(state, a)``);
    the physics is MJX."""

    def __init__(self, cfg: JoystickConfig | None = None):
        self.cfg = cfg or JoystickConfig()
        self.mj_model = load_go1_model()
        self.sys = mjx.put_model(self.mj_model)
        dt = float(self.mj_model.opt.timestep)
        self.n_substeps = max(1, int(round(self.cfg.ctrl_dt / dt)))
        self.init_q = jnp.asarray(self.mj_model.key_qpos[0])
        self.default_joints = jnp.asarray(STAND_JOINTS, jnp.float32)
        self.lower = jnp.asarray(self.mj_model.jnt_range[1:, 0])
        self.upper = jnp.asarray(self.mj_model.jnt_range[1:, 1])
        self.feet = np.array([self.mj_model.geom(f"{leg}_foot").id for leg in LEGS])
        self.floor = self.mj_model.geom("floor").id

    # -- brax Env interface -------------------------------------------------------------
    @property
    def observation_size(self) -> int:
        return OBS_SIZE

    @property
    def action_size(self) -> int:
        return ACTION_SIZE

    @property
    def backend(self) -> str:
        return "mjx"

    @property
    def dt(self) -> float:
        return self.cfg.ctrl_dt

    @property
    def unwrapped(self):
        return self

    def sample_command(self, key):
        c = self.cfg
        k1, k2 = jax.random.split(key)
        vx = jax.random.uniform(k1, (), minval=c.vx_range[0], maxval=c.vx_range[1])
        yaw = jax.random.uniform(k2, (), minval=c.yaw_range[0], maxval=c.yaw_range[1])
        return jnp.array([vx, 0.0, yaw])

    def reset(self, rng, command=None, base_pose=None):
        """``base_pose`` (x, y, yaw) places the trunk on the floor plane (default: the origin,
        facing +x)."""
        k_cmd, k_q = jax.random.split(rng)
        qpos = self.init_q.at[7:].add(jax.random.uniform(k_q, (12,), minval=-0.05, maxval=0.05))
        if base_pose is not None:
            x, y, yaw = jnp.asarray(base_pose, jnp.float32)
            half = jnp.stack([jnp.cos(yaw / 2), 0.0 * yaw, 0.0 * yaw, jnp.sin(yaw / 2)])
            qpos = qpos.at[0:2].set(jnp.stack([x, y])).at[3:7].set(half)
        data = mjx.make_data(self.sys).replace(qpos=qpos, ctrl=self.default_joints)
        data = mjx.forward(self.sys, data)
        cmd = self.sample_command(k_cmd) if command is None else jnp.asarray(command, jnp.float32)
        info = {
            "command": cmd,
            "last_act": jnp.zeros(ACTION_SIZE),
            "air_time": jnp.zeros(4),
            "last_contact": jnp.ones(4, bool),
            "rng": rng,
        }
        metrics = {name: jnp.zeros(()) for name in _REWARD_NAMES}
        obs = self._obs(data, info, *self._kinematics(data))
        return State(data, obs, jnp.zeros(()), jnp.zeros(()), metrics, info)

    def step(self, state, action):
        c = self.cfg
        action = jnp.clip(jnp.nan_to_num(action), -1.0, 1.0)
        target = jnp.clip(self.default_joints + c.action_scale * action, self.lower, self.upper)
        data0 = state.pipeline_state.replace(ctrl=target)
        data = jax.lax.fori_loop(0, self.n_substeps, lambda _, d: mjx.step(self.sys, d), data0)
        info = dict(state.info)
        contact = self._foot_contact(data)
        first = contact & ~info["last_contact"]
        air = info["air_time"] + c.ctrl_dt
        kin = self._kinematics(data)
        terms = self._reward_terms(data, kin, action, info, first, air)
        info["air_time"] = jnp.where(contact, 0.0, air)
        info["last_contact"] = contact
        fell = self._fell(data)
        bad = ~jnp.all(jnp.isfinite(data.qpos)) | ~jnp.all(jnp.isfinite(data.qvel))
        done = fell | bad
        terms["termination"] = done.astype(jnp.float32)
        weights = {k: getattr(c, f"w_{k}") for k in _REWARD_NAMES}
        reward = c.ctrl_dt * sum(weights[k] * terms[k] for k in _REWARD_NAMES)
        reward = jnp.where(bad, -1.0, jnp.nan_to_num(reward))
        info["last_act"] = action
        obs = jnp.where(bad, 0.0, self._obs(data, info, *kin))
        return state.replace(
            pipeline_state=data,
            obs=obs,
            reward=reward,
            done=done.astype(jnp.float32),
            metrics={**state.metrics, **{k: terms[k] for k in _REWARD_NAMES}},
            info=info,
        )

    # -- pieces ---------------------------------------------------------------------------
    def body_velocity(self, data):
        """(linear velocity [3] in the body frame, angular velocity [3] in the body frame)."""
        # the free joint's angular velocity is already in the body frame
        return inv_rotate(data.qvel[:3], data.qpos[3:7]), data.qvel[3:6]

    def _kinematics(self, data):
        """(body-frame linear velocity, angular velocity, gravity direction) of the trunk."""
        v, w = self.body_velocity(data)
        return v, w, inv_rotate(jnp.array([0.0, 0.0, -1.0]), data.qpos[3:7])

    def _obs(self, data, info, v, w, g):
        return jnp.concatenate(
            [
                v,
                w,
                g,
                info["command"],
                data.qpos[7:] - self.default_joints,
                data.qvel[6:] * 0.1,
                info["last_act"],
            ]
        )

    def _foot_contact(self, data):
        c = data._impl.contact if hasattr(data, "_impl") else data.contact
        g1, g2, close = c.geom1[:, None], c.geom2[:, None], (c.dist < 1e-3)[:, None]
        pair = ((g1 == self.feet) & (g2 == self.floor)) | ((g2 == self.feet) & (g1 == self.floor))
        return jnp.any(pair & close, axis=0)  # [4]: each foot touching the floor

    def _fell(self, data):
        q = data.qpos[3:7]
        up_z = 1 - 2 * (q[1] ** 2 + q[2] ** 2)
        return (up_z < self.cfg.fall_cos_tilt) | (data.qpos[2] < self.cfg.fall_height)

    def _reward_terms(self, data, kin, action, info, first_contact, air_time):
        c = self.cfg
        v, w, g = kin
        cmd = info["command"]
        moving = jnp.linalg.norm(cmd) > 0.05
        return {
            "tracking_lin_vel": jnp.exp(-jnp.sum((cmd[:2] - v[:2]) ** 2) / c.tracking_sigma),
            "tracking_ang_vel": jnp.exp(-((cmd[2] - w[2]) ** 2) / c.tracking_sigma),
            "lin_vel_z": v[2] ** 2,
            "ang_vel_xy": jnp.sum(w[:2] ** 2),
            "orientation": jnp.sum(g[:2] ** 2),
            "torques": jnp.sum(data.actuator_force**2),
            "action_rate": jnp.sum((action - info["last_act"]) ** 2),
            "feet_air_time": jnp.sum((air_time - 0.1) * first_contact) * moving,
            "termination": jnp.zeros(()),
        }


_REWARD_NAMES = (
    "tracking_lin_vel",
    "tracking_ang_vel",
    "lin_vel_z",
    "ang_vel_xy",
    "orientation",
    "torques",
    "action_rate",
    "feet_air_time",
    "termination",
)


def make_env(cfg: JoystickConfig | None = None) -> Go1Joystick:
    return Go1Joystick(cfg)
