"""Unit tests of torchrl_atq.recipes.run.checkpoint (generic over what is stored) and recipes.run.logging."""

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
from torchrl_atq.recipes.run.checkpoint import (
    Checkpointer,
    CheckpointError,
    find_checkpoint,
    get_rng_state,
    set_rng_state,
)
from torchrl_atq.recipes.run.logging import read_scalars, truncate_csv_logs
from torchrl_atq.recipes.run.signals import GracefulInterrupt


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
    path = ckpt.save(
        7, {"net": net, "opt": opt, "sampler": sampler, "sched": sched}, buffers={"rb": rb}, counters={"frames": 7}
    )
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


def test_a_checkpoint_is_on_the_disk_before_its_rename_publishes_it(tmp_path, monkeypatch):
    """Every file and directory of a checkpoint is flushed (fsync) before the rename that gives it its
    final name, and the checkpoints root after the renames: a machine crash cannot leave a named
    checkpoint whose bytes never reached the disk."""
    events = []
    real_fsync, real_replace = os.fsync, os.replace

    def fsync(fd):
        events.append(("fsync", os.readlink(f"/proc/self/fd/{fd}")))
        real_fsync(fd)

    def replace(src, dst):
        events.append(("replace", str(src), str(dst)))
        real_replace(src, dst)

    monkeypatch.setattr(os, "fsync", fsync)
    monkeypatch.setattr(os, "replace", replace)
    path = Checkpointer(tmp_path).save(3, {"net": torch.nn.Linear(2, 2)}, buffers={"rb": _buffer(7)})
    monkeypatch.undo()
    publish = next(i for i, e in enumerate(events) if e[0] == "replace" and e[2] == str(path))
    tmp = events[publish][1]
    flushed = {e[1] for e in events[:publish] if e[0] == "fsync"}
    written = {str(tmp)} | {os.path.join(tmp, str(p.relative_to(path))) for p in path.rglob("*")}
    assert len(written) > 5 and written <= flushed  # state.pt, manifest, the buffer's files and dirs
    latest = next(i for i, e in enumerate(events) if e[0] == "replace" and e[2].endswith("latest"))
    assert ("fsync", events[latest][1]) in events[publish:latest]
    assert ("fsync", str(tmp_path)) in events[latest:]


