"""The faults of a long run end in a message a user can act on, lose nothing, and the same command continues.

* a full disk at a checkpoint (a simulated free-space shortage, and a real size-limited tmpfs where this
  process may mount one): exit status 74 with the dir, the space needed and free; the last checkpoint
  loads; the records are cut back to it; launched again once space returns, the run finishes with every
  evaluation once, and the temporary checkpoints of writers that died are removed (only theirs);
* a diverged update (``optim.lr=1e4``): exit status 65 at the first non-finite loss term, naming it,
  the update and the last checkpoint, which loads;
* a replay buffer larger than the memory the run may use: refused before anything is written;
* a full disk during a record append leaves no torn line.
"""

from __future__ import annotations

import errno
import fcntl
import json
import os
import re
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest
import torch
from conf_dirs import conf_dir
from hydra import compose, initialize_config_dir
from omegaconf import OmegaConf
from tensordict import TensorDict
from torchrl.data import LazyTensorStorage, TensorDictReplayBuffer

import torchrl_atq.recipes.run.resources as resources
from torchrl_atq.analysis.study import resume_commands
from torchrl_atq.recipes.data.writers import write_d4rl_hdf5
from torchrl_atq.recipes.run.checkpoint import Checkpointer, find_checkpoint, read_manifest
from torchrl_atq.recipes.run.finite import EXIT_DIVERGED, FiniteCheck, NonFiniteError, check_batch
from torchrl_atq.recipes.run.logging import log_metrics, make_logger, read_scalars
from torchrl_atq.recipes.run.relaunch import LOCK_FILE, RunDirError
from torchrl_atq.recipes.run.resources import (
    EXIT_NO_SPACE,
    MARGIN_BYTES,
    NoSpaceError,
    ResourceError,
    append_line,
    available_memory,
    check_buffer_fits,
)
from torchrl_atq.recipes.run.run_context import RunContext, exit_on_fault

ROOT = Path(__file__).resolve().parents[1]
ONLINE = ROOT / "sota_scripts" / "atq_sac_online.py"
OFFLINE = ROOT / "sota_scripts" / "atq_sac_offline.py"

# the tiny online run of tests/test_relaunch.py: InvertedPendulum, updates from frame 100, an evaluation and a
# checkpoint every 100 frames
TINY = [
    "env=inverted_pendulum",
    "collector.init_random_frames=100",
    "collector.frames_per_batch=50",
    "collector.max_episode_steps=200",
    "replay_buffer.size=10000",
    "optim.batch_size=16",
    "network.num_cells=16",
    "eval.interval_frames=100",
    "eval.episodes=1",
    "checkpoint.interval_frames=100",
    "logger.log_interval_frames=50",
    "logger.backend=csv",
    "progress_bar=false",
    "estimator.max_level=4",
    "num_threads=1",
]

#: a recipe run whose checkpoints see ``FAULT_FREE_BYTES`` free once ``FAULT_CKPTS_OK`` of them were checked
#: (``FAULT_NO_CHECK``: the check before writing always passes, so the write itself meets the full disk)
SHORTAGE = textwrap.dedent(
    """
    import os, runpy, sys
    import torchrl_atq.recipes.run.checkpoint as checkpoint
    import torchrl_atq.recipes.run.resources as resources
    real, seen = resources.free_bytes, []
    def free_bytes(path):
        if "checkpoints" in str(path) and "FAULT_CKPTS_OK" in os.environ:
            seen.append(path)
            if len(seen) > int(os.environ["FAULT_CKPTS_OK"]):
                return int(os.environ.get("FAULT_FREE_BYTES", "1000"))
        return real(path)
    resources.free_bytes = free_bytes
    if os.environ.get("FAULT_NO_CHECK"):
        checkpoint.require_space = lambda *args, **kwargs: None
    sys.argv = sys.argv[1:]
    runpy.run_path(sys.argv[0], run_name="__main__")
    """
)


def _env(**extra):
    env = {k: v for k, v in os.environ.items() if k != "PYTHONPATH"}
    env.update(HYDRA_FULL_ERROR="1", PYTHONWARNINGS="ignore", OMP_NUM_THREADS="1", **extra)
    return env


