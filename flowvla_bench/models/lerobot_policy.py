"""A LeRobot policy as an agent: any policy directory lerobot writes (``save_pretrained``, e.g.
``outputs/train/<run>/checkpoints/last/pretrained_model`` from ``lerobot-train``).

The policy is loaded with ``from_pretrained`` from the local folder (weights are safetensors,
configs JSON; nothing is fetched) together with the pre- and post-processors saved beside it,
which hold its normalisation. Each ``act`` maps our observation to the keys
``flowvla-bench export-lerobot`` wrote, the ones the policy was trained on:

    agentview_rgb, eye_in_hand_rgb (uint8 H x W x 3, upright)
        -> observation.images.agentview, observation.images.eye_in_hand (float 1 x 3 x H x W in
           [0, 1], resized to the policy's size if the env renders another)
    proprio (eef pos, eef axis-angle, 2 finger joints) -> observation.state (float32 1 x 8)
    the instruction                                    -> task

and returns ``select_action``'s one step as a ``(1, 7)`` chunk; the policy's own action queue
(ACT's and Diffusion Policy's ``n_action_steps``) decides when it predicts a new chunk.
``reset`` calls ``policy.reset()``, which empties that queue. Only the cameras the policy
reads are rendered.
"""

from __future__ import annotations

import json
import logging
from pathlib import Path
from typing import Any

import numpy as np

from flowvla_bench.data.layout import IMAGE_OBS
from flowvla_bench.data.lerobot_export import (
    ACTION_KEY,
    CAMERA_KEY,
    INSTALL_HINT,
    STATE_KEY,
    STATE_NAMES,
)

logger = logging.getLogger(__name__)

ACTION_DIM = 7
CAMERAS = {CAMERA_KEY.format(cam): (key, cam) for key, cam in IMAGE_OBS.items()}
WEIGHTS = "model.safetensors"
CONFIG = "config.json"


def policy_dir(path: Path) -> Path:
    """The folder holding a LeRobot policy's ``config.json`` and ``model.safetensors``: ``path``
    itself, or its ``pretrained_model`` (a training checkpoint folder names that one)."""
    path = Path(path).expanduser()
    for folder in (path, path / "pretrained_model"):
        if (folder / CONFIG).is_file() and (folder / WEIGHTS).is_file():
            return folder
    if not path.exists():
        found = "; it does not exist"
    else:
        have = sorted(p.name for p in path.iterdir())[:12] if path.is_dir() else []
        found = f"; it has: {', '.join(have)}" if have else "; it is empty or a file"
    raise ValueError(f"{path} is not a LeRobot policy directory: it needs {CONFIG} and {WEIGHTS} "
                     "(what lerobot's save_pretrained writes, e.g. outputs/train/<run>/"
                     f"checkpoints/last/pretrained_model){found}")


def _policy_type(folder: Path) -> str:
    try:
        config = json.loads((folder / CONFIG).read_text())
    except (OSError, json.JSONDecodeError) as exc:
        raise ValueError(f"{folder / CONFIG}: not readable JSON ({exc}); not a LeRobot policy "
                         "directory") from exc
    kind = config.get("type") if isinstance(config, dict) else None
    if not isinstance(kind, str):
        raise ValueError(f"{folder / CONFIG} has no policy 'type' (act, diffusion, ...); not a "
                         "LeRobot policy directory")
    return kind


