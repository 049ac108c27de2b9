"""The FlowVLA agent: constrained decoding gives valid chunks; it acts through the runner."""

import numpy as np
import pytest
import torch
from test_flowvla_train import args, synthetic  # noqa: F401  (the shared fixture)

from flowvla_bench.harness.agent import check_chunk, load_spec
from flowvla_bench.harness.runner import RunConfig, run
from flowvla_bench.models.flowvla.model import CheckpointError
from flowvla_bench.models.flowvla.policy import ActionOnly, FlowVLAPolicy
from flowvla_bench.models.flowvla.train import train


@pytest.fixture(scope="module")
def policy_ckpt(synthetic, tmp_path_factory):  # noqa: F811
    root = tmp_path_factory.mktemp("policy")
    stage1 = train(args(synthetic, root / "s1", stage=1, steps=3))
    return train(args(synthetic, root / "s2", stage=2, steps=5, init=stage1))


def test_action_only_processor_leaves_only_action_tokens_and_eoa():
    allowed = [5, 6, 7, 9]
    scores = torch.randn(64, 12) * 10
    picked = ActionOnly(allowed, 12)(None, scores).argmax(-1)
    assert set(picked.tolist()) <= set(allowed)
    assert not set(scores.argmax(-1).tolist()) <= set(allowed), "unconstrained would escape"


def test_constrained_decoding_yields_action_tokens_and_valid_chunks(policy_ckpt):
    agent = FlowVLAPolicy(checkpoint=policy_ckpt, mode="full", max_action_tokens=40)
    assert agent.cameras == ("agentview",)  # the env renders the wrist camera for nobody
    agent.reset("push the red square right", {})
    rng = np.random.default_rng(0)
    for _ in range(3):
        obs = {"agentview_rgb": rng.integers(0, 255, (128, 128, 3), dtype=np.uint8),
               "eye_in_hand_rgb": rng.integers(0, 255, (128, 128, 3), dtype=np.uint8),
               "proprio": np.zeros(8)}
        chunk = agent.act(obs)
        assert agent.last_tokens and all(t in agent.vocab.action_ids()
                                         for t in agent.last_tokens)
        assert len(agent.last_tokens) <= 40
        ok, why = check_chunk(chunk)
        assert ok is not None, why
        assert chunk.shape == (agent.fast.chunk, 7) and np.abs(chunk).max() <= 1.0
    assert len(agent.history) == max(agent.cfg.history - 1, 1), "history is bounded"


def test_binarize_gripper_sets_only_the_gripper_to_its_sign(policy_ckpt):
    obs = {"agentview_rgb": np.full((128, 128, 3), 40, np.uint8), "proprio": np.zeros(8)}
    chunks = []
    for binarize in (False, True):
        agent = FlowVLAPolicy(checkpoint=policy_ckpt, binarize_gripper=binarize)
        agent.reset("push the red square right", {})
        chunks.append(agent.act(obs))
    raw, binary = chunks
    np.testing.assert_array_equal(binary[:, :6], raw[:, :6])
    np.testing.assert_array_equal(binary[:, 6], np.where(raw[:, 6] >= 0, 1.0, -1.0))
    with pytest.raises(ValueError, match="binarize_gripper must be true or false, got 'no'"):
        FlowVLAPolicy(checkpoint=policy_ckpt, binarize_gripper="no")


def test_proprio_goes_in_as_rot6d_bins(synthetic, policy_ckpt, tmp_path):  # noqa: F811
    stage1 = policy_ckpt.parent.parent / "s1" / "last"
    ckpt = train(args(synthetic, tmp_path / "s2p", stage=2, steps=2, init=stage1, proprio=True))
    agent = FlowVLAPolicy(checkpoint=ckpt)
    assert agent.cfg.proprio and agent.cfg.proprio_rep == "rot6d"
    assert len(agent.proprio_range[0]) == 11, "eef pos, two rotation columns, fingers"
    agent.reset("push the red square right", {})
    # an axis-angle that wraps (pi - e against -(pi - e) about one axis) is one pose: same bins
    poses = [np.r_[0.1, 0.0, 0.9, 0.0, 0.0, s * (np.pi - 1e-6), 0.04, -0.04] for s in (1, -1)]
    bins = [agent._observation({"agentview_rgb": np.zeros((128, 128, 3), np.uint8),
                                "proprio": p}).ids for p in poses]
    assert bins[0] == bins[1]
    assert agent.act({"agentview_rgb": np.zeros((128, 128, 3), np.uint8),
                      "proprio": poses[0]}).shape == (agent.fast.chunk, 7)