def _launch(tmp_path, args, **env):
    wrapper = tmp_path / "shortage.py"
    wrapper.write_text(SHORTAGE)
    cmd = [sys.executable, str(wrapper), *map(str, args)]
    return subprocess.run(cmd, capture_output=True, text=True, env=_env(**env), cwd=tmp_path, timeout=300)


def _script(path):
    import importlib.util

    spec = importlib.util.spec_from_file_location(path.stem, path)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def _train(run_dir, *overrides, script=ONLINE, config="online", base=TINY):
    with initialize_config_dir(config_dir=conf_dir(config), version_base="1.3"):
        cfg = compose(config, overrides=[*base, *overrides])
    return _script(script).train(cfg, run_dir)


def _evals(run_dir, unit="frames"):
    return [json.loads(line)[unit] for line in (run_dir / "evaluations.jsonl").read_text().splitlines()]


def _leftovers(run_dir):
    return sorted(p.name for p in (run_dir / "checkpoints").glob(".*"))


def _dead_pid():
    proc = subprocess.Popen([sys.executable, "-c", "pass"])
    proc.wait()
    return proc.pid


def _plant_leftover(run_dir, step):
    """What a writer killed while saving leaves (a SIGBUS, a SIGKILL): its temporary checkpoint."""
    tmp = run_dir / "checkpoints" / f".tmp-step_{step:012d}-{_dead_pid()}"
    (tmp / "replay_buffer").mkdir(parents=True)
    (tmp / "state.pt").write_bytes(b"x" * 1000)
    return tmp


def _assert_stopped_at_checkpoint(run_dir, text, last_step, checked=True):
    """The message of a full disk (``checked``: the checkpoint was refused before it was written), and the
    records cut back to the intact last checkpoint."""
    ckpt = run_dir / "checkpoints" / f"step_{last_step:012d}"
    assert f"No space left in '{run_dir / 'checkpoints'}'" in text, text[-3000:]
    if checked:
        assert re.search(r"needs [\d.]+ [KMG]?i?B, [\d.]+ [KMG]?i?B are free there", text), text[-3000:]
    assert f"the last checkpoint, {ckpt}, is intact" in text and "launch the same command again" in text
    assert find_checkpoint(run_dir) == ckpt and _leftovers(run_dir) == []  # no .tmp-step_* or .latest-*
    assert _evals(run_dir) == list(range(100, last_step + 1, 100))  # none past the checkpoint
    assert max(s for s, _ in read_scalars(run_dir / "logs")["train_updates"]) == last_step
    summary = json.loads((run_dir / "summary.json").read_text())
    assert summary["fault"] == "no_space" and summary["exit_status"] == EXIT_NO_SPACE and not summary["finished"]
    assert summary["checkpoint"] == str(ckpt) and summary["frames"] == last_step


# ------------------------------------------------------------------------------------ a full disk
@pytest.mark.slow
def test_full_disk_at_a_checkpoint_stops_with_74_and_the_same_command_continues(tmp_path, capsys):
    run_dir = tmp_path / "run"
    cmd = [ONLINE, *TINY, "collector.total_frames=400", f"hydra.run.dir={run_dir}"]
    first = _launch(tmp_path, cmd, FAULT_CKPTS_OK="2")  # checkpoints 100 and 200 fit, 300 does not
    assert first.returncode == EXIT_NO_SPACE, first.stderr[-3000:]
    assert "Traceback" not in first.stderr
    _assert_stopped_at_checkpoint(run_dir, first.stderr, last_step=200)
    assert read_manifest(run_dir)["step"] == 200

    apart = []  # study.py resume: the run is listed apart, not among the commands to run
    assert resume_commands(tmp_path, apart=apart) == []
    assert [(run, fault, status) for run, fault, status, _ in apart] == [(run_dir, "no_space", EXIT_NO_SPACE)]

    leftover = _plant_leftover(run_dir, 300)
    capsys.readouterr()
    summary = _train(run_dir, "collector.total_frames=400")  # space is back: the same run, launched again
    out = capsys.readouterr().out
    assert f"Removed what a run that ended while checkpointing left in {run_dir / 'checkpoints'}" in out
    assert leftover.name in out and out.count("Removed what") == 1
    assert not leftover.exists() and not list((run_dir / "checkpoints").glob(".tmp-*"))
    assert "Resumed" in out and "step_000000000200 at 200 frames" in out
    assert summary["finished"] and summary["frames"] == 400 and "fault" not in summary
    assert _evals(run_dir) == [100, 200, 300, 400]  # every evaluation once


