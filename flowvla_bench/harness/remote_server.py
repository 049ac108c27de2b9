"""``flowvla-bench serve``: any of our agents behind openpi's websocket policy protocol.

A GPU machine serves while CPU machines simulate (``flowvla-bench run --agent remote``), and
openpi's own ``WebsocketClientPolicy`` works as a client too. The wire format is
``remote_client``'s: metadata first, then one msgpack observation map per request and one
``{"actions": (n, 7) array, "server_timing": {"infer_ms": ...}}`` per reply; an error sends
the traceback as a text message and closes the connection (openpi's behaviour). ``GET
/healthz`` answers 200.

Agents: each connection gets an agent of its own, so stateful agents (FlowVLA's history,
Diffusion Policy's seeded noise) never mix two clients' episodes; one is built at start
(a bad spec or checkpoint fails before the server listens) and a closed connection's agent
is reused by the next. At most ``max_clients`` connections are served at once; the others
are closed with code 1013 (try again later).

Request -> our observation (the inverse of the client's mapping): an ``rgb`` agent gets
``{"agentview_rgb": observation/image, "eye_in_hand_rgb": observation/wrist_image,
"proprio": observation/state}`` for the cameras it reads, each image turned back by
``orientation`` and resized to ``image_size`` (the agent's camera size) if it came in
another size; a ``proprio`` or ``state`` agent gets ``observation/state``; a ``none`` agent
nothing.

Reset rule: before answering a request the server calls ``agent.reset(prompt, task_info)``
when the request's ``flowvla/episode`` id differs from the previous request's on this
connection, or, for a request without one (a plain openpi client), when its prompt
differs; the first request of a connection always resets. A plain openpi client that runs
two episodes of the same task back to back must reconnect between them (or send
``flowvla/episode``). ``task_info`` holds the episode map's fields (suite, task, task_index,
variant, trial, init_state, seed, max_steps; absent ones are left out), ``action_space``,
``observation_space`` (from the request's arrays) and ``env = None``: there is no simulator
here, so the privileged scripted agent cannot be served.
"""

from __future__ import annotations

import logging
import threading
import time
import traceback
from http import HTTPStatus
from typing import Any

import numpy as np

from flowvla_bench.harness.agent import ACTION_DIM, Agent, AgentSpec, build_agent, check_chunk
from flowvla_bench.harness.remote_client import (
    CAMERA_KEYS,
    DEFAULT_KEYS,
    ORIENTATIONS,
    SERVER_NAME,
    TASK_INFO_KEYS,
    _deps,
    packb,
    resize_image,
    unpackb,
)

logger = logging.getLogger(__name__)
DEFAULT_CAMERA_SIZE = 128  # TaskSuiteEnv's camera_size when a spec's [env] sets none


