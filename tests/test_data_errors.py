"""Bad dataset input: clear errors naming the file and the key."""

import json

import h5py
import numpy as np
import pytest

from flowvla_bench.data.flows import FlowConfig, add_flow
from flowvla_bench.data.layout import (
    DatasetError,
    dataset_suites,
    demo_files,
    open_dataset,
    read_demo,
)


def _dataset(path, with_states=True):
    with h5py.File(path, "w") as f:
        data = f.create_group("data")
        data.attrs["env_args"] = json.dumps({"suite": "libero_spatial", "task_index": 0,
                                             "env_kwargs": {"camera_heights": 32}})
        g = data.create_group("demo_0")
        g["actions"] = np.zeros((5, 7))
        if with_states:
            g["states"] = np.zeros((5, 10))
        g["rewards"] = np.zeros(5, np.uint8)
        g["dones"] = np.zeros(5, np.uint8)
        g["obs/keyframe_index"] = np.array([0])
    return path


def test_truncated_file_names_the_file(tmp_path):
    path = _dataset(tmp_path / "t_demo.hdf5")
    raw = path.read_bytes()
    path.write_bytes(raw[: len(raw) // 3])
    with pytest.raises(DatasetError, match="t_demo.hdf5.*truncated or corrupt"):
        open_dataset(path)


def test_not_hdf5_and_missing_file(tmp_path):
    (tmp_path / "x.hdf5").write_text("hello")
    with pytest.raises(DatasetError, match="x.hdf5: not a readable HDF5"):
        open_dataset(tmp_path / "x.hdf5")
    with pytest.raises(DatasetError, match="no such dataset file"):
        open_dataset(tmp_path / "none.hdf5")


def test_missing_key_names_file_and_key(tmp_path):
    path = _dataset(tmp_path / "m_demo.hdf5")
    with open_dataset(path) as f, pytest.raises(
            DatasetError, match=r"m_demo.hdf5: missing key 'data/demo_0/obs/ee_pos'"):
        read_demo(f, "demo_0")


def test_exact_flow_without_states_says_how_to_collect(tmp_path):
    path = _dataset(tmp_path / "s_demo.hdf5", with_states=False)
    with pytest.raises(DatasetError, match="no 'states'.*flowvla-bench collect"):
        add_flow(path, FlowConfig(method="exact"), progress=False)


def test_raft_needs_a_weights_file():
    with pytest.raises(ValueError, match="--raft-weights"):
        FlowConfig(method="raft")
    with pytest.raises(ValueError, match="valid: exact, dis, farneback, raft"):
        FlowConfig(method="pwc")


def test_demo_files_of_several_suites_are_one_sorted_set_and_bad_paths_are_named(tmp_path):
    one, two = tmp_path / "libero_spatial", tmp_path / "libero_goal"
    (two / ".parts").mkdir(parents=True)
    one.mkdir()
    a, b = _dataset(one / "a_demo.hdf5"), two / "b_demo.hdf5"
    with h5py.File(b, "w") as f:  # no env_args: the folder names the suite
        f.create_group("data")
    _dataset(two / ".parts" / "c_demo.hdf5")  # an unfinished collection: never read
    assert demo_files([one, two]) == demo_files([two, one, b]) == sorted([a, b])
    assert dataset_suites(demo_files([one, two])) == ["libero_goal", "libero_spatial"]
    with pytest.raises(DatasetError, match="nowhere: no such file or folder"):
        demo_files([one, tmp_path / "nowhere"])
    with pytest.raises(DatasetError, match=r"no dataset files \(\*_demo.hdf5\) in .*collect"):
        demo_files(two / ".parts")


def _demos(path, bad_key=None, bad_value=np.nan):
    """Two complete 20-step demos (keyframes every 10 steps); ``bad_key`` of demo_1 gets
    ``bad_value`` at step 3."""
    with h5py.File(path, "w") as f:
        f.create_group("data").attrs["language_instruction"] = "push the square"
        for d in range(2):
            g = f.create_group(f"data/demo_{d}")
            g["actions"] = np.zeros((20, 7))
            for key, width in (("ee_pos", 3), ("ee_ori", 3), ("gripper_states", 2)):
                g[f"obs/{key}"] = np.zeros((20, width))
            g["obs/keyframe_index"] = np.array([0, 10])
            g["obs/agentview_rgb"] = np.zeros((2, 8, 8, 3), np.uint8)
            if d == 1 and bad_key is not None:
                g[bad_key][3, 0] = bad_value
    return path


def test_nan_or_inf_in_actions_or_proprio_is_refused_at_load_naming_file_and_demo(tmp_path):
    from flowvla_bench.models.baselines.dataset import load_samples
    from flowvla_bench.models.flowvla.dataset import load_episodes

    good = _demos(tmp_path / "good_demo.hdf5")
    assert len(load_samples([good], image_size=8, chunk=10)) == 4, "finite data loads"
    nan = _demos(tmp_path / "nan_demo.hdf5", "actions")
    with pytest.raises(DatasetError, match=r"nan_demo.hdf5: demo 'demo_1' has NaN or inf in "
                                           r"'actions' \(first at step 3\)"):
        load_samples([nan], image_size=8, chunk=10)
    inf = _demos(tmp_path / "inf_demo.hdf5", "obs/ee_pos", np.inf)
    with pytest.raises(DatasetError, match="inf_demo.hdf5: demo 'demo_1' has NaN or inf in "
                                           "'obs/ee_pos'"):
        load_samples([inf], image_size=8, chunk=10)
    with pytest.raises(DatasetError, match="inf_demo.hdf5: demo 'demo_1' has NaN or inf in "
                                           "'obs/ee_pos'"):
        load_episodes([inf], vq=None, fast=None)
