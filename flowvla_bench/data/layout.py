"""The LIBERO HDF5 layout: one file per task, one group per demo; careful reading.

    data/                         attrs: env_args, bddl_file_content, language_instruction,
                                         problem_info, flowvla_bench_version, git_sha,
                                         num_demos, total, keyframe_every, all_frames, ...
    data/demo_<i>/                attrs: num_samples, init_state_index, init_state_source,
                                         init_state_seed, git_sha
        actions      (T, 7) float64    the action taken at step t
        states       (T, S) float64    MuJoCo state [time, qpos, qvel] *before* action t
        rewards      (T,)   uint8      1 where the goal holds after action t
        dones        (T,)   uint8      1 at the last step (the episode ended in success)
        obs/ee_pos, ee_ori (axis-angle), gripper_states (finger qpos), joint_states (arm qpos)
                     (T, .) float64    every step, at the state before action t
        obs/keyframe_index (K,) int64  the steps whose images are stored
        obs/agentview_rgb, obs/eye_in_hand_rgb
                     (K, H, W, 3) uint8 upright images at those steps
        flow/pair_index (P, 2) int64   (source step, target step) of each flow pair
        flow/<camera>, flow_rgb/<camera>, flow_mask/<camera>   (added by ``flowvla-bench flow``)

Image ``i`` of ``obs/agentview_rgb`` shows the state ``states[obs/keyframe_index[i]]``. By
default keyframes are every ``k`` = 10 steps (0, 10, 20, ...); ``--all-frames`` stores
every step, and then ``keyframe_index == arange(T)``, exactly LIBERO's layout.
"""

from __future__ import annotations

import json
from collections.abc import Iterable
from pathlib import Path
from typing import Any

import h5py
import numpy as np

DEMO_KEYS = ("actions", "states", "rewards", "dones")
OPTIONAL_DEMO_KEYS = ("executed_actions",)  # only in noise-injected (DART) demos
PROPRIO_OBS = ("ee_pos", "ee_ori", "gripper_states")  # the env's proprio vector, in order
LOW_DIM_OBS = (*PROPRIO_OBS, "joint_states")
IMAGE_OBS = {"agentview_rgb": "agentview", "eye_in_hand_rgb": "eye_in_hand"}  # key -> camera
KEYFRAME_INDEX = "keyframe_index"
IMAGE_CONVENTION = "opencv"  # upright (row 0 at the top), not OpenGL-flipped


class DatasetError(ValueError):
    """A dataset file that cannot be used: names the file and the key."""


def _compression(array: np.ndarray) -> dict[str, Any]:
    if array.ndim >= 3:  # images and flow: one chunk per frame, gzip (readable anywhere)
        return {"chunks": (1, *array.shape[1:]), "compression": "gzip", "compression_opts": 4}
    return {}


def write_array(group: h5py.Group, key: str, array: np.ndarray) -> None:
    if key in group:
        del group[key]
    group.create_dataset(key, data=array, **_compression(array))


def write_demo(group: h5py.Group, demo: dict[str, Any]) -> None:
    """Write one demo (``demo["obs"]`` a dict, ``demo["attrs"]`` a dict) into ``group``."""
    for key in DEMO_KEYS + tuple(k for k in OPTIONAL_DEMO_KEYS if k in demo):
        write_array(group, key, np.asarray(demo[key]))
    obs = group.require_group("obs")
    for key, array in demo["obs"].items():
        write_array(obs, key, np.asarray(array))
    for key, value in demo["attrs"].items():
        group.attrs[key] = value
    group.attrs["num_samples"] = len(demo["actions"])


def open_dataset(path: str | Path, mode: str = "r") -> h5py.File:
    """Open a dataset file; a missing, truncated or corrupt file gets a clear error."""
    path = Path(path)
    if not path.exists():
        raise DatasetError(f"{path}: no such dataset file")
    try:
        f = h5py.File(path, mode)
    except OSError as exc:
        raise DatasetError(f"{path}: not a readable HDF5 file ({exc}); it may be truncated "
                           "or corrupt: collect it again (flowvla-bench collect ...)") from exc
    if "data" not in f:
        f.close()
        raise DatasetError(f"{path}: missing key 'data' (not a LIBERO-layout dataset)")
    return f


def demo_names(f: h5py.File) -> list[str]:
    """``demo_0, demo_1, ...`` in numeric order."""
    names = [n for n in f["data"] if n.startswith("demo_")]
    return sorted(names, key=lambda n: int(n.split("_")[1]))


def require(f: h5py.File, key: str) -> h5py.Dataset | h5py.Group:
    """``f[key]``, or a DatasetError naming the file and the missing or unreadable key."""
    try:
        return f[key]
    except KeyError:
        parent = key.rsplit("/", 1)[0] if "/" in key else ""
        have = sorted(f[parent]) if parent in f else []
        raise DatasetError(f"{f.filename}: missing key '{key}'"
                           + (f" (it has: {', '.join(have)})" if have else "")) from None
    except (OSError, RuntimeError) as exc:
        raise DatasetError(f"{f.filename}: key '{key}' is unreadable ({exc}); the file may be "
                           "truncated or corrupt") from exc


