"""The sb3 agent: a PPO model.zip trained on StateObservation, evaluated through --agent."""

import json

import gymnasium as gym
import numpy as np
import pytest
import torch
from stable_baselines3 import PPO

from flowvla_bench.cli import main
from flowvla_bench.envs.wrappers import StateObservation
from flowvla_bench.harness.agent import checkpoint_hash, load_spec
from flowvla_bench.harness.builtin_agents import SB3Agent

TASK_ID = "FlowVLA/LiberoSpatial-T00-v0"


def state_env(max_steps: int = 40) -> gym.Env:
    return StateObservation(gym.make(TASK_ID, obs_mode="proprio", max_episode_steps=max_steps))


def test_state_observation_is_proprio_then_object_poses():
    env = state_env()
    try:
        obs, _ = env.reset(seed=0, options={"init_state": 3})
        names = env.state_names
        assert names and all(not env.unwrapped.scene.entities[n].info.fixture for n in names)
        assert obs.shape == env.observation_space.shape == (8 + 7 * len(names),)
        np.testing.assert_allclose(obs[:8], env.unwrapped.proprio())
        first = env.unwrapped.scene.body_pos(names[0])
        np.testing.assert_allclose(obs[8:11], first, atol=1e-6)
        assert np.linalg.norm(obs[11:15]) == pytest.approx(1.0, abs=1e-5), "a unit quaternion"
    finally:
        env.close()


def test_ppo_model_trained_on_state_observations_runs_through_the_agent_spec(tmp_path):
    env = state_env()
    model = PPO("MlpPolicy", env, n_steps=128, batch_size=64, n_epochs=1, seed=0, device="cpu")
    model.learn(total_timesteps=256)
    model.save(tmp_path / "model.zip")
    env.close()
    spec = tmp_path / "ppo.toml"
    spec.write_text(f'class = "flowvla_bench.harness.builtin_agents:SB3Agent"\n'
                    f'checkpoint = "{tmp_path / "model.zip"}"\ntrain_seed = 0\n'
                    '[settings]\nalgo = "PPO"\n')
    out = tmp_path / "sb3.jsonl"
    main(["run", "--agent", str(spec), "--suite", "libero_spatial", "--tasks", "0",
          "--trials", "2", "--max-steps", "20", "--out", str(out)])
    records = [json.loads(line) for line in out.read_text().splitlines()]
    assert len(records) == 2
    for r in records:
        assert r["agent"] == "ppo" and r["train_seed"] == 0
        assert r["checkpoint_hash"] == checkpoint_hash(tmp_path / "model.zip")
        assert r["steps"] == 20 and r["failure_reason"] == "step limit 20 reached", r


def test_sb3_agent_acts_like_the_model_it_loads(tmp_path):
    env = state_env()
    model = PPO("MlpPolicy", env, n_steps=64, batch_size=32, seed=1, device="cpu")
    model.save(tmp_path / "model.zip")
    agent = SB3Agent(checkpoint=tmp_path / "model.zip")
    obs, _ = env.reset(seed=0, options={"init_state": 0})
    agent.reset("", {"observation_space": env.observation_space,
                     "action_space": env.action_space})
    chunk = agent.act(obs)
    expected, _ = model.predict(obs, deterministic=True)
    assert chunk.shape == (1, 7)
    np.testing.assert_allclose(chunk[0], expected, rtol=1e-6)
    env.close()


def test_sb3_agent_refuses_models_that_need_unpickling(tmp_path):
    env = state_env()
    PPO("MlpPolicy", env, n_steps=64, batch_size=32, device="cpu",
        policy_kwargs={"activation_fn": torch.nn.Tanh}).save(tmp_path / "model.zip")
    agent = SB3Agent(checkpoint=tmp_path / "model.zip")
    with pytest.raises(ValueError, match=r"\['policy_kwargs'\] can only be loaded by "
                                         "unpickling; set trust_pickle"):
        agent.reset("", {"observation_space": env.observation_space,
                         "action_space": env.action_space})
    env.close()


def test_sb3_spec_without_checkpoint_says_how_to_give_one():
    spec = load_spec("sb3")
    assert spec.checkpoint is None
    with pytest.raises(ValueError, match="needs a checkpoint"):
        SB3Agent(checkpoint=None)
