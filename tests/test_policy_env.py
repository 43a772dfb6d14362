"""The Go1 joystick task behind the ``policy`` locomotion mode (no training here: PPO runs on a
GPU, ``experiments/train_go1_policy.py``). One compiled reset and one compiled 10-step rollout
serve every check, to keep the MJX compile cost to one."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

pytest.importorskip("brax")

from mjx_env.policy import ACTION_SIZE, OBS_SIZE, JoystickConfig, make_env  # noqa: E402


def test_joystick_task_reset_reward_fall_and_bad_actions():
    env = make_env(JoystickConfig())
    assert env.observation_size == OBS_SIZE and env.action_size == ACTION_SIZE
    reset = jax.jit(env.reset)
    run = jax.jit(
        lambda st, a: jax.lax.scan(lambda s, _: (env.step(s, a), s.done), st, None, length=10)
    )

    # reset: a sampled command inside the ranges, observed; gravity straight down (upright)
    st = reset(jax.random.key(0))
    cmd = np.asarray(st.info["command"])
    assert -0.5 <= cmd[0] <= 1.0 and cmd[1] == 0.0 and -1.0 <= cmd[2] <= 1.0
    np.testing.assert_allclose(np.asarray(st.obs[9:12]), cmd)
    np.testing.assert_allclose(np.asarray(st.obs[6:9]), [0, 0, -1], atol=1e-3)

    # standing with the zero command for 0.2 s: no fall, positive reward, tracking terms high
    still = st.replace(info={**st.info, "command": jnp.zeros(3)})
    end, dones = run(still, jnp.zeros(ACTION_SIZE))
    assert not bool(jnp.any(dones)) and float(end.done) == 0.0
    assert 0.2 < float(end.pipeline_state.qpos[2]) < 0.33
    assert float(end.metrics["tracking_lin_vel"]) > 0.5
    assert float(end.metrics["tracking_ang_vel"]) > 0.5
    assert np.isfinite(float(end.reward)) and float(end.reward) > 0

    # a robot laid on its side (90 degrees about x) is a fall at the first step
    q = st.pipeline_state.qpos.at[3:7].set(jnp.array([0.7071, 0.7071, 0.0, 0.0]))
    _, dones = run(st.replace(pipeline_state=st.pipeline_state.replace(qpos=q)), jnp.zeros(12))
    assert float(dones[1]) == 1.0

    # NaN actions are treated as zero: observations and rewards stay finite
    end, _ = run(st, jnp.full(ACTION_SIZE, jnp.nan, jnp.float32))  # strong: no second compile
    assert bool(jnp.all(jnp.isfinite(end.obs))) and np.isfinite(float(end.reward))
