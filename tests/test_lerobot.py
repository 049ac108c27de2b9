"""LeRobotDataset export and LeRobot policies as agents (needs lerobot 0.4: docs/lerobot.md).

A tiny synthetic dataset (two tasks, two demos each, an image at every step, VideoJAM flow
maps every 10 steps) goes out through ``export-lerobot`` and back in through lerobot's own
``LeRobotDataset``, offline.
"""

import json
import os
from pathlib import Path

import h5py
import numpy as np
import pytest

os.environ["HF_HUB_OFFLINE"] = "1"  # everything is local; never reach for the hub
pytest.importorskip("lerobot")

from lerobot.datasets.lerobot_dataset import LeRobotDataset, LeRobotDatasetMetadata  # noqa: E402

from flowvla_bench.cli import main  # noqa: E402
from flowvla_bench.data.flowmap import FlowMapConfig, flow_to_rgb  # noqa: E402
from flowvla_bench.data.layout import DatasetError, write_demo  # noqa: E402
from flowvla_bench.data.lerobot_export import ExportConfig, export_lerobot  # noqa: E402
from flowvla_bench.harness.agent import build_agent, load_spec  # noqa: E402
from flowvla_bench.models.lerobot_policy import LeRobotPolicy  # noqa: E402

INSTRUCTIONS = ["put the red block on the left", "put the blue block on the right"]
SIZE, STEPS, DEMOS, K = 64, 23, 2, 10  # 23 steps: pairs (0, 10), (10, 20); 20..22 uncovered
CAMERAS = ("agentview", "eye_in_hand")


def _frames(task: int, demo: int, steps: int) -> np.ndarray:
    """Smooth backgrounds with a moving square: natural enough for a video codec."""
    yy, xx = np.mgrid[0:SIZE, 0:SIZE]
    frames = np.empty((steps, SIZE, SIZE, 3), np.uint8)
    for t in range(steps):
        frames[t, ..., 0] = 60 + xx + 20 * task
        frames[t, ..., 1] = 40 + yy + 10 * demo
        frames[t, ..., 2] = 120
        x = 8 + t + 4 * demo
        frames[t, 20:34, x:x + 14] = (230, 200, 40) if task == 0 else (40, 200, 230)
    return frames


def write_demos(path: Path, task: int, demos: int = DEMOS, steps: int = STEPS,
                all_frames: bool = True, flow: bool = True) -> Path:
    rng = np.random.default_rng(task)
    with h5py.File(path, "w") as f:
        data = f.create_group("data")
        data.attrs["language_instruction"] = INSTRUCTIONS[task]
        for d in range(demos):
            kf = np.arange(steps) if all_frames else np.arange(0, steps, K)
            frames = _frames(task, d, steps)[kf]
            group = data.create_group(f"demo_{d}")
            write_demo(group, {
                "actions": rng.uniform(-1, 1, (steps, 7)),  # float64, as collected
                "states": np.zeros((steps, 5)), "rewards": np.zeros(steps, np.uint8),
                "dones": np.zeros(steps, np.uint8),
                "obs": {"ee_pos": rng.normal(size=(steps, 3)),
                        "ee_ori": rng.normal(size=(steps, 3)),
                        "gripper_states": rng.uniform(0, 0.04, (steps, 2)),
                        "joint_states": np.zeros((steps, 7)), "keyframe_index": kf,
                        "agentview_rgb": frames, "eye_in_hand_rgb": frames[:, ::-1].copy()},
                "attrs": {"init_state_index": d}})
            if flow:
                pairs = np.array([(s, s + K) for s in range(0, steps - K + 1, K)], np.int64)
                fg = group.create_group("flow")
                fg.attrs.update({"method": "exact", "keyframe_every": K,
                                 "flowmap": json.dumps({"sigma": 0.15, "mapping": "value"})})
                fg["pair_index"] = pairs
                for c, cam in enumerate(CAMERAS):
                    uv = np.zeros((len(pairs), SIZE, SIZE, 2), np.float32)
                    uv[:, 16:48, 16:48, 0] = 2.0 + np.arange(len(pairs))[:, None, None] + c
                    uv[:, 16:48, 16:48, 1] = -1.5
                    group.require_group("flow_rgb")[cam] = flow_to_rgb(uv, FlowMapConfig())
    return path


@pytest.fixture(scope="module")
def data_dir(tmp_path_factory) -> Path:
    folder = tmp_path_factory.mktemp("hdf5")
    for task in range(2):
        write_demos(folder / f"task{task}_demo.hdf5", task)
    return folder