def test_agent_refuses_a_checkpoint_of_another_mode(policy_ckpt):
    with pytest.raises(CheckpointError, match="pre-trained in mode 'full'.*expects mode 'no_cot'"):
        FlowVLAPolicy(checkpoint=policy_ckpt, mode="no_cot")


def test_agent_acts_for_one_episode_through_the_harness_runner(policy_ckpt, tmp_path):
    spec = load_spec("flowvla", checkpoint=str(policy_ckpt))
    cfg = RunConfig(spec=spec, suite="libero_spatial", tasks=[0], trials=1, max_steps=20,
                    out=tmp_path, command="pytest")
    records = run(cfg)
    assert len(records) == 1
    r = records[0]
    # an untrained-for-this-scene policy just runs out of steps; any agent fault would
    # be named here instead (exception, bad chunk shape, NaN)
    assert r["failure_reason"] == "step limit 20 reached", r["failure_reason"]
    assert r["steps"] == 20 and r["checkpoint_hash"]


def test_lean_decoder_picks_the_same_tokens_as_the_hf_modules(policy_ckpt):
    rng = np.random.default_rng(1)
    frames = [rng.integers(0, 255, (128, 128, 3), dtype=np.uint8) for _ in range(3)]
    tokens = {}
    for decoder in ("lean", "hf"):
        agent = FlowVLAPolicy(checkpoint=policy_ckpt, max_action_tokens=20, decoder=decoder)
        agent.reset("push the red square right", {})
        tokens[decoder] = []
        for frame in frames:
            agent.act({"agentview_rgb": frame, "eye_in_hand_rgb": frame, "proprio": np.zeros(8)})
            tokens[decoder].append(agent.last_tokens)
    assert tokens["lean"] == tokens["hf"]
    ctx = list(range(3, 40))
    agent.reset("push the red square right", {})
    lean = FlowVLAPolicy(checkpoint=policy_ckpt).lean
    lean.forward(agent.prefix.ids, 0)
    with torch.inference_mode():
        want = agent.model(input_ids=torch.tensor([agent.prefix.ids + ctx])).logits[:, -1]
    # the lean head computes the FAST and <eoa> rows alone
    assert lean.logit_ids == sorted([*agent.vocab.action_ids(), agent.vocab.eoa])
    assert torch.allclose(lean.forward(ctx, len(agent.prefix)), want[:, lean.logit_ids],
                          atol=1e-4)
    # one token at a time from the same start gives the prefill's logits too
    for k, token in enumerate(ctx):
        got = lean.forward([token], len(agent.prefix) + k)
    assert torch.allclose(got, want[:, lean.logit_ids], atol=1e-4)


@pytest.mark.parametrize("decoder", ["lean", "hf"])
def test_min_action_tokens_holds_eoa_back(policy_ckpt, decoder):
    frame = np.random.default_rng(2).integers(0, 255, (128, 128, 3), dtype=np.uint8)
    agent = FlowVLAPolicy(checkpoint=policy_ckpt, max_action_tokens=12, decoder=decoder)
    agent.min_action_tokens = 12
    agent.reset("push the red square right", {})
    agent.act({"agentview_rgb": frame, "eye_in_hand_rgb": frame, "proprio": np.zeros(8)})
    assert len(agent.last_tokens) == 12


def test_bf16_prefill_stays_near_fp32_and_decodes_in_fp32(policy_ckpt):
    fp32 = FlowVLAPolicy(checkpoint=policy_ckpt).lean
    bf16 = FlowVLAPolicy(checkpoint=policy_ckpt, prefill="bf16").lean
    assert bf16.prefill_layers[0][1].dtype == torch.bfloat16
    assert bf16.layers[0][1].dtype == torch.float32  # one-token steps
    ctx = list(range(3, 60))
    want, got = fp32.forward(ctx, 0), bf16.forward(ctx, 0)
    assert got.dtype == torch.float32 and not torch.equal(got, want)
    assert torch.allclose(got, want, atol=0.05 * want.abs().max().item())
    # the cache it leaves is fp32, and a decode step reads it as fp32 does
    assert bf16.kv_cache.dtype == torch.float32
    assert torch.allclose(bf16.forward([7], len(ctx)), fp32.forward([7], len(ctx)),
                          atol=0.05 * want.abs().max().item())


def test_bad_prefill_settings_are_refused(policy_ckpt):
    with pytest.raises(ValueError, match="prefill must be one of"):
        FlowVLAPolicy(checkpoint=policy_ckpt, prefill="int8")
    with pytest.raises(ValueError, match="needs decoder='lean'"):
        FlowVLAPolicy(checkpoint=policy_ckpt, prefill="bf16", decoder="hf")
