"""Export LIBERO-layout HDF5 demos as a LeRobotDataset (v3 layout), written by lerobot itself.

``LeRobotDataset.create`` / ``add_frame`` / ``save_episode`` / ``finalize`` write
``meta/info.json``, ``meta/stats.json``, ``meta/tasks.parquet``, ``meta/episodes/``, the
frames in ``data/*.parquet`` and the cameras in ``videos/*.mp4``. One LeRobot frame is one
control step (fps 20, robosuite's control frequency), one episode is one demo. Features:

    observation.images.agentview     video (H, W, 3)  obs/agentview_rgb (upright)
    observation.images.eye_in_hand   video (H, W, 3)  obs/eye_in_hand_rgb (upright)
    observation.state                float32 (8,)     the env's proprio: obs/ee_pos,
                                                      ee_ori (axis-angle), gripper_states
    action                           float32 (7,)     actions (the float64 values cast)
    task                             the file's language_instruction

When every demo carries flow maps (``flowvla-bench flow``), each camera's VideoJAM map becomes
one more video, ``flow.<camera>``, with ``flow.pair_index`` int64 (2,). Flow pairs are
keyframes ``k`` steps apart, LeRobot wants a frame per step: step ``t`` holds the map of the
pair ``(s, s + k)`` with ``s <= t < s + k`` and ``flow.pair_index`` is ``(s, s + k)``; a step
that no pair covers holds the map of zero flow and ``(-1, -1)``. The exact maps are the frames
whose ``frame_index`` equals ``flow.pair_index[0]``. LeRobot policies read every video
feature as a camera, so a dataset to train a policy on is exported with ``flow=False``.

The ``observation.*`` keys are exactly what an agent gets at run time (the policy agent in
``models/lerobot_policy.py`` maps our observation to them), which is why joint states and
flow stay out of that namespace. ``meta/flowvla_bench.json`` records what LeRobot's metadata
has no place for: provenance, render settings, the source of each episode, the flow maps'
encoding.
"""

from __future__ import annotations

import json
import logging
import shutil
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import h5py
import numpy as np
from tqdm import tqdm

from flowvla_bench.data.layout import (
    IMAGE_OBS,
    KEYFRAME_INDEX,
    PROPRIO_OBS,
    DatasetError,
    dataset_attrs,
    demo_files,
    demo_names,
    open_dataset,
    read,
    render_settings,
    require,
)
from flowvla_bench.provenance import provenance

logger = logging.getLogger(__name__)

FPS = 20  # robosuite's control frequency (OSC_POSE at 20 Hz)
ROBOT_TYPE = "panda"
INSTALL_HINT = "lerobot 0.4 in its own environment (docs/lerobot.md)"
VCODECS = ("libsvtav1", "h264", "hevc")  # the software encoders lerobot accepts
CAMERA_KEY = "observation.images.{}"  # + camera name: agentview, eye_in_hand
FLOW_KEY = "flow.{}"
FLOW_PAIR_KEY = "flow.pair_index"
STATE_KEY = "observation.state"
ACTION_KEY = "action"
STATE_NAMES = ["eef_x", "eef_y", "eef_z", "eef_axis_angle_x", "eef_axis_angle_y",
               "eef_axis_angle_z", "gripper_finger_left", "gripper_finger_right"]
ACTION_NAMES = ["dx", "dy", "dz", "droll", "dpitch", "dyaw", "gripper"]
SIDECAR = "meta/flowvla_bench.json"


def import_lerobot():
    """lerobot's ``LeRobotDataset``, or a ValueError saying how to install it."""
    try:
        from lerobot.datasets.lerobot_dataset import LeRobotDataset
    except ImportError as exc:
        raise ValueError(f"export-lerobot needs the lerobot package: {INSTALL_HINT} "
                         f"({exc})") from exc
    return LeRobotDataset


@dataclass(frozen=True)
class ExportConfig:
    paths: tuple[str, ...]  # dataset files or folders of *_demo.hdf5
    out: str  # a new or empty folder
    repo_id: str | None = None  # default: flowvla-bench/<out folder name>
    max_demos: int | None = None  # per file, the first ones
    flow: bool = True  # export flow maps if every demo carries them
    vcodec: str = "libsvtav1"
    progress: bool = True

    def __post_init__(self):
        if self.vcodec not in VCODECS:
            raise ValueError(f"unknown video codec {self.vcodec!r}; valid: {', '.join(VCODECS)}")
        if self.max_demos is not None and self.max_demos < 1:
            raise ValueError(f"max_demos must be >= 1, got {self.max_demos}")


def _check_out(out: Path) -> None:
    if out.exists() and not out.is_dir():
        raise ValueError(f"--out {out} is a file; give a new or empty folder")
    if out.is_dir() and any(out.iterdir()):
        raise ValueError(f"--out {out} is not empty; give a new or empty folder (an export "
                         "never mixes with or overwrites what is there)")


