"""One evaluation episode: the env for an agent, the protocol, the outcome, the video.

Protocol (LIBERO's ``run_libero_eval``): trial ``i`` resets to fixed initial state ``i``,
then ``suite.noop_wait_steps`` (10) no-op steps (zero motion, gripper open) let
the objects settle; these do **not** count toward the step limit. The agent then acts for
at most ``max_steps`` steps (the suite's limit). Success is "the goal held at some step"
(the env terminates on success), or, for suites with ``success_at_final_step`` (SimplerEnv),
the success flag of the final step. ``grasp`` is recorded where the env reports
``info["grasp"]``: whether the object was grasped at any step.
"""

from __future__ import annotations

import logging
import textwrap
import time
import traceback
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np

from flowvla_bench.envs.suites import NOOP_ACTION, NOOP_WAIT_STEPS  # noqa: F401 (re-exported)
from flowvla_bench.harness.agent import Agent, IncompatibleAgent, check_chunk

logger = logging.getLogger(__name__)
VIDEO_SIZE = 256  # px; frames are upscaled so the overlaid instruction is legible


@dataclass(frozen=True)
class EpisodeJob:
    suite: str
    task_index: int
    trial: int  # = the fixed initial state index
    variant: str | None
    seed: int
    max_steps: int
    video: str | None = None  # MP4 path, or None


@dataclass
class Outcome:
    task: str
    success: bool = False
    grasp: bool | None = None
    steps: int = 0
    wall_s: float = 0.0
    failure_reason: str | None = None
    video: str | None = None
    env_broken: bool = field(default=False, repr=False)  # the worker must rebuild its env


def suite_env_id(suite) -> str:
    return suite.env_id


def step_limit(suite) -> int:
    """The suite's step limit (``Suite.step_limit``)."""
    return suite.step_limit()


def make_env(suite, task_index: int, variant: str | None, observation: str,
             env_kwargs: dict[str, Any], max_steps: int,
             cameras: tuple[str, ...] | None = None) -> gym.Env:
    """The env an agent sees: images only for ``rgb`` agents (rendered at chunk
    boundaries, only the ``cameras`` it reads), a state vector for ``state`` agents,
    nothing rendered otherwise."""
    from flowvla_bench.envs.wrappers import ObserveOnDemand, StateObservation

    kwargs = {"task": task_index, "obs_mode": "rgb" if observation == "rgb" else "proprio",
              "render_mode": "rgb_array", **env_kwargs}
    if observation == "rgb" and cameras is not None:
        kwargs["cameras"] = tuple(cameras)
    if variant is not None:
        kwargs["variant"] = variant
    if suite.files:  # a folder of BDDL files: one env id, the suite named in its kwargs
        kwargs["suite"] = suite.name
    wait = suite.noop_wait_steps
    env = gym.make(suite.env_id, max_episode_steps=max_steps + wait,
                   disable_env_checker=True, **kwargs)
    if observation == "state":
        env = StateObservation(env)
    elif observation == "rgb":
        env = ObserveOnDemand(env)
    return env


def _overlay(frame: np.ndarray, instruction: str) -> np.ndarray:
    import cv2

    frame = cv2.resize(frame, (VIDEO_SIZE, VIDEO_SIZE), interpolation=cv2.INTER_LINEAR)
    for i, line in enumerate(textwrap.wrap(instruction, 42)[:4]):
        org = (4, 12 + 12 * i)
        cv2.putText(frame, line, org, cv2.FONT_HERSHEY_SIMPLEX, 0.33, (0, 0, 0), 2, cv2.LINE_AA)
        cv2.putText(frame, line, org, cv2.FONT_HERSHEY_SIMPLEX, 0.33, (255, 255, 255), 1,
                    cv2.LINE_AA)
    return frame


def _write_video(path: str, frames: list[np.ndarray]) -> None:
    import imageio.v2 as imageio

    Path(path).parent.mkdir(parents=True, exist_ok=True)
    imageio.mimwrite(path, frames, fps=20, codec="libx264", quality=7, macro_block_size=16)