def _mount_tmpfs(path, size):
    path.mkdir(parents=True, exist_ok=True)
    try:
        proc = subprocess.run(["mount", "-t", "tmpfs", "-o", f"size={size}", "tmpfs", str(path)], capture_output=True)
    except FileNotFoundError:
        pytest.skip("no mount command here: the tmpfs test needs one (the simulated shortage covers the rest)")
    if proc.returncode != 0:
        pytest.skip(f"this process may not mount a tmpfs ({proc.stderr.decode().strip()[:200]})")


@pytest.mark.slow
def test_a_write_that_meets_a_full_tmpfs_raises_74_not_sigbus(tmp_path, capsys):
    # the check before writing is bypassed: another writer filled the disk after it, so the write itself fails
    # (before the buffer's files were allocated before their mapping, this ended with SIGBUS, status 135)
    mount = tmp_path / "small"
    _mount_tmpfs(mount, "1600k")  # two checkpoints of about 620 KiB and the logs fit, a third does not
    try:
        run_dir = mount / "run"
        cmd = [ONLINE, *TINY, "collector.total_frames=400", f"hydra.run.dir={run_dir}"]
        first = _launch(tmp_path, cmd, FAULT_NO_CHECK="1")
        assert first.returncode == EXIT_NO_SPACE, (first.returncode, first.stderr[-3000:])
        assert "Traceback" not in first.stderr and "No space left on device" in first.stderr
        last = read_manifest(run_dir)["step"]
        assert 100 <= last < 400
        _assert_stopped_at_checkpoint(run_dir, first.stderr, last, checked=False)
        subprocess.run(["mount", "-o", "remount,size=8m", str(mount)], check=True)  # space returns
        capsys.readouterr()
        summary = _train(run_dir, "collector.total_frames=400")
        assert f"step_{last:012d} at {last} frames" in capsys.readouterr().out
        assert summary["finished"] and _evals(run_dir) == [100, 200, 300, 400]
        assert not list((run_dir / "checkpoints").glob(".tmp-*"))
    finally:
        subprocess.run(["umount", "-l", str(mount)], capture_output=True)


def test_a_short_disk_refuses_the_checkpoint_before_writing_and_the_last_one_loads(tmp_path, monkeypatch):
    rb = TensorDictReplayBuffer(storage=LazyTensorStorage(5000), batch_size=4)
    rb.extend(
        TensorDict({"observation": torch.randn(100, 11), ("next", "done"): torch.zeros(100, 1, dtype=bool)}, [100])
    )
    net = torch.nn.Linear(11, 64)
    ckpt = Checkpointer(tmp_path / "checkpoints")
    first = ckpt.save(1, {"net": net}, buffers={"rb": rb})
    size = sum(p.stat().st_size for p in first.rglob("*") if p.is_file())
    # the estimate never falls short of what is written, and over-asks by at most the margin and 64 KiB of metadata
    monkeypatch.setattr(resources, "free_bytes", lambda path: size + MARGIN_BYTES - 1)
    with pytest.raises(NoSpaceError, match=r"the checkpoint at step 2 needs .* are free there") as err:
        ckpt.save(2, {"net": net}, buffers={"rb": rb})
    assert f"the last checkpoint, {first}, is intact" in str(err.value)
    assert sorted(p.name for p in ckpt.root.iterdir()) == ["latest", first.name]  # nothing of step 2
    net2, rb2 = torch.nn.Linear(11, 64), TensorDictReplayBuffer(storage=LazyTensorStorage(5000), batch_size=4)
    ckpt.load(ckpt.root, {"net": net2}, buffers={"rb": rb2})
    assert torch.equal(net2.weight, net.weight) and torch.equal(rb2[:]["observation"], rb[:]["observation"])
    monkeypatch.setattr(resources, "free_bytes", lambda path: size + MARGIN_BYTES + (64 << 10))
    assert ckpt.save(2, {"net": net}, buffers={"rb": rb}).name == "step_000000000002"


