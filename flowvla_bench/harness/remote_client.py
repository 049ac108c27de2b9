"""``--agent remote``: an agent that asks a policy server over openpi's websocket protocol.

The protocol is openpi's (``openpi_client.websocket_client_policy`` and openpi's
``serving/websocket_policy_server.py``): the client opens a websocket to ``ws://host:port``;
the server first sends its metadata (a msgpack map); then each request is one binary
message, an observation map, and each reply one binary message, a map holding
``"actions"``, an ``(n, 7)`` array. Arrays travel as msgpack maps with ``b"__ndarray__"``,
``b"data"``, ``b"dtype"`` and ``b"shape"`` (openpi's ``msgpack_numpy``); nothing is pickled.
A server that fails sends its traceback as a text message and closes the connection.

A request holds openpi's LIBERO example keys (each a setting; ``""`` leaves one out):

- ``observation/image``: the agentview frame, uint8 (H, W, 3);
- ``observation/wrist_image``: the eye-in-hand frame;
- ``observation/state``: the proprio (eef position, eef axis-angle, the two finger joints:
  the 8 numbers of openpi's LIBERO state); for a ``state`` agent the flat state vector;
- ``prompt``: the instruction;
- ``flowvla/episode`` (``episode_key``): a map with an id per episode and the task info
  (suite, task, task_index, variant, trial, init_state, seed, max_steps). A
  ``flowvla-bench serve`` server resets its agent when the id changes and hands it the same
  task info as the runner does in-process; openpi's servers ignore keys they do not read.

``"auto"`` settings follow a ``flowvla-bench serve`` server's metadata (the observation and
cameras its agent reads, its image size and orientation: exactly what the agent sees
in-process); with any other server they are openpi's LIBERO example: rgb, both cameras,
224 px, and ``orientation = "fliplr"`` (openpi turns LIBERO's OpenGL-flipped frames half a
turn, ``img[::-1, ::-1]``, which is our upright frame mirrored left to right).

Failures: a server that is not there when the agent is built raises ``ServerUnreachable``
naming the address (the runner's workers then stop the run before any episode). In an
episode, a timeout, a dropped connection, a server error or a malformed reply raises
``RemotePolicyError`` from ``act``: the runner records it as that episode's
``failure_reason`` and goes on; the connection is dropped (unless only the reply's content
was wrong) and the next episode's ``reset`` reconnects.
"""

from __future__ import annotations

import inspect
import logging
import time
import uuid
from pathlib import Path
from typing import Any

import numpy as np

from flowvla_bench.harness.agent import ACTION_DIM, OBSERVATIONS, IncompatibleAgent

logger = logging.getLogger(__name__)

SERVER_NAME = "flowvla-bench"  # the ``server`` field of our server's metadata
# setting name -> default wire key; a flowvla-bench server reads these keys
DEFAULT_KEYS = {"image_key": "observation/image", "wrist_image_key": "observation/wrist_image",
                "state_key": "observation/state", "prompt_key": "prompt",
                "episode_key": "flowvla/episode"}
CAMERA_KEYS = {"agentview": "image_key", "eye_in_hand": "wrist_image_key"}
# Every orientation is its own inverse, so the server undoes one by applying it again.
ORIENTATIONS = {
    "upright": lambda im: im,             # as our envs render (row 0 at the top)
    "fliplr": lambda im: im[:, ::-1],     # openpi's LIBERO example
    "flipud": lambda im: im[::-1],        # OpenGL's convention (LIBERO's raw frames)
    "rot180": lambda im: im[::-1, ::-1],
}
OPENPI_LIBERO_IMAGE = {"image_size": 224, "orientation": "fliplr"}
TASK_INFO_KEYS = ("suite", "task", "task_index", "variant", "trial", "init_state", "seed",
                  "max_steps")


class RemotePolicyError(RuntimeError):
    """One request to the policy server failed (timeout, dropped connection, server error,
    malformed reply); raised from ``act``, it fails that episode with this message."""