def read(f: h5py.File, key: str, rows: slice | None = None) -> np.ndarray:
    """Read a dataset (whole, or only ``rows``) with errors naming the file and key."""
    ds = require(f, key)
    if not isinstance(ds, h5py.Dataset):
        raise DatasetError(f"{f.filename}: '{key}' is a group, expected a dataset")
    try:
        return ds[()] if rows is None else ds[rows]
    except (OSError, RuntimeError) as exc:
        raise DatasetError(f"{f.filename}: key '{key}' is unreadable ({exc}); the file may be "
                           "truncated or corrupt") from exc


def read_demo(f: h5py.File, name: str) -> dict[str, Any]:
    """Every array of one demo, checked for the keys and lengths the layout promises."""
    base = f"data/{name}"
    demo: dict[str, Any] = {k: read(f, f"{base}/{k}") for k in DEMO_KEYS}
    demo["obs"] = {k: read(f, f"{base}/obs/{k}")
                   for k in (*LOW_DIM_OBS, KEYFRAME_INDEX, *IMAGE_OBS)}
    demo["attrs"] = dict(require(f, base).attrs)
    n = len(demo["actions"])
    for key, array in [*((k, demo[k]) for k in DEMO_KEYS),
                       *((f"obs/{k}", demo["obs"][k]) for k in LOW_DIM_OBS)]:
        if len(array) != n:
            raise DatasetError(f"{f.filename}: '{base}/{key}' has {len(array)} rows, "
                               f"'{base}/actions' has {n}")
    kf = demo["obs"][KEYFRAME_INDEX]
    for key in IMAGE_OBS:
        if len(demo["obs"][key]) != len(kf):
            raise DatasetError(f"{f.filename}: '{base}/obs/{key}' has {len(demo['obs'][key])} "
                               f"images, '{base}/obs/{KEYFRAME_INDEX}' lists {len(kf)}")
    return demo


def check_finite(f: h5py.File, names: Iterable[str]) -> None:
    """Refuse demos with NaN or inf in their actions or proprio (a policy trained on them
    reaches loss=nan), naming the file, the demo, the key and the first bad step."""
    for name in names:
        for key in ("actions", *(f"obs/{k}" for k in PROPRIO_OBS)):
            array = read(f, f"data/{name}/{key}")
            bad = np.flatnonzero(~np.isfinite(array.reshape(len(array), -1)).all(1))
            if len(bad):
                raise DatasetError(f"{f.filename}: demo '{name}' has NaN or inf in '{key}' "
                                   f"(first at step {bad[0]}); collect it again or drop it")


# how a dataset's frames were rendered, with the values of the days before each was recorded
def demo_files(paths: str | Path | list[str | Path]) -> list[Path]:
    """The ``*_demo.hdf5`` files named, or found under the folders named (one suite's folder,
    or several suites' for joint training), sorted, so that the order of ``paths`` does not
    change what is trained on or its hash."""
    paths = [paths] if isinstance(paths, (str, Path)) else list(paths)
    files: set[Path] = set()
    for p in map(Path, paths):
        if p.is_dir():
            files.update(f for f in p.rglob("*_demo.hdf5") if ".parts" not in f.parts)
        elif p.is_file():
            files.add(p)
        else:
            raise DatasetError(f"{p}: no such file or folder")
    if not files:
        raise DatasetError(f"no dataset files (*_demo.hdf5) in {', '.join(map(str, paths))}: "
                           "collect them with flowvla-bench collect --suite ... --out data/ "
                           "and add flow with flowvla-bench flow data/<suite>")
    return sorted(files)


def dataset_suites(files) -> list[str]:
    """The suites whose demos ``files`` hold, sorted: each file's ``env_args`` says, or else
    its folder's name (``data/<suite>/``)."""
    suites = set()
    for path in files:
        with h5py.File(path, "r") as f:
            attrs = dataset_attrs(f)
        suites.add(attrs.get("env_args", {}).get("suite") or Path(path).parent.name)
    return sorted(suites)


# TaskSuiteEnv's keywords that decide how frames look; a dataset made before one was
# recorded used its default of then
RENDER_DEFAULTS = {"robot_mesh": "lowpoly", "tessellation": "full", "camera_size": 128}


def render_settings(files) -> dict[str, Any]:
    """The render settings the datasets' frames were made with; they must all agree, so
    that an agent trained on them can be evaluated in the env that made them."""
    found: dict[str, dict[str, Any]] = {}
    for path in files:
        with h5py.File(path, "r") as f:
            kwargs = dict(dataset_attrs(f).get("env_args", {}).get("env_kwargs", {}))
        if "camera_heights" in kwargs:  # robomimic's name, as collect writes it
            kwargs.setdefault("camera_size", int(kwargs["camera_heights"]))
        found[str(path)] = {k: kwargs.get(k, v) for k, v in RENDER_DEFAULTS.items()}
    settings = {tuple(s.items()) for s in found.values()}
    if len(settings) > 1:
        raise DatasetError("the datasets were rendered differently (" + "; ".join(
            f"{p}: {s}" for p, s in found.items()) + "); train on data made one way")
    return dict(next(iter(settings), RENDER_DEFAULTS.items()))


def dataset_attrs(f: h5py.File) -> dict[str, Any]:
    """The ``data`` attributes, JSON ones decoded."""
    attrs = dict(f["data"].attrs)
    for key in ("env_args", "problem_info", "attempted", "rejected"):
        if key in attrs:
            attrs[key] = json.loads(attrs[key])
    return attrs