def test_leftovers_of_a_dead_writer_are_removed_and_a_live_writers_are_not(tmp_path, capsys):
    cfg = OmegaConf.create(
        {"device": "cpu", "num_threads": None, "seed": 0, "resume": None, "checkpoint": {"keep": 2}}
        | {"logger": {"backend": "none", "project": "p", "wandb_mode": "offline"}}
    )
    run_dir = tmp_path / "run"
    kept = Checkpointer(run_dir / "checkpoints").save(100, {"net": torch.nn.Linear(1, 1)})  # a run to continue
    tmp = _plant_leftover(run_dir, 300)
    (run_dir / "checkpoints" / ".latest-12345").write_text("step_000000000300")
    holder = subprocess.Popen(  # a live writer of the run dir: it holds the lock
        [sys.executable, "-c", "import fcntl, sys, time; f = open(sys.argv[1], 'a'); "
         "fcntl.flock(f, fcntl.LOCK_EX); print('held', flush=True); time.sleep(60)", str(run_dir / LOCK_FILE)],
        stdout=subprocess.PIPE, text=True,
    )  # fmt: skip
    try:
        assert holder.stdout.readline().strip() == "held"
        with pytest.raises(RunDirError, match="is in use"):
            RunContext(cfg, run_dir, unit="updates")
        assert tmp.exists()  # a live writer's temporary checkpoint is left alone
    finally:
        holder.kill()
        holder.wait()
    capsys.readouterr()
    run = RunContext(cfg, run_dir, unit="updates")
    out = capsys.readouterr().out
    assert not tmp.exists() and not (run_dir / "checkpoints" / ".latest-12345").exists()
    assert out.count("\n") == 1 and tmp.name in out and ".latest-12345" in out and "(1017 B)" in out
    assert (kept / "manifest.json").is_file() and find_checkpoint(run_dir) == kept
    run.release()
    fcntl.flock(open(run_dir / LOCK_FILE, "a"), fcntl.LOCK_EX | fcntl.LOCK_NB)  # released


# ------------------------------------------------------------------------------------ a diverged update
@pytest.mark.slow
def test_a_diverging_run_stops_at_its_first_non_finite_loss_with_65(tmp_path, capsys):
    run_dir = tmp_path / "run"
    overrides = ["optim.lr=1e4", "checkpoint.interval_frames=50", "collector.total_frames=400"]
    first = _launch(tmp_path, [ONLINE, *TINY, *overrides, f"hydra.run.dir={run_dir}"])
    assert first.returncode == EXIT_DIVERGED, first.stderr[-3000:]
    assert "Traceback" not in first.stderr and "environment produced" not in first.stderr
    found = re.search(r"Update (\d+) gave a non-finite (loss_\w+|grad_norm_\w+)", first.stderr)
    assert found, first.stderr[-3000:]
    ckpt = run_dir / "checkpoints" / "step_000000000050"  # before the first update (updates start at frame 100)
    assert f"The last checkpoint, {ckpt}, was written before it and loads" in first.stderr
    assert "a lower learning rate" in first.stderr and "gradient clipping" in first.stderr
    assert find_checkpoint(run_dir) == ckpt  # no checkpoint of diverged weights was written
    summary = json.loads((run_dir / "summary.json").read_text())
    assert summary["fault"] == "diverged" and summary["exit_status"] == EXIT_DIVERGED
    # launched again, the checkpoint loads and the run (deterministic) diverges at the same update
    capsys.readouterr()
    with pytest.raises(NonFiniteError, match=rf"Update {found.group(1)} gave a non-finite"):
        _train(run_dir, *overrides)
    assert f"Resumed {ckpt} at 50 frames" in capsys.readouterr().out


