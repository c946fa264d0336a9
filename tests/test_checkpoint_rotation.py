"""What docs/online.md says of the checkpoints a run keeps and of the records ``restart=true`` moves:

* a run keeps ``checkpoint.keep`` checkpoints and writes the next one beside them before it deletes
  the oldest (the order itself, seen at the moment of the deletion, and a save that fails midway);
* a run dir whose latest checkpoint is corrupt is refused with a message naming ``restart=true`` and,
  where one exists, ``resume=<older checkpoint>``;
* the study tools skip the records moved to ``<run dir>/.restarted/``.
"""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import pytest
import torch
from omegaconf import OmegaConf

from torchrl_atq.recipes.run import checkpoint as checkpoint_module
from torchrl_atq.recipes.run.checkpoint import Checkpointer, CheckpointError, find_checkpoint, read_manifest
from torchrl_atq.recipes.run.relaunch import LOCK_FILE, RESTARTED_DIR, RunDirError, move_records_aside, plan_launch
from torchrl_atq.recipes.run.run_context import RunContext
from torchrl_atq.recipes.run.run_state import RunState


def _complete(root: Path) -> list[str]:
    """The checkpoints under ``root`` that load: a readable manifest and a state file of its checksum."""
    out = []
    for d in sorted(root.glob("step_*")):
        try:
            Checkpointer(root).load(d, {"net": torch.nn.Linear(1, 1)}, restore_rng=False)
        except CheckpointError:
            continue
        out.append(d.name)
    return out


def test_the_next_checkpoint_is_complete_and_latest_before_the_oldest_is_deleted(tmp_path, monkeypatch):
    root = tmp_path / "checkpoints"
    ckpt = Checkpointer(root, keep=2)
    seen = []
    real_rmtree = shutil.rmtree

    def rmtree(path, *args, **kwargs):
        path = Path(path)
        if path.name.startswith("step_"):  # a deletion of a kept checkpoint: what is on the disk now
            seen.append((path.name, _complete(root), (root / "latest").read_text()))
        real_rmtree(path, *args, **kwargs)

    monkeypatch.setattr(checkpoint_module.shutil, "rmtree", rmtree)
    net = torch.nn.Linear(1, 1)
    for step in (10, 20, 30, 40):
        ckpt.save(step, {"net": net})
    names = [f"step_{s:012d}" for s in (10, 20, 30, 40)]
    assert (
        seen
        == [
            (names[0], names[0:3], names[2]),  # step 30 written, flushed and latest while 10 and 20 still exist
            (names[1], names[1:4], names[3]),
        ]
    )
    assert _complete(root) == names[2:]


def test_a_save_that_fails_midway_leaves_the_kept_checkpoints_and_latest(tmp_path, monkeypatch):
    root = tmp_path / "checkpoints"
    ckpt = Checkpointer(root, keep=2)
    net = torch.nn.Linear(1, 1)
    for step in (10, 20):
        ckpt.save(step, {"net": net})
    real_save = torch.save

    def full_disk(obj, path, *args, **kwargs):
        real_save(obj, path, *args, **kwargs)
        raise OSError(28, "No space left on device")

    monkeypatch.setattr(checkpoint_module.torch, "save", full_disk)
    with pytest.raises((OSError, CheckpointError)):
        ckpt.save(30, {"net": net})
    monkeypatch.undo()
    assert _complete(root) == ["step_000000000010", "step_000000000020"]
    assert find_checkpoint(root).name == "step_000000000020"


# ------------------------------------------------------------------------------------ corrupt latest
def _run_with_checkpoints(run_dir: Path, steps) -> list[Path]:
    """A run dir with the records of a run and a checkpoint (objects and run state) at each step."""
    run_dir.mkdir(parents=True)
    (run_dir / "config.yaml").write_text("seed: 0\n")
    (run_dir / "evaluations.jsonl").write_text("")
    ckpt = Checkpointer(run_dir / "checkpoints", keep=len(steps))
    paths = []
    for step in steps:
        state = RunState(unit="updates", updates=step)
        paths.append(state.save(ckpt, {"net": torch.nn.Linear(1, 1)}))
    return paths


