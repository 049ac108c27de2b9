"""Add optical flow to a collected dataset: exact (from saved states) or estimated (pixels).

For each demo the flow pairs are consecutive keyframes ``k`` steps apart (``f_t`` from
``v_t`` to ``v_{t+1}``), listed in ``flow/pair_index`` as (source step, target step).
Per camera it writes ``flow/<camera>`` (P, H, W, 2) float16 ``(u, v)`` pixels,
``flow_rgb/<camera>`` (P, H, W, 3) uint8 VideoJAM maps and, for exact flow,
``flow_mask/<camera>`` (P, H, W) uint8 (``sim.flow.VALID | VISIBLE`` flags). The file is
rewritten through a temporary copy, so a kill never leaves it half-written.
"""

from __future__ import annotations

import json
import logging
import os
import shutil
import tempfile
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np

from flowvla_bench.data.flowmap import FlowMapConfig, flow_to_rgb
from flowvla_bench.data.layout import (
    IMAGE_OBS,
    KEYFRAME_INDEX,
    RENDER_DEFAULTS,
    DatasetError,
    dataset_attrs,
    demo_names,
    open_dataset,
    read,
    write_array,
)

logger = logging.getLogger(__name__)
METHODS = ("exact", "dis", "farneback", "raft")
COLLECT_HINT = ("collect it with states: flowvla-bench collect --suite <suite> --out data/ "
                "(every demo stores data/demo_<i>/states)")


@dataclass(frozen=True)
class FlowConfig:
    method: str = "exact"
    keyframe_every: int | None = None  # None: the dataset's own keyframe spacing
    flowmap: FlowMapConfig = FlowMapConfig()
    raft_weights: str | None = None

    def __post_init__(self):
        if self.method not in METHODS:
            raise ValueError(f"unknown flow method {self.method!r}; valid: {', '.join(METHODS)}")
        if self.method == "raft" and not self.raft_weights:
            raise ValueError("--method raft needs --raft-weights FILE (weights are never "
                             "downloaded)")


def flow_pairs(keyframes: np.ndarray, every: int) -> np.ndarray:
    """(source, target) step pairs ``every`` steps apart among the stored keyframes."""
    steps = [int(s) for s in keyframes if s % every == 0]
    return np.array([(a, b) for a, b in zip(steps, steps[1:], strict=False) if b - a == every],
                    dtype=np.int64).reshape(-1, 2)


# -------------------------------------------------------------------------------- estimates
class Estimator:
    """Estimated flow between two upright uint8 RGB images: (H, W, 2) float32 pixels."""

    def __init__(self, method: str, raft_weights: str | None = None):
        import cv2

        self.method, self._cv2 = method, cv2
        if method == "dis":
            self._dis = cv2.DISOpticalFlow_create(cv2.DISOPTICAL_FLOW_PRESET_MEDIUM)
        elif method == "raft":
            self._raft = load_raft(raft_weights)

    def __call__(self, a: np.ndarray, b: np.ndarray) -> np.ndarray:
        cv2 = self._cv2
        if self.method == "raft":
            return raft_flow(self._raft, a, b)
        ga, gb = cv2.cvtColor(a, cv2.COLOR_RGB2GRAY), cv2.cvtColor(b, cv2.COLOR_RGB2GRAY)
        if self.method == "dis":
            return self._dis.calc(ga, gb, None)
        return cv2.calcOpticalFlowFarneback(ga, gb, None, pyr_scale=0.5, levels=3, winsize=15,
                                            iterations=3, poly_n=5, poly_sigma=1.2, flags=0)


def load_raft(path: str | None):
    """torchvision RAFT (large or small, told apart by the weights) from a local file."""
    try:
        import torch
        from torchvision.models.optical_flow import raft_large, raft_small
    except ImportError as exc:
        raise ValueError("RAFT needs torchvision: pip install torchvision") from exc
    path = Path(str(path))
    if not path.exists():
        raise ValueError(f"--raft-weights {path}: no such file")
    if path.suffix == ".safetensors":
        from safetensors.torch import load_file

        state = load_file(str(path))
    else:  # never unpickle: tensors only
        state = torch.load(path, map_location="cpu", weights_only=True)
    for build in (raft_large, raft_small):
        model = build(weights=None)
        try:
            model.load_state_dict(state)
        except RuntimeError:
            continue
        return model.eval()
    raise ValueError(f"{path}: not a torchvision raft_large or raft_small state dict")


