"""Baselines: tiny BC and Diffusion Policy runs lower their loss, resume exactly, refuse
mismatched checkpoints, and act through ``flowvla-bench run``; the shaped reward follows an
expert's episode stage by stage; a PPO state policy trained with it runs as ``ppo-state``.

The data is a small synthetic LIBERO-layout dataset: a coloured square whose colour says
the task, and actions that depend on the task and on the square's position, so images and
language both carry what the networks need.
"""

import json
from pathlib import Path

import gymnasium as gym
import h5py
import numpy as np
import pytest
import torch

from flowvla_bench.cli import main
from flowvla_bench.data.layout import demo_files
from flowvla_bench.envs.shaped_reward import RewardWeights, ShapedReward
from flowvla_bench.harness.agent import checkpoint_hash, load_spec
from flowvla_bench.models import trainer
from flowvla_bench.models.baselines import dataset as D
from flowvla_bench.models.baselines import train as T
from flowvla_bench.models.baselines.checkpoint import CheckpointError, load_checkpoint
from flowvla_bench.models.baselines.config import BaselineConfig
from flowvla_bench.models.baselines.encoders import ResNet18, SpatialSoftmax
from flowvla_bench.models.baselines.policy import BaselinePolicy
from flowvla_bench.models.proprio import proprio_features
from flowvla_bench.models.trainer import read_log, spread_indices

INSTRUCTIONS = ["push the red square right", "push the blue square down"]
K, STRIDE, SIZE = 5, 10, 32


