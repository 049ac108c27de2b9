"""The agent interface, agent spec files and their resolution.

An agent is any object with

- ``observation``: what it needs to see, ``"none"`` (no observation; the runner renders
  nothing), ``"proprio"`` (the env's proprio vector only), ``"rgb"`` (the env's full
  ``Dict`` observation with the camera images) or ``"state"`` (a flat vector of proprio
  and object poses, ``flowvla_bench.envs.wrappers.StateObservation``);
- optionally, for ``"rgb"`` agents, ``cameras``: the cameras it reads (``agentview``,
  ``eye_in_hand``; default both). The others are not rendered;
- ``reset(instruction, task_info)``, called once per episode after the no-op wait steps;
- ``act(obs) -> np.ndarray`` of shape ``(n, 7)``, an action chunk (n >= 1). The runner
  executes the whole chunk (or until the episode ends), then calls ``act`` again with the
  newest observation.

A spec file ``agents/<name>.toml`` names the class and its arguments::

    class = "flowvla_bench.harness.builtin_agents:SB3Agent"
    checkpoint = "runs/ppo/model.zip"   # optional; relative paths are taken from the cwd
    train_seed = 0                      # optional; tables aggregate over training seeds
    [settings]                          # keyword arguments of the class
    algo = "PPO"
    [env]                               # optional extra gym.make keyword arguments
    camera_size = 128

The class is constructed as ``Class(checkpoint=Path | None, **settings)``.
"""

from __future__ import annotations

import hashlib
import importlib
import inspect
import json
import tomllib
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path
from typing import Any, Protocol, runtime_checkable

import numpy as np

from flowvla_bench.provenance import checkpoint_hash  # re-exported for old callers

OBSERVATIONS = ("none", "proprio", "rgb", "state")
ACTION_DIM = 7
SPEC_KEYS = {"class", "checkpoint", "train_seed", "settings", "env", "description"}


class IncompatibleAgent(ValueError):
    """Raised by an agent's ``reset`` that cannot act in this env at all (e.g. a model of
    observations of another shape): the run stops with the message, instead of every
    episode failing."""


@runtime_checkable
class Agent(Protocol):
    observation: str

    def reset(self, instruction: str, task_info: dict[str, Any]) -> None: ...

    def act(self, obs: Any) -> np.ndarray: ...


@dataclass
class AgentSpec:
    name: str
    cls: str  # "module:Class"
    checkpoint: Path | None = None
    train_seed: int | None = None
    settings: dict[str, Any] = field(default_factory=dict)
    env: dict[str, Any] = field(default_factory=dict)
    source: str = ""  # the spec file it was read from

    def checkpoint_hash(self) -> str | None:
        return None if self.checkpoint is None else checkpoint_hash(self.checkpoint)

    def settings_hash(self) -> str:
        """sha256 (first 16 hex digits) of what the spec sets besides its checkpoint: the
        class, ``[settings]`` and ``[env]``."""
        text = json.dumps([self.cls, self.settings, self.env], sort_keys=True, default=str)
        return hashlib.sha256(text.encode()).hexdigest()[:16]

    def env_kwargs(self) -> dict[str, Any]:
        """gym.make keywords: the render settings of the checkpoint's training data (an
        agent is evaluated in frames made the way its data was), then the spec's ``[env]``.

        An ``[env]`` that renders otherwise than the training data (another camera size,
        robot mesh or tessellation) is an error unless it also sets
        ``allow_render_mismatch = true``: the agent then sees frames unlike its data (and
        resizes images of another size)."""
        render = checkpoint_render(self.checkpoint)
        env = dict(self.env)
        allow = env.pop("allow_render_mismatch", False)
        clash = {k: (render[k], env[k]) for k in render.keys() & env.keys()
                 if env[k] != render[k]}
        if clash and allow is not True:
            raise ValueError(
                f"agent {self.name!r}: the spec's [env] renders otherwise than the checkpoint's "
                f"training data (" + ", ".join(f"{k}: trained {a!r}, [env] {b!r}"
                                               for k, (a, b) in sorted(clash.items()))
                + f"; checkpoint {self.checkpoint}): remove those [env] keys, or set "
                "allow_render_mismatch = true in [env] to evaluate on other frames anyway")
        return {**render, **env}


def agents_dir() -> Path:
    """The built-in spec files (``agents/`` in the repo, ``flowvla_bench.agents`` in a wheel)."""
    return Path(str(resources.files("flowvla_bench.agents")))


def available_agents() -> list[str]:
    return sorted(p.stem for p in agents_dir().glob("*.toml"))


def resolve_spec_path(agent: str) -> Path:
    """``agent`` is a built-in name (``agents/<name>.toml``) or a path to a spec file."""
    path = Path(agent).expanduser()
    if agent.endswith(".toml") or path.is_file():
        if not path.is_file():
            raise ValueError(f"agent spec file {path} does not exist")
        return path
    builtin = agents_dir() / f"{agent}.toml"
    if builtin.is_file():
        return builtin
    raise ValueError(f"unknown agent {agent!r}; available agents: "
                     f"{', '.join(available_agents()) or '(none)'} "
                     f"(or give the path to a spec .toml file)")