@pytest.fixture(scope="module")
def exported(data_dir, tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("export") / "lerobot"
    export_lerobot(ExportConfig(paths=(str(data_dir),), out=str(out), progress=False))
    return out


def _hdf5(data_dir: Path, key: str) -> np.ndarray:
    """``key`` of every demo, concatenated in export order (files sorted, demos in order)."""
    rows = []
    for path in sorted(data_dir.glob("*_demo.hdf5")):
        with h5py.File(path) as f:
            rows += [f[f"data/demo_{d}/{key}"][()] for d in range(DEMOS)]
    return np.concatenate(rows)


def test_export_writes_the_v3_layout_with_our_features(exported):
    info = json.loads((exported / "meta/info.json").read_text())
    assert info["codebase_version"] == "v3.0" and info["fps"] == 20
    assert info["total_episodes"] == 2 * DEMOS and info["total_frames"] == 2 * DEMOS * STEPS
    assert set(info["features"]) >= {
        "observation.images.agentview", "observation.images.eye_in_hand", "observation.state",
        "action", "flow.agentview", "flow.eye_in_hand", "flow.pair_index"}
    assert info["features"]["observation.state"]["shape"] == [8]
    assert info["features"]["flow.agentview"]["dtype"] == "video"
    for path in ("meta/stats.json", "meta/tasks.parquet", "meta/flowvla_bench.json"):
        assert (exported / path).is_file(), f"{path} missing"
    assert list((exported / "data").rglob("*.parquet")), "no episode parquet"
    assert len(list((exported / "videos").rglob("*.mp4"))) == 4, "one mp4 per video feature"
    assert not (exported / "images").exists(), "LeRobot's temporary frames left behind"
    sidecar = json.loads((exported / "meta/flowvla_bench.json").read_text())
    assert [e["demo"] for e in sidecar["episodes"]] == ["demo_0", "demo_1"] * 2


def test_lerobot_reads_back_actions_bit_for_bit_and_frames_within_codec_error(
        exported, data_dir):
    ds = LeRobotDataset("flowvla-bench/lerobot", root=exported)
    assert ds.num_episodes == 2 * DEMOS and len(ds) == 2 * DEMOS * STEPS
    table = ds.hf_dataset.with_format("numpy")
    actions = np.stack(table["action"])
    want = _hdf5(data_dir, "actions").astype(np.float32)  # LeRobot's float32, exactly
    assert actions.dtype == np.float32 and actions.tobytes() == want.tobytes()
    state = np.concatenate([_hdf5(data_dir, f"obs/{k}") for k in
                            ("ee_pos", "ee_ori", "gripper_states")], 1).astype(np.float32)
    assert np.stack(table["observation.state"]).tobytes() == state.tobytes()
    images = {"agentview": _hdf5(data_dir, "obs/agentview_rgb"),
              "eye_in_hand": _hdf5(data_dir, "obs/eye_in_hand_rgb")}
    errors = {cam: [] for cam in CAMERAS}
    for i in range(len(ds)):
        item = ds[i]
        assert item["task"] == INSTRUCTIONS[int(item["episode_index"]) // DEMOS]
        for cam in CAMERAS:
            frame = (item[f"observation.images.{cam}"].permute(1, 2, 0).numpy() * 255).round()
            errors[cam].append(np.abs(frame - images[cam][i]))
    for cam, err in errors.items():
        err = np.stack(err)
        print(f"{cam}: max abs pixel error {err.max():.0f}, mean {err.mean():.2f}")
        assert err.mean() < 3.0, f"{cam}: mean pixel error {err.mean():.2f} beyond codec error"
        assert np.percentile(err, 99) < 30, f"{cam}: p99 pixel error beyond codec error"


def test_flow_maps_are_held_over_their_pair_and_exact_at_its_source(exported, data_dir):
    ds = LeRobotDataset("flowvla-bench/lerobot", root=exported)
    table = ds.hf_dataset.with_format("numpy")
    pairs = np.stack(table["flow.pair_index"])
    frame_index = np.asarray(table["frame_index"])
    expect = np.where((frame_index < 20)[:, None],
                      np.c_[frame_index // K * K, frame_index // K * K + K], -1)
    np.testing.assert_array_equal(pairs, expect)
    with h5py.File(data_dir / "task0_demo.hdf5") as f:
        stored = f["data/demo_0/flow_rgb/agentview"][()]
    still = np.zeros_like(stored[0])  # zero flow: black with mapping "value"
    for i, want in ((0, stored[0]), (5, stored[0]), (10, stored[1]), (21, still)):
        got = (ds[i]["flow.agentview"].permute(1, 2, 0).numpy() * 255).round()
        err = np.abs(got - want)
        assert err.mean() < 3.0, f"frame {i}: flow map off by {err.mean():.2f} on average"


def test_an_export_into_a_non_empty_folder_is_refused(data_dir, tmp_path):
    out = tmp_path / "taken"
    out.mkdir()
    (out / "keep.txt").write_text("mine")
    with pytest.raises(ValueError, match="not empty"):
        export_lerobot(ExportConfig(paths=(str(data_dir),), out=str(out), progress=False))
    assert [p.name for p in out.iterdir()] == ["keep.txt"]


def test_a_data_dir_without_demos_is_refused(tmp_path):
    empty = tmp_path / "empty"
    empty.mkdir()
    with pytest.raises(DatasetError, match="no dataset files"):
        export_lerobot(ExportConfig(paths=(str(empty),), out=str(tmp_path / "a"), progress=False))
    write_demos(empty / "none_demo.hdf5", 0, demos=0)
    with pytest.raises(DatasetError, match="no demos"):
        export_lerobot(ExportConfig(paths=(str(empty),), out=str(tmp_path / "b"), progress=False))
    assert not (tmp_path / "a").exists() and not (tmp_path / "b").exists()


def test_keyframe_only_demos_are_refused_naming_all_frames(tmp_path):
    path = write_demos(tmp_path / "kf_demo.hdf5", 0, all_frames=False, flow=False)
    with pytest.raises(DatasetError, match="--all-frames"):
        export_lerobot(ExportConfig(paths=(str(path),), out=str(tmp_path / "o"), progress=False))


def test_demos_with_and_without_flow_maps_are_refused_naming_no_flow(tmp_path):
    write_demos(tmp_path / "a_demo.hdf5", 0, demos=1)
    write_demos(tmp_path / "b_demo.hdf5", 1, demos=1, flow=False)
    with pytest.raises(DatasetError, match="1 of 2 demos carry no flow maps.*--no-flow"):
        export_lerobot(ExportConfig(paths=(str(tmp_path),), out=str(tmp_path / "o"),
                                    progress=False))


def test_the_cli_reports_bad_input_in_one_line(tmp_path, capsys):
    (tmp_path / "empty").mkdir()
    with pytest.raises(SystemExit) as exit_:
        main(["export-lerobot", str(tmp_path / "empty"), "--out", str(tmp_path / "o")])
    assert exit_.value.code == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("error: no dataset files")


# ------------------------------------------------------------------------- policies as agents
def save_act(dataset: Path, out: Path) -> Path:
    """An untrained, tiny ACT on the dataset's features, saved as lerobot's training does."""
    from lerobot.policies.act.configuration_act import ACTConfig
    from lerobot.policies.factory import make_policy, make_pre_post_processors

    meta = LeRobotDatasetMetadata("flowvla-bench/lerobot", root=dataset)
    config = ACTConfig(device="cpu", chunk_size=4, n_action_steps=4, dim_model=16, n_heads=2,
                       dim_feedforward=32, n_encoder_layers=1, n_decoder_layers=1,
                       use_vae=False, pretrained_backbone_weights=None)
    policy = make_policy(config, ds_meta=meta)
    pre, post = make_pre_post_processors(config, dataset_stats=meta.stats)
    for part in (policy, pre, post):
        part.save_pretrained(out)
    return out


@pytest.fixture(scope="module")
def act_dir(data_dir, tmp_path_factory) -> Path:
    root = tmp_path_factory.mktemp("act")
    export_lerobot(ExportConfig(paths=(str(data_dir / "task0_demo.hdf5"),), out=str(root / "d"),
                                max_demos=1, flow=False, progress=False))
    return save_act(root / "d", root / "pretrained_model")


def _obs(size: int = SIZE) -> dict[str, np.ndarray]:
    frame = _frames(0, 0, 1)[0]
    if size != SIZE:
        frame = frame[::SIZE // size, ::SIZE // size].copy()
    return {"agentview_rgb": frame, "eye_in_hand_rgb": frame[::-1].copy(),
            "proprio": np.zeros(8)}


def test_a_lerobot_policy_acts_through_the_agent_spec(act_dir):
    agent = build_agent(load_spec("lerobot", checkpoint=str(act_dir)))
    assert isinstance(agent, LeRobotPolicy)
    assert agent.observation == "rgb" and agent.cameras == CAMERAS
    agent.reset(INSTRUCTIONS[0], {"task_index": 0})
    chunk = agent.act(_obs())
    assert chunk.shape == (1, 7) and np.isfinite(chunk).all()
    assert len(agent.policy._action_queue) == 3, "select_action queues the rest of its chunk"
    agent.act(_obs(size=32))  # another render size is resized to the policy's
    agent.reset(INSTRUCTIONS[0], {})
    assert len(agent.policy._action_queue) == 0, "reset must call policy.reset()"


def test_a_training_checkpoint_folder_finds_its_pretrained_model(act_dir):
    agent = LeRobotPolicy(checkpoint=act_dir.parent)
    assert agent.folder == act_dir


def test_a_policy_that_reads_flow_is_refused_naming_it(exported, tmp_path):
    with pytest.raises(ValueError, match="flow.agentview.*--no-flow"):
        LeRobotPolicy(checkpoint=save_act(exported, tmp_path / "flow_policy"))


def test_a_directory_that_is_not_a_lerobot_policy_is_refused(tmp_path):
    (tmp_path / "notes.txt").write_text("hello")
    with pytest.raises(ValueError, match="not a LeRobot policy directory.*notes.txt"):
        LeRobotPolicy(checkpoint=tmp_path)
    (tmp_path / "config.json").write_text("{}")
    (tmp_path / "model.safetensors").write_bytes(b"")
    with pytest.raises(ValueError, match="no policy 'type'"):
        LeRobotPolicy(checkpoint=tmp_path)
    with pytest.raises(ValueError, match="needs --checkpoint"):
        LeRobotPolicy(checkpoint=None)