def test_the_first_non_finite_update_is_named_whether_checked_at_once_or_every_k():
    def out(actor=1.0, qvalue=2.0):
        return TensorDict({"loss_actor": torch.tensor(actor), "loss_qvalue": torch.tensor(qvalue)})

    at_once = FiniteCheck("cpu", start=7)
    at_once(out())
    with pytest.raises(NonFiniteError, match=r"^Update 9 gave a non-finite loss_qvalue \(inf\): "):
        at_once(out(qvalue=float("inf")))
    flagged = FiniteCheck("cpu", every=5)  # the device path: a flag read every 5 updates
    for o in (out(), out(), out(qvalue=float("nan")), out(actor=float("nan"), qvalue=float("nan"))):
        flagged(o)  # not read yet: no host sync
    with pytest.raises(NonFiniteError, match=r"^Update 3 gave a non-finite loss_qvalue: "):
        flagged(out())
    flagged = FiniteCheck("cpu", every=100, last_checkpoint=lambda: "run/checkpoints/step_000000000050")
    flagged(out(actor=float("-inf")))
    with pytest.raises(NonFiniteError, match=r"Update 1 .* The last checkpoint, run/checkpoints/step_000000000050"):
        flagged.flush()  # what a checkpoint or an evaluation does first


def test_non_finite_rewards_blame_the_actor_when_its_actions_were_non_finite():
    def batch(action, reward):
        return TensorDict(
            {"action": torch.tensor([[0.1], [action]]), ("next", "reward"): torch.tensor([[1.0], [reward]])}, [2]
        )

    check_batch(batch(0.2, 1.0), frames=100)
    with pytest.raises(NonFiniteError, match=r"frame 100 holds non-finite actions: .*environment is not at fault"):
        check_batch(batch(float("nan"), float("nan")), frames=100)
    with pytest.raises(NonFiniteError, match=r"non-finite rewards for finite actions: the environment produced"):
        check_batch(batch(0.2, float("nan")), frames=100)


def test_a_fault_exits_with_its_status_and_message_and_no_traceback(capsys):
    for fault, status in ((NoSpaceError("No space left in 'x': ..."), 74), (NonFiniteError("Update 3 ..."), 65)):
        with pytest.raises(SystemExit) as stop:
            with exit_on_fault():
                raise fault
        assert stop.value.code == status and stop.value.__cause__ is None
        assert capsys.readouterr().err == f"Stopped: {fault}\n"
    assert status != 75  # a requested stop's, which a requeue follows


# ------------------------------------------------------------------------------------ an oversized buffer
@pytest.mark.slow
def test_an_oversized_replay_buffer_is_refused_before_anything_is_written(tmp_path):
    run_dir = tmp_path / "run"
    with pytest.raises(ResourceError, match=r"replay_buffer.size=1000000000000 transitions x \d+ bytes needs") as err:
        _train(run_dir, "replay_buffer.size=1000000000000", "collector.total_frames=1000000000000")
    assert "Lower replay_buffer.size" in str(err.value) and "more than the" in str(err.value)
    assert not run_dir.exists()  # not even the run dir or its lock
    with pytest.raises(ResourceError, match=r"on the disk of replay_buffer.scratch_dir"):
        _train(
            run_dir,
            "replay_buffer.size=1000000000000",
            "replay_buffer.storage=memmap",
            "collector.total_frames=1000000000000",
            f"replay_buffer.scratch_dir={tmp_path}",
        )
    assert not run_dir.exists()


