"""The fast render path changes pixels only, never physics; GL contexts and forks."""

import ctypes.util
import os

import numpy as np
import pytest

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


FORK_SCRIPT = """
import os
import flowvla_bench  # noqa: F401  (MUJOCO_GL)
import mujoco
from flowvla_bench.sim import gl_contexts

model = mujoco.MjModel.from_xml_string("<mujoco><worldbody><geom size='.1'/></worldbody></mujoco>")

def render():
    renderer = gl_contexts.new_context(model, 8, 8)
    renderer.update_scene(mujoco.MjData(model))
    renderer.render()
    return renderer

def in_a_forked_child():
    pid = os.fork()
    if pid == 0:
        try:
            gl_contexts.free([render()])
        except RuntimeError as exc:
            os._exit(3 if "forked from one that had rendered" in str(exc) else 4)
        os._exit(0)
    return os.waitstatus_to_exitcode(os.waitpid(pid, 0)[1])

live = render()
print("live", in_a_forked_child())
gl_contexts.free([live])
print("freed", in_a_forked_child())
"""


@pytest.mark.parametrize("backend", ["egl", "osmesa"])
def test_a_child_forked_after_rendering_renders_or_says_why_it_cannot(backend, fresh_python):
    """Never a hang: with EGL, freeing the last context makes forked children able to render;
    a live context (or OSMesa, once used) makes their first context raise, naming the fix."""
    if not ctypes.util.find_library({"egl": "EGL", "osmesa": "OSMesa"}[backend]):
        pytest.skip(f"no {backend}")
    env = {**os.environ, "MUJOCO_GL": backend, "PYOPENGL_PLATFORM": backend}
    out = fresh_python(FORK_SCRIPT, env=env)
    freed = 0 if backend == "egl" else 3
    assert out.stdout.split() == ["live", "3", "freed", str(freed)], out.stdout + out.stderr
