"""Remote agents over openpi's websocket policy protocol, on loopback: ``flowvla-bench serve``
answers openpi's own client; ``--agent remote`` against it gives the records of the same
agent run in-process; a server that is not there is one error before any episode; a bad
reply (timeout, dropped connection, server error, malformed) fails its episode with the
reason and the run goes on.

The served agent is a tiny BC checkpoint trained here on ``test_baselines``' synthetic data.
"""

import dataclasses
import socket
import threading
import time
import urllib.request
from types import SimpleNamespace

import numpy as np
import pytest
from test_baselines import tiny, write_suite

from flowvla_bench.cli import main
from flowvla_bench.commands.harness import with_settings
from flowvla_bench.harness.agent import IncompatibleAgent, build_agent, load_spec
from flowvla_bench.harness.remote_client import ServerUnreachable, packb, unpackb
from flowvla_bench.harness.remote_server import PolicyServer
from flowvla_bench.harness.runner import RunConfig, run
from flowvla_bench.models.baselines import train as T
from flowvla_bench.models.baselines.policy import BaselinePolicy

PROMPT = "pick up the black bowl and place it on the plate"
OUTCOME = ("trial", "task", "success", "grasp", "steps", "failure_reason")


@pytest.fixture(scope="module")
def bc(tmp_path_factory):
    """A tiny BC checkpoint (its weights do not matter, only that both ends run the same)."""
    root = tmp_path_factory.mktemp("remote_bc")
    return T.train(tiny("bc", write_suite(root / "data", demos=2), root / "run", steps=4))


def remote_spec(port: int, *sets: str, env: dict | None = None):
    spec = with_settings(load_spec("remote"), [f"port={port}", *sets])
    return dataclasses.replace(spec, env=env or {})


def config(spec, out, **kw) -> RunConfig:
    kw = {"suite": "libero_spatial", "tasks": [0], "trials": 2, "max_steps": 20,
          "command": "pytest", **kw}
    return RunConfig(spec=spec, out=out, **kw)


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.mark.filterwarnings("ignore:connect\\(\\) must be used:DeprecationWarning")  # openpi's
def test_openpi_client_gets_the_served_agents_action_chunks(bc):
    from openpi_client.websocket_client_policy import WebsocketClientPolicy

    rng = np.random.default_rng(0)
    image = rng.integers(0, 256, (128, 128, 3), dtype=np.uint8)
    state = rng.normal(size=8)
    local = BaselinePolicy(checkpoint=bc)
    with PolicyServer(load_spec("bc", checkpoint=bc), port=0) as server:
        with urllib.request.urlopen(f"http://127.0.0.1:{server.port}/healthz") as reply:
            assert reply.status == 200
        client = WebsocketClientPolicy(host="127.0.0.1", port=server.port)
        meta = client.get_server_metadata()
        assert meta["agent"] == "bc" and meta["observation"] == "rgb", meta
        for prompt in (PROMPT, "put the bowl on the stove"):  # a new prompt resets the agent
            reply = client.infer({"observation/image": image, "observation/wrist_image": image,
                                  "observation/state": state, "prompt": prompt})
            local.reset(prompt, {})
            want = local.act({"agentview_rgb": image, "proprio": state})
            assert reply["actions"].shape == want.shape and want.shape[1] == 7
            np.testing.assert_array_equal(reply["actions"], want, "bit-identical chunks")
            assert reply["server_timing"]["infer_ms"] > 0
        # openpi's LIBERO example sends 224 px frames: the server resizes them for the agent
        big = client.infer({"observation/image": np.zeros((224, 224, 3), np.uint8),
                            "observation/state": state, "prompt": PROMPT})
        assert big["actions"].shape == want.shape
        with pytest.raises(ValueError, match="--orientation fliplr"):
            build_agent(remote_spec(server.port, "orientation=fliplr"))
        # frames rendered unlike the served agent's training data stop the run, saying how
        remote = build_agent(remote_spec(server.port))
        with pytest.raises(IncompatibleAgent, match="put robot_mesh = 'lowpoly' under"):
            remote.reset(PROMPT, {"env": SimpleNamespace(robot_mesh="hull", tessellation="full")})


def test_server_resets_its_agent_on_a_new_episode_id_only():
    from websockets.sync.client import connect

    with PolicyServer(load_spec("random"), port=0) as server, \
            connect(f"ws://127.0.0.1:{server.port}", proxy=None) as ws:
        assert unpackb(ws.recv())["observation"] == "none"

        def ask(**request):
            ws.send(packb(request))
            return unpackb(ws.recv())["actions"]

        episode = {"id": "a", "seed": 3, "task_index": 1}
        first = ask(prompt=PROMPT, **{"flowvla/episode": episode})
        second = ask(prompt=PROMPT, **{"flowvla/episode": episode})
        assert not np.array_equal(first, second), "the same episode goes on: no reset"
        again = ask(prompt=PROMPT, **{"flowvla/episode": {**episode, "id": "b"}})
        np.testing.assert_array_equal(again, first, "a new id resets (and reseeds) the agent")


