"""The Meta-World suite: ids, the shared interface, determinism, upright images, experts."""

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import flowvla_bench  # noqa: F401  (registers the ids)
from flowvla_bench.commands.metaworld import run_metaworld_expert
from flowvla_bench.envs.metaworld_env import MT10_TASKS, TASKS, MetaWorldEnv, metaworld_id
from flowvla_bench.envs.registration import register_metaworld_envs

MW_IDS = register_metaworld_envs()


def test_every_v3_task_has_an_id_an_instruction_and_a_policy():
    from metaworld.env_dict import ALL_V3_ENVIRONMENTS, MT10_V3
    from metaworld.policies import ENV_POLICY_MAP

    assert [f"{t}-v3" for t in TASKS] == list(ALL_V3_ENVIRONMENTS)
    assert [f"{t}-v3" for t in MT10_TASKS] == list(MT10_V3)
    assert set(ENV_POLICY_MAP) == set(ALL_V3_ENVIRONMENTS)
    assert all(len(TASKS[t].split()) >= 2 for t in TASKS), "every task needs an instruction"
    assert "FlowVLA/MetaWorld-PickPlace-v0" in MW_IDS and "FlowVLA/MetaWorldMT10-v0" in MW_IDS
    assert len(MW_IDS) == 51 and metaworld_id("button-press-topdown-wall") in MW_IDS


@pytest.mark.parametrize("env_id", ["FlowVLA/MetaWorld-PickPlace-v0", "FlowVLA/MetaWorldMT10-v0"])
def test_check_env_passes(env_id):
    env = gym.make(env_id, camera_size=64)
    try:
        check_env(env.unwrapped, skip_render_check=True)
    finally:
        env.close()


@pytest.fixture(scope="module")
def mt10():
    env = gym.make("FlowVLA/MetaWorldMT10-v0", camera_size=64)
    yield env
    env.close()


def test_same_observation_dict_and_info_keys(mt10):
    obs, info = mt10.reset(options={"task": "pick-place", "init_state": 3})
    assert set(obs) == {"agentview_rgb", "eye_in_hand_rgb", "proprio"}
    assert obs["agentview_rgb"].shape == (64, 64, 3) and obs["agentview_rgb"].dtype == np.uint8
    assert obs["proprio"].shape == (8,) and obs["proprio"].dtype == np.float32
    assert info["instruction"] == "pick up the puck and place it at the goal"
    assert (info["task"], info["task_index"], info["init_state"]) == ("pick-place", 2, 3)
    _, reward, terminated, _, info = mt10.step(np.zeros(4))
    assert {"is_success", "success", "instruction", "task", "task_index"} <= set(info)
    assert info["success"] is False and reward == 0.0 and not terminated


def test_camera_sizes_and_init_states_of_the_wrong_kind_or_range_are_refused(mt10):
    for size in (0, 100_000, 64.0):
        with pytest.raises(ValueError, match=rf"camera_size must be an int in 1..480 .*got {size}"):
            MetaWorldEnv(camera_size=size)
    for state in (True, 1.0):
        with pytest.raises(ValueError, match=rf"init_state must be an int in 0..49, got {state}"):
            mt10.reset(options={"task": 0, "init_state": state})


def test_same_seed_gives_the_same_episode(mt10):
    actions = np.random.default_rng(0).uniform(-1, 1, (20, 4))

    def rollout(seed):
        obs, info = mt10.reset(seed=seed)
        out = [obs]
        out += [mt10.step(a)[0] for a in actions]
        return info["task"], out

    task_a, first = rollout(7)
    rollout(8)  # a different episode in between must leave no trace
    task_b, second = rollout(7)
    assert task_a == task_b
    for a, b in zip(first, second, strict=True):
        for key in a:
            assert np.array_equal(a[key], b[key]), f"{key} differs between same-seed episodes"


def test_init_states_are_distinct_and_fixed():
    env = MetaWorldEnv(tasks=["pick-place"], obs_mode="proprio")
    try:
        env.reset(options={"init_state": 0})
        goal0 = env.state_obs[-3:].copy()
        env.reset(options={"init_state": 1})
        goal1 = env.state_obs[-3:].copy()
        env.reset(options={"init_state": 0})
        assert np.array_equal(env.state_obs[-3:], goal0)
        assert not np.allclose(goal0, goal1), "init states 0 and 1 should differ"
    finally:
        env.close()


def test_agentview_is_upright():
    """Lifting the puck 25 cm must move it up in the image, not down."""
    env = MetaWorldEnv(tasks=["pick-place"], camera_size=128)
    try:
        env.reset(options={"init_state": 0})
        mw = env.mw_env
        puck = [g for g in range(mw.model.ngeom) if mw.model.geom_bodyid[g] ==
                mw.model.body("obj").id]
        mw.model.geom_rgba[puck] = (0.0, 1.0, 0.0, 1.0)

        def puck_row():
            import mujoco

            mujoco.mj_forward(mw.model, mw.data)
            img = env._render("agentview").astype(int)
            green = (img[..., 1] > img[..., 0] + 30) & (img[..., 1] > img[..., 2] + 30)
            assert green.sum() > 3, "the puck should be visible in the agentview"
            return np.nonzero(green)[0].mean()

        low = puck_row()
        mw.data.joint("objjoint").qpos[2] += 0.25
        assert puck_row() < low - 5, "a higher puck must appear higher: the image is upside down"
    finally:
        env.close()


@pytest.mark.parametrize("task", ["reach", "pick-place"])
def test_scripted_policy_solves_the_task(task):
    results = run_metaworld_expert(task, [0, 1])
    assert all(r["success"] for r in results), results


def test_bad_input_gets_clear_errors(mt10):
    mt10.reset(seed=0)
    with pytest.raises(ValueError, match=r"shape \(4,\)"):
        mt10.step(np.zeros(7))
    with pytest.raises(ValueError, match="finite"):
        mt10.step(np.array([0, np.nan, 0, 0]))
    with pytest.raises(ValueError, match="valid tasks: reach, push"):
        mt10.reset(options={"task": "assembly"})
    with pytest.raises(ValueError, match="valid tasks:"):
        MetaWorldEnv(tasks=["pick-pleace"])
    with pytest.raises(ValueError, match="init_state"):
        mt10.reset(options={"init_state": 50})
    with pytest.raises(ValueError, match="distinct names from"):
        MetaWorldEnv(cameras=("corner",))


@pytest.mark.slow
def test_mt10_experts_succeed_mostly():
    from flowvla_bench.commands.metaworld import evaluate_metaworld_experts

    results = evaluate_metaworld_experts(list(MT10_TASKS), 10, 2)
    assert np.mean([r["success"] for r in results]) >= 0.9


def test_only_the_requested_cameras_are_rendered():
    env = MetaWorldEnv(task="reach", camera_size=32, cameras=("agentview",))
    try:
        obs, _ = env.reset(options={"init_state": 0})
        assert set(obs) == {"agentview_rgb", "proprio"} == set(env.observation_space.spaces)
    finally:
        env.close()