class ServerUnreachable(ConnectionError):
    """No policy server answered at the address: a configuration error, not an episode's."""


# ------------------------------------------------------------------ the wire format
def _deps():
    try:
        import msgpack
        import websockets  # noqa: F401
    except ImportError as exc:
        raise ImportError("the remote agent and flowvla-bench serve need websockets and "
                          "msgpack: pip install 'flowvla-bench[remote]'") from exc
    return msgpack


def _pack_array(obj: Any) -> Any:
    """openpi's ``msgpack_numpy`` encoding of arrays and numpy scalars."""
    if isinstance(obj, np.ndarray | np.generic) and obj.dtype.kind in "VOc":
        raise ValueError(f"cannot send numpy dtype {obj.dtype} (object, void and complex "
                         "arrays have no openpi encoding)")
    if isinstance(obj, np.ndarray):
        return {b"__ndarray__": True, b"data": np.ascontiguousarray(obj).tobytes(),
                b"dtype": obj.dtype.str, b"shape": obj.shape}
    if isinstance(obj, np.generic):
        return {b"__npgeneric__": True, b"data": obj.item(), b"dtype": obj.dtype.str}
    raise TypeError(f"cannot send a {type(obj).__name__} over the policy protocol")


def _unpack_array(obj: dict) -> Any:
    if b"__ndarray__" in obj:
        dtype = np.dtype(obj[b"dtype"])
        if dtype.kind in "VOc":
            raise ValueError(f"refusing an array of dtype {dtype}")
        # a writable copy: agents may modify their inputs, and a bytes buffer is read-only
        return np.frombuffer(obj[b"data"], dtype=dtype).reshape(obj[b"shape"]).copy()
    if b"__npgeneric__" in obj:
        return np.dtype(obj[b"dtype"]).type(obj[b"data"])
    return obj


def packb(obj: Any) -> bytes:
    return _deps().packb(obj, default=_pack_array)


def unpackb(data: bytes) -> Any:
    return _deps().unpackb(data, object_hook=_unpack_array)


def resize_image(image: np.ndarray, size: int) -> np.ndarray:
    """(H, W, 3) uint8 -> (size, size, 3); area interpolation down, bilinear up."""
    if image.shape[:2] == (size, size):
        return image
    import cv2

    down = size < max(image.shape[:2])
    return cv2.resize(np.ascontiguousarray(image), (size, size),
                      interpolation=cv2.INTER_AREA if down else cv2.INTER_LINEAR)