def load_spec(agent: str, checkpoint: str | None = None,
              train_seed: int | None = None) -> AgentSpec:
    """Read and check a spec; ``checkpoint`` and ``train_seed`` override the file's."""
    path = resolve_spec_path(agent)
    try:
        data = tomllib.loads(path.read_text())
    except tomllib.TOMLDecodeError as exc:
        raise ValueError(f"{path}: invalid TOML ({exc})") from exc
    unknown = set(data) - SPEC_KEYS
    if unknown:
        raise ValueError(f"{path}: unknown keys {sorted(unknown)}; valid: {sorted(SPEC_KEYS)}")
    if not isinstance(data.get("class"), str) or ":" not in data["class"]:
        raise ValueError(f"{path}: 'class' must be a string 'module:Class', "
                         f"got {data.get('class')!r}")
    for table in ("settings", "env"):
        if not isinstance(data.get(table, {}), dict):
            raise ValueError(f"{path}: [{table}] must be a table")
    ckpt = checkpoint if checkpoint is not None else data.get("checkpoint")
    ckpt_path = None
    if ckpt is not None:
        ckpt_path = Path(str(ckpt)).expanduser().resolve()
        if not ckpt_path.exists():
            raise ValueError(f"{path}: checkpoint {ckpt_path} does not exist")
    seed = train_seed if train_seed is not None else data.get("train_seed")
    if seed is not None and not isinstance(seed, int):
        raise ValueError(f"{path}: train_seed must be an integer, got {seed!r}")
    return AgentSpec(name=path.stem, cls=data["class"], checkpoint=ckpt_path, train_seed=seed,
                     settings=dict(data.get("settings", {})), env=dict(data.get("env", {})),
                     source=str(path))


def import_class(ref: str) -> type:
    module_name, _, attr = ref.partition(":")
    try:
        module = importlib.import_module(module_name)
    except ImportError as exc:
        raise ValueError(f"agent class {ref!r}: cannot import module {module_name!r} "
                         f"({exc})") from exc
    if not hasattr(module, attr):
        raise ValueError(f"agent class {ref!r}: module {module_name!r} has no {attr!r}")
    return getattr(module, attr)


def build_agent(spec: AgentSpec) -> Agent:
    """Construct the agent; bad settings name the accepted ones."""
    cls = import_class(spec.cls)
    try:
        agent = cls(checkpoint=spec.checkpoint, **spec.settings)
    except TypeError as exc:
        raise ValueError(f"agent {spec.name} ({spec.source}): cannot construct {spec.cls} "
                         f"with settings {spec.settings}: {exc}; its signature is "
                         f"{inspect.signature(cls)}") from exc
    observation = getattr(agent, "observation", None)
    if observation not in OBSERVATIONS:
        raise ValueError(f"agent {spec.cls}: 'observation' must be one of {OBSERVATIONS}, "
                         f"got {observation!r}")
    for method in ("reset", "act"):
        if not callable(getattr(agent, method, None)):
            raise ValueError(f"agent {spec.cls} has no {method}() method")
    return agent


def check_chunk(chunk: Any) -> tuple[np.ndarray | None, str | None]:
    """(chunk as float array, None) if it is a valid (n, 7) finite chunk, else (None, why)."""
    try:
        arr = np.asarray(chunk, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        return None, f"agent returned a non-numeric action chunk ({exc})"
    if arr.ndim != 2 or arr.shape[0] < 1 or arr.shape[1] != ACTION_DIM:
        return None, (f"agent returned an action chunk of shape {arr.shape}; "
                      f"expected (n, {ACTION_DIM}) with n >= 1")
    if not np.all(np.isfinite(arr)):
        return None, "agent returned NaN or inf in its action chunk"
    return arr, None


def _checkpoint_meta(path: Path | None, name: str = "meta.json") -> dict[str, Any]:
    """A checkpoint folder's ``meta.json`` (FlowVLA and the baselines write one), or {}."""
    meta_file = None if path is None else Path(path) / name
    if meta_file is None or not meta_file.is_file():
        return {}
    try:
        meta = json.loads(meta_file.read_text())
    except (OSError, json.JSONDecodeError):
        return {}
    return meta if isinstance(meta, dict) else {}


def checkpoint_provenance(path: Path | None) -> dict[str, Any]:
    """What a checkpoint says it was trained on: ``data_hash``, ``train_git_sha``,
    ``train_suites`` (the suites of its demos; several for joint training), and where the
    checkpoint records them, ``train_config`` (the named size), ``train_mode`` (FlowVLA's),
    ``train_precision`` and ``train_step`` (the step it was saved at): the ablation page
    pairs on these."""
    meta = _checkpoint_meta(path)
    out = {"data_hash": meta.get("data_hash"), "train_git_sha": meta.get("git_sha"),
           "train_config": meta.get("config_name"),
           "train_mode": (meta.get("args") or {}).get("mode"),
           "train_precision": meta.get("precision")}
    out = {k: str(v) for k, v in out.items() if v}
    if meta.get("suites"):
        out["train_suites"] = list(meta["suites"])
    step = _checkpoint_meta(path, "config.json").get("step")
    if isinstance(step, int):
        out["train_step"] = step
    return out


def checkpoint_render(path: Path | None) -> dict[str, Any]:
    """How the frames a checkpoint was trained on were rendered (``meta.json``'s ``render``).
    A setting its checkpoint does not record (made before it was), for a checkpoint trained
    on data, is the default of then."""
    from flowvla_bench.data.layout import RENDER_DEFAULTS

    meta = _checkpoint_meta(path)
    if "render" not in meta and "data_hash" not in meta:
        return {}
    return {**RENDER_DEFAULTS, **(meta.get("render") or {})}