def _plan(files: list[Path], max_demos: int | None, want_flow: bool) -> dict[str, Any]:
    """The demos to export, checked before anything is written: every demo stores an image
    at every step, all images have one size, and which flow cameras every demo has."""
    demos: list[tuple[Path, str]] = []
    image_shape: tuple[int, ...] | None = None
    flow_cams: set[str] | None = None
    lacking: list[str] = []
    for path in files:
        with open_dataset(path) as f:
            if "language_instruction" not in f["data"].attrs:
                raise DatasetError(f"{path}: 'data' has no 'language_instruction' attribute "
                                   "(the task of its episodes)")
            names = demo_names(f)[:max_demos]
            for name in names:
                base = f"data/{name}"
                steps = len(read(f, f"{base}/actions"))
                kf = read(f, f"{base}/obs/{KEYFRAME_INDEX}")
                if not np.array_equal(kf, np.arange(steps)):
                    raise DatasetError(
                        f"{path}: demo '{name}' stores images at {len(kf)} of its {steps} "
                        "steps; a LeRobotDataset has a frame per control step: collect with "
                        "flowvla-bench collect ... --all-frames")
                for key in IMAGE_OBS:
                    shape = require(f, f"{base}/obs/{key}").shape[1:]
                    if image_shape is None:
                        image_shape = shape
                    elif shape != image_shape:
                        raise DatasetError(f"{path}: demo '{name}' has {key} of {shape}, "
                                           f"earlier demos {image_shape}; export datasets "
                                           "rendered at one camera size")
                cams = set(f[f"{base}/flow_rgb"]) if f"{base}/flow_rgb" in f else set()
                if not cams:
                    lacking.append(f"{path.name}:{name}")
                flow_cams = cams if flow_cams is None else flow_cams & cams
            demos += [(path, n) for n in names]
    if not demos:
        raise DatasetError(f"no demos in {', '.join(map(str, files))}: collect them with "
                           "flowvla-bench collect --suite ... --all-frames")
    if want_flow and lacking and len(lacking) < len(demos):
        raise DatasetError(f"{len(lacking)} of {len(demos)} demos carry no flow maps (first: "
                           f"{lacking[0]}); add them with flowvla-bench flow, or export "
                           "without flow (--no-flow)")
    cameras = sorted(c for c in (flow_cams or ()) if c in IMAGE_OBS.values()) if want_flow else []
    return {"demos": demos, "image_shape": tuple(image_shape), "flow_cameras": cameras}


def features(image_shape: tuple[int, ...], flow_cameras: Sequence[str]) -> dict[str, dict]:
    """The LeRobot feature spec of an export (see the module docstring)."""
    video = {"dtype": "video", "shape": tuple(image_shape),
             "names": ["height", "width", "channels"]}
    out = {CAMERA_KEY.format(cam): dict(video) for cam in IMAGE_OBS.values()}
    out[STATE_KEY] = {"dtype": "float32", "shape": (len(STATE_NAMES),), "names": STATE_NAMES}
    out[ACTION_KEY] = {"dtype": "float32", "shape": (len(ACTION_NAMES),), "names": ACTION_NAMES}
    for cam in flow_cameras:
        out[FLOW_KEY.format(cam)] = dict(video)
    if flow_cameras:
        out[FLOW_PAIR_KEY] = {"dtype": "int64", "shape": (2,), "names": ["source", "target"]}
    return out


def _flow_per_step(f: h5py.File, base: str, steps: int, cameras: Sequence[str],
                   image_shape: tuple[int, ...]) -> tuple[np.ndarray, dict[str, np.ndarray]]:
    """(steps, 2) pair of each step and, per camera, (steps, H, W, 3) maps (see docstring)."""
    from flowvla_bench.data.flowmap import FlowMapConfig, flow_to_rgb

    pairs = read(f, f"{base}/flow/pair_index").astype(np.int64).reshape(-1, 2)
    flowmap = json.loads(f[f"{base}/flow"].attrs.get("flowmap", "{}"))
    still = flow_to_rgb(np.zeros((*image_shape[:2], 2), np.float32), FlowMapConfig(**flowmap))
    which = np.full(steps, -1)
    for i, (s, t) in enumerate(pairs):
        which[max(s, 0):min(t, steps)] = i
    covered = which >= 0
    pair_of_step = np.full((steps, 2), -1, np.int64)
    pair_of_step[covered] = pairs[which[covered]]
    maps = {}
    for cam in cameras:
        stored = read(f, f"{base}/flow_rgb/{cam}")
        maps[cam] = np.repeat(still[None], steps, 0)
        maps[cam][covered] = stored[which[covered]]
    return pair_of_step, maps