def test_remote_run_gives_the_records_of_the_agent_run_in_process(bc, tmp_path):
    spec = load_spec("bc", checkpoint=bc)
    local = run(config(spec, tmp_path / "local.jsonl"))
    with PolicyServer(spec, port=0) as server:
        remote = run(config(remote_spec(server.port, env=spec.env_kwargs()),
                            tmp_path / "remote.jsonl"))
    (served,) = server.idle  # one worker, one connection, one agent
    assert len(served.latencies_ms) == 2 * -(-20 // served.execute), "every chunk was served"
    assert [r["agent"] for r in remote] == ["remote", "remote"]
    assert all(r["steps"] == 20 for r in local), "ran the whole step limit"
    assert [{k: r[k] for k in OUTCOME} for r in remote] == \
        [{k: r[k] for k in OUTCOME} for r in local]


def test_an_unreachable_server_is_one_clear_error_before_any_episode(tmp_path, capsys):
    port, out = free_port(), tmp_path / "records.jsonl"
    with pytest.raises(SystemExit) as exit_:
        main(["run", "--agent", "remote", "--set", f"port={port}", "--set", "connect_timeout=2",
              "--suite", "libero_spatial", "--tasks", "0", "--trials", "2", "--max-steps", "5",
              "--out", str(out)])
    assert exit_.value.code == 2
    err = capsys.readouterr().err
    assert err.count("error:") == 1, err
    assert f"no policy server at 127.0.0.1:{port}" in err and "flowvla-bench serve" in err, err
    assert not out.exists() or not out.read_text(), "no episode was recorded"
    with pytest.raises(ServerUnreachable, match=f"127.0.0.1:{port}"):
        build_agent(remote_spec(port))


def test_flowvla_bench_serve_answers_openpi_requests(fresh_python):
    script = """
import re, subprocess, sys
import numpy as np
from flowvla_bench.harness.remote_client import packb, unpackb
from websockets.sync.client import connect
proc = subprocess.Popen([sys.executable, "-m", "flowvla_bench.cli", "serve", "--agent", "random",
                         "--set", "chunk=4", "--port", "0"], stdout=subprocess.PIPE, text=True)
try:
    port = re.search(r"ws://127.0.0.1:(\\d+)", proc.stdout.readline()).group(1)
    with connect(f"ws://127.0.0.1:{port}", proxy=None) as ws:
        meta = unpackb(ws.recv())
        ws.send(packb({"prompt": "x", "flowvla/episode": {"id": "e", "seed": 0, "task_index": 0}}))
        print(meta["agent"], meta["observation"], unpackb(ws.recv())["actions"].shape)
finally:
    proc.terminate()
    proc.wait(10)
"""
    result = fresh_python(script, timeout=120)
    assert result.returncode == 0, result.stderr[-3000:]
    assert result.stdout.split() == ["random", "none", "(4,", "7)"], result.stdout


class BadServer:
    """An openpi-style server (empty metadata) that answers each trial's episode its own
    wrong way; the last trial gets zero chunks."""

    def __init__(self):
        from websockets.sync.server import serve

        self.server = serve(self.handle, "127.0.0.1", 0, compression=None, max_size=None)
        self.port = self.server.socket.getsockname()[1]
        threading.Thread(target=self.server.serve_forever, daemon=True).start()

    def handle(self, ws):
        from websockets.exceptions import ConnectionClosed

        ws.send(packb({}))
        try:
            while True:
                trial = unpackb(ws.recv())["flowvla/episode"]["trial"]
                if trial == 0:
                    ws.send(packb({"actions": np.zeros(3)}))
                elif trial == 1:
                    ws.send(b"\xc1 not msgpack")
                elif trial == 2:
                    ws.send("Traceback (most recent call last):\nRuntimeError: policy exploded")
                    ws.close()
                elif trial == 3:
                    time.sleep(3)  # past the client's 1 s timeout
                    ws.send(packb({"actions": np.zeros((2, 7))}))
                elif trial == 4:
                    ws.socket.close()  # the connection drops, no close frame
                    return
                else:
                    ws.send(packb({"actions": np.zeros((2, 7))}))
        except ConnectionClosed:
            pass


def test_bad_replies_fail_their_episode_with_the_reason_and_the_run_goes_on(tmp_path):
    server = BadServer()
    try:
        spec = remote_spec(server.port, "observation=proprio", "timeout=1.0")
        records = run(config(spec, tmp_path / "bad.jsonl", trials=6, max_steps=5))
    finally:
        server.server.shutdown()
    reasons = {r["trial"]: r["failure_reason"] for r in records}
    expected = {0: "malformed reply from the policy server at 127.0.0.1:"
                   f"{server.port}: 'actions' has shape (3,); expected (n, 7)",
                1: "malformed reply", 2: "failed: RuntimeError: policy exploded",
                3: "sent no reply within 1.0 s", 4: "dropped"}
    for trial, text in expected.items():
        assert reasons[trial].startswith("agent act() raised RemotePolicyError"), reasons
        assert text in reasons[trial], (trial, reasons[trial])
    assert "not msgpack" in reasons[1]
    assert reasons[5] == "step limit 5 reached", "the run went on, reconnecting each time"
    assert [r["steps"] for r in records] == [0, 0, 0, 0, 0, 5]