def raft_flow(model, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    import torch

    def prep(img):
        return torch.from_numpy(img).permute(2, 0, 1)[None].float() / 127.5 - 1.0

    with torch.no_grad():
        flows = model(prep(a), prep(b))
    return flows[-1][0].permute(1, 2, 0).numpy().astype(np.float32)


# -------------------------------------------------------------------------------- exact
class ExactFlow:
    """Restores a task's saved states in a scene and renders depth and bodies."""

    def __init__(self, attrs: dict[str, Any]):
        from flowvla_bench.envs.suites import get_suite
        from flowvla_bench.sim.bddl import load_bddl
        from flowvla_bench.sim.rendering import SceneRenderer
        from flowvla_bench.sim.scene import BDDLScene

        args = attrs["env_args"]
        suite = get_suite(args["suite"])
        self.scene = BDDLScene(load_bddl(suite.task_files[args["task_index"]]))
        size = args["env_kwargs"]["camera_heights"]
        render = {k: args["env_kwargs"].get(k, v) for k, v in RENDER_DEFAULTS.items()
                  if k != "camera_size"}  # the size is ``size``, from robomimic's keys
        self.renderer = SceneRenderer(self.scene.mj_model, self.scene.mj_data, size, size,
                                      **render)

    def frames(self, state: np.ndarray) -> dict[str, Any]:
        from flowvla_bench.sim.flow import capture
        from flowvla_bench.sim.scene import CAMERAS

        if state.shape != (1 + self.scene.mj_model.nq + self.scene.mj_model.nv,):
            raise DatasetError(f"state of size {state.shape} does not fit the task's model "
                               "(the task changed since collection: collect again)")
        self.scene.sim.set_state_from_flattened(state)
        self.scene.sim.forward()
        return {cam: capture(self.renderer, CAMERAS[cam]) for cam in IMAGE_OBS.values()}

    def close(self) -> None:
        self.renderer.close()
        self.scene.close()


def exact_demo_flow(exact: ExactFlow, states: np.ndarray, pairs: np.ndarray):
    """{camera: (flow (P,H,W,2) float32, mask (P,H,W) uint8)} for the step pairs."""
    from flowvla_bench.sim.flow import exact_flow

    cache: dict[int, dict] = {}
    out: dict[str, tuple[list, list]] = {cam: ([], []) for cam in IMAGE_OBS.values()}
    for a, b in pairs:
        for s in (a, b):
            if s not in cache:
                cache[s] = exact.frames(states[s])
        for cam in out:
            flow, mask = exact_flow(cache[a][cam], cache[b][cam])
            out[cam][0].append(flow)
            out[cam][1].append(mask)
        cache.pop(a)
    return {cam: (np.stack(f), np.stack(m)) for cam, (f, m) in out.items() if f}


def images_at(f, name: str, steps: np.ndarray) -> dict[str, np.ndarray]:
    """Stored images of both cameras at the given steps (they must be keyframes)."""
    kf = read(f, f"data/{name}/obs/{KEYFRAME_INDEX}")
    where = {int(s): i for i, s in enumerate(kf)}
    missing = [int(s) for s in steps if int(s) not in where]
    if missing:
        raise DatasetError(f"{f.filename}: data/{name} stores no images at steps {missing}")
    return {cam: read(f, f"data/{name}/obs/{key}")[[where[int(s)] for s in steps]]
            for key, cam in IMAGE_OBS.items()}


def demo_states(f, name: str) -> np.ndarray:
    if f"data/{name}/states" not in f:
        raise DatasetError(f"{f.filename}: data/{name} has no 'states', so exact flow cannot be "
                           f"computed; {COLLECT_HINT}")
    return read(f, f"data/{name}/states")


# -------------------------------------------------------------------------------- commands
def add_flow(path: str | Path, config: FlowConfig, progress: bool = True) -> dict[str, Any]:
    """Compute flow for every demo of one file and store it; returns magnitude statistics."""
    from tqdm import tqdm

    path = Path(path)
    with open_dataset(path) as f:
        attrs = dataset_attrs(f)
        names = demo_names(f)
        if config.method == "exact":
            for n in names:
                demo_states(f, n)  # fail before any work on a dataset without states
    every = config.keyframe_every or int(attrs.get("keyframe_every", 10))
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=path.name + ".", suffix=".tmp")
    os.close(fd)
    shutil.copyfile(path, tmp)
    exact = ExactFlow(attrs) if config.method == "exact" else None
    estimator = None if exact else Estimator(config.method, config.raft_weights)
    magnitudes: list[np.ndarray] = []
    try:
        import h5py

        with h5py.File(tmp, "r+") as f:
            for n in tqdm(names, desc=f"flow {path.name[:40]}", disable=not progress):
                kf = read(f, f"data/{n}/obs/{KEYFRAME_INDEX}")
                pairs = flow_pairs(kf, every)
                if exact is not None:
                    flows = exact_demo_flow(exact, demo_states(f, n), pairs)
                else:
                    imgs = images_at(f, n, pairs.ravel()) if len(pairs) else {}
                    flows = {cam: (np.stack([estimator(im[2 * i], im[2 * i + 1])
                                             for i in range(len(pairs))]), None)
                             for cam, im in imgs.items()}
                grp = f[f"data/{n}"]
                for key in ("flow", "flow_rgb", "flow_mask"):
                    if key in grp:
                        del grp[key]
                fg = grp.create_group("flow")
                fg.attrs.update({"method": config.method, "keyframe_every": every,
                                 "flowmap": json.dumps(asdict(config.flowmap)),
                                 "units": "pixels, u right, v down"})
                write_array(fg, "pair_index", pairs)
                for cam, (flow, mask) in flows.items():
                    write_array(fg, cam, flow.astype(np.float16))
                    write_array(grp.require_group("flow_rgb"), cam,
                                flow_to_rgb(flow, config.flowmap))
                    if mask is not None:
                        write_array(grp.require_group("flow_mask"), cam, mask)
                    magnitudes.append(np.linalg.norm(flow, axis=-1).ravel())
        os.chmod(tmp, 0o644)
        os.replace(tmp, path)
    finally:
        Path(tmp).unlink(missing_ok=True)
        if exact is not None:
            exact.close()
    return magnitude_stats(np.concatenate(magnitudes) if magnitudes else np.zeros(0),
                           config.flowmap, attrs)


