"""FlowVLA training: stage 1 then stage 2 lower the loss; checkpoints resume exactly.

The data is a small synthetic LIBERO-layout dataset: a coloured square moves across the
frame (its flow map is a solid square of the motion's colour), and the actions are the
smooth motion that moves it, so every token stream has structure to learn. The VQ is an
untrained tiny VQTokenizer (a fixed deterministic image -> code map is all the sequence
model needs) and FAST is fitted on the synthetic chunks.
"""

import json
from pathlib import Path

import h5py
import numpy as np
import pytest
import torch

from flowvla_bench.data.layout import DatasetError
from flowvla_bench.models.fast import FASTTokenizer
from flowvla_bench.models.flowvla.model import CheckpointError, load_checkpoint
from flowvla_bench.models.flowvla.train import TrainArgs, train
from flowvla_bench.models.trainer import read_log, train_seconds
from flowvla_bench.models.vq import VQTokenizer, get_config

INSTRUCTIONS = ["push the red square right", "push the blue square down"]
K, STRIDE, SIZE = 6, 10, 32


def _frame(pos, color):
    im = np.zeros((SIZE, SIZE, 3), np.uint8)
    im[..., 2] = 40  # a dim background, not black like static flow
    x, y = int(pos[0]), int(pos[1])
    im[y:y + 8, x:x + 8] = color
    return im


