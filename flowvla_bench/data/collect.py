"""Collect expert demonstrations: parallel, resumable, keyframes re-rendered from states.

Each (task, init state) episode runs in a worker process without cameras, recording the full
state trajectory. The images of the kept frames are then rendered by restoring those states.
A successful episode becomes one part file, ``<out>/.parts/<suite>/<task>/demo_NNNN.hdf5``,
written to a unique temporary name and moved into place with ``os.replace``; a failed one
becomes a ``demo_NNNN.rejected.json`` marker the same way. A killed run (even SIGKILL) so
leaves only whole part files, and a rerun skips every episode that has one. When every
episode of a task is accounted for, the parts (and any earlier merged file) are copied into
``<out>/<suite>/<task>_demo.hdf5``, again through a temporary file, and the parts removed.

Init states ``0..49`` (the suite's ``init_states_per_task``) are the task's fixed states.
More demos use extra states from the same generator (``generate_init_states``; for grid
suites, ``jittered_grid_states``: near the grid, never on it), seeded with
``EXTRA_STATES_SEED + 1000 * task + index`` and recorded in each demo's attributes.
"""

from __future__ import annotations

import atexit
import json
import logging
import multiprocessing
import os
import tempfile
import threading
import time
from concurrent.futures import ProcessPoolExecutor, as_completed
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import h5py
import mujoco
import numpy as np
from tqdm import tqdm

from flowvla_bench.data.layout import (
    IMAGE_CONVENTION,
    IMAGE_OBS,
    KEYFRAME_INDEX,
    RENDER_DEFAULTS,
    DatasetError,
    dataset_attrs,
    demo_names,
    open_dataset,
    write_demo,
)
from flowvla_bench.envs.suites import INIT_STATES_PER_TASK, get_suite
from flowvla_bench.experts.skills import EXPERT_VERSION, check_version

logger = logging.getLogger(__name__)
EXTRA_STATES_SEED = 1_000_000
NOISE_SEED = 2_000_000
NOISE_CORRELATION = 0.9  # AR(1) coefficient per step: the noise drifts over ~10 steps
PARTS = ".parts"


@dataclass(frozen=True)
class CollectConfig:
    """One collection run (``flowvla-bench collect``)."""

    suite: str
    # init states tried per task; beyond the fixed ones, extra seeded states
    demos_per_task: int = 50
    # first init-state index; 50 leaves out the 50 fixed states the evaluation protocol uses
    first_state: int = 0
    out: str = "data"  # the demos go to <out>/<suite>
    workers: int = os.cpu_count() or 1  # worker processes
    keyframe_every: int = 10  # store images every k steps (k = action chunk length)
    all_frames: bool = False  # store images at every step
    camera_size: int = 128  # image height and width in pixels
    robot_mesh: str = "hull"  # hull, lowpoly or full (sim/rendering.py)
    tessellation: str = "coarse"  # coarse or full (sim/rendering.py)
    # task indices (None: all); the command line gives them as --tasks 0,3 or names
    tasks: tuple[int, ...] | None = field(default=None, metadata={"cmd": False})
    # Render both cameras at every step while stepping, instead of re-rendering from states
    # (the slow baseline of benchmarks/collect_throughput.py; implies all frames).
    live_render: bool = False
    # DART-style noise injection (Laskey et al. 2017): the arm executes the expert's action
    # plus temporally correlated Gaussian noise of this std on dx, dy, dz, while the
    # demo records the expert's own action, so the data shows how to recover from drift.
    # 0 = clean demos.
    action_noise: float = 0.0
    # 2: a close ends when the fingers are still and the lift ramps up; 3: 2, with a pick's
    # turn to its grasp yaw put off until the hand is over the object; 4: 2, pushing where the
    # instruction says push; 1: the fixed 10-step close of datasets made before
    expert_version: int = EXPERT_VERSION

    def __post_init__(self):
        if self.demos_per_task < 1:
            raise ValueError(f"--demos-per-task must be >= 1, got {self.demos_per_task}")
        if self.first_state < 0:
            raise ValueError(f"--first-state must be >= 0, got {self.first_state}")
        if self.keyframe_every < 1:
            raise ValueError(f"--keyframe-every must be >= 1, got {self.keyframe_every}")
        if self.workers < 1:
            raise ValueError(f"--workers must be >= 1, got {self.workers}")
        check_version(self.expert_version)
        if not 0.0 <= self.action_noise <= 1.0:
            raise ValueError(f"--action-noise must be in [0, 1] (a std in action units), got "
                             f"{self.action_noise}")

    def recording(self) -> dict[str, Any]:
        """What a demo's content depends on: a resumed run must use the same values."""
        return {"keyframe_every": self.keyframe_every,
                "all_frames": bool(self.all_frames or self.live_render),
                "camera_size": self.camera_size, "robot_mesh": self.robot_mesh,
                "tessellation": self.tessellation, "action_noise": self.action_noise,
                "expert_version": self.expert_version}

    def indices(self) -> range:
        """The init-state indices this collection covers."""
        return range(self.first_state, self.first_state + self.demos_per_task)


