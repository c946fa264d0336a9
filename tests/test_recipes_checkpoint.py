"""Unit tests of torchrl_atq.recipes.checkpoint (generic over what is stored) and recipes.logging."""
from __future__ import annotations

import os
import random
import signal

import numpy as np
import pytest
import torch
from tensordict import TensorDict
from torchrl.data import LazyTensorStorage, TensorDictReplayBuffer

from torchrl_atq import BaseLevelScheduler, SobolNormalSampler
from torchrl_atq.recipes.checkpoint import (
    CheckpointError,
    Checkpointer,
    GracefulInterrupt,
    find_checkpoint,
    get_rng_state,
    set_rng_state,
)
from torchrl_atq.recipes.logging import read_scalars, truncate_csv_logs


def _buffer(n):
    rb = TensorDictReplayBuffer(storage=LazyTensorStorage(50), batch_size=4)
    rb.extend(TensorDict({"obs": torch.arange(float(n)).unsqueeze(-1)}, [n]))
    return rb


def test_roundtrip_of_modules_optimizers_scheduler_and_buffer(tmp_path):
    net = torch.nn.Linear(3, 2)
    opt = torch.optim.Adam(net.parameters())
    net(torch.randn(4, 3)).sum().backward()
    opt.step()
    sampler = SobolNormalSampler(dim=2, max_level=5, generator=torch.Generator().manual_seed(0))
    sched = BaseLevelScheduler(sampler, beta=0.01)
    sched.observe(100.0)
    sampler.sample()
    rb = _buffer(70)  # wraps around: cursor matters
    ckpt = Checkpointer(tmp_path, metadata={"k": 1})
    path = ckpt.save(7, {"net": net, "opt": opt, "sampler": sampler, "sched": sched}, buffers={"rb": rb},
                     counters={"frames": 7})
    expected_draw = sampler.sample()[0]

    net2 = torch.nn.Linear(3, 2)
    opt2 = torch.optim.Adam(net2.parameters())
    sampler2 = SobolNormalSampler(dim=2, max_level=5, generator=torch.Generator().manual_seed(99))
    sched2 = BaseLevelScheduler(sampler2, beta=0.01)
    rb2 = TensorDictReplayBuffer(storage=LazyTensorStorage(50), batch_size=4)
    counters = ckpt.load(path, {"net": net2, "opt": opt2, "sampler": sampler2, "sched": sched2}, buffers={"rb": rb2})
    assert counters == {"frames": 7}
    assert torch.equal(net2.weight, net.weight)
    assert opt2.state_dict()["state"][0]["step"] == 1
    assert sched2.base_level == sched.base_level == sampler2.base_level and sched2.last_return == 100.0
    assert torch.equal(sampler2.sample()[0], expected_draw)  # the sampler's stream continues exactly
    assert len(rb2) == 50 and torch.equal(rb2[:]["obs"], rb[:]["obs"])
    rb.extend(TensorDict({"obs": torch.full((1, 1), -1.0)}, [1]))
    rb2.extend(TensorDict({"obs": torch.full((1, 1), -1.0)}, [1]))
    assert torch.equal(rb2[:]["obs"], rb[:]["obs"])  # the writer's cursor was restored


def test_rng_state_roundtrip():
    state = get_rng_state()
    a = (random.random(), float(np.random.rand()), float(torch.rand(1)))
    set_rng_state(state)
    assert (random.random(), float(np.random.rand()), float(torch.rand(1))) == a


def test_keep_latest_and_find(tmp_path):
    net = torch.nn.Linear(1, 1)
    ckpt = Checkpointer(tmp_path / "checkpoints", keep=2)
    for step in (10, 20, 30):
        ckpt.save(step, {"net": net})
    names = sorted(p.name for p in (tmp_path / "checkpoints").iterdir())
    assert names == ["latest", "step_000000000020", "step_000000000030"]
    assert find_checkpoint(tmp_path).name == "step_000000000030"  # run dir
    assert find_checkpoint(tmp_path / "checkpoints").name == "step_000000000030"
    # an interrupted save leaves a temporary folder that is ignored
    (tmp_path / "checkpoints" / ".tmp-step_000000000040-1").mkdir()
    assert find_checkpoint(tmp_path).name == "step_000000000030"
    (tmp_path / "checkpoints" / "latest").write_text("step_000000000099")
    with pytest.raises(CheckpointError, match="not a complete checkpoint"):
        find_checkpoint(tmp_path)


def test_mismatch_lists_every_differing_key(tmp_path):
    net = torch.nn.Linear(1, 1)
    path = Checkpointer(tmp_path, metadata={"env": "Hopper-v5", "lr": 1e-3, "cells": 256}).save(1, {"net": net})
    other = Checkpointer(tmp_path, metadata={"env": "Hopper-v5", "lr": 3e-4, "cells": 64})
    with pytest.raises(CheckpointError) as err:
        other.load(path, {"net": net})
    msg = str(err.value)
    assert "cells: checkpoint 256, this run 64" in msg and "lr: checkpoint 0.001, this run 0.0003" in msg
    assert "env" not in msg.split("does not match this run:")[1]


def test_state_that_does_not_fit(tmp_path):
    path = Checkpointer(tmp_path).save(1, {"net": torch.nn.Linear(2, 2)})
    with pytest.raises(CheckpointError, match="saved state of 'net' does not fit"):
        Checkpointer(tmp_path).load(path, {"net": torch.nn.Linear(3, 2)})
    with pytest.raises(CheckpointError, match=r"lacks the states \['opt'\]"):
        Checkpointer(tmp_path).load(path, {"opt": torch.optim.Adam(torch.nn.Linear(2, 2).parameters())})


def test_other_manifest_version(tmp_path):
    import json

    path = Checkpointer(tmp_path).save(1, {"net": torch.nn.Linear(2, 2)})
    m = json.loads((path / "manifest.json").read_text())
    m["version"] = 99
    (path / "manifest.json").write_text(json.dumps(m))
    with pytest.raises(CheckpointError, match="format version 99"):
        Checkpointer(tmp_path).load(path, {})


def test_graceful_interrupt_second_ctrl_c_aborts():
    previous = signal.getsignal(signal.SIGINT)
    with GracefulInterrupt() as stop:
        os.kill(os.getpid(), signal.SIGINT)
        assert stop.requested and stop.signal_name == "SIGINT"
        with pytest.raises(KeyboardInterrupt):
            os.kill(os.getpid(), signal.SIGINT)
    assert signal.getsignal(signal.SIGINT) is previous


def test_truncate_csv_logs(tmp_path):
    scalars = tmp_path / "scalars"
    scalars.mkdir()
    (scalars / "a.csv").write_text("100,1.0\n200,2.0\n300,3.0\n")
    assert truncate_csv_logs(tmp_path, 200) == 1
    assert read_scalars(tmp_path) == {"a": [(100, 1.0), (200, 2.0)]}
