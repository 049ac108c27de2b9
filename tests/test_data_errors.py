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