def task_file(config: CollectConfig, task: int) -> Path:
    suite = get_suite(config.suite)
    return Path(config.out) / suite.name / f"{suite.task_names[task]}_demo.hdf5"


def parts_dir(config: CollectConfig, task: int) -> Path:
    suite = get_suite(config.suite)
    return Path(config.out) / PARTS / suite.name / suite.task_files[task].stem


# ---------------------------------------------------------------------------------- worker
_WORKER: dict[str, Any] = {}


def _task_env(config: CollectConfig, task: int):
    """One env (no cameras) and one renderer per worker process and task, reused."""
    from flowvla_bench.envs.task_env import TaskSuiteEnv
    from flowvla_bench.sim.rendering import SceneRenderer

    key = (config.suite, task, config.camera_size, config.robot_mesh, config.tessellation)
    if _WORKER.get("key") != key:
        if "env" in _WORKER:
            _WORKER["renderer"].close()
            _WORKER["env"].close()
        env = TaskSuiteEnv(suite=config.suite, task=task, obs_mode="proprio")
        # The env renders nothing in proprio mode, so this is the model's only renderer
        # (a second SceneRenderer would apply the low-poly robot edit twice).
        renderer = SceneRenderer(env.scene.mj_model, env.scene.mj_data, config.camera_size,
                                 config.camera_size, config.robot_mesh,
                                 tessellation=config.tessellation)
        if not _WORKER:
            atexit.register(_close_worker)  # runs before EGL's own atexit teardown
        _WORKER.update(key=key, env=env, renderer=renderer)
    return _WORKER["env"], _WORKER["renderer"]


def _close_worker() -> None:
    if "env" in _WORKER:
        _WORKER.pop("renderer").close()
        _WORKER.pop("env").close()
        _WORKER.pop("key", None)


def _low_dim(env) -> list[np.ndarray]:
    proprio = env.proprio().astype(np.float64)
    robot = env.scene.robots[0]
    joints = env.scene.mj_data.qpos[robot._ref_joint_pos_indexes]
    return [proprio[:3], proprio[3:6], proprio[6:8], np.array(joints, dtype=np.float64)]


def render_cameras(renderer) -> dict[str, np.ndarray]:
    from flowvla_bench.sim.scene import CAMERAS

    images = renderer.render_many([CAMERAS[cam] for cam in IMAGE_OBS.values()])
    return dict(zip(IMAGE_OBS, images, strict=True))


def render_from_states(env, renderer, states: np.ndarray) -> dict[str, np.ndarray]:
    """Images of both cameras at each given state, restored into the scene."""
    frames: dict[str, list] = {key: [] for key in IMAGE_OBS}
    for state in states:
        env.scene.sim.set_state_from_flattened(state)
        env.scene.sim.forward()
        for key, image in render_cameras(renderer).items():
            frames[key].append(image)
    return {k: np.stack(v) for k, v in frames.items()}


def fixed_states(suite) -> int:
    return int(getattr(suite, "init_states_per_task", INIT_STATES_PER_TASK))


def init_state(env, task: int, index: int) -> tuple[np.ndarray, str, int | None]:
    """(state, source, seed): a fixed state, or an extra one from the seeded generator."""
    if index < fixed_states(env.suite):
        return env.init_states[index], "fixed", None
    from flowvla_bench.sim.episode_grid import jittered_grid_states
    from flowvla_bench.sim.init_states import generate_init_states

    seed = EXTRA_STATES_SEED + 1000 * task + index
    generate = jittered_grid_states if getattr(env.suite, "episode_grid", False) \
        else generate_init_states
    states, _ = generate(env.scene, 1, seed)
    return states[0], "generated", seed