def test_buffer_fits_against_the_cgroup_limit_where_one_is_set(tmp_path):
    meminfo = tmp_path / "meminfo"
    meminfo.write_text("MemTotal: 8000000 kB\nMemAvailable: 4000000 kB\n")
    assert available_memory(tmp_path / "none", meminfo) == (4000000 * 1024, "MemAvailable in /proc/meminfo")
    (tmp_path / "memory.max").write_text("1000000000\n")
    (tmp_path / "memory.current").write_text("400000000\n")
    assert available_memory(tmp_path, meminfo)[0] == 600000000  # limit less usage, below MemAvailable
    (tmp_path / "memory.max").write_text("max\n")  # cgroup v2 without a limit
    assert available_memory(tmp_path, meminfo)[0] == 4000000 * 1024
    assert check_buffer_fits({"size": 1000, "storage": "tensor"}, 600, memory=(600000, "x")) == 600000
    with pytest.raises(ResourceError, match=r"at most 1000 fit"):
        check_buffer_fits({"size": 1001, "storage": "tensor"}, 600, memory=(600000, "x"))
    # a run of 1000 frames fills 1000 transitions of a larger buffer, and touches only their pages
    assert check_buffer_fits({"size": 10**9, "storage": "tensor"}, 600, filled=1000, memory=(600000, "x")) == 600000
    with pytest.raises(
        ResourceError, match=r"size=1000000000 transitions \(of which collector.total_frames fills 1001\)"
    ):
        check_buffer_fits({"size": 10**9, "storage": "tensor"}, 600, filled=1001, memory=(600000, "x"))


# ------------------------------------------------------------------------------------ record appends
def _failing_writes(monkeypatch, partial):
    real = os.write

    def write(fd, data):
        real(fd, data[:partial])  # part of the line reaches the file, then the disk is full
        raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))

    monkeypatch.setattr(os, "write", write)


def test_a_full_disk_during_an_append_leaves_no_torn_line(tmp_path, monkeypatch):
    path = tmp_path / "evaluations.jsonl"
    append_line(path, json.dumps({"return": 1.0, "frames": 100}))
    logger = make_logger("csv", tmp_path, exp_name="logs")
    log_metrics(logger, {"train/loss": 0.5}, step=100)
    before = path.read_bytes(), (tmp_path / "logs" / "scalars" / "train_loss.csv").read_bytes()
    _failing_writes(monkeypatch, partial=7)
    with pytest.raises(NoSpaceError, match=r"No space left in .*a line of evaluations.jsonl"):
        append_line(path, json.dumps({"return": 2.0, "frames": 200}))
    with pytest.raises(NoSpaceError, match=r"a line of train_loss.csv"):
        log_metrics(logger, {"train/loss": 0.25}, step=200)
    monkeypatch.undo()
    assert (path.read_bytes(), (tmp_path / "logs" / "scalars" / "train_loss.csv").read_bytes()) == before
    assert read_scalars(tmp_path / "logs")["train_loss"] == [(100, 0.5)]


def test_make_dataset_writes_nothing_where_the_file_does_not_fit(tmp_path, monkeypatch):
    rows = {"observations": np.zeros((1000, 17)), "actions": np.zeros((1000, 6)), "rewards": np.zeros(1000)}
    rows.update(terminals=np.zeros(1000, bool), timeouts=np.zeros(1000, bool), next_observations=np.zeros((1000, 17)))
    needed = 4 * 1000 * (17 + 6 + 1 + 17) + 2 * 1000  # float32 fields and two bool ones, uncompressed
    monkeypatch.setattr(resources, "free_bytes", lambda path: needed + MARGIN_BYTES - 1)
    with pytest.raises(NoSpaceError, match=r"d.hdf5 \(uncompressed\) needs .*Nothing was written"):
        write_d4rl_hdf5(tmp_path / "d.hdf5", **rows)
    assert list(tmp_path.iterdir()) == []
    monkeypatch.setattr(resources, "free_bytes", lambda path: needed + MARGIN_BYTES)
    assert write_d4rl_hdf5(tmp_path / "d.hdf5", **rows).is_file()