class PolicyServer:
    """Serves ``spec``'s agent on ``ws://host:port`` (``port=0``: any free port; ``.port``
    says which). ``serve_forever`` blocks; ``start`` serves from a background thread."""

    def __init__(self, spec: AgentSpec, host: str = "127.0.0.1", port: int = 8000,
                 max_clients: int = 4, image_size: int | None = None,
                 orientation: str = "upright"):
        _deps()
        if max_clients < 1:
            raise ValueError(f"--max-clients must be >= 1, got {max_clients}")
        if orientation not in ORIENTATIONS:
            raise ValueError(f"--orientation must be one of {sorted(ORIENTATIONS)}, "
                             f"got {orientation!r}")
        env_kwargs = spec.env_kwargs()
        self.image_size = int(image_size or env_kwargs.get("camera_size", DEFAULT_CAMERA_SIZE))
        if self.image_size < 1:
            raise ValueError(f"--image-size must be >= 1 px, got {image_size}")
        self.spec, self.host, self.max_clients = spec, host, max_clients
        self.orientation = orientation
        first = build_agent(spec)
        self.kind = first.observation
        self.cameras = tuple(getattr(first, "cameras", CAMERA_KEYS)) if self.kind == "rgb" \
            else ()
        unknown = sorted(set(self.cameras) - set(CAMERA_KEYS))
        if unknown:
            raise ValueError(f"agent {spec.name} reads cameras {unknown}; the protocol carries "
                             f"{sorted(CAMERA_KEYS)}")
        self.idle: list[Agent] = [first]
        self.active = 0
        self.lock = threading.Lock()
        from flowvla_bench.provenance import provenance

        self.metadata = {
            "server": SERVER_NAME, **provenance(), "agent": spec.name, "class": spec.cls,
            "checkpoint": str(spec.checkpoint) if spec.checkpoint else None,
            "checkpoint_hash": spec.checkpoint_hash(), "settings_hash": spec.settings_hash(),
            "train_seed": spec.train_seed, "observation": self.kind,
            "cameras": list(self.cameras), "image_size": self.image_size,
            "orientation": orientation, "keys": dict(DEFAULT_KEYS), "env_kwargs": env_kwargs,
            "action_dim": ACTION_DIM,
        }
        from websockets.sync.server import serve

        try:
            self.server = serve(self._handle, host, port, compression=None, max_size=None,
                                process_request=_health_check)
        except OSError as exc:
            raise OSError(f"cannot listen on {host}:{port} ({exc}); pick another --port") \
                from exc
        self.port = int(self.server.socket.getsockname()[1])
        self.thread: threading.Thread | None = None

    def serve_forever(self) -> None:
        self.server.serve_forever()

    def start(self) -> PolicyServer:
        self.thread = threading.Thread(target=self.serve_forever, daemon=True,
                                       name=f"policy-server-{self.port}")
        self.thread.start()
        return self

    def shutdown(self) -> None:
        """Stop listening, close the open connections and wait for their handlers."""
        self.server.shutdown()
        if self.thread is not None:
            self.thread.join(timeout=10)

    def __enter__(self) -> PolicyServer:
        return self.start()

    def __exit__(self, *exc: Any) -> None:
        self.shutdown()

    # ---------------------------------------------------------------- connections
    def _handle(self, ws: Any) -> None:
        from websockets.exceptions import ConnectionClosed
        from websockets.frames import CloseCode

        with self.lock:
            busy = self.active >= self.max_clients
            if not busy:
                self.active += 1
                agent = self.idle.pop() if self.idle else None
        if busy:
            ws.close(CloseCode.TRY_AGAIN_LATER, f"busy: serving {self.max_clients} clients "
                                                "already (flowvla-bench serve --max-clients)")
            return
        peer = ws.remote_address  # (the socket cannot say once it is closed)
        logger.info("connection from %s opened", peer)
        session: list[Any] = [object()]  # the episode the agent was last reset for
        try:
            ws.send(packb(self.metadata))
            while True:
                message = ws.recv()
                try:
                    if agent is None:
                        agent = build_agent(self.spec)
                    reply = self._answer(agent, message, session)
                except Exception:
                    text = traceback.format_exc()
                    logger.warning("request from %s failed:\n%s", peer, text)
                    ws.send(text)
                    ws.close(CloseCode.INTERNAL_ERROR,
                             "Internal server error. Traceback included in previous frame.")
                    return
                ws.send(packb(reply))
        except ConnectionClosed:
            logger.info("connection from %s closed", peer)
        finally:
            with self.lock:
                self.active -= 1
                if agent is not None:
                    self.idle.append(agent)

    def _answer(self, agent: Agent, message: bytes | str, session: list[Any]) -> dict[str, Any]:
        start = time.perf_counter()
        if not isinstance(message, bytes):
            raise ValueError("a request must be a binary msgpack message, got text")
        request = unpackb(message)
        if not isinstance(request, dict):
            raise ValueError(f"a request must be a msgpack map (openpi's observation dict), "
                             f"got {type(request).__name__}")
        prompt = request.get(DEFAULT_KEYS["prompt_key"], "")
        episode = request.get(DEFAULT_KEYS["episode_key"])
        episode = episode if isinstance(episode, dict) else {}
        obs = self.observation(request)
        key = ("episode", episode["id"]) if "id" in episode else ("prompt", prompt)
        if key != session[0]:
            agent.reset(str(prompt), self._task_info(episode, obs))
            session[0] = key
        chunk, why = check_chunk(agent.act(obs))
        if why is not None:
            raise ValueError(f"agent {self.spec.name}: {why}")
        return {"actions": chunk,
                "server_timing": {"infer_ms": 1000.0 * (time.perf_counter() - start)}}

    # ---------------------------------------------------------------- observations
    def observation(self, request: dict[str, Any]) -> Any:
        """The agent's observation from a request (the inverse of the client's mapping)."""
        if self.kind == "none":
            return None
        if self.kind in ("proprio", "state"):
            return self._array(request, DEFAULT_KEYS["state_key"])
        obs = {f"{cam}_rgb": self._image(request, DEFAULT_KEYS[CAMERA_KEYS[cam]])
               for cam in self.cameras}
        if DEFAULT_KEYS["state_key"] in request:
            obs["proprio"] = self._array(request, DEFAULT_KEYS["state_key"])
        return obs

    def _array(self, request: dict[str, Any], key: str) -> np.ndarray:
        if key not in request:
            raise ValueError(f"the request has no {key!r} (keys: {sorted(request)}); agent "
                             f"{self.spec.name} observes {self.kind}")
        value = request[key]
        if not isinstance(value, np.ndarray) or value.dtype.kind not in "fiu":
            raise ValueError(f"{key!r} must be a numeric array, got "
                             f"{getattr(value, 'dtype', type(value).__name__)}")
        return value

    def _image(self, request: dict[str, Any], key: str) -> np.ndarray:
        image = self._array(request, key)
        if image.dtype != np.uint8 or image.ndim != 3 or image.shape[2] != 3:
            raise ValueError(f"{key!r} must be a uint8 (H, W, 3) image, got {image.dtype} "
                             f"{image.shape}")
        image = ORIENTATIONS[self.orientation](image)
        return np.ascontiguousarray(resize_image(image, self.image_size))

    def _task_info(self, episode: dict[str, Any], obs: Any) -> dict[str, Any]:
        from gymnasium import spaces

        def box(a: np.ndarray) -> spaces.Box:
            if a.dtype == np.uint8:
                return spaces.Box(0, 255, a.shape, np.uint8)
            return spaces.Box(-np.inf, np.inf, a.shape, np.float32)

        if isinstance(obs, dict):
            space = spaces.Dict({k: box(v) for k, v in obs.items()})
        else:
            space = None if obs is None else box(obs)
        # absent fields stay absent, so an agent's own defaults apply (BC seeds with 0)
        return {**{k: episode[k] for k in TASK_INFO_KEYS if k in episode},
                "action_space": spaces.Box(-1.0, 1.0, (ACTION_DIM,), np.float32),
                "observation_space": space, "env": None}


def _health_check(connection: Any, request: Any) -> Any:
    if request.path == "/healthz":
        return connection.respond(HTTPStatus.OK, "OK\n")
    return None
