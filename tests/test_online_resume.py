"""A stopped and relaunched online run against an uninterrupted one (docs/online.md, "Stop, launch
again, resume").

What a resume keeps is compared bit for bit at the resume point, the moment the relaunched run starts
collecting again: the replay buffer's contents, the networks, target networks and alpha, the
optimizer, the base-level scheduler, the sampler's generator and counts, the run's counters and
evaluations, and the Python, NumPy and torch RNG states. What it does not keep is the envs' state:
the relaunched collector starts fresh episodes in envs seeded from ``seed + frames`` (and the
evaluation env from ``seed + 10_000 + frames``), so the transitions collected after the resume, and
what is learnt from them, are another run's. The evaluations still fall on the same frames, once each.
"""

from __future__ import annotations

import copy
import importlib.util
import json
import os
import random
import signal
from pathlib import Path

import numpy as np
import pytest
import torch
from conf_dirs import ONLINE_CONF
from hydra import compose, initialize_config_dir

ROOT = Path(__file__).resolve().parents[1]

pytestmark = pytest.mark.slow

# 50-frame batches, updates from frame 100, an evaluation every 100 frames and a checkpoint every 50:
# the uninterrupted run checkpoints at 150, where the stopped one is stopped
TINY = [
    "env=inverted_pendulum",
    "estimator=atq",
    "estimator.max_level=4",
    "collector.total_frames=200",
    "collector.init_random_frames=100",
    "collector.frames_per_batch=50",
    "collector.max_episode_steps=200",
    "replay_buffer.size=1000",
    "optim.batch_size=16",
    "network.num_cells=16",
    "eval.interval_frames=100",
    "eval.episodes=1",
    "checkpoint.interval_frames=50",
    "checkpoint.keep=10",
    "logger.log_interval_frames=50",
    "progress_bar=false",
    "num_threads=1",
]


def _load_script():
    path = ROOT / "sota_scripts" / "atq_sac_online.py"
    spec = importlib.util.spec_from_file_location("atq_sac_online_resume_test", path)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def _state(run, replay_buffer) -> dict:
    """Everything a resume promises to keep, copied out of the live run: the checkpointed objects'
    states, the buffer's contents, the run state (its wall clock aside) and the RNG states."""
    counters = run.state.state_dict()
    counters.pop("elapsed_s")
    counters.pop("solved_at_s")
    data = replay_buffer[: len(replay_buffer)] if len(replay_buffer) else None
    buffer_state = dict(replay_buffer.state_dict())  # the writer's cursor, the sampler's state
    buffer_state.pop("_storage")  # its written rows are "buffer"; the rows past them were never written
    return copy.deepcopy(
        {
            "objects": {name: obj.state_dict() for name, obj in run._objects.items()},
            "buffer": data.to_dict() if data is not None else None,
            "buffer_state": buffer_state,
            "counters": counters,
            "rng": {
                "python": random.getstate(),
                "numpy": np.random.get_state(legacy=True),
                "torch": torch.get_rng_state(),
            },
        }
    )


def _assert_same(a, b, path="state"):
    """Bit for bit: tensors and arrays by value, dtype and shape; everything else by ``==``."""
    if isinstance(a, torch.Tensor):
        assert isinstance(b, torch.Tensor) and a.dtype == b.dtype and a.shape == b.shape, path
        assert torch.equal(a, b), path
    elif isinstance(a, np.ndarray):
        assert isinstance(b, np.ndarray) and a.dtype == b.dtype and np.array_equal(a, b), path
    elif isinstance(a, dict):
        assert set(a) == set(b), (path, sorted(map(str, a)), sorted(map(str, b)))
        for key in a:
            _assert_same(a[key], b[key], f"{path}.{key}")
    elif isinstance(a, (list, tuple)):
        assert isinstance(b, (list, tuple)) and len(a) == len(b), path
        for i, (x, y) in enumerate(zip(a, b, strict=True)):
            _assert_same(x, y, f"{path}[{i}]")
    else:
        assert a == b, (path, a, b)