def write_suite(folder: Path, demos: int = 3) -> Path:
    folder.mkdir(parents=True, exist_ok=True)
    for task, text in enumerate(INSTRUCTIONS):
        color = (220, 30, 30) if task == 0 else (30, 30, 220)
        direction = np.array([1.0, 0.0]) if task == 0 else np.array([0.0, 1.0])
        with h5py.File(folder / f"task{task}_demo.hdf5", "w") as f:
            data = f.create_group("data")
            data.attrs["language_instruction"] = text
            for d in range(demos):
                g = data.create_group(f"demo_{d}")
                steps = K * STRIDE
                t = np.arange(steps)
                actions = np.zeros((steps, 7))
                actions[:, :2] = direction * (0.4 + 0.1 * d) * (1 - t / steps)[:, None]
                actions[:, 6] = np.where(t > steps // 2, 1.0, -1.0)
                pos = np.array([2.0 + 2 * d, 2.0 + 2 * d]) + np.cumsum(actions[:, :2], 0) / 2
                kf = np.arange(0, steps, STRIDE)
                frames = np.zeros((len(kf), SIZE, SIZE, 3), np.uint8)
                for i, s in enumerate(kf):
                    x, y = np.clip(pos[s].astype(int), 0, SIZE - 8)
                    frames[i, y:y + 8, x:x + 8] = color
                g["actions"] = actions
                g["obs/keyframe_index"] = kf
                g["obs/agentview_rgb"] = frames
                g["obs/eye_in_hand_rgb"] = frames[:, ::-1]
                g["obs/ee_pos"] = np.c_[pos / SIZE, np.zeros(steps)]
                g["obs/ee_ori"] = np.zeros((steps, 3))
                g["obs/gripper_states"] = np.c_[actions[:, 6:], -actions[:, 6:]] * 0.04
    return folder


@pytest.fixture(scope="module")
def suite(tmp_path_factory) -> Path:
    return write_suite(tmp_path_factory.mktemp("baseline_data"))


def tiny(agent: str, data: Path, out: Path, steps: int = 60, **overrides) -> T.BaselineTrainArgs:
    return T.BaselineTrainArgs(agent=agent, data=data, out=out, config="tiny", steps=steps,
                               save_every=10, threads=1, overrides=overrides)


@pytest.fixture(scope="module")
def trained(suite, tmp_path_factory) -> dict[str, Path]:
    """A tiny MiniLM-conditioned checkpoint of each baseline (``<out>/last``)."""
    root = tmp_path_factory.mktemp("baseline_runs")
    return {agent: T.train(tiny(agent, suite, root / agent)) for agent in ("bc", "diffusion")}


def test_sample_chunks_come_from_the_keyframes_and_pad_with_the_last_action(suite):
    files = demo_files(suite)
    samples = D.load_samples(files, image_size=32, chunk=16, require=10)
    # 2 tasks x 3 demos x 5 keyframes (the last keyframe at step 40 still has 10 steps)
    assert len(samples) == 30 and samples.instructions == INSTRUCTIONS
    with h5py.File(files[0]) as f:
        actions = f["data/demo_0/actions"][()]
    np.testing.assert_allclose(samples.actions[1], actions[10:26])
    last = samples.actions[4]  # keyframe 40: steps 40..49, then step 49 repeated
    np.testing.assert_allclose(last[:10], actions[40:50])
    np.testing.assert_allclose(last[10:], np.repeat(actions[49:50], 6, 0))
    held = D.load_samples(files, 32, 16, holdout_every=3, split="val")
    assert held.episodes == 2, "demo_2 of each task is held out"
    half = D.load_samples(files, 32, 16, data_fraction=0.5)
    assert half.episodes == 4, "the first ceil(0.5 * 3) = 2 demos of each of the 2 tasks"


@pytest.mark.parametrize("agent,language,pool", [("bc", "minilm", "avg"),
                                                 ("bc", "minilm", "spatial-softmax"),
                                                 ("diffusion", "learned", "avg")])
def test_tiny_training_lowers_the_loss(agent, language, pool, suite, tmp_path):
    args = tiny(agent, suite, tmp_path / "run", language=language, pool=pool)
    cfg = T.make_config(args)
    samples = T.training_samples(cfg, demo_files(suite))
    norms = (D.Normaliser.fit(samples.actions, cfg.normalise),
             D.Normaliser.fit(samples.proprio, cfg.normalise))
    before = T.evaluation_loss(T.initial_network(cfg, samples.instructions, 0), samples, norms)
    net, data, meta = load_checkpoint(T.train(args))
    after = T.evaluation_loss(net, samples, (D.Normaliser.from_dict(meta["action_stats"]),
                                             D.Normaliser.from_dict(meta["proprio_stats"])))
    assert data["step"] == 60 and meta["instructions"] == INSTRUCTIONS
    # the noise-prediction loss has a floor well above zero, so diffusion falls less
    ratio = 0.7 if agent == "bc" else 0.8
    assert after < ratio * before, f"{agent}: loss {before:.4f} -> {after:.4f} after 60 steps"
    rows = read_log(tmp_path / "run")
    assert [r["step"] for r in rows] == list(range(1, 61))


def test_killed_run_resumes_to_the_same_weights(suite, tmp_path, monkeypatch):
    straight = load_checkpoint(T.train(tiny("bc", suite, tmp_path / "a", steps=30,
                                            language="learned")))[0]
    real = trainer.step_generator

    def dies_at_step_15(seed, step):
        if step == 15:
            raise KeyboardInterrupt("killed")
        return real(seed, step)

    monkeypatch.setattr(trainer, "step_generator", dies_at_step_15)
    with pytest.raises(KeyboardInterrupt):
        T.train(tiny("bc", suite, tmp_path / "b", steps=30, language="learned"))
    assert json.loads((tmp_path / "b/last/config.json").read_text())["step"] == 10
    monkeypatch.setattr(trainer, "step_generator", real)
    resumed = load_checkpoint(T.train(tiny("bc", suite, tmp_path / "b", steps=30,
                                           language="learned")))[0]
    for (name, a), (_, b) in zip(straight.state_dict().items(), resumed.state_dict().items(),
                                 strict=True):
        torch.testing.assert_close(a, b, msg=f"{name} differs after resume")
    assert [r["step"] for r in read_log(tmp_path / "b")] == list(range(1, 31))


def test_resume_with_another_architecture_is_refused(suite, tmp_path):
    T.train(tiny("bc", suite, tmp_path / "run", steps=10, language="learned"))
    with pytest.raises(CheckpointError, match=r"cannot resume.*width: checkpoint 8, now 16"):
        T.train(tiny("bc", suite, tmp_path / "run", steps=20, language="learned", width=16))


def test_bad_checkpoints_say_what_is_wrong(trained, tmp_path):
    with pytest.raises(ValueError, match="needs a checkpoint"):
        BaselinePolicy(checkpoint=None)
    with pytest.raises(CheckpointError, match="missing model.safetensors"):
        BaselinePolicy(checkpoint=tmp_path)
    with pytest.raises(CheckpointError, match="a bc checkpoint, but this agent spec expects "
                                              "diffusion"):
        BaselinePolicy(checkpoint=trained["bc"], kind="diffusion")
    with pytest.raises(ValueError, match="does not exist"):
        load_spec("bc", checkpoint=str(tmp_path / "nowhere"))
    broken = tmp_path / "broken"
    broken.mkdir()
    for name in ("config.json", "meta.json"):
        (broken / name).write_text((trained["bc"] / name).read_text())
    cfg = json.loads((broken / "config.json").read_text())
    cfg["baseline"]["hidden"] = 48
    (broken / "config.json").write_text(json.dumps(cfg))
    (broken / "model.safetensors").write_bytes((trained["bc"] / "model.safetensors").read_bytes())
    with pytest.raises(CheckpointError, match="does not match config.json: head"):
        load_checkpoint(broken)


def test_learned_language_refuses_an_unseen_instruction(suite, tmp_path):
    last = T.train(tiny("bc", suite, tmp_path / "run", steps=2, language="learned"))
    policy = BaselinePolicy(checkpoint=last)
    policy.reset(INSTRUCTIONS[1], {})
    obs = {"agentview_rgb": np.zeros((128, 128, 3), np.uint8), "proprio": np.zeros(8)}
    assert policy.act(obs).shape == (10, 7)
    with pytest.raises(ValueError, match="was not in the training data"):
        policy.reset("open the drawer", {})


def test_held_out_loss_reads_samples_from_every_file_not_the_first_ones():
    # samples are stored file by file (one task each): the first 256 of 4000 are one task's
    idx = spread_indices(4000, 256)
    assert len(idx) == len(set(idx.tolist())) == 256
    assert idx[0] == 0 and idx[-1] == 3999
    assert len({int(i) // 400 for i in idx}) == 10  # every one of 10 files of 400 samples
    assert spread_indices(5, 256).tolist() == [0, 1, 2, 3, 4]
    assert spread_indices(0, 256).tolist() == []


def test_rot6d_proprio_is_continuous_where_the_axis_angle_wraps():
    """Two nearly equal orientations near a half turn have axis-angles 2 pi apart in
    norm terms (opposite vectors); their rot6d features are nearly equal."""
    from scipy.spatial.transform import Rotation

    a = Rotation.from_rotvec([0.0, 0.0, np.pi - 1e-3]).as_rotvec()
    b = Rotation.from_rotvec([0.0, 0.0, np.pi + 1e-3]).as_rotvec()  # wraps to -(pi - 1e-3)
    raw = np.stack([np.r_[0.1, 0.2, 0.3, a, 0.04, -0.04], np.r_[0.1, 0.2, 0.3, b, 0.04, -0.04]])
    assert np.abs(raw[0, 3:6] - raw[1, 3:6]).max() > 6.0
    features = proprio_features(raw, "rot6d")
    assert features.shape == (2, 11) and np.abs(features[0] - features[1]).max() < 3e-3
    np.testing.assert_array_equal(proprio_features(raw, "axis_angle"), raw)
    with pytest.raises(ValueError, match="valid: rot6d, axis_angle"):
        proprio_features(raw, "quat")


def test_minmax_scaling_keeps_the_rare_large_commands_that_quantiles_clip():
    roll = np.r_[np.full(98, 0.01), -0.35, 0.2][:, None]  # the start's turn: 1 step in 100
    for rule, kept in (("minmax", True), ("quantile", False)):
        norm = D.Normaliser.fit(roll, rule)
        back = norm.denormalise(norm.normalise(roll))
        assert np.allclose(back, roll) == kept, rule
    assert D.Normaliser.from_dict({"q01": [0.0], "q99": [2.0]}).high == 2.0, "older stats"
    with pytest.raises(ValueError, match="unknown normalise rule 'zscore'; valid: minmax"):
        D.Normaliser.fit(roll, "zscore")


def test_samples_near_gripper_changes_are_drawn_more_often():
    gripper = np.r_[-np.ones(30), np.ones(30), -np.ones(10)]  # changes at steps 30 and 60
    steps = np.arange(0, 70, 5)
    w = D.draw_weights(gripper, steps, boost=2.0, window=5)
    assert dict(zip(steps.tolist(), w.tolist(), strict=True)) == {
        0: 1, 5: 1, 10: 1, 15: 1, 20: 1, 25: 3, 30: 3, 35: 3, 40: 1, 45: 1, 50: 1, 55: 3,
        60: 3, 65: 3}
    assert np.all(D.draw_weights(gripper, steps, boost=0.0, window=5) == 1)


def test_centred_minilm_separates_near_identical_instructions():
    from flowvla_bench.models.baselines.config import BaselineConfig
    from flowvla_bench.models.baselines.language import embed

    texts = [f"pick up the black bowl {w} and place it on the plate" for w in
             ("on the stove", "on the wooden cabinet", "next to the plate", "in the drawer")]
    cfg = BaselineConfig.named("bc", "tiny", language="minilm-centred")
    table = T.initial_network(cfg, texts, 0).instruction_table.numpy()
    raw = embed(texts)

    def closest(v):
        cos = v @ v.T
        return cos[~np.eye(len(v), dtype=bool)].max()

    assert closest(raw) > 0.8 and closest(table) < closest(raw) - 0.3
    np.testing.assert_allclose(np.linalg.norm(table, axis=1), 1.0, atol=1e-5)


def test_config_overrides_parse_by_field_type():
    from flowvla_bench.commands.baselines import parse_overrides

    assert parse_overrides(["epochs=2.5", "ema_decay=0", "wrist=true", "width=16",
                            "down_dims=32,64", "language=learned"]) == {
        "epochs": 2.5, "ema_decay": 0.0, "wrist": True, "width": 16, "down_dims": (32, 64),
        "language": "learned"}
    with pytest.raises(ValueError, match="KEY one of .*epochs"):
        parse_overrides(["epoch=3"])
    with pytest.raises(ValueError, match="width is a int"):
        parse_overrides(["width=wide"])


def test_policy_binarises_the_gripper_and_reads_rot6d_proprio(trained):
    obs = {"agentview_rgb": np.full((128, 128, 3), 40, np.uint8),
           "proprio": np.r_[0.1, 0.2, 0.3, 0.0, 0.0, 3.1, 0.04, -0.04].astype(np.float32)}
    policy = BaselinePolicy(checkpoint=trained["bc"])
    assert policy.cfg.proprio_rep == "rot6d" and policy.cfg.ema_decay > 0
    policy.reset(INSTRUCTIONS[0], {})
    assert set(np.unique(policy.act(obs)[:, 6])) <= {-1.0, 1.0}
    raw = BaselinePolicy(checkpoint=trained["bc"], binarize_gripper=False)
    raw.reset(INSTRUCTIONS[0], {})
    assert not set(np.unique(raw.act(obs)[:, 6])) <= {-1.0, 1.0}


def test_diffusion_policy_samples_with_ddim_and_records_latency(trained):
    policy = BaselinePolicy(checkpoint=trained["diffusion"], inference_steps=3)
    policy.reset(INSTRUCTIONS[0], {"seed": 0, "task_index": 0})
    obs = {"agentview_rgb": np.full((128, 128, 3), 40, np.uint8),
           "proprio": np.zeros(8, np.float32)}
    chunk = policy.act(obs)
    assert chunk.shape == (10, 7) and np.all(np.abs(chunk) <= 1)
    assert len(policy.net.sample_scheduler.timesteps) == 3
    assert len(policy.latencies_ms) == 1 and policy.latencies_ms[0] > 0
    policy.reset(INSTRUCTIONS[0], {"seed": 0, "task_index": 0})
    np.testing.assert_allclose(policy.act(obs), chunk, err_msg="seeded noise per episode")


def test_resnet18_has_torchvisions_layout():
    net = ResNet18(width=64, norm="batch")
    params = sum(p.numel() for p in net.parameters())
    assert params == 11_176_512, "torchvision resnet18 (11,689,512) minus its 1000-way fc"
    names = {k: tuple(v.shape) for k, v in net.state_dict().items()}
    assert names["layer4.0.downsample.0.weight"] == (512, 256, 1, 1)
    assert names["conv1.weight"] == (64, 3, 7, 7)
    assert net(torch.rand(2, 3, 64, 64)).shape == (2, 512)
    try:
        from torchvision.models import resnet18
    except (ImportError, RuntimeError):
        return  # torchvision does not import beside the CPU torch build (see encoders.py)
    theirs = {k: tuple(v.shape) for k, v in resnet18(weights=None).state_dict().items()
              if not k.startswith("fc.")}
    assert {k: v for k, v in names.items() if k not in ("mean", "std")} == theirs


def test_spatial_softmax_reads_where_a_feature_is_and_average_pooling_cannot():
    pool = SpatialSoftmax(channels=1, keypoints=1)
    with torch.no_grad():
        pool.heat.weight.fill_(1.0)
        pool.heat.bias.zero_()
        pool.log_temperature.fill_(np.log(0.01))
    spots = torch.zeros(2, 1, 4, 4)
    spots[0, 0, 0, 3] = 1.0  # top right
    spots[1, 0, 3, 0] = 1.0  # bottom left
    np.testing.assert_allclose(pool(spots).detach(), [[1, -1], [-1, 1]], atol=1e-3)
    avg = torch.nn.AdaptiveAvgPool2d(1)
    assert torch.equal(avg(spots[:1]), avg(spots[1:])), "the average is blind to the place"
    net = ResNet18(width=8, keypoints=16)
    out = net(torch.rand(3, 3, 64, 64))
    assert out.shape == (3, 32) and out.abs().max() <= 1.0
    with pytest.raises(ValueError, match="unknown pool 'max'; valid: avg, spatial-softmax"):
        BaselineConfig(pool="max")
    assert BaselineConfig.from_dict({"kind": "bc"}).pool == "avg", "older checkpoints"


@pytest.mark.parametrize("agent", ["bc", "diffusion"])
def test_baseline_acts_for_one_episode_through_flowvla_bench_run(agent, trained, tmp_path):
    out = tmp_path / f"{agent}.jsonl"
    main(["run", "--agent", agent, "--checkpoint", str(trained[agent]), "--train-seed", "0",
          "--suite", "libero_spatial", "--tasks", "0", "--trials", "1", "--max-steps", "20",
          "--out", str(out)])
    (record,) = [json.loads(line) for line in out.read_text().splitlines()]
    assert record["agent"] == agent and record["train_seed"] == 0
    assert record["checkpoint_hash"] == checkpoint_hash(trained[agent])
    meta = json.loads((trained[agent] / "meta.json").read_text())
    assert record["data_hash"] == meta["data_hash"]
    assert record.get("train_git_sha") == (meta.get("git_sha") or None)
    # evaluated in frames rendered the way its training data was (these synthetic demos
    # record no render settings, so they read as the defaults of before)
    assert meta["render"] == {"robot_mesh": "lowpoly", "tessellation": "full",
                              "camera_size": 128}
    assert record["env_kwargs"] == meta["render"]
    assert record["steps"] == 20 and record["failure_reason"] == "step limit 20 reached", record


def test_agents_are_evaluated_with_their_datas_render_settings(tmp_path):
    from flowvla_bench.data.layout import DatasetError, render_settings
    from flowvla_bench.harness.agent import AgentSpec

    old, new = tmp_path / "old", tmp_path / "new"
    old.mkdir(), new.mkdir()
    (old / "meta.json").write_text(json.dumps({"data_hash": "abc"}))  # before it was recorded
    (new / "meta.json").write_text(json.dumps({"data_hash": "abc", "render": {
        "robot_mesh": "lowpoly", "tessellation": "coarse"}}))
    spec = AgentSpec("bc", "m:C", checkpoint=old)
    assert spec.env_kwargs() == {"robot_mesh": "lowpoly", "tessellation": "full",
                                 "camera_size": 128}
    assert AgentSpec("bc", "m:C", checkpoint=new).env_kwargs() == {
        "robot_mesh": "lowpoly", "tessellation": "coarse", "camera_size": 128}
    # [env] that renders otherwise than the training data: an error naming both, unless asked
    for key, value in (("tessellation", "coarse"), ("camera_size", 224)):
        with pytest.raises(ValueError, match=f"{key}: trained .* \\[env\\] {value!r}"):
            AgentSpec("bc", "m:C", checkpoint=old, env={key: value}).env_kwargs()
        allowed = AgentSpec("bc", "m:C", checkpoint=old,
                            env={key: value, "allow_render_mismatch": True}).env_kwargs()
        assert allowed[key] == value and "allow_render_mismatch" not in allowed
    assert AgentSpec("bc", "m:C", checkpoint=old, env={"camera_size": 128}).env_kwargs()
    assert AgentSpec("random", "m:C", env={"camera_size": 224}).env_kwargs() == {
        "camera_size": 224}
    files = []
    for name, kwargs in (("a", {"tessellation": "coarse"}), ("b", {}),
                         ("c", {"camera_heights": 224, "camera_widths": 224})):
        files.append(tmp_path / f"{name}.hdf5")
        with h5py.File(files[-1], "w") as f:
            f.create_group("data").attrs["env_args"] = json.dumps({"env_kwargs": kwargs})
    assert render_settings(files[1:2]) == {"robot_mesh": "lowpoly", "tessellation": "full",
                                           "camera_size": 128}
    assert render_settings(files[2:])["camera_size"] == 224
    for pair in (files[:2], files[1:]):
        with pytest.raises(DatasetError, match="rendered differently"):
            render_settings(pair)


def test_shaped_reward_rises_through_the_stages_of_an_expert_episode():
    from flowvla_bench.experts.scripted import ScriptedExpert

    env = ShapedReward(gym.make("FlowVLA/LiberoSpatial-T00-v0", obs_mode="proprio"))
    try:
        env.reset(seed=0, options={"init_state": 0})
        scene = env.unwrapped.scene
        expert = ScriptedExpert(scene)
        w = RewardWeights()
        rewards, stages = [], []
        for _ in range(220):
            _, reward, terminated, truncated, info = env.step(expert.act())
            parts = info["reward_components"]
            if not terminated:
                assert reward == max(parts["reach"], parts["grasp"], parts["lift"],
                                     parts["place"]) < 1.0
            rewards.append(reward)
            stages.append(parts["grasp"] > 0)
            if terminated or truncated:
                break
        eef = env.unwrapped.proprio()[:3]
        bowl = scene.body_pos("akita_black_bowl_1")
        expected = w.reach * (1 - np.tanh(10 * np.linalg.norm(eef - bowl)))
        assert info["reward_components"]["reach"] == pytest.approx(expected, rel=1e-5)
    finally:
        env.close()
    assert info["success"] and rewards[-1] == 1.0 and info["sparse_reward"] == 1.0
    assert rewards[0] < w.reach, "the episode starts in the reach stage"
    assert any(stages) and max(rewards[:-1]) > w.lift, "grasp, lift and place were rewarded"
    first_grasp = stages.index(True)
    assert max(rewards[:first_grasp]) <= w.reach < min(rewards[first_grasp:first_grasp + 5])


def test_ppo_state_policy_trained_on_the_shaped_reward_runs_as_ppo_state(tmp_path):
    from flowvla_bench.models.baselines.ppo import PPOArgs, train_ppo

    model = train_ppo(PPOArgs(suite="libero_spatial", task=0, out=tmp_path / "ppo", steps=256,
                              n_steps=128, n_epochs=1, max_steps=60, progress_bar=False))
    summary = json.loads((tmp_path / "ppo/train.json").read_text())
    assert summary["env_steps"] == 256 and summary["episodes"] >= 4  # 60-step episodes
    with pytest.raises(ValueError, match="not resumed: pass --fresh"):
        train_ppo(PPOArgs(suite="libero_spatial", task=0, out=tmp_path / "ppo", steps=256))
    out = tmp_path / "ppo.jsonl"
    main(["run", "--agent", "ppo-state", "--checkpoint", str(model), "--suite",
          "libero_spatial", "--tasks", "0", "--trials", "1", "--max-steps", "20",
          "--out", str(out)])
    (record,) = [json.loads(line) for line in out.read_text().splitlines()]
    assert record["agent"] == "ppo-state" and record["steps"] == 20, record
