"""The sb3 agent: a PPO model.zip trained on StateObservation, evaluated through --agent."""

import json
import zipfile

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
    env.close()
    with pytest.raises(ValueError, match=r"\['policy_kwargs'\] can only be loaded by "
                                         "unpickling; set trust_pickle"):
        SB3Agent(checkpoint=tmp_path / "model.zip")


def test_sb3_spec_without_checkpoint_says_how_to_give_one():
    spec = load_spec("sb3")
    assert spec.checkpoint is None
    with pytest.raises(ValueError, match="needs a checkpoint"):
        SB3Agent(checkpoint=None)


class Flat(gym.Env):
    """A do-nothing env: just the spaces a model is made for."""

    def __init__(self, obs: int, act: int):
        self.observation_space = gym.spaces.Box(-1, 1, (obs,), np.float32)
        self.action_space = gym.spaces.Box(-1, 1, (act,), np.float32)


def test_a_corrupt_or_incompatible_model_zip_is_refused_when_the_agent_is_built(tmp_path):
    from stable_baselines3 import SAC

    (tmp_path / "junk.zip").write_bytes(b"not a zip")
    PPO("MlpPolicy", Flat(5, 1), device="cpu").save(tmp_path / "one_action.zip")
    SAC("MlpPolicy", Flat(5, 7), buffer_size=10, device="cpu").save(tmp_path / "sac.zip")
    PPO("MlpPolicy", Flat(5, 7), device="cpu").save(tmp_path / "ppo.zip")
    with zipfile.ZipFile(tmp_path / "ppo.zip") as src, \
            zipfile.ZipFile(tmp_path / "bad_weights.zip", "w") as dst:
        for item in src.namelist():
            dst.writestr(item, b"junk" if item == "policy.pth" else src.read(item))
    for name, why in (("junk", "junk.zip: not a stable-baselines3 model.zip"),
                      ("one_action", r"observations \(5,\) and actions \(1,\); the sb3 agent "
                                     r"needs flat state vectors and actions \(7,\)"),
                      ("sac", "policy comes from stable_baselines3.sac.policies, not from "
                              "stable_baselines3.common.policies as PPO's: set algo"),
                      ("bad_weights", "cannot be loaded as a PPO MlpPolicy model")):
        with pytest.raises(ValueError, match=why):
            SB3Agent(checkpoint=tmp_path / f"{name}.zip", algo="PPO")


def test_a_model_of_another_tasks_observations_stops_the_run_with_one_error(tmp_path, capsys):
    PPO("MlpPolicy", Flat(5, 7), device="cpu").save(tmp_path / "model.zip")
    out = tmp_path / "sb3.jsonl"
    with pytest.raises(SystemExit):
        main(["run", "--agent", "sb3", "--checkpoint", str(tmp_path / "model.zip"),
              "--suite", "libero_spatial", "--tasks", "0", "--trials", "2", "--max-steps", "5",
              "--out", str(out)])
    err = capsys.readouterr().err.splitlines()[-1]
    assert err.startswith("error: agent sb3: ") and "observes vectors of shape (5,)" in err, err
    assert not out.exists() or not out.read_text(), "no episode recorded as failed"