def test_the_update_keeps_the_gradient_norms_that_clipping_computes():
    from torchrl.data import Bounded

    from torchrl_atq.recipes.training.models import make_atq_loss, make_sac_models
    from torchrl_atq.recipes.training.update import SACUpdate

    spec = Bounded(-torch.ones(2), torch.ones(2), (2,))
    actor, qvalue = make_sac_models(3, spec, num_cells=16)
    loss = make_atq_loss(actor, qvalue, estimator="sac", max_level=3, seed=0)
    update = SACUpdate(loss, lr=1e-3, max_grad_norm=1e30)  # a bound no norm reaches: the gradients stay as computed
    batch = TensorDict(
        {"observation": torch.randn(8, 3), "action": spec.rand((8,)), ("next", "observation"): torch.randn(8, 3)}
        | {("next", "reward"): torch.randn(8, 1), ("next", "done"): torch.zeros(8, 1, dtype=torch.bool)}
        | {("next", "terminated"): torch.zeros(8, 1, dtype=torch.bool)},
        [8],
    )
    out = update(batch)
    for key, params in (("grad_norm_actor", update.actor_params), ("grad_norm_critic", update.critic_params)):
        expected = torch.linalg.vector_norm(torch.cat([p.grad.reshape(-1) for p in params if p.grad is not None]))
        torch.testing.assert_close(out[key], expected)
    assert "grad_norm_actor" not in SACUpdate(loss)(batch).keys()  # no clipping, no norm


# ------------------------------------------------------------------------------------ offline
OFFLINE_TINY = [
    "dataset=local_halfcheetah_medium",
    "network.num_cells=32",
    "dataset.num_qvalue_nets=3",
    "dataset.max_level=3",
    "optim.batch_size=32",
    "eval.episodes=1",
    "eval.final_episodes=1",
    "eval.max_steps=30",
    "logger.log_interval_updates=5",
    "progress_bar=false",
    "eval.interval_updates=100",
    "checkpoint.interval_updates=100",
    "num_threads=1",
]


@pytest.mark.slow
def test_offline_runs_stop_at_a_full_disk_and_at_divergence_the_same_way(tmp_path, monkeypatch, capsys):
    n, rng = 1200, np.random.default_rng(0)
    timeouts = np.zeros(n, bool)
    timeouts[99::100] = True
    data = write_d4rl_hdf5(
        tmp_path / "hc.hdf5",
        observations=rng.normal(size=(n, 17)),
        actions=rng.uniform(-1, 1, (n, 6)),
        rewards=rng.normal(size=n),
        terminals=np.zeros(n, bool),
        timeouts=timeouts,
        next_observations=rng.normal(size=(n, 17)),
        metadata={"env_id": "HalfCheetah-v5"},
    )

    def train(run_dir, *overrides):
        args = [f"dataset.path={data}", "optim.num_updates=300", *overrides]
        return _train(run_dir, *args, script=OFFLINE, config="offline", base=OFFLINE_TINY)

    run_dir, real, seen = tmp_path / "run", resources.free_bytes, []

    def free_bytes(path):  # the checkpoint at 100 fits, the next one does not
        if "checkpoints" in str(path):
            seen.append(path)
            return 1000 if len(seen) > 1 else real(path)
        return real(path)

    monkeypatch.setattr(resources, "free_bytes", free_bytes)
    with pytest.raises(NoSpaceError, match=r"the checkpoint at step 200 needs .*step_000000000100, is intact"):
        train(run_dir)
    assert _evals(run_dir, "updates") == [100]  # the evaluation at 200 is cut back with its checkpoint
    summary = json.loads((run_dir / "summary.json").read_text())
    assert summary["fault"] == "no_space" and summary["updates"] == 100
    monkeypatch.undo()
    summary = train(run_dir)  # space is back: the same command finishes the run
    assert summary["finished"] and _evals(run_dir, "updates") == [100, 200, 300]

    lr = ["optim.actor_lr=1e4", "optim.critic_lr=1e4", "optim.alpha_lr=1e4", "checkpoint.interval_updates=1"]
    with pytest.raises(NonFiniteError, match=r"Update (\d+) gave a non-finite loss_") as err:
        train(tmp_path / "diverged", *lr)
    update = int(re.search(r"Update (\d+)", str(err.value)).group(1))
    ckpt = find_checkpoint(tmp_path / "diverged")
    assert read_manifest(ckpt)["step"] == update - 1 and f"The last checkpoint, {ckpt}, was written" in str(err.value)
    capsys.readouterr()
    with pytest.raises(NonFiniteError, match=rf"Update {update} gave"):  # it loads, and diverges again there
        train(tmp_path / "diverged", *lr)
    assert f"Resumed {ckpt} at {update - 1} updates" in capsys.readouterr().out
