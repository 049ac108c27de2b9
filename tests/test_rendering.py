"""The fast render path changes pixels only, never physics."""

import numpy as np

from flowvla_bench.envs.task_env import TaskSuiteEnv


def _rollout(robot_mesh):
    env = TaskSuiteEnv(suite="libero_spatial", task=0, camera_size=64, robot_mesh=robot_mesh)
    try:
        obs, _ = env.reset(options={"init_state": 3})
        actions = np.random.default_rng(0).uniform(-1, 1, (10, 7))
        for a in actions:
            obs = env.step(a)[0]
        return env.scene.sim.get_state().flatten(), obs
    finally:
        env.close()


def test_lowpoly_and_full_robot_meshes_give_identical_physics():
    state_low, obs_low = _rollout("lowpoly")
    state_full, obs_full = _rollout("full")
    assert np.array_equal(state_low, state_full)
    assert np.array_equal(obs_low["proprio"], obs_full["proprio"])
    # Both draw the scene; they differ only where the robot is.
    diff = np.abs(obs_low["agentview_rgb"].astype(int) - obs_full["agentview_rgb"]).max(axis=2)
    assert 0 < (diff > 30).mean() < 0.25