def agent_view(obs: Any, observation: str) -> Any:
    """What an agent of kind ``observation`` is shown of the env's observation."""
    if observation == "none":
        return None
    if observation == "proprio":
        return obs["proprio"]
    return obs


def _agent_error(what: str, exc: BaseException) -> str:
    logger.warning("agent %s raised:\n%s", what, traceback.format_exc())
    return f"agent {what} raised {type(exc).__name__}: {exc}"


def run_episode(env: gym.Env, agent: Agent, suite, job: EpisodeJob) -> Outcome:
    """Run one episode under the protocol; agent errors end it with a reason, and only an
    ``IncompatibleAgent`` raises."""
    start = time.perf_counter()
    base = env.unwrapped
    observe = env if hasattr(env, "observe_next") else None
    out = Outcome(task=suite.task_names[job.task_index])
    frames: list[np.ndarray] = []
    final_success = getattr(suite, "success_at_final_step", False)
    try:
        obs, info = env.reset(seed=job.seed,
                              options={"task": job.task_index, "init_state": job.trial})
        instruction = info.get("instruction", getattr(base, "instruction", ""))
        out.task = info.get("task", out.task)
        wait = suite.noop_wait_steps
        terminated = truncated = False
        for i in range(wait):
            if observe is not None:
                observe.observe_next = i == wait - 1
            obs, _, terminated, truncated, info = env.step(NOOP_ACTION)
            if terminated or truncated:
                break
        if job.video:
            frames.append(_overlay(env.render(), instruction))
        if terminated or truncated:
            out.failure_reason = info.get("failure_reason", "episode ended during no-op wait")
            out.success = bool(info.get("success", False))
            return out
        task_info = {"suite": suite.name, "task": out.task, "task_index": job.task_index,
                     "variant": job.variant, "trial": job.trial, "init_state": job.trial,
                     "seed": job.seed, "max_steps": job.max_steps,
                     "action_space": env.action_space,
                     "observation_space": env.observation_space, "env": base}
        try:
            agent.reset(instruction, task_info)
        except IncompatibleAgent:
            raise
        except Exception as exc:  # an agent's bug fails its episode, not the run
            out.failure_reason = _agent_error("reset()", exc)
            return out
        done = False
        while not done:
            try:
                chunk = agent.act(agent_view(obs, agent.observation))
            except Exception as exc:
                out.failure_reason = _agent_error("act()", exc)
                return out
            actions, why = check_chunk(chunk)
            if why is not None:
                out.failure_reason = why
                return out
            for j, action in enumerate(actions):
                if observe is not None:
                    observe.observe_next = j == len(actions) - 1
                obs, _, terminated, truncated, info = env.step(action)
                out.steps += 1
                if job.video:
                    frames.append(_overlay(env.render(), instruction))
                if "grasp" in info:
                    out.grasp = bool(out.grasp) or bool(info["grasp"])
                success = bool(info.get("success", info.get("is_success", False)))
                out.success = success if final_success else (out.success or success)
                if terminated or truncated or out.steps >= job.max_steps:
                    done = True
                    break
        if not out.success:
            out.failure_reason = info.get("failure_reason") or (
                "not successful at the final step" if final_success
                else f"step limit {job.max_steps} reached")
    except IncompatibleAgent:
        raise
    except Exception as exc:  # the env itself failed: record it, rebuild the env
        logger.error("env failed in %s:\n%s", job, traceback.format_exc())
        out.failure_reason = f"env raised {type(exc).__name__}: {exc}"
        out.success, out.env_broken = False, True
    finally:
        out.wall_s = time.perf_counter() - start
        if job.video and frames:
            try:
                _write_video(job.video, frames)
                out.video = job.video
            except Exception:  # a video is a by-product; never fail the episode on it
                logger.exception("could not write %s", job.video)
    return out