def magnitude_stats(mag: np.ndarray, flowmap: FlowMapConfig, attrs: dict) -> dict[str, Any]:
    size = attrs["env_args"]["env_kwargs"]["camera_heights"]
    scale = flowmap.scale(size, size)
    if mag.size == 0:
        return {"pixels": 0}
    moving = mag[mag > 0.5]
    pct = {f"p{q}": float(np.percentile(mag, q)) for q in (50, 90, 99)}
    return {"pixels": int(mag.size), "moving_fraction": float((mag > 0.5).mean()),
            "moving_median": float(np.median(moving)) if moving.size else 0.0,
            "moving_p99": float(np.percentile(moving, 99)) if moving.size else 0.0,
            "max": float(mag.max()), **pct, "m_norm_scale_px": scale,
            "saturated_fraction": float((mag >= scale).mean()),
            "levels_median_moving": float(min(255.0, np.median(moving) / scale * 255))
            if moving.size else 0.0}


def compare(paths: list[str | Path], methods: tuple[str, ...], max_demos: int | None = None,
            raft_weights: str | None = None, progress: bool = True) -> list[dict[str, Any]]:
    """EPE of each estimate against exact flow, per suite and camera (exact from states)."""
    from tqdm import tqdm

    from flowvla_bench.sim.flow import VALID, VISIBLE, end_point_error

    sums: dict[tuple, list[float]] = {}
    for path in paths:
        with open_dataset(path) as f:
            attrs = dataset_attrs(f)
            exact = ExactFlow(attrs)
            estimators = {m: Estimator(m, raft_weights) for m in methods}
            try:
                names = demo_names(f)[:max_demos]
                for n in tqdm(names, desc=f"compare {Path(path).name[:40]}", disable=not progress):
                    pairs = flow_pairs(read(f, f"data/{n}/obs/{KEYFRAME_INDEX}"),
                                       int(attrs.get("keyframe_every", 10)))
                    if not len(pairs):
                        continue
                    ref = exact_demo_flow(exact, demo_states(f, n), pairs)
                    imgs = images_at(f, n, pairs.ravel())
                    for cam, (flow, mask) in ref.items():
                        good = mask == (VALID | VISIBLE)
                        for m, est in estimators.items():
                            for i in range(len(pairs)):
                                e = est(imgs[cam][2 * i], imgs[cam][2 * i + 1])
                                moving = good[i] & (np.linalg.norm(flow[i], axis=-1) > 0.5)
                                key = (attrs["env_args"]["suite"], cam, m)
                                acc = sums.setdefault(key, [0.0, 0, 0.0, 0, 0.0])
                                acc[0] += end_point_error(e, flow[i], good[i]) * good[i].sum()
                                acc[1] += int(good[i].sum())
                                if moving.any():
                                    acc[2] += end_point_error(e, flow[i], moving) * moving.sum()
                                    acc[3] += int(moving.sum())
                                acc[4] += float(np.linalg.norm(flow[i], axis=-1)[moving].sum())
            finally:
                exact.close()
    rows = []
    for (suite, cam, m), (s_all, n_all, s_mov, n_mov, mag) in sorted(sums.items()):
        rows.append({"suite": suite, "camera": cam, "method": m,
                     "epe_visible": s_all / max(n_all, 1),
                     "epe_moving": s_mov / n_mov if n_mov else float("nan"),
                     "mean_moving_magnitude": mag / n_mov if n_mov else float("nan"),
                     "pixels": n_all, "moving_pixels": n_mov})
    return rows
