"""recipes.trained_models: the loss and actor of a real online-recipe run (tests/online_run.py), rebuilt
from the checkpoint's settings, and the errors for checkpoints that cannot be rebuilt."""

from __future__ import annotations

import json
import shutil

import pytest
import torch

from torchrl_atq.recipes.run.checkpoint import Checkpointer, CheckpointError
from torchrl_atq.recipes.trained_models import MODEL_SETTINGS, load_actor, load_loss, read_recipe_checkpoint

pytestmark = pytest.mark.slow


def _latest(run):
    return run / "checkpoints" / "step_000000000300"


def test_load_loss_restores_every_saved_tensor(online_sac_run):
    loss, ckpt = load_loss(online_sac_run)
    assert ckpt.path == _latest(online_sac_run) and ckpt.step == 300 and ckpt.run_dir == online_sac_run
    assert ckpt.env_id == "InvertedPendulum-v5" and ckpt.counters["frames"] == 300
    assert loss.estimator == "sac" and loss.num_qvalue_nets == 2
    saved = torch.load(ckpt.path / "state.pt", weights_only=True)["loss"]
    mine = loss.state_dict()
    assert mine.keys() == saved.keys()
    tensors = [k for k, v in saved.items() if isinstance(v, torch.Tensor)]
    assert len(tensors) > 10 and all(torch.equal(mine[k], saved[k]) for k in tensors)
    # an earlier checkpoint of the same run has other weights
    early, info = load_loss(online_sac_run / "checkpoints" / "step_000000000100")
    assert info.step == 100 and not torch.equal(early.log_alpha, loss.log_alpha)


def test_load_actor_is_the_losss_trained_actor(online_sac_run):
    actor, ckpt = load_actor(online_sac_run / "checkpoints")
    saved = torch.load(ckpt.path / "state.pt", weights_only=True)["loss"]
    state = actor.state_dict()
    # the actor module's parameters are the loss's actor_network_params
    weights = [k for k in saved if k.startswith("actor_network_params.")]
    assert weights and all(torch.equal(state[k.split(".", 1)[1]], saved[k]) for k in weights)


def test_checkpoints_that_cannot_be_rebuilt(online_sac_run, tmp_path):
    run = tmp_path / "run"
    shutil.copytree(online_sac_run, run)
    manifest_path = _latest(run) / "manifest.json"
    manifest = json.loads(manifest_path.read_text())

    def with_settings(**changes):
        m = json.loads(json.dumps(manifest))
        m["metadata"].update(changes)
        manifest_path.write_text(json.dumps(m))

    with_settings(**{"network.num_cells": 32})
    with pytest.raises(CheckpointError, match=r"the saved state of 'loss' does not fit this run's ATQSACLoss"):
        load_loss(run)
    with_settings(obs_dim=5)
    with pytest.raises(CheckpointError, match=r"the run had obs_dim=5, InvertedPendulum-v5 has 4 here"):
        load_loss(run)
    with_settings()
    state = _latest(run) / "state.pt"
    data = bytearray(state.read_bytes())
    data[100:200] = b"\0" * 100
    state.write_bytes(bytes(data))
    with pytest.raises(CheckpointError, match=r"state\.pt' is corrupt"):
        load_loss(run)
    # a checkpoint that records too little to rebuild its models (not a recipe's)
    Checkpointer(tmp_path / "other" / "checkpoints", metadata={"env.name": "InvertedPendulum-v5"}).save(
        1, {"net": torch.nn.Linear(1, 1)}
    )
    with pytest.raises(CheckpointError, match=r"does not record \['seed', 'network.num_cells'"):
        read_recipe_checkpoint(tmp_path / "other")
    assert MODEL_SETTINGS[0] == "env.name"
    with pytest.raises(CheckpointError, match="does not exist"):
        load_actor(tmp_path / "nothing")