def write_synthetic_suite(folder: Path, demos: int = 4) -> list[Path]:
    """Two tasks x ``demos`` demos of ``K`` keyframes, ``STRIDE`` steps apart."""
    folder.mkdir(parents=True, exist_ok=True)
    files = []
    for task, text in enumerate(INSTRUCTIONS):
        color = (220, 30, 30) if task == 0 else (30, 30, 220)
        direction = np.array([1.0, 0.0]) if task == 0 else np.array([0.0, 1.0])
        path = folder / f"task{task}_demo.hdf5"
        with h5py.File(path, "w") as f:
            data = f.create_group("data")
            data.attrs["language_instruction"] = text
            for d in range(demos):
                g = data.create_group(f"demo_{d}")
                steps = K * STRIDE
                speed = 0.3 + 0.05 * d
                t = np.arange(steps)
                actions = np.zeros((steps, 7))
                actions[:, :2] = direction * speed * (1 + 0.3 * np.sin(t / 9.0 + d))[:, None]
                actions[:, 6] = np.where(t > steps // 2, 1.0, -1.0)
                pos = np.array([2.0 + d, 2.0 + d]) + np.cumsum(actions[:, :2], 0) / 3
                kf = np.arange(0, steps, STRIDE)
                g["actions"] = actions
                g["obs/keyframe_index"] = kf
                g["obs/agentview_rgb"] = np.stack([_frame(pos[i], color) for i in kf])
                g["obs/eye_in_hand_rgb"] = g["obs/agentview_rgb"][()][:, ::-1]
                g["obs/ee_pos"] = np.c_[pos / SIZE, np.zeros(steps)]
                g["obs/ee_ori"] = np.zeros((steps, 3))
                g["obs/gripper_states"] = np.c_[actions[:, 6:], -actions[:, 6:]] * 0.04
                g["flow/pair_index"] = np.stack([kf[:-1], kf[1:]], 1)
                flow_color = (0, 200, 200) if task == 0 else (200, 0, 200)
                g["flow_rgb/agentview"] = np.stack(
                    [_frame(pos[i], flow_color) * (np.arange(3) > -1) for i in kf[:-1]]
                ).astype(np.uint8)
                # exact flow: the square's pixels move by its displacement, nothing else moves
                flow = np.zeros((len(kf) - 1, SIZE, SIZE, 2), np.float32)
                for j in range(len(kf) - 1):
                    x, y = pos[kf[j]].astype(int)
                    flow[j, y:y + 8, x:x + 8] = pos[kf[j + 1]] - pos[kf[j]]
                g["flow/agentview"] = flow
                g["flow"].attrs["flowmap"] = json.dumps({"sigma": 0.15, "mapping": "value"})
                g["flow_mask/agentview"] = np.ones(flow.shape[:3], np.uint8)
        files.append(path)
    return files


@pytest.fixture(scope="session")
def synthetic(tmp_path_factory):
    """(data folder, VQ dir, FAST dir) shared by the FlowVLA tests."""
    root = tmp_path_factory.mktemp("flowvla")
    files = write_synthetic_suite(root / "suite")
    torch.manual_seed(0)
    vq = VQTokenizer(get_config("tiny"))
    vq.save(root / "vq")
    chunks = []
    for path in files:
        with h5py.File(path) as f:
            for name in f["data"]:
                a = f[f"data/{name}/actions"][()]
                chunks += [a[s:s + STRIDE] for s in range(0, len(a) - STRIDE + 1, 5)]
    FASTTokenizer.fit(np.stack(chunks), vocab_size=300).save(root / "fast")
    return root / "suite", root / "vq", root / "fast"


def args(synthetic, out, **kw):
    data, vq, fast = synthetic
    return TrainArgs(data=data, vq=vq, fast=fast, out=out, config="tiny", threads=1, **kw)


def mean_loss(rows, key, first):
    vals = [r[key] for r in rows if r["kind"] == "train"]
    return float(np.mean(vals[:5] if first else vals[-5:]))


@pytest.fixture(scope="session")
def stage1_ckpt(synthetic, tmp_path_factory):
    out = tmp_path_factory.mktemp("stage1")
    return train(args(synthetic, out, stage=1, steps=30, holdout_every=4, val_every=10)), out


def test_stage1_lowers_flow_and_frame_loss(stage1_ckpt):
    _, out = stage1_ckpt
    rows = [r for r in read_log(out) if r["kind"] == "train"]
    assert len(rows) == 30 and {"loss_flow", "loss_frame"} <= set(rows[0])
    assert "loss_action" not in rows[0], "stage 1 has no action loss"
    for key in ("loss", "loss_flow", "loss_frame"):
        first, last = mean_loss(rows, key, True), mean_loss(rows, key, False)
        assert last < 0.8 * first, f"{key} did not fall enough: {first:.3f} -> {last:.3f}"


def test_train_seconds_sum_the_train_rows_up_to_each_step(stage1_ckpt):
    _, out = stage1_ckpt
    rows = [r for r in read_log(out) if r["kind"] == "train"]
    upto = train_seconds(out)
    assert sorted(upto) == [r["step"] for r in rows]
    assert upto[10] == pytest.approx(sum(r["seconds"] for r in rows[:10]))
    assert upto[30] == pytest.approx(sum(r["seconds"] for r in rows))


def test_held_out_demos_give_a_validation_loss_that_falls(stage1_ckpt):
    ckpt, out = stage1_ckpt
    val = [r for r in read_log(out) if r["kind"] == "val"]
    assert [r["step"] for r in val] == [10, 20, 30]
    assert {"loss_flow", "loss_frame"} <= set(val[0])
    assert val[-1]["loss"] < val[0]["loss"], [r["loss"] for r in val]
    meta = json.loads((ckpt / "meta.json").read_text())
    assert meta["val_episodes"] == 2 and meta["episodes"] == 6, "1 of 4 demos per task held out"


def test_stage2_from_stage1_lowers_the_action_loss_and_trains_actions_only(
        synthetic, stage1_ckpt, tmp_path):
    ckpt, _ = stage1_ckpt
    last = train(args(synthetic, tmp_path, stage=2, steps=30, init=ckpt))
    rows = read_log(tmp_path)
    assert {k for k in rows[0] if k.startswith("loss_")} == {"loss_action"}
    first, final = mean_loss(rows, "loss_action", True), mean_loss(rows, "loss_action", False)
    assert final < 0.6 * first, f"action loss did not fall enough: {first:.3f} -> {final:.3f}"
    meta = json.loads((last / "meta.json").read_text())
    assert meta["init"] == str(ckpt) and len(meta["data_hash"]) == 16
    assert meta["vq_hash"] and meta["fast_hash"]


def test_heldout_loss_script_reads_the_demos_the_checkpoint_held_out(
        synthetic, stage1_ckpt, tmp_path):
    import subprocess
    import sys

    ckpt, _ = stage1_ckpt
    last = train(args(synthetic, tmp_path / "s2", stage=2, steps=10, init=ckpt,
                      holdout_every=4, val_every=10))
    logged = [r for r in read_log(tmp_path / "s2") if r["kind"] == "val"][-1]
    out = tmp_path / "heldout.json"
    subprocess.run([sys.executable, str(Path(__file__).parents[1] / "scripts" /
                    "heldout_loss.py"), str(last), "--json", str(out)], check=True)
    result = json.loads(out.read_text())["results"][str(last)]
    assert len(result) == 3, "two tasks and all"  # the synthetic suite has two tasks
    # fewer than 256 held-out samples: the script's set is the trainer's, the loss the same
    assert result["all"] == pytest.approx(logged["loss_action"], rel=1e-5)


@pytest.mark.parametrize("mode,kinds", [("no_cot", {"loss_frame"}),
                                        ("no_flow_loss", {"loss_frame"}),
                                        ("grouped", {"loss_frame", "loss_flow"})])
def test_each_ablation_trains_with_its_own_loss_terms(synthetic, tmp_path, mode, kinds):
    train(args(synthetic, tmp_path, stage=1, steps=2, mode=mode))
    row = read_log(tmp_path)[0]
    assert {k for k in row if k.startswith("loss_")} == kinds, f"mode {mode}"


def test_bf16_autocast_trains_the_same_model_close_to_fp32_and_says_so(synthetic, tmp_path):
    fp32 = read_log(tmp_path / "fp32") if train(args(synthetic, tmp_path / "fp32", stage=1,
                                                     steps=20)) else None
    last = train(args(synthetic, tmp_path / "bf16", stage=1, steps=20, precision="bf16"))
    bf16 = read_log(tmp_path / "bf16")
    assert json.loads((last / "meta.json").read_text())["precision"] == "bf16"
    first, final = mean_loss(bf16, "loss", True), mean_loss(bf16, "loss", False)
    assert final < 0.8 * first, f"bf16 loss did not fall: {first:.3f} -> {final:.3f}"
    # the same seed and batches: bf16 rounding moves the losses a little, never far
    np.testing.assert_allclose([r["loss"] for r in bf16], [r["loss"] for r in fp32], rtol=0.05)
    with pytest.raises(ValueError, match="precision must be one of .*fp32.*bf16.*'fp16'"):
        train(args(synthetic, tmp_path / "bad", stage=1, steps=1, precision="fp16"))


def test_bf16_warning_knows_which_cpus_run_bf16_natively(tmp_path):
    from flowvla_bench.models.flowvla.train import cpu_runs_bf16_natively

    cpuinfo = tmp_path / "cpuinfo"
    cpuinfo.write_text("flags\t\t: fpu sse avx2 fma\n")  # the AMD EPYC of docs/flowvla.md
    assert not cpu_runs_bf16_natively(cpuinfo)
    cpuinfo.write_text("flags\t\t: fpu avx2 avx512f amx_bf16 amx_tile\n")
    assert cpu_runs_bf16_natively(cpuinfo)
    assert cpu_runs_bf16_natively(tmp_path / "absent")  # cannot tell: no warning


class Killed(Exception):
    pass


def test_resume_after_a_kill_continues_exactly(synthetic, tmp_path):
    full = tmp_path / "full"
    train(args(synthetic, full, stage=1, steps=12, save_every=6))

    def kill(ckpt, step):
        raise Killed  # dies right after the step-6 checkpoint

    cut = tmp_path / "cut"
    with pytest.raises(Killed):
        train(args(synthetic, cut, stage=1, steps=12, save_every=6, eval_every=6), kill)
    assert (cut / "step_000006" / "model.safetensors").is_file(), "--eval-every checkpoint"
    train(args(synthetic, cut, stage=1, steps=12, save_every=6))
    a, b = read_log(full), read_log(cut)
    assert [r["step"] for r in b] == list(range(1, 13))
    np.testing.assert_allclose([r["loss"] for r in b], [r["loss"] for r in a], rtol=1e-5,
                               err_msg="the resumed run diverged from the uninterrupted one")


def test_bad_checkpoints_get_clear_errors(stage1_ckpt, tmp_path):
    ckpt, _ = stage1_ckpt
    bad = tmp_path / "bad"
    bad.mkdir()
    for name in ("config.json", "vocab.json", "meta.json"):
        (bad / name).write_text((ckpt / name).read_text())
    with pytest.raises(CheckpointError, match="missing model.safetensors"):
        load_checkpoint(bad)
    (bad / "model.safetensors").write_bytes(b"not safetensors at all")
    with pytest.raises(CheckpointError, match="not a readable safetensors file"):
        load_checkpoint(bad)
    cfg = json.loads((ckpt / "config.json").read_text())
    cfg["flowvla"]["d_model"] = 128
    cfg["flowvla"]["d_ff"] = 344
    (bad / "config.json").write_text(json.dumps(cfg))
    (bad / "model.safetensors").write_bytes((ckpt / "model.safetensors").read_bytes())
    with pytest.raises(CheckpointError, match="does not match config.json"):
        load_checkpoint(bad)


def test_data_stored_at_every_step_gives_the_same_keyframe_episodes(synthetic, tmp_path):
    """``collect --all-frames`` stores an image per step; the world model keeps its stride."""
    from flowvla_bench.models.flowvla import dataset as D

    data, vq_dir, fast_dir = synthetic
    vq, fast = VQTokenizer.load(vq_dir), FASTTokenizer.load(fast_dir)
    dense = []
    for path in sorted(data.glob("*.hdf5")):
        out = tmp_path / path.name
        with h5py.File(path) as src, h5py.File(out, "w") as dst:
            src.copy(src["data"], dst, name="data")
            dst["data"].attrs.update(keyframe_every=STRIDE, all_frames=True)
            for name in dst["data"]:
                obs = dst[f"data/{name}/obs"]
                for key in ("agentview_rgb", "eye_in_hand_rgb"):
                    frames = np.repeat(obs[key][()], STRIDE, axis=0)  # a frame per step
                    del obs[key]
                    obs[key] = frames
                steps = len(obs["agentview_rgb"])
                del obs["keyframe_index"]
                obs["keyframe_index"] = np.arange(steps)
        dense.append(out)
    sparse = D.load_episodes(sorted(data.glob("*.hdf5")), vq, fast, wrist=True)
    every = D.load_episodes(dense, vq, fast, wrist=True)
    assert len(every) == len(sparse)
    for a, b in zip(sparse, every, strict=True):
        np.testing.assert_array_equal(a.frames, b.frames)
        np.testing.assert_array_equal(a.wrist, b.wrist)
        np.testing.assert_array_equal(a.proprio, b.proprio)
        assert a.actions == b.actions

    # phases = 2: keyframe grids from steps 0 and STRIDE / 2, the first the sparse episode
    grids = D.load_episodes(dense, vq, fast, wrist=True, phases=2)
    assert len(grids) == 2 * len(sparse)
    for i, a in enumerate(sparse):
        first, *shifted = grids[2 * i:2 * i + 2]
        np.testing.assert_array_equal(first.frames, a.frames)
        assert first.actions == a.actions
        for g in shifted:
            assert len(g.flows) == 0
            # the dense copy repeats keyframe j's image over steps jk..jk+k-1
            np.testing.assert_array_equal(g.frames, a.frames[:len(g.frames)])
            assert len(g.proprio) == len(g.frames)
            assert g.actions != a.actions[:len(g.actions)]  # other steps' chunks
    with pytest.raises(DatasetError, match="--all-frames"):
        D.load_episodes(sorted(data.glob("*.hdf5")), vq, fast, phases=2)
    with pytest.raises(ValueError, match=f"phases must be in 1..{STRIDE}"):
        D.load_episodes(dense, vq, fast, phases=STRIDE + 1)


def test_stage2_reads_demos_without_flow_and_stage1_refuses_them(synthetic, tmp_path):
    """DART demos (``collect --action-noise``) carry no flow; stage 2 never reads it."""
    from flowvla_bench.models.flowvla import dataset as D

    data, vq_dir, fast_dir = synthetic
    vq, fast = VQTokenizer.load(vq_dir), FASTTokenizer.load(fast_dir)
    files = sorted(data.glob("*.hdf5"))
    bare = []
    for path in files:
        out = tmp_path / path.name
        with h5py.File(path) as src, h5py.File(out, "w") as dst:
            src.copy(src["data"], dst, name="data")
            for name in dst["data"]:
                for group in ("flow", "flow_rgb"):
                    del dst[f"data/{name}/{group}"]
        bare.append(out)
    with_flow, without = D.load_episodes(files, vq, fast), D.load_episodes(bare, vq, fast)
    assert len(with_flow) == len(without)
    for a, b in zip(with_flow, without, strict=True):
        np.testing.assert_array_equal(a.frames, b.frames)
        assert a.actions == b.actions and len(b.flows) == 0
    with pytest.raises(DatasetError, match="flow/pair_index"):
        D.load_episodes(bare, vq, None)
