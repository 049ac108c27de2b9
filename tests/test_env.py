"""The Gymnasium API: registration, spaces, determinism, bad input, instability."""

import subprocess
import sys

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import flowvla_bench  # noqa: F401  (registers the ids)
from flowvla_bench.envs.registration import register_envs

ALL_IDS = register_envs()


@pytest.fixture(scope="module")
def env():
    env = gym.make("FlowVLA/LiberoSpatial-v0")
    yield env
    env.close()


def test_suite_and_per_task_ids_are_registered():
    assert "FlowVLA/LiberoSpatial-v0" in ALL_IDS
    assert [i for i in ALL_IDS if i.startswith("FlowVLA/LiberoSpatial-T")] == [
        f"FlowVLA/LiberoSpatial-T{i:02d}-v0" for i in range(10)]
    assert gym.spec("FlowVLA/LiberoSpatial-v0").max_episode_steps == 220


@pytest.mark.parametrize("env_id", ALL_IDS)
def test_check_env_passes(env_id):
    env = gym.make(env_id, camera_size=64)
    try:
        check_env(env.unwrapped, skip_render_check=True)
    finally:
        env.close()


def test_observation_layout_and_info_keys(env):
    obs, info = env.reset(seed=0, options={"task": 3, "init_state": 7})
    assert obs["agentview_rgb"].shape == (128, 128, 3) and obs["agentview_rgb"].dtype == np.uint8
    assert obs["eye_in_hand_rgb"].shape == (128, 128, 3)
    assert obs["proprio"].shape == (8,) and obs["proprio"].dtype == np.float32
    assert info["instruction"] == env.unwrapped.instruction
    assert info["instruction"].startswith("pick up the black bowl on the cookie box")
    assert (info["task_index"], info["init_state"]) == (3, 7)
    _, reward, terminated, truncated, info = env.step(np.zeros(7))
    assert info["is_success"] is False and info["success"] is False and reward == 0.0


def test_images_are_upright(env):
    obs, _ = env.reset(options={"task": 0, "init_state": 0})
    view = obs["agentview_rgb"].astype(float).mean(axis=2)
    # The near table edge (white) is at the bottom; the floor and robot are at the top.
    assert view[-8:].mean() > view[:8].mean() + 20
    wrist = obs["eye_in_hand_rgb"].astype(float).mean(axis=2)
    # The (dark) fingers enter the wrist view from the bottom edge.
    assert wrist[-6:].mean() < wrist[:6].mean() - 40


def test_same_seed_same_actions_bit_identical(env):
    actions = np.random.default_rng(1).uniform(-1, 1, (15, 7))

    def rollout():
        obs, _ = env.reset(seed=123)
        out = [obs]
        for a in actions:
            out.append(env.step(a)[0])
        return out

    first, second = rollout(), rollout()
    for a, b in zip(first, second, strict=True):
        for key in a:
            assert np.array_equal(a[key], b[key]), f"{key} differs between identical rollouts"


def test_plain_seed_picks_task_and_state(env):
    _, info_a = env.reset(seed=5)
    _, info_b = env.reset(seed=5)
    assert (info_a["task_index"], info_a["init_state"]) == (info_b["task_index"],
                                                            info_b["init_state"])


@pytest.mark.parametrize("bad, message", [
    (np.full(7, np.nan), "finite"),
    (np.array([0, 0, np.inf, 0, 0, 0, 0]), "finite"),
    (np.zeros(6), "shape"),
    (np.zeros((1, 7)), "shape"),
])
def test_bad_actions_raise_value_error(env, bad, message):
    env.reset(seed=0)
    with pytest.raises(ValueError, match=message):
        env.step(bad)


def test_out_of_range_action_is_clipped(env):
    env.reset(seed=0, options={"task": 0, "init_state": 0})
    obs_big = env.step(np.full(7, 5.0))[0]
    env.reset(seed=0, options={"task": 0, "init_state": 0})
    obs_one = env.step(np.ones(7))[0]
    assert np.array_equal(obs_big["proprio"], obs_one["proprio"])


def test_unknown_task_lists_valid_ones(env):
    with pytest.raises(ValueError, match="(?s)valid tasks:.*between_plate_ramekin"):
        env.reset(options={"task": "pick_up_the_spoon"})
    with pytest.raises(ValueError, match="out of range"):
        env.reset(options={"task": 10})
    with pytest.raises(ValueError, match="init_state"):
        env.reset(options={"init_state": 50})
    with pytest.raises(ValueError, match="valid: task, init_state, variant"):
        env.reset(options={"colour": "x"})


