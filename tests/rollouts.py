"""Shared by the variant tests: a short rollout's observations and physical states."""

import numpy as np


def physical_state(env) -> np.ndarray:
    return env.unwrapped.scene.sim.get_state().flatten()


def rollout(env, variant=None, init_state=0, seed=None, *, steps):
    options = {"init_state": init_state, **({"variant": variant} if variant is not None else {})}
    obs, info = env.reset(seed=seed, options=options)
    frames, states = [obs], [physical_state(env)]
    for a in steps:
        frames.append(env.step(a)[0])
        states.append(physical_state(env))
    return frames, states, info


def before_and_after_first_render(env, variant, *, steps):
    """Frames of ``variant`` given at construction of a fresh env (before its renderer
    exists), and given at reset to ``env``, which has rendered already."""
    from flowvla_bench.envs.task_env import TaskSuiteEnv

    after, _, _ = rollout(env, variant, steps=steps)
    fresh = TaskSuiteEnv(task=0, camera_size=64, variant=variant)
    try:
        before, _, _ = rollout(fresh, steps=steps)
    finally:
        fresh.close()
    return before, after