class ActionNoise:
    """AR(1) Gaussian noise with stationary std ``std`` on the translation dims; rotation and
    gripper are left alone (rotation noise breaks the experts' grasps far more often).
    ``std = 0`` returns the action unchanged."""

    def __init__(self, std: float, seed: int):
        self.std, self.seed = std, seed
        self.rng = np.random.default_rng(seed)
        self.state = np.zeros(3)

    def perturb(self, action: np.ndarray) -> np.ndarray:
        if not self.std:
            return action
        rho = NOISE_CORRELATION
        self.state = rho * self.state + np.sqrt(1 - rho ** 2) * self.std * \
            self.rng.standard_normal(3)
        out = action.copy()
        out[:3] += self.state
        return np.clip(out, -1.0, 1.0)


def record_episode(config: CollectConfig, task: int, index: int) -> dict[str, Any]:
    """Run the expert from one init state; the demo dict, or a rejection reason."""
    from flowvla_bench.experts.scripted import ScriptedExpert
    from flowvla_bench.provenance import git_sha

    env, renderer = _task_env(config, task)
    start, source, seed = init_state(env, task, index)
    env.reset(options={"init_state": min(index, fixed_states(env.suite) - 1)})
    scene = env.scene
    scene.sim.set_state_from_flattened(start)
    scene.sim.forward()
    expert = ScriptedExpert(scene, version=config.expert_version)
    states, low, actions, executed, rewards, live = [], [], [], [], [], []
    noise = ActionNoise(config.action_noise, NOISE_SEED + 1000 * task + index)
    info: dict[str, Any] = {}
    for _ in range(env.suite.max_episode_steps):
        states.append(scene.sim.get_state().flatten())
        low.append(_low_dim(env))
        if config.live_render:
            live.append(render_cameras(renderer))
        action = np.clip(np.asarray(expert.act(), dtype=np.float64), -1.0, 1.0)
        executed.append(noise.perturb(action))
        _, reward, terminated, _, info = env.step(executed[-1])
        # robosuite leaves the kinematics one substep behind qpos after a step; bring them
        # up to date so every recorded quantity (state, proprio, image) is the same instant.
        mujoco.mj_forward(scene.mj_model, scene.mj_data)
        actions.append(action)
        rewards.append(reward)
        # Suites judged at the final step do not terminate on success: a demo ends there too.
        if terminated or info.get("is_success"):
            break
    steps = len(actions)
    if not info.get("is_success"):
        why = info.get("failure_reason") or f"no success within {steps} steps"
        return {"task": task, "index": index, "kept": False, "reason": why, "steps": steps}
    states_arr = np.stack(states)
    if config.all_frames or config.live_render:
        keyframes = np.arange(steps)
    else:
        keyframes = np.arange(0, steps, config.keyframe_every)
    if config.live_render:
        images = {k: np.stack([frame[k] for frame in live]) for k in IMAGE_OBS}
    else:
        images = render_from_states(env, renderer, states_arr[keyframes])
    dones = np.zeros(steps, dtype=np.uint8)
    dones[-1] = 1
    obs = {k: np.stack([row[i] for row in low]) for i, k in
           enumerate(("ee_pos", "ee_ori", "gripper_states", "joint_states"))}
    obs[KEYFRAME_INDEX] = keyframes.astype(np.int64)
    obs.update(images)
    attrs = {"init_state_index": index, "init_state_source": source,
             "init_state_seed": -1 if seed is None else seed, "git_sha": git_sha()}
    demo = {"actions": np.stack(actions), "states": states_arr,
            "rewards": np.asarray(rewards, dtype=np.uint8), "dones": dones, "obs": obs,
            "attrs": attrs}
    if config.action_noise:  # what the arm ran (replaying "actions" would not reproduce it)
        demo["executed_actions"] = np.stack(executed)
        attrs.update(action_noise=config.action_noise, noise_seed=noise.seed)
    return {"task": task, "index": index, "kept": True, "steps": steps, "demo": demo}


def _atomic_write(path: Path, write) -> None:
    """``write(tmp_path)``, then move into place; a kill leaves only a ``.tmp`` file."""
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=path.name + ".", suffix=".tmp")
    os.close(fd)
    try:
        write(tmp)
        os.chmod(tmp, 0o644)  # mkstemp makes 0600
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def collect_one(config: CollectConfig, task: int, index: int) -> dict[str, Any]:
    """Worker entry: record one episode and write its part file (or rejection marker)."""
    result = record_episode(config, task, index)
    folder = parts_dir(config, task)
    folder.mkdir(parents=True, exist_ok=True)
    if result["kept"]:
        demo = result.pop("demo")

        def write(tmp):
            with h5py.File(tmp, "w") as f:
                write_demo(f.create_group("data/demo_0"), demo)

        _atomic_write(folder / f"demo_{index:04d}.hdf5", write)
    else:
        marker = {"index": index, "reason": result["reason"], "steps": result["steps"]}
        _atomic_write(folder / f"demo_{index:04d}.rejected.json",
                      lambda tmp: Path(tmp).write_text(json.dumps(marker)))
    return result