class LeRobotPolicy:
    """Agent interface (``reset``/``act``) over a LeRobot policy directory."""

    observation = "rgb"

    def __init__(self, checkpoint: Path | None = None, device: str = "cpu",
                 threads: int | None = 1):
        if checkpoint is None:
            raise ValueError("the lerobot agent needs --checkpoint: a LeRobot policy directory "
                             "(e.g. outputs/train/<run>/checkpoints/last/pretrained_model)")
        folder = policy_dir(Path(checkpoint))
        kind = _policy_type(folder)
        try:
            import torch
            from lerobot.configs.policies import PreTrainedConfig
            from lerobot.policies.factory import get_policy_class, make_pre_post_processors
        except ImportError as exc:
            raise ValueError(f"the lerobot agent needs the lerobot package: {INSTALL_HINT} "
                             f"({exc})") from exc
        known = sorted(PreTrainedConfig.get_known_choices())
        if kind not in known:
            raise ValueError(f"{folder / CONFIG}: unknown LeRobot policy type {kind!r}; this "
                             f"lerobot knows: {', '.join(known)}")
        if threads:
            torch.set_num_threads(threads)
        self._torch = torch
        config = PreTrainedConfig.from_pretrained(folder)
        config.device = device  # a GPU-trained policy runs here on the device asked for
        self.policy = get_policy_class(kind).from_pretrained(folder, config=config)
        self.policy.eval()
        self.preprocess, self.postprocess = make_pre_post_processors(
            config, pretrained_path=str(folder),
            preprocessor_overrides={"device_processor": {"device": device}})
        inputs = dict(config.input_features)
        unknown = sorted(set(inputs) - set(CAMERAS) - {STATE_KEY})
        if unknown:
            raise ValueError(f"{folder}: the policy reads {unknown}, which our observations do "
                             f"not have; it may read {sorted(CAMERAS)} and {STATE_KEY} (train "
                             "it on an export made with flowvla-bench export-lerobot --no-flow)")
        action = config.output_features.get(ACTION_KEY)
        if action is None or tuple(action.shape) != (ACTION_DIM,):
            raise ValueError(f"{folder}: the policy's action is "
                             f"{None if action is None else tuple(action.shape)}; our env takes "
                             f"({ACTION_DIM},) (OSC_POSE deltas and the gripper)")
        state = inputs.get(STATE_KEY)
        if state is not None and tuple(state.shape) != (len(STATE_NAMES),):
            raise ValueError(f"{folder}: the policy's {STATE_KEY} is {tuple(state.shape)}; our "
                             f"proprio is ({len(STATE_NAMES)},): {', '.join(STATE_NAMES)}")
        self.reads_state = state is not None
        self.images = {key: tuple(inputs[key].shape[-2:]) for key in CAMERAS if key in inputs}
        self.cameras = tuple(CAMERAS[key][1] for key in self.images)
        if not self.images:  # a state-only policy: nothing to render
            self.observation = "proprio"
        self.kind, self.folder = kind, folder
        self.instruction: str | None = None

    def reset(self, instruction: str, task_info: dict[str, Any] | None = None) -> None:
        self.policy.reset()  # drops the previous episode's queued actions
        self.instruction = instruction

    def _image(self, obs: dict[str, np.ndarray], key: str):
        obs_key = CAMERAS[key][0]
        if obs_key not in obs:
            raise ValueError(f"observation has no {obs_key!r} (keys: {sorted(obs)}); the "
                             f"policy reads {key}")
        image = np.asarray(obs[obs_key], dtype=np.uint8)
        if image.shape[:2] != self.images[key]:
            import cv2  # the env renders another size than the policy was trained on

            h, w = self.images[key]
            image = cv2.resize(image, (w, h), interpolation=cv2.INTER_AREA)
        tensor = self._torch.from_numpy(np.ascontiguousarray(image)).permute(2, 0, 1)
        return (tensor.float() / 255.0)[None]

    def act(self, obs: Any) -> np.ndarray:
        if self.instruction is None:
            raise RuntimeError("call reset(instruction, task_info) before act()")
        torch = self._torch
        proprio = obs["proprio"] if isinstance(obs, dict) else obs
        batch: dict[str, Any] = {key: self._image(obs, key) for key in self.images}
        if self.reads_state:
            batch[STATE_KEY] = torch.from_numpy(np.asarray(proprio, np.float32).reshape(1, -1))
        batch["task"] = [self.instruction]
        with torch.inference_mode():
            action = self.postprocess(self.policy.select_action(self.preprocess(batch)))
        return action.detach().cpu().numpy().astype(np.float64).reshape(1, ACTION_DIM)