def test_camera_sizes_and_init_states_of_the_wrong_kind_or_range_are_refused(env):
    from flowvla_bench.envs.task_env import TaskSuiteEnv

    for size in (0, -4, 100_000, 64.0, True):
        with pytest.raises(ValueError, match=rf"camera_size must be an int in 1..480 .*got {size}"):
            TaskSuiteEnv(camera_size=size)
    for state in (True, 1.0):  # never read as state 1
        with pytest.raises(ValueError, match=rf"init_state must be an int in 0..49, got {state}"):
            env.reset(options={"task": 0, "init_state": state})


def test_unknown_suite_obs_mode_and_tessellation():
    from flowvla_bench.envs.task_env import TaskSuiteEnv

    with pytest.raises(ValueError, match="valid suites"):
        TaskSuiteEnv(suite="libero_nope")
    with pytest.raises(ValueError, match="obs_mode"):
        TaskSuiteEnv(obs_mode="depth")
    with pytest.raises(ValueError, match=r"tessellation must be one of \('coarse', 'full'\)"):
        TaskSuiteEnv(tessellation="low")
    with pytest.raises(ValueError, match=r"robot_mesh must be one of \('hull', 'lowpoly'"):
        TaskSuiteEnv(robot_mesh="low")
    for bad in ((), ("agentview", "agentview"), ("wrist",)):
        with pytest.raises(ValueError, match=r"distinct names from \('agentview', 'eye_in_hand'\)"):
            TaskSuiteEnv(cameras=bad)


def test_only_the_requested_cameras_are_observed_and_they_match_both_cameras():
    both = gym.make("FlowVLA/LiberoSpatial-T01-v0", camera_size=48)
    one = gym.make("FlowVLA/LiberoSpatial-T01-v0", camera_size=48, cameras=["eye_in_hand"])
    try:
        assert set(one.observation_space.spaces) == {"eye_in_hand_rgb", "proprio"}
        obs_both, _ = both.reset(options={"init_state": 2})
        obs_one, _ = one.reset(options={"init_state": 2})
        for _ in range(3):
            assert set(obs_one) == {"eye_in_hand_rgb", "proprio"}
            assert one.observation_space.contains(obs_one)
            # two cameras drawn in two GL contexts give each camera's own pixels
            assert np.array_equal(obs_one["eye_in_hand_rgb"], obs_both["eye_in_hand_rgb"])
            assert np.array_equal(both.unwrapped._render("agentview"), obs_both["agentview_rgb"])
            obs_both = both.step(np.full(7, 0.5))[0]
            obs_one = one.step(np.full(7, 0.5))[0]
    finally:
        both.close()
        one.close()


def test_instability_ends_episode_with_reason(env):
    env.reset(seed=0, options={"task": 0, "init_state": 0})
    scene = env.unwrapped.scene
    scene.mj_data.qvel[:] = 1e12  # blow the state up
    _, _, terminated, _, info = env.step(np.zeros(7))
    assert terminated and "failure_reason" in info and not info["is_success"]


def test_render_rgb_array_and_proprio_mode():
    env = gym.make("FlowVLA/LiberoSpatial-T01-v0", render_mode="rgb_array", obs_mode="proprio",
                   camera_size=64)
    try:
        obs, _ = env.reset(seed=0)
        assert set(obs) == {"proprio"}
        frame = env.render()
        assert frame.shape == (64, 64, 3) and frame.dtype == np.uint8 and frame.std() > 5
    finally:
        env.close()


ASYNC_SCRIPT = """
import gymnasium as gym, numpy as np
import flowvla_bench
envs = gym.make_vec("FlowVLA/LiberoSpatial-T02-v0", num_envs=2, vectorization_mode="async",
                    camera_size=32)
obs, info = envs.reset(seed=[0, 1])
assert obs["agentview_rgb"].shape == (2, 32, 32, 3)
obs, reward, term, trunc, info = envs.step(np.zeros((2, 7)))
assert reward.shape == (2,)
envs.close()
print("ok")
"""


def test_async_vector_env_steps():
    """In a fresh interpreter, as a user runs it (forked workers; this test process already
    holds GL contexts, which forked children must not inherit)."""
    out = subprocess.run([sys.executable, "-c", ASYNC_SCRIPT], capture_output=True, text=True,
                         timeout=300)
    assert out.returncode == 0 and out.stdout.strip().endswith("ok"), out.stderr[-2000:]