def _launch_again(run_dir: Path):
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
    run = RunContext(cfg, run_dir, unit="updates")
    try:
        run.restore({"net": torch.nn.Linear(1, 1)}, metadata={}, total=100, total_key="optim.num_updates")
    finally:
        run.release()


def _snapshot(run_dir: Path) -> dict:
    """Every file of the run's records with its bytes (not the lock a launch holds while it runs)."""
    return {
        str(p.relative_to(run_dir)): p.read_bytes()
        for p in sorted(run_dir.rglob("*"))
        if p.is_file() and p.name != LOCK_FILE
    }


@pytest.mark.parametrize("damage", ["state.pt truncated", "manifest.json unreadable"])
def test_a_corrupt_latest_checkpoint_is_refused_naming_restart_and_the_older_checkpoint(tmp_path, damage):
    run_dir = tmp_path / "run"
    older, latest = _run_with_checkpoints(run_dir, (10, 20))
    if damage == "state.pt truncated":
        (latest / "state.pt").write_bytes((latest / "state.pt").read_bytes()[:50])
    else:
        (latest / "manifest.json").write_text('{"format": ')
    before = _snapshot(run_dir)
    with pytest.raises(RunDirError) as err:
        _launch_again(run_dir)
    message = str(err.value)
    assert "restart=true" in message
    assert f"resume={older}" in message  # the checkpoint that still loads, to continue from it
    assert f"resume={latest}" not in message
    assert _snapshot(run_dir) == before  # nothing written
    read_manifest(older)  # the named one is usable


def test_a_corrupt_only_checkpoint_is_refused_naming_restart_alone(tmp_path):
    run_dir = tmp_path / "run"
    (only,) = _run_with_checkpoints(run_dir, (10,))
    (only / "state.pt").write_bytes(b"")
    with pytest.raises(RunDirError) as err:
        _launch_again(run_dir)
    assert "restart=true" in str(err.value) and "resume=" not in str(err.value)


# ------------------------------------------------------------------------------------ study tools
def test_the_study_tools_skip_the_records_moved_to_restarted(online_sac_run, tmp_path):
    """A sweep with one job launched with restart=true: its old records (unfinished: the final
    checkpoint gone) lie under <run>/.restarted/<time>/, its new run is finished. The study tools see
    the new run only: no second run to aggregate or copy, no command to resume the old one."""
    from torchrl_atq.analysis import study
    from torchrl_atq.analysis.curves import load_runs

    sweep = tmp_path / "sweep"
    job = sweep / "job0"
    shutil.copytree(online_sac_run, job)
    shutil.rmtree(sorted((job / "checkpoints").glob("step_*"))[-1])  # the old run: unfinished
    (job / "checkpoints" / "latest").unlink()
    summary = json.loads((job / "summary.json").read_text())
    (job / "summary.json").write_text(json.dumps({**summary, "finished": False}))
    moved = move_records_aside(job)
    assert moved is not None and moved.parent == job / RESTARTED_DIR and (moved / "config.yaml").is_file()
    for name in ("config.yaml", "evaluations.jsonl", "summary.json", "logs", "checkpoints"):  # the new run
        src = online_sac_run / name
        (shutil.copytree if src.is_dir() else shutil.copy2)(src, job / name)
    assert plan_launch(job).kind == "continue" and study.resume_commands(sweep) == []

    assert study.find_runs([sweep]) == [job]
    assert len(load_runs([sweep])) == 1
    copied = study.save_records(sweep, tmp_path / "records")
    assert copied == [tmp_path / "records" / "sweep" / "job0"]
    assert not list((tmp_path / "records").rglob(RESTARTED_DIR))
