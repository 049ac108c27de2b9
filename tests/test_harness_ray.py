"""``--backend ray``: the same records and resume semantics as the process pool."""

import pytest

from flowvla_bench.harness.agent import load_spec
from flowvla_bench.harness.results import episode_key, read_records
from flowvla_bench.harness.runner import RunConfig, run

ray = pytest.importorskip("ray")


@pytest.mark.slow  # starting a local Ray takes tens of seconds on 2 cores
def test_ray_backend_writes_the_same_records_and_resumes(tmp_path):
    out = tmp_path / "ray.jsonl"

    def config(trials):
        return RunConfig(spec=load_spec("random"), suite="libero_spatial", tasks=[0],
                         trials=trials, max_steps=8, out=out, workers=2, backend="ray",
                         command="pytest")

    try:
        first = run(config(2))
        assert sorted(r["trial"] for r in first) == [0, 1]
        assert all(r["steps"] == 8 and r["failure_reason"] == "step limit 8 reached"
                   for r in first)
        everything = run(config(3))  # resume: only trial 2 is new
        records = read_records(out).records
        assert len(records) == 3 and len({episode_key(r) for r in records}) == 3
        assert len(everything) == 3 and records[:2] == first
    finally:
        ray.shutdown()