def test_a_truncated_replay_buffer_file_is_refused_with_its_name(tmp_path):
    ckpt = Checkpointer(tmp_path)
    path = ckpt.save(3, {"net": torch.nn.Linear(2, 2)}, buffers={"rb": _buffer(40)})
    files = sorted((p for p in (path / "rb").rglob("*") if p.is_file()), key=lambda p: p.stat().st_size)
    victim = files[-1]  # the storage's data file
    victim.write_bytes(victim.read_bytes()[: victim.stat().st_size // 2])
    rb = TensorDictReplayBuffer(storage=LazyTensorStorage(50), batch_size=4)
    with pytest.raises(CheckpointError, match="replay buffer 'rb' is corrupt") as err:
        ckpt.load(path, {"net": torch.nn.Linear(2, 2)}, buffers={"rb": rb})
    assert str(victim.relative_to(path / "rb")) in str(err.value) and "older checkpoint" in str(err.value)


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


def test_metadata_defaults_stand_in_only_for_keys_this_run_records(tmp_path):
    """An older checkpoint lacks a setting added since: its default stands in where this run records
    the setting (PPO's algo.distribution), and is ignored where this run has no such setting (SAC)."""
    net = torch.nn.Linear(1, 1)
    defaults = {"algo.distribution": "tanh_normal"}
    path = Checkpointer(tmp_path, metadata={"algo.name": "ppo"}).save(1, {"net": net})
    same = {"algo.name": "ppo", "algo.distribution": "tanh_normal"}
    Checkpointer(tmp_path, metadata=same, metadata_defaults=defaults).load(path, {"net": net})
    other = {"algo.name": "ppo", "algo.distribution": "normal"}
    with pytest.raises(CheckpointError, match="algo.distribution: checkpoint 'tanh_normal', this run 'normal'"):
        Checkpointer(tmp_path, metadata=other, metadata_defaults=defaults).load(path, {"net": net})
    sac = Checkpointer(tmp_path, metadata={"algo.name": "sac"}).save(2, {"net": net})
    Checkpointer(tmp_path, metadata={"algo.name": "sac"}, metadata_defaults=defaults).load(sac, {"net": net})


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


def test_graceful_interrupt_keeps_the_first_stop_and_takes_over_one_a_sweep_worker_kept():
    from torchrl_atq.recipes.run.sweep_signals import PendingStop, catches_signal

    previous = signal.getsignal(signal.SIGTERM)
    pending = PendingStop()
    signal.signal(signal.SIGTERM, pending)
    try:
        assert catches_signal(os.getpid(), signal.SIGTERM)
        os.kill(os.getpid(), signal.SIGTERM)  # between two runs of a joblib worker: kept, not fatal
        assert pending.signal_name == "SIGTERM"
        with GracefulInterrupt() as stop:
            assert stop.requested and stop.signal_name == "SIGTERM"  # the next run stops at once
            assert pending.signal_name is None  # taken over, not kept for the run after
            os.kill(os.getpid(), signal.SIGUSR2)
            assert stop.signal_name == "SIGTERM"
        assert signal.getsignal(signal.SIGTERM) is pending
        with GracefulInterrupt() as stop:
            assert not stop.requested
            os.kill(os.getpid(), signal.SIGINT)
            os.kill(os.getpid(), signal.SIGTERM)  # a Ctrl-C a sweep launcher passed on as SIGTERM
            assert stop.signal_name == "SIGINT"
    finally:
        signal.signal(signal.SIGTERM, previous)


def test_a_joblib_launcher_stops_on_the_preemption_signal_the_runs_handle(tmp_path, monkeypatch):
    """Inside a SLURM allocation submitted with ``--signal=USR1@<delay>`` (``SUBMITIT_PREEMPT_SIGNAL=USR1``)
    the launcher of a joblib sweep stops on SIGUSR1, as its runs do, and leaves SIGUSR2 alone."""
    import json

    from omegaconf import OmegaConf

    from torchrl_atq.recipes.run.signals import stop_signals
    from torchrl_atq.recipes.run.sweep_signals import STOP_FILE, ForwardStopToWorkers

    monkeypatch.setenv("SUBMITIT_PREEMPT_SIGNAL", "USR1")
    assert stop_signals() == (signal.SIGTERM, signal.SIGUSR1)
    config = OmegaConf.create(
        {
            "hydra": {
                "launcher": {"_target_": "hydra_plugins.hydra_joblib_launcher.JoblibLauncher"},
                "sweep": {"dir": str(tmp_path)},
            }
        }
    )
    before = {sig: signal.getsignal(sig) for sig in (signal.SIGTERM, signal.SIGUSR1, signal.SIGUSR2, signal.SIGINT)}
    callback = ForwardStopToWorkers()
    callback.on_multirun_start(config)
    try:
        assert callback.installed
        assert signal.getsignal(signal.SIGUSR2) is before[signal.SIGUSR2]  # not the runs' signal here
        os.kill(os.getpid(), signal.SIGUSR1)
        assert callback.stopped_by == "SIGUSR1"
        assert json.loads((tmp_path / STOP_FILE).read_text())["signal"] == "SIGUSR1"
        with pytest.raises(SystemExit) as stopped:
            callback.on_multirun_end(config)
        assert stopped.value.code == 75
    finally:
        for sig, handler in before.items():
            signal.signal(sig, handler)
    assert {sig: signal.getsignal(sig) for sig in before} == before


def test_truncate_csv_logs(tmp_path):
    scalars = tmp_path / "scalars"
    scalars.mkdir()
    (scalars / "a.csv").write_text("100,1.0\n200,2.0\n300,3.0\n")
    assert truncate_csv_logs(tmp_path, 200) == 1
    assert read_scalars(tmp_path) == {"a": [(100, 1.0), (200, 2.0)]}


# ---------------------------------------------------------------------------------------- RunState
from torchrl_atq.recipes.run.run_state import RunState, prepare_process, resolve_run_dir  # noqa: E402


def test_run_state_roundtrip_through_a_checkpoint(tmp_path):
    net = torch.nn.Linear(1, 1)
    state = RunState(unit="frames")
    state.start_clock()
    state.frames, state.updates, state.episodes, state.update_credit = 300, 250, 4, 0.5
    state.record_eval({"return": 12.0}, solved_return=10.0, path=tmp_path / "evaluations.jsonl")
    path = state.save(Checkpointer(tmp_path / "checkpoints"), {"net": net})
    assert state.last_ckpt == 300 and read_manifest_counters(path)["frames"] == 300
    back = RunState(unit="frames")
    back.load(Checkpointer(tmp_path / "checkpoints"), path, {"net": net}, total=400, total_key="collector.total_frames")
    saved = read_manifest_counters(path)
    assert back.state_dict() == saved and saved["version"] == 1 and saved["unit"] == "frames"
    assert (back.solved_at, back.best_eval, back.evaluations) == (300, 12.0, [{"return": 12.0, "frames": 300}])
    back.start_clock()
    assert back.elapsed() >= saved["elapsed_s"] > 0  # the wall clock continues across sessions
    with pytest.raises(
        CheckpointError, match=r"is at 300 frames, already >= collector.total_frames=300: the run is finished"
    ):
        RunState(unit="frames").load(
            Checkpointer(tmp_path / "checkpoints"), path, {"net": net}, total=300, total_key="collector.total_frames"
        )
    with pytest.raises(CheckpointError, match="it counts 'frames', this run counts 'updates'"):
        RunState(unit="updates").load(
            Checkpointer(tmp_path / "checkpoints"), path, {"net": net}, total=10**6, total_key="optim.num_updates"
        )


def read_manifest_counters(path):
    import json

    return json.loads((path / "manifest.json").read_text())["counters"]


def test_run_state_refuses_checkpoints_of_older_recipes_with_the_reason(tmp_path):
    """Before RunState and SACUpdate: three optimizers and unversioned counters (online), or a
    'history' object and {'updates': N} (offline). Both are refused, naming what they hold."""
    net = torch.nn.Linear(1, 1)
    opts = {name: torch.optim.Adam(net.parameters()) for name in ("optim_actor", "optim_critic", "optim_alpha")}
    old_online = {
        "frames": 200,
        "updates": 150,
        "update_credit": 0.0,
        "episodes": 3,
        "elapsed_s": 9.5,
        "last_eval_frames": 200,
        "last_ckpt_frames": 200,
        "last_log_frames": 200,
        "solved_at_frames": None,
        "solved_at_s": None,
        "best_eval": 7.0,
    }
    path = Checkpointer(tmp_path / "a").save(200, {"loss": net, **opts}, counters=old_online)
    with pytest.raises(
        CheckpointError,
        match=r"cannot be resumed: it holds the states \['loss', 'optim_actor', "
        r"'optim_alpha', 'optim_critic'\] and this run needs \['loss', "
        r"'update'\]; it was written by an older version of the recipes",
    ):
        RunState(unit="frames").load(
            Checkpointer(tmp_path / "a"),
            path,
            {"loss": net, "update": opts["optim_actor"]},
            total=400,
            total_key="collector.total_frames",
        )
    path = Checkpointer(tmp_path / "b").save(10, {"net": net}, counters={"updates": 10})
    with pytest.raises(CheckpointError, match="older version of the recipes"):
        RunState(unit="updates").load(
            Checkpointer(tmp_path / "b"), path, {"net": net}, total=20, total_key="optim.num_updates"
        )
    with pytest.raises(ValueError, match=r"counters \['updates'\] have no run-state version"):
        RunState(unit="updates").load_state_dict({"updates": 10})


def test_discard_after_checkpoint_drops_what_a_killed_run_wrote_later(tmp_path):
    (tmp_path / "logs" / "scalars").mkdir(parents=True)
    (tmp_path / "logs" / "scalars" / "eval_return.csv").write_text("10,1.0\n20,2.0\n")
    (tmp_path / "evaluations.jsonl").write_text('{"return": 1.0, "updates": 10}\n{"return": 2.0, "updates": 20}\n')
    state = RunState(unit="updates", updates=10, evaluations=[{"return": 1.0, "updates": 10}])
    state.discard_after_checkpoint(tmp_path)
    assert read_scalars(tmp_path / "logs") == {"eval_return": [(10, 1.0)]}
    assert (tmp_path / "evaluations.jsonl").read_text() == '{"return": 1.0, "updates": 10}\n'


def test_resolve_run_dir_and_prepare_process(tmp_path):
    path = Checkpointer(tmp_path / "run" / "checkpoints").save(5, {"net": torch.nn.Linear(1, 1)})
    for resume in (tmp_path / "run", tmp_path / "run" / "checkpoints", path):
        assert resolve_run_dir(resume, tmp_path / "new") == (tmp_path / "run", path)
    assert resolve_run_dir(None, tmp_path / "new") == (tmp_path / "new", None)
    draws = []
    for _ in range(2):
        assert prepare_process("cpu", None, 3) == torch.device("cpu")
        draws.append((random.random(), float(np.random.rand()), float(torch.rand(1))))
    assert draws[0] == draws[1]  # python, numpy and torch are all seeded


def test_a_checkpoint_at_the_end_that_owes_its_final_evaluation_is_continued_not_finished(tmp_path, capsys):
    """A run stopped after its last update but before its final evaluation checkpoints at ``total``;
    launched again it is resumed there (to evaluate), and only its final checkpoint counts as finished."""
    from omegaconf import OmegaConf

    from torchrl_atq.recipes.run.checkpoint import read_manifest
    from torchrl_atq.recipes.run.run_context import RunContext
    from torchrl_atq.recipes.run.run_state import checkpoint_is_final

    cfg = OmegaConf.create(
        {
            "device": "cpu",
            "num_threads": None,
            "seed": 0,
            "resume": None,
            "checkpoint": {"keep": 2},
            "logger": {"backend": "none", "project": "p", "wandb_mode": "offline"},
        }
    )
    net = torch.nn.Linear(1, 1)

    def launch():
        run = RunContext(cfg, tmp_path, unit="updates")
        run.restore({"net": net}, metadata={}, total=10, total_key="optim.num_updates")
        return run

    first = launch()
    first.open_logger()
    first.state.updates = 5
    first.record_eval({"return": 1.0})  # the interval evaluation
    first.state.updates = 10  # the last update done, then the stop: no final evaluation
    path = first.save_checkpoint()
    first.finish({}, interrupted="SIGTERM", checkpoint=path)
    assert not checkpoint_is_final(read_manifest(path), 10)

    second = launch()
    assert not second.already_finished and second.relaunched and second.state.updates == 10
    assert "launched again in its run dir" in capsys.readouterr().out
    second.open_logger()
    second.record_eval({"return": 2.0})  # the final evaluation, at 10
    path = second.save_checkpoint()
    assert second.finish({}, interrupted=None, checkpoint=path)["finished"]
    assert checkpoint_is_final(read_manifest(path), 10)
    assert [row["updates"] for row in second.state.evaluations] == [5, 10]

    assert launch().already_finished


@pytest.mark.slow
def test_checkpoint_cost_benchmark_round_trips_the_recipes_buffer(tmp_path):
    """``benchmarks/checkpoint_cost.py`` on a small buffer: the recipe's checkpoint of a filled buffer
    loads back equal, and the sizes it reports are the buffer's."""
    import importlib.util
    from pathlib import Path

    path = Path(__file__).resolve().parents[1] / "benchmarks" / "checkpoint_cost.py"
    spec = importlib.util.spec_from_file_location("checkpoint_cost", path)
    bench = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(bench)
    row = bench.measure_task("hopper", 2500, tmp_path)
    assert row["verified"] is True and row["transitions"] == 2500
    # observation and next observation (11 floats each), action (3), reward: float32; 3 done flags: bool
    assert row["ram_bytes_per_transition"] == (11 + 11 + 3 + 1) * 4 + 3
    assert row["checkpoint_disk_mb"] >= row["buffer_ram_mb"] > 0
    assert list(tmp_path.iterdir()) == []  # the checkpoint was removed after it was measured