class _Probe:
    """Patches the script so that a run records :func:`_state` at each checkpoint it saves and each
    time its collector starts, and (``stop_after_eval_at``) sends itself SIGTERM right after the
    evaluation at that frame, as a scheduler would."""

    def __init__(self, script, monkeypatch, stop_after_eval_at=None):
        self.at_checkpoint: dict[int, dict] = {}
        self.at_collect: list[dict] = []
        probe = self
        base = script.RunContext

        class RunContext(base):
            def save_checkpoint(self):
                path = super().save_checkpoint()
                probe.at_checkpoint[self.state.frames] = _state(self, probe.buffer)
                return path

            def restore(self, objects, *, buffers=None, **kwargs):
                probe.run, probe.buffer = self, buffers["replay_buffer"]
                return super().restore(objects, buffers=buffers, **kwargs)

        class Collector:
            def __init__(self, inner):
                self.inner = inner

            def __iter__(self):
                probe.at_collect.append(_state(probe.run, probe.buffer))
                return iter(self.inner)

            def __getattr__(self, name):
                return getattr(self.inner, name)

        make_collector, evaluate = script.make_collector, script.evaluate

        def collector(*args, **kwargs):
            inner = make_collector(*args, **kwargs)
            return None if inner is None else Collector(inner)

        def evaluate_then_stop(*args, **kwargs):
            out = evaluate(*args, **kwargs)
            if stop_after_eval_at is not None and probe.run.state.frames == stop_after_eval_at:
                os.kill(os.getpid(), signal.SIGTERM)  # GracefulInterrupt: stop at the next update
            return out

        monkeypatch.setattr(script, "RunContext", RunContext)
        monkeypatch.setattr(script, "make_collector", collector)
        monkeypatch.setattr(script, "evaluate", evaluate_then_stop)


def _train(script, run_dir):
    with initialize_config_dir(config_dir=str(ONLINE_CONF), version_base="1.3"):
        cfg = compose("online", overrides=TINY)
    return script.train(cfg, run_dir)


def _evals(run_dir):
    return [json.loads(line) for line in (run_dir / "evaluations.jsonl").read_text().splitlines()]


def test_a_stopped_and_relaunched_run_continues_with_everything_an_uninterrupted_run_has(tmp_path, monkeypatch):
    """The stop comes right after the evaluation at 100 frames: the run collects the batch that
    reaches 150, stops before its first update (50 updates owed) and checkpoints. Launched again with
    the same command, it does the owed updates and collects on. When it starts collecting, every
    promised state equals the uninterrupted run's at 150 frames, bit for bit."""
    script = _load_script()
    straight = _Probe(script, monkeypatch)
    full = _train(script, tmp_path / "straight")
    assert full["finished"] and full["frames"] == 200

    script = _load_script()
    first = _Probe(script, monkeypatch, stop_after_eval_at=100)
    stopped = _train(script, tmp_path / "stopped")
    assert stopped["interrupted"] == "SIGTERM" and stopped["frames"] == 150
    assert stopped["update_credit"] == 50  # stopped before the batch's first update
    assert stopped["updates"] == full["updates"] - 100  # the owed 50, and the 50 of the last batch

    script = _load_script()
    again = _Probe(script, monkeypatch)
    resumed = _train(script, tmp_path / "stopped")  # the same command in the same run dir
    assert resumed["finished"] and resumed["frames"] == 200 and resumed["updates"] == full["updates"]
    assert len(again.at_collect) == 1
    resume_point = again.at_collect[0]
    assert resume_point["counters"]["frames"] == 150 and resume_point["counters"]["update_credit"] == 0
    _assert_same(resume_point, straight.at_checkpoint[150])  # buffer, optimizer, sampler, RNG, counters ...
    assert first.at_checkpoint[150]["counters"]["updates"] == straight.at_checkpoint[150]["counters"]["updates"] - 50

    # after the resume: the same frames, updates and buffer length, every evaluation once on its frame;
    # the evaluation before the stop is the uninterrupted run's
    assert resumed["replay_buffer_len"] == full["replay_buffer_len"] == 200
    evals, full_evals = _evals(tmp_path / "stopped"), _evals(tmp_path / "straight")
    assert [e["frames"] for e in evals] == [e["frames"] for e in full_evals] == [100, 200]
    assert evals[0] == full_evals[0]
    final, full_final = again.at_checkpoint[200], straight.at_checkpoint[200]
    for key in ("observation", "action"):  # the buffer keeps the first 150 transitions, in their places
        assert torch.equal(final["buffer"][key][:150], full_final["buffer"][key][:150]), key
    # the relaunched collector starts a new episode in an env seeded from seed + 150: not the
    # uninterrupted run's transitions (what a resume does not keep, docs/online.md)
    assert not torch.equal(final["buffer"]["observation"][150:], full_final["buffer"]["observation"][150:])