def _demo_frames(f: h5py.File, name: str, flow_cameras: Sequence[str],
                 image_shape: tuple[int, ...], task: str):
    """The LeRobot frames of one demo, one per step."""
    base = f"data/{name}"
    actions = read(f, f"{base}/actions").astype(np.float32)
    state = np.concatenate([read(f, f"{base}/obs/{k}") for k in PROPRIO_OBS], 1)
    state = state.astype(np.float32)
    images = {cam: read(f, f"{base}/obs/{key}") for key, cam in IMAGE_OBS.items()}
    if flow_cameras:
        pair_of_step, maps = _flow_per_step(f, base, len(actions), flow_cameras, image_shape)
    for t in range(len(actions)):
        frame = {CAMERA_KEY.format(cam): images[cam][t] for cam in images}
        frame[STATE_KEY] = state[t]
        frame[ACTION_KEY] = actions[t]
        for cam in flow_cameras:
            frame[FLOW_KEY.format(cam)] = maps[cam][t]
        if flow_cameras:
            frame[FLOW_PAIR_KEY] = pair_of_step[t]
        frame["task"] = task
        yield frame


def _episode_record(f: h5py.File, name: str, index: int, path: Path,
                    attrs: dict[str, Any]) -> dict[str, Any]:
    demo = f[f"data/{name}"].attrs
    return {"episode_index": index, "file": path.name, "demo": name,
            "init_state_index": int(demo.get("init_state_index", -1)),
            "suite": attrs.get("env_args", {}).get("suite")}


def _flow_record(f: h5py.File, name: str) -> dict[str, Any]:
    flow = f[f"data/{name}/flow"].attrs
    return {"method": str(flow.get("method")), "keyframe_every": int(flow.get("keyframe_every", 0)),
            "flowmap": json.loads(flow.get("flowmap", "{}")),
            "per_step": "step t holds the pair (s, s + k) with s <= t < s + k "
                        "(flow.pair_index); uncovered steps hold zero flow and (-1, -1)"}


def export_lerobot(config: ExportConfig) -> dict[str, Any]:
    """Write the demos of ``config.paths`` as a LeRobotDataset at ``config.out``; returns a
    summary (episodes, frames, features, repo_id, root). A failed export removes ``out``."""
    LeRobotDataset = import_lerobot()
    out = Path(config.out).expanduser()
    _check_out(out)
    files = demo_files(list(config.paths))
    plan = _plan(files, config.max_demos, config.flow)
    spec = features(plan["image_shape"], plan["flow_cameras"])
    repo_id = config.repo_id or f"flowvla-bench/{out.resolve().name}"
    if out.is_dir():
        out.rmdir()  # empty (checked); LeRobot creates the root itself
    sidecar: dict[str, Any] = {"source_files": [str(p.resolve()) for p in files],
                               "render": render_settings(files), "episodes": [],
                               "flow_cameras": plan["flow_cameras"]}
    sidecar.update(provenance())
    try:
        dataset = LeRobotDataset.create(repo_id=repo_id, fps=FPS, features=spec, root=out,
                                        robot_type=ROBOT_TYPE, use_videos=True,
                                        vcodec=config.vcodec)
        bar = tqdm(total=len(plan["demos"]), desc="export-lerobot", unit="demo",
                   disable=not config.progress)
        for path in files:
            names = [n for p, n in plan["demos"] if p == path]
            with open_dataset(path) as f:
                attrs = dataset_attrs(f)
                task = str(attrs["language_instruction"])
                for name in names:
                    for frame in _demo_frames(f, name, plan["flow_cameras"],
                                              plan["image_shape"], task):
                        dataset.add_frame(frame)
                    dataset.save_episode()
                    sidecar["episodes"].append(_episode_record(
                        f, name, len(sidecar["episodes"]), path, attrs))
                    if plan["flow_cameras"] and "flow" not in sidecar:
                        sidecar["flow"] = _flow_record(f, name)
                    bar.update()
        bar.close()
        dataset.finalize()
        frames_dir = out / "images"  # LeRobot's temporary frames, emptied after each episode
        if frames_dir.is_dir() and not any(p.is_file() for p in frames_dir.rglob("*")):
            shutil.rmtree(frames_dir)
        (out / SIDECAR).write_text(json.dumps(sidecar, indent=1, default=str))
    except BaseException:
        shutil.rmtree(out, ignore_errors=True)  # never leave a half-written dataset behind
        raise
    return {"root": str(out), "repo_id": repo_id, "episodes": dataset.meta.total_episodes,
            "frames": dataset.meta.total_frames, "tasks": dataset.meta.total_tasks,
            "features": sorted(spec)}