FORKED_VECTOR_ENVS_SCRIPT = """
import gymnasium as gym
import flowvla_bench
from stable_baselines3.common.vec_env import SubprocVecEnv

ID = "FlowVLA/LiberoSpatial-T02-v0"

def make():
    return gym.make(ID, camera_size=32)

env = make()
env.reset(seed=0)  # the parent renders, and keeps its env open
try:
    gym.make_vec(ID, num_envs=1, vectorization_mode="async", camera_size=32).reset(seed=0)
except RuntimeError as exc:  # the worker's error, passed on
    print("async refused:", exc)
try:
    SubprocVecEnv([make], start_method="fork").reset()
except EOFError:  # the worker died of it
    print("SubprocVecEnv refused")
env.close()
envs = gym.make_vec(ID, num_envs=2, vectorization_mode="async", camera_size=32)  # forks
assert envs.reset(seed=0)[0]["agentview_rgb"].shape == (2, 32, 32, 3)
envs.close()
vec = SubprocVecEnv([make, make], start_method="fork")
assert vec.reset()["agentview_rgb"].shape == (2, 32, 32, 3)
vec.close()
print("ok")
"""


def test_forked_vector_envs_render_after_the_parent_closed_its_env_and_never_hang(
        fresh_python):
    """gymnasium's AsyncVectorEnv and SB3's SubprocVecEnv with fork, after the parent has
    rendered: they work once its env is closed; before, they raise naming the fix."""
    out = fresh_python(FORKED_VECTOR_ENVS_SCRIPT, timeout=120)
    assert out.returncode == 0 and out.stdout.endswith("ok\n"), out.stdout + out.stderr[-3000:]
    why = "this process was forked from one that had rendered"
    assert f"async refused: {why}" in out.stdout, out.stdout
    assert "SubprocVecEnv refused" in out.stdout and why in out.stderr, out.stderr[-3000:]


def test_a_script_that_never_closes_its_env_or_raises_in_reset_exits_cleanly(fresh_python):
    script = ("import gymnasium as gym, flowvla_bench\n"
              "env = gym.make('FlowVLA/LiberoSpatial-T00-v0', camera_size=32)\n"
              "env.reset(seed=0)\n"  # renders, and is never closed
              "env.reset(options={'init_state': 99})\n")
    out = fresh_python(script)
    assert out.returncode == 1, out.stderr
    assert out.stderr.count("Traceback") == 1, f"only the script's own error:\n{out.stderr}"
    assert out.stderr.rstrip().endswith("init_state must be an int in 0..49, got 99")


def test_malformed_or_unplaceable_task_files_raise_clear_errors(spatial, tmp_path):
    from flowvla_bench.sim.bddl import BDDLError, load_bddl
    from flowvla_bench.sim.scene import BDDLScene

    text = spatial.task_files[0].read_text()
    broken = tmp_path / "broken.bddl"
    broken.write_text(text.replace("(:goal", "(:goal (", 1))
    with pytest.raises(BDDLError, match="broken.bddl:"):
        load_bddl(broken)
    unknown = tmp_path / "unknown.bddl"
    unknown.write_text(text.replace("ramekin_1 - ramekin", "ramekin_1 - spaceship"))
    with pytest.raises(ValueError, match="unknown object category 'spaceship'.*known"):
        BDDLScene(load_bddl(unknown))


def test_observe_on_demand_keeps_observations_in_its_space():
    from flowvla_bench.envs.wrappers import ObserveOnDemand

    env = ObserveOnDemand(gym.make("FlowVLA/LiberoSpatial-T00-v0", camera_size=64))
    try:
        check_env(env, skip_render_check=True)
        obs, _ = env.reset(seed=0, options={"init_state": 0})
        env.observe_next = False
        skipped, _, _, _, info = env.step(np.zeros(7))
        assert info["images_stale"] and env.observation_space.contains(skipped)
        assert np.array_equal(skipped["agentview_rgb"], obs["agentview_rgb"])
        assert not np.array_equal(skipped["proprio"], obs["proprio"]), "proprio is live"
        env.observe_next = True
        fresh, _, _, _, info = env.step(np.array([0.0, 0, 0.5, 0, 0, 0, 0]))
        assert "images_stale" not in info and env.observation_space.contains(fresh)
        assert not np.array_equal(fresh["agentview_rgb"], obs["agentview_rgb"]), "drawn again"
    finally:
        env.close()


def test_state_observation_passes_check_env():
    from flowvla_bench.envs.wrappers import StateObservation

    env = StateObservation(gym.make("FlowVLA/LiberoSpatial-T00-v0", obs_mode="proprio"))
    try:
        check_env(env, skip_render_check=True)
    finally:
        env.close()