# ---------------------------------------------------------------------------------- driver
def _merged_entries(path: Path) -> tuple[dict[int, str], dict[int, str], dict[str, Any]]:
    """(init index -> demo group, init index -> rejection reason, attrs) of a merged file."""
    if not path.exists():
        return {}, {}, {}
    with open_dataset(path) as f:
        attrs = dataset_attrs(f)
        kept = {int(f[f"data/{n}"].attrs["init_state_index"]): n for n in demo_names(f)}
    rejected = {int(k): v for k, v in attrs.get("rejected", {}).items()}
    return kept, rejected, attrs


def _check_recording(config: CollectConfig, where: Path, recorded: dict[str, Any]) -> None:
    want = config.recording()
    # a key older collections did not record had its default value then
    defaults = {"action_noise": 0.0, "tessellation": RENDER_DEFAULTS["tessellation"],
                "expert_version": 1}
    diff = {k: (recorded.get(k, defaults.get(k)), v) for k, v in want.items()
            if recorded.get(k, defaults.get(k)) != v}
    if diff:
        raise ValueError(f"{where} was collected with different settings "
                         f"({', '.join(f'{k}={a!r}, asked {b!r}' for k, (a, b) in diff.items())}); "
                         "rerun with the same settings or use another --out")


def pending_episodes(config: CollectConfig, task: int) -> list[int]:
    """Init indices of a task with neither a part file, a marker nor a merged demo."""
    kept, rejected, attrs = _merged_entries(task_file(config, task))
    if attrs:
        _check_recording(config, task_file(config, task), attrs)
    folder = parts_dir(config, task)
    todo = []
    for j in config.indices():
        if j in kept or j in rejected:
            continue
        if (folder / f"demo_{j:04d}.hdf5").exists():
            continue
        if (folder / f"demo_{j:04d}.rejected.json").exists():
            continue
        todo.append(j)
    return todo


def _prepare_parts(config: CollectConfig, task: int) -> None:
    folder = parts_dir(config, task)
    folder.mkdir(parents=True, exist_ok=True)
    manifest = folder / "recording.json"
    if manifest.exists():
        _check_recording(config, folder, json.loads(manifest.read_text()))
    else:
        _atomic_write(manifest, lambda tmp: Path(tmp).write_text(json.dumps(config.recording())))
    for tmp in folder.glob("*.tmp"):  # left by a killed run: never moved into place
        tmp.unlink(missing_ok=True)
    for part in folder.glob("demo_*.hdf5"):
        try:  # os.replace makes parts whole; a damaged disk could still break one
            with h5py.File(part, "r") as f:
                f["data/demo_0/actions"].shape  # noqa: B018
        except (OSError, KeyError):
            logger.warning("removing unreadable part %s; it will be collected again", part)
            part.unlink()