# ------------------------------------------------------------------ the agent
class RemoteAgent:
    """The agent interface over a policy server (module docstring: keys, ``"auto"``,
    failures). ``round_trip_ms`` and ``server_ms`` record every chunk's time, as seen here and
    as the server's ``server_timing["infer_ms"]`` reports it."""

    def __init__(self, checkpoint: Path | None = None, host: str = "127.0.0.1",
                 port: int = 8000, api_key: str = "", observation: str = "auto",
                 image_key: str = DEFAULT_KEYS["image_key"],
                 wrist_image_key: str = DEFAULT_KEYS["wrist_image_key"],
                 state_key: str = DEFAULT_KEYS["state_key"],
                 prompt_key: str = DEFAULT_KEYS["prompt_key"],
                 episode_key: str = DEFAULT_KEYS["episode_key"],
                 image_size: int | str = "auto", orientation: str = "auto", execute: int = 0,
                 connect_timeout: float = 5.0, timeout: float = 60.0):
        if checkpoint is not None:
            raise ValueError("the remote agent takes no checkpoint: the server loads it "
                             "(flowvla-bench serve --agent NAME --checkpoint PATH)")
        if observation not in ("auto", *OBSERVATIONS):
            raise ValueError(f"observation must be 'auto' or one of {OBSERVATIONS}, "
                             f"got {observation!r}")
        if orientation not in ("auto", *ORIENTATIONS):
            raise ValueError(f"orientation must be 'auto' or one of {sorted(ORIENTATIONS)}, "
                             f"got {orientation!r}")
        if image_size != "auto" and (not isinstance(image_size, int) or image_size < 0):
            raise ValueError(f"image_size must be 'auto', 0 (as rendered) or a size in px, "
                             f"got {image_size!r}")
        if not isinstance(execute, int) or execute < 0:
            raise ValueError(f"execute must be 0 (the whole chunk) or the steps of each chunk "
                             f"to run, got {execute!r}")
        if connect_timeout <= 0 or timeout <= 0:
            raise ValueError(f"connect_timeout and timeout must be > 0 s, got "
                             f"{connect_timeout} and {timeout}")
        self.host, self.port, self.api_key = str(host), int(port), str(api_key)
        self.keys = {"image_key": image_key, "wrist_image_key": wrist_image_key,
                     "state_key": state_key, "prompt_key": prompt_key,
                     "episode_key": episode_key}
        self.execute, self.connect_timeout, self.timeout = execute, connect_timeout, timeout
        self.address = f"{self.host}:{self.port}"
        # as openpi's client: a host may carry its scheme (ws://, wss://), the port follows
        self.uri = f"{self.host if self.host.startswith('ws') else 'ws://' + self.host}:{self.port}"
        self.ws, self.metadata = self._connect()
        try:
            self._configure(observation, orientation, image_size)
        except ValueError:
            self._drop()
            raise
        self.client_id = uuid.uuid4().hex[:12]
        self.episodes = 0
        self.instruction = ""
        self.episode: dict[str, Any] = {}
        self.round_trip_ms: list[float] = []
        self.server_ms: list[float] = []

    def _configure(self, observation: str, orientation: str, image_size: int | str) -> None:
        """Resolve the ``"auto"`` settings from the server's metadata; refuse settings a
        flowvla-bench server would misread."""
        ours = self.metadata.get("server") == SERVER_NAME
        self.server_agent = self.metadata.get("agent") if ours else None
        served = self.metadata if ours else {"observation": "rgb", **OPENPI_LIBERO_IMAGE}
        self.observation = served["observation"] if observation == "auto" else observation
        self.orientation = served["orientation"] if orientation == "auto" else orientation
        self.image_size = int(served["image_size"] if image_size == "auto" else image_size)
        if ours:
            self._check_keys()
            if self.observation != served["observation"]:
                raise ValueError(f"the agent served at {self.address} observes "
                                 f"{served['observation']}, this agent sends "
                                 f"{self.observation}: leave observation at 'auto'")
            if self.observation == "rgb" and self.orientation != served["orientation"]:
                raise ValueError(f"the server at {self.address} expects "
                                 f"{served['orientation']} images, this agent sends "
                                 f"{self.orientation}: leave orientation at 'auto', or "
                                 f"restart the server with --orientation {self.orientation}")
        if self.observation in ("proprio", "state") and not self.keys["state_key"]:
            raise ValueError(f"a {self.observation} observation is sent under state_key, "
                             "which is empty")
        if self.observation == "rgb":
            sent = [cam for cam, key in CAMERA_KEYS.items() if self.keys[key]]
            read = served.get("cameras") or sent
            self.cameras = tuple(cam for cam in sent if cam in read)
            if not self.cameras:
                raise ValueError(f"no camera to send: image_key and wrist_image_key are empty "
                                 f"or name cameras the server does not read ({read})")

    # ---------------------------------------------------------------- connection
    def _connect(self) -> tuple[Any, dict[str, Any]]:
        _deps()
        from websockets.exceptions import ConnectionClosed, InvalidHandshake, InvalidURI
        from websockets.sync.client import connect

        headers = {"Authorization": f"Api-Key {self.api_key}"} if self.api_key else None
        how = (f"start one with `flowvla-bench serve --agent NAME --port {self.port}` (or "
               "openpi's scripts/serve_policy.py) and give its address with --set host=HOST "
               "--set port=PORT")
        # websockets 17 deprecates connect() outside a `with` unless legacy=True (new in 17)
        legacy = {"legacy": True} if "legacy" in inspect.signature(connect).parameters else {}
        try:  # proxy=None: a loopback or LAN server is never behind the environment's proxy
            ws = connect(self.uri, open_timeout=self.connect_timeout, compression=None,
                         max_size=None, additional_headers=headers, proxy=None, **legacy)
        except (OSError, TimeoutError, InvalidHandshake, InvalidURI) as exc:
            raise ServerUnreachable(f"no policy server at {self.address} ({type(exc).__name__}"
                                    f": {exc or 'timed out'}); {how}") from exc
        try:  # openpi's server sends its metadata as soon as the connection opens
            metadata = unpackb(ws.recv(timeout=self.timeout))
        except TimeoutError as exc:
            ws.close()
            raise ServerUnreachable(f"{self.address} accepted a websocket but sent no metadata "
                                    f"within {self.timeout} s: not an openpi policy server? "
                                    f"{how}") from exc
        except ConnectionClosed as exc:
            raise ServerUnreachable(f"the policy server at {self.address} closed the "
                                    f"connection before its metadata ({exc})") from exc
        except Exception as exc:
            ws.close()
            raise ServerUnreachable(f"{self.address} sent metadata that is not msgpack "
                                    f"({exc}): not an openpi policy server? {how}") from exc
        if not isinstance(metadata, dict):
            ws.close()
            raise ServerUnreachable(f"{self.address} sent {type(metadata).__name__} metadata, "
                                    "not a map: not an openpi policy server?")
        return ws, metadata

    def _check_keys(self) -> None:
        served = self.metadata.get("keys") or {}
        wrong = {k: v for k, v in self.keys.items() if v and served.get(k, v) != v}
        if wrong:
            raise ValueError(f"the flowvla-bench server at {self.address} reads the keys "
                             f"{ {k: served[k] for k in wrong} }, this agent sends {wrong}: "
                             "leave the key settings at their defaults")

    def _drop(self) -> None:
        if self.ws is not None:
            try:
                self.ws.close()
            except Exception:  # closing a broken connection may fail too; it is gone anyway
                pass
        self.ws = None

    def close(self) -> None:
        self._drop()

    # ---------------------------------------------------------------- episode
    def _check_env(self, env: Any) -> None:
        """The served agent's render settings (its training data's) against this env's;
        the camera size may differ, since images are resized to ``image_size``."""
        want = self.metadata.get("env_kwargs") if self.server_agent else None
        if not want or env is None:
            return
        differ = {k: (v, getattr(env, k)) for k, v in want.items()
                  if k != "camera_size" and isinstance(v, str | int | float | bool)
                  and hasattr(env, k)
                  and getattr(env, k) != v}
        if differ:
            lines = ", ".join(f"{k} = {v[0]!r}" for k, v in differ.items())
            raise IncompatibleAgent(
                f"the served agent {self.server_agent} sees frames rendered with "
                f"{ {k: v[0] for k, v in differ.items()} }, this env renders "
                f"{ {k: v[1] for k, v in differ.items()} }: put {lines} under [env] in the "
                "remote agent's spec file")

    def reset(self, instruction: str, task_info: dict[str, Any]) -> None:
        self._check_env(task_info.get("env"))
        if self.ws is None:  # dropped in an earlier episode
            self.ws, metadata = self._connect()
            same = ("agent", "checkpoint_hash", "settings_hash")
            if any(metadata.get(k) != self.metadata.get(k) for k in same):
                raise IncompatibleAgent(
                    f"the server at {self.address} now serves "
                    f"{ {k: metadata.get(k) for k in same} }, the run started with "
                    f"{ {k: self.metadata.get(k) for k in same} }")
        self.instruction = instruction
        self.episode = {"id": f"{self.client_id}-{self.episodes}",
                        **{k: task_info.get(k) for k in TASK_INFO_KEYS}}
        self.episodes += 1

    def _image(self, image: np.ndarray) -> np.ndarray:
        image = ORIENTATIONS[self.orientation](np.asarray(image))
        if self.image_size:
            image = resize_image(image, self.image_size)
        return np.ascontiguousarray(image)

    def request(self, obs: Any) -> dict[str, Any]:
        """The wire observation for ``obs`` (what ``act`` sends)."""
        keys = self.keys
        out: dict[str, Any] = {}
        if keys["prompt_key"]:
            out[keys["prompt_key"]] = self.instruction
        if keys["episode_key"]:
            out[keys["episode_key"]] = self.episode
        if self.observation == "rgb":
            for cam in self.cameras:
                out[keys[CAMERA_KEYS[cam]]] = self._image(obs[f"{cam}_rgb"])
            if keys["state_key"]:
                out[keys["state_key"]] = np.asarray(obs["proprio"])
        elif self.observation in ("proprio", "state"):
            out[keys["state_key"]] = np.asarray(obs)
        return out

    def act(self, obs: Any) -> np.ndarray:
        from websockets.exceptions import ConnectionClosed

        if self.ws is None:
            raise RemotePolicyError(f"no connection to the policy server at {self.address}")
        message = packb(self.request(obs))
        start = time.perf_counter()
        try:
            self.ws.send(message)
            reply = self.ws.recv(timeout=self.timeout)
        except TimeoutError as exc:
            self._drop()  # a late reply would be read as the next one's
            raise RemotePolicyError(f"the policy server at {self.address} sent no reply within "
                                    f"{self.timeout} s (the spec's timeout setting)") from exc
        except ConnectionClosed as exc:
            self._drop()
            raise RemotePolicyError(f"the connection to the policy server at {self.address} "
                                    f"dropped ({exc})") from exc
        self.round_trip_ms.append(1000.0 * (time.perf_counter() - start))
        if isinstance(reply, str):  # openpi's servers send their traceback, then close
            self._drop()
            logger.warning("policy server %s failed:\n%s", self.address, reply)
            last = [line for line in reply.strip().splitlines() if line.strip()] or ["?"]
            raise RemotePolicyError(f"the policy server at {self.address} failed: {last[-1]}")
        return self._chunk(reply)

    def _chunk(self, reply: bytes) -> np.ndarray:
        where = f"malformed reply from the policy server at {self.address}"
        try:
            data = unpackb(reply)
        except Exception as exc:
            raise RemotePolicyError(f"{where}: not msgpack ({type(exc).__name__}: {exc})") \
                from exc
        if not isinstance(data, dict) or "actions" not in data:
            got = sorted(map(str, data)) if isinstance(data, dict) else type(data).__name__
            raise RemotePolicyError(f"{where}: expected a map with 'actions' (an (n, "
                                    f"{ACTION_DIM}) array), got {got}")
        actions = data["actions"]
        if not isinstance(actions, np.ndarray) or actions.dtype.kind not in "fiu":
            raise RemotePolicyError(f"{where}: 'actions' must be a numeric array, got "
                                    f"{getattr(actions, 'dtype', type(actions).__name__)}")
        if actions.ndim != 2 or len(actions) < 1 or actions.shape[1] != ACTION_DIM:
            raise RemotePolicyError(f"{where}: 'actions' has shape {actions.shape}; expected "
                                    f"(n, {ACTION_DIM}) with n >= 1")
        if not np.all(np.isfinite(actions)):
            raise RemotePolicyError(f"{where}: 'actions' holds NaN or inf")
        timing = data.get("server_timing")
        if isinstance(timing, dict) and isinstance(timing.get("infer_ms"), float | int):
            self.server_ms.append(float(timing["infer_ms"]))
        return actions[:self.execute or None].astype(np.float64)