def merge_task(config: CollectConfig, task: int) -> dict[str, Any] | None:
    """Merge a task's parts into its LIBERO-layout file; None while episodes are missing."""
    from flowvla_bench.provenance import provenance
    from flowvla_bench.sim.bddl import load_bddl

    suite = get_suite(config.suite)
    final, folder = task_file(config, task), parts_dir(config, task)
    kept_old, rejected, _ = _merged_entries(final)
    parts = {int(p.name[5:9]): p for p in folder.glob("demo_*.hdf5")}
    markers = list(folder.glob("demo_*.rejected.json"))
    for marker in markers:
        info = json.loads(marker.read_text())
        rejected[int(info["index"])] = info["reason"]
    attempted = set(kept_old) | set(parts) | set(rejected)
    if not set(config.indices()) <= attempted:
        return None
    if not parts and not markers and final.exists():  # nothing new since the last merge
        return {"file": str(final), "kept": len(kept_old), "rejected": rejected,
                "attempted": sorted(attempted)}
    kept = {j: ("part", p) for j, p in parts.items()}
    kept.update({j: ("old", n) for j, n in kept_old.items() if j not in kept})
    rejected = {j: r for j, r in rejected.items() if j not in kept}
    spec = load_bddl(suite.task_files[task])
    prov = provenance()
    final.parent.mkdir(parents=True, exist_ok=True)

    def write(tmp):
        old = h5py.File(final, "r") if kept_old else None
        total = 0
        try:
            with h5py.File(tmp, "w") as out:
                data = out.create_group("data")
                for i, j in enumerate(sorted(kept)):
                    kind, src = kept[j]
                    if kind == "part":
                        with h5py.File(src, "r") as part:
                            part.copy(part["data/demo_0"], data, name=f"demo_{i}")
                    else:
                        old.copy(old[f"data/{src}"], data, name=f"demo_{i}")
                    total += int(data[f"demo_{i}"].attrs["num_samples"])
                env_args = {"type": "flowvla_bench", "env_name": f"FlowVLA/{suite.id_stem}-"
                            f"T{task:02d}-v0", "suite": suite.name, "task_index": task,
                            "task_name": suite.task_names[task],
                            "env_kwargs": {"robots": ["Panda"], "controller": "OSC_POSE",
                                           "control_freq": 20,
                                           "camera_names": list(IMAGE_OBS.values()),
                                           "camera_heights": config.camera_size,
                                           "camera_widths": config.camera_size,
                                           "robot_mesh": config.robot_mesh,
                                           "tessellation": config.tessellation}}
                problem = {"problem_name": suite.task_names[task], "domain_name": suite.name,
                           "language_instruction": spec.language}
                data.attrs.update({
                    "env_args": json.dumps(env_args), "problem_info": json.dumps(problem),
                    "bddl_file_name": suite.task_files[task].name,
                    "bddl_file_content": suite.task_files[task].read_text(),
                    "language_instruction": spec.language,
                    "flowvla_bench_version": prov["version"], "git_sha": prov["git_sha"],
                    "macros_image_convention": IMAGE_CONVENTION, "num_demos": len(kept),
                    "total": total, "attempted": json.dumps(sorted(attempted)),
                    "rejected": json.dumps({str(j): r for j, r in sorted(rejected.items())}),
                    **config.recording()})
        finally:
            if old is not None:
                old.close()

    _atomic_write(final, write)
    for p in parts.values():
        p.unlink(missing_ok=True)
    for marker in markers:
        marker.unlink(missing_ok=True)
    return {"file": str(final), "kept": len(kept), "rejected": rejected,
            "attempted": sorted(attempted)}


def _exit_with(parent: int) -> None:
    """Pool initializer: a worker whose driver is gone (SIGKILL included) exits, instead of
    waiting on the pool's task queue for ever. Parts are written atomically, so a worker cut
    off mid-episode leaves nothing half-written."""
    def watch() -> None:
        while os.getppid() == parent:
            time.sleep(1.0)
        os._exit(1)

    threading.Thread(target=watch, name="exit-with-driver", daemon=True).start()


def collect(config: CollectConfig, progress: bool = True) -> list[dict[str, Any]]:
    """Collect every missing episode, then merge each task; one summary per task."""
    suite = get_suite(config.suite)
    n = len(suite.task_files)
    tasks = list(range(n)) if config.tasks is None else list(config.tasks)
    bad = [t for t in tasks if not 0 <= t < n]
    if bad:
        raise ValueError(f"tasks {bad} out of range for {suite.name}: valid 0..{n - 1}")
    from flowvla_bench.provenance import git_sha

    git_sha()  # read (and kept) now: the merged files record the commit collection began at
    jobs = []
    for t in tasks:
        _prepare_parts(config, t)
        jobs += [(t, j) for j in pending_episodes(config, t)]
    if jobs:
        logger.info("%d episodes to collect (%d already done)",
                    len(jobs), len(tasks) * config.demos_per_task - len(jobs))
        bar = tqdm(total=len(jobs), desc=f"collect {suite.name}", unit="demo",
                   disable=not progress)
        ctx = multiprocessing.get_context("spawn")  # no GL state or env crosses a fork
        kept = 0
        with ProcessPoolExecutor(min(config.workers, len(jobs)), mp_context=ctx,
                                 initializer=_exit_with, initargs=(os.getpid(),)) as pool:
            futures = [pool.submit(collect_one, config, t, j) for t, j in jobs]
            for done, fut in enumerate(as_completed(futures), 1):
                r = fut.result()
                kept += r["kept"]
                if not r["kept"]:
                    tqdm.write(f"rejected T{r['task']:02d} init state {r['index']}: "
                               f"{r['reason']}")
                bar.update(1)
                bar.set_postfix(kept=f"{kept}/{done}")
        bar.close()
    summaries = []
    for t in tasks:
        summary = merge_task(config, t)
        if summary is None:
            raise DatasetError(f"task {t}: episodes still missing after collection")
        summaries.append({"task": t, "name": suite.task_names[t], **summary})
    return summaries


def config_dict(config: CollectConfig) -> dict[str, Any]:
    return asdict(config)
