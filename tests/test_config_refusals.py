"""Every value the recipes' config checks (``torchrl_atq/recipes/config.py``, and the offline recipe's
own keys in ``torchrl_atq/recipes/offline.py``) is refused when wrong, with a line that names the key,
what it holds and what is accepted; every problem is reported at once, before anything is built.

Each case changes one value of a composed, valid config and calls the check directly (fast); two
cases go through the scripts, as a user meets them.
"""

from __future__ import annotations

import copy
import importlib.util
import math
import os
import subprocess
import sys
from pathlib import Path

import pytest
from conf_dirs import conf_dir
from hydra import compose, initialize_config_dir
from omegaconf import OmegaConf, open_dict

from torchrl_atq.recipes.config import ConfigError, check_online_config
from torchrl_atq.recipes.offline import check_offline_config

ROOT = Path(__file__).resolve().parents[1]

_BASES: dict = {}


def _base(recipe: str, groups: tuple[str, ...]):
    """The composed config of ``recipe`` with the group choices ``groups`` (composed once, copied per case)."""
    key = (recipe, groups)
    if key not in _BASES:
        with initialize_config_dir(config_dir=conf_dir(recipe), version_base="1.3"):
            cfg = compose(recipe, overrides=list(groups))
        OmegaConf.resolve(cfg)  # a case changes one value, not what interpolates it
        _BASES[key] = cfg
    return copy.deepcopy(_BASES[key])


def _refusal_lines(check, cfg) -> list[str]:
    with pytest.raises(ConfigError) as err:
        check(cfg)
    text = str(err.value)
    assert text.startswith("Invalid configuration:\n"), text
    return [line.removeprefix("  - ") for line in text.splitlines()[1:]]


def _set(cfg, changes: dict) -> None:
    with open_dict(cfg):
        for key, value in changes.items():
            OmegaConf.update(cfg, key, value, merge=False)


# (groups, {key: bad value}, the refusal's line, or the parts it must hold in this order)
ONLINE = [
    ((), {"seed": -1}, "seed must be an integer >= 0, got -1."),
    ((), {"seed": 1.5}, "seed must be an integer >= 0, got 1.5."),
    ((), {"restart": "yes"}, "restart must be one of True, False, got 'yes'."),
    (
        (),
        {"restart": True, "resume": "runs/x"},
        "restart=true starts a run over; it cannot be combined with resume='runs/x' (choose one).",
    ),
    ((), {"num_threads": 0}, "num_threads must be an integer >= 1, got 0."),
    ((), {"progress_bar": "off"}, "progress_bar must be one of True, False, got 'off'."),
    ((), {"env.beta": -1.0}, "env.beta must be a finite number >= 0, got -1.0."),
    ((), {"env.max_level": 31}, "env.max_level must be an integer in [1, 30], got 31."),
    ((), {"env.solved_return": "high"}, "env.solved_return must be a finite number, got 'high'."),
    ((), {"env.solved_return": math.inf}, "env.solved_return must be a finite number, got inf."),
    (
        (),
        {"estimator.scramble": "sobol"},
        "estimator.scramble must be one of 'owen', 'lms', 'shift', 'none', got 'sobol'.",
    ),
    ((), {"estimator.level_decay": 0.0}, "estimator.level_decay must be a finite number > 0, got 0.0."),
    (
        (),
        {"loss.actor_critic_call": "fast"},
        "loss.actor_critic_call must be one of 'auto', 'vmap', 'loop', got 'fast'.",
    ),
    ((), {"loss.deactivate_vmap": "no"}, "loss.deactivate_vmap must be one of True, False, got 'no'."),
    (
        (),
        {"loss.actor_critic_dtype": "int8"},
        "loss.actor_critic_dtype must be one of 'auto', None, 'bfloat16', 'float16', 'float32', got 'int8'.",
    ),
    ((), {"loss.actor_chunk_rows": 0}, "loss.actor_chunk_rows must be an integer >= 1, got 0."),
    ((), {"loss.critic_num_cells": 0}, "loss.critic_num_cells must be an integer >= 1, got 0."),
    (("loss=tqc",), {"loss.num_quantiles": 0}, "loss.num_quantiles must be an integer >= 1, got 0."),
    (
        ("loss=tqc",),
        {"loss.top_quantiles_to_drop_per_net": -1},
        "loss.top_quantiles_to_drop_per_net must be an integer >= 0, got -1.",
    ),
    (
        ("loss=crossq",),
        {"loss.batch_renorm_momentum": 1.5},
        "loss.batch_renorm_momentum must be a finite number > 0 and <= 1, got 1.5.",
    ),
    ((), {"collector.total_frames": 0}, "collector.total_frames must be an integer >= 1, got 0."),
    ((), {"collector.frames_per_batch": 0}, "collector.frames_per_batch must be an integer >= 1, got 0."),
    ((), {"collector.init_random_frames": -1}, "collector.init_random_frames must be an integer >= 0, got -1."),
    ((), {"collector.num_workers": 0}, "collector.num_workers must be an integer >= 1, got 0."),
    ((), {"collector.num_workers": 2.5}, "collector.num_workers must be an integer >= 1, got 2.5."),
    ((), {"collector.num_envs": 0}, "collector.num_envs must be an integer >= 1, got 0."),
    (
        (),
        {"collector.num_workers": 3},
        "collector.frames_per_batch=1000 must be a multiple of collector.num_workers x collector.num_envs = 3 "
        "(every env steps as often in a batch).",
    ),
    ((), {"collector.max_episode_steps": 0}, "collector.max_episode_steps must be an integer >= 1, got 0."),
    ((), {"replay_buffer.size": 0}, "replay_buffer.size must be an integer >= 1, got 0."),
    ((), {"replay_buffer.size": "1M"}, "replay_buffer.size must be an integer >= 1, got '1M'."),
    ((), {"optim.weight_decay": -0.1}, "optim.weight_decay must be a finite number >= 0, got -0.1."),
    ((), {"optim.adam_eps": 0.0}, "optim.adam_eps must be a finite number > 0, got 0.0."),
    ((), {"optim.utd_ratio": 0}, "optim.utd_ratio must be a finite number > 0, got 0."),
    ((), {"optim.utd_ratio": math.nan}, "optim.utd_ratio must be a finite number > 0, got nan."),
    ((), {"optim.batch_size": 0}, "optim.batch_size must be an integer >= 1, got 0."),
    ((), {"optim.gamma": 0.0}, "optim.gamma must be a finite number > 0 and <= 1, got 0.0."),
    ((), {"optim.gamma": 1.01}, "optim.gamma must be a finite number > 0 and <= 1, got 1.01."),
    (
        (),
        {"optim.target_update_polyak": 1.0},
        "optim.target_update_polyak must be a finite number >= 0 and < 1, got 1.0.",
    ),
    (
        (),
        {"optim.target_update_polyak": -0.5},
        "optim.target_update_polyak must be a finite number >= 0 and < 1, got -0.5.",
    ),
    ((), {"optim.alpha_init": 0.0}, "optim.alpha_init must be a finite number > 0, got 0.0."),
    ((), {"optim.alpha_lr": -1e-3}, "optim.alpha_lr must be a finite number > 0, got -0.001."),
    ((), {"optim.max_grad_norm": 0}, "optim.max_grad_norm must be a finite number > 0, got 0."),
    ((), {"network.num_cells": 0}, "network.num_cells must be an integer >= 1, got 0."),
    ((), {"network.depth": 0}, "network.depth must be an integer >= 1, got 0."),
    (
        (),
        {"network.activation": "sigmoid"},
        ("network.activation must be one of 'relu', 'tanh', 'elu'", ", got 'sigmoid'."),
    ),
    ((), {"network.num_qvalue_nets": 0}, "network.num_qvalue_nets must be an integer >= 1, got 0."),
    ((), {"network.scale_lb": 0.0}, "network.scale_lb must be a finite number > 0, got 0.0."),
    ((), {"eval.interval_frames": -1}, "eval.interval_frames must be an integer >= 0, got -1."),
    ((), {"eval.episodes": 0}, "eval.episodes must be an integer >= 1, got 0."),
    ((), {"checkpoint.interval_frames": -1}, "checkpoint.interval_frames must be an integer >= 0, got -1."),
    ((), {"checkpoint.keep": 0}, "checkpoint.keep must be an integer >= 1, got 0."),
    ((), {"logger.log_interval_frames": 0}, "logger.log_interval_frames must be an integer >= 1, got 0."),
    ((), {"compile.compile": "yes"}, "compile.compile must be true or false, got 'yes'."),
    ((), {"compile.scope": "graph"}, "compile.scope must be one of 'loss', 'update', got 'graph'."),
    (("estimator=sac",), {"compile.cudagraphs": "no"}, "compile.cudagraphs must be one of True, False, got 'no'."),
    (
        (),
        {"compile.cudagraphs": True, "estimator.base_level": 3},
        ("compile.cudagraphs=true needs fixed tensor shapes, but estimator.kind='atq' draws a different number",),
    ),
    (
        (),
        {"compile.cudagraphs": True, "estimator.kind": "qmc", "estimator.base_level": "adaptive"},
        "compile.cudagraphs=true needs a fixed estimator.base_level (adaptive b changes shapes).",
    ),
    (
        ("loss=crossq", "estimator=sac"),
        {"compile.cudagraphs": True},
        ("compile.cudagraphs=true captures one update, but loss.policy_delay=3 alternates",),
    ),
]

OFFLINE = [
    ((), {"optim.critic_lr": None}, "optim.critic_lr must be a finite number > 0, got None."),
    ((), {"optim.actor_lr": 0.0}, "optim.actor_lr must be a finite number > 0, got 0.0."),
    ((), {"optim.gamma": 2}, "optim.gamma must be a finite number > 0 and <= 1, got 2."),
    ((), {"eval.interval_updates": -1}, "eval.interval_updates must be an integer >= 0, got -1."),
    ((), {"checkpoint.interval_updates": -5}, "checkpoint.interval_updates must be an integer >= 0, got -5."),
    ((), {"checkpoint.keep": 0}, "checkpoint.keep must be an integer >= 1, got 0."),
    ((), {"logger.log_interval_updates": 0}, "logger.log_interval_updates must be an integer >= 1, got 0."),
    ((), {"eval.final_episodes": 0}, "eval.final_episodes must be an integer >= 1, got 0."),
    ((), {"eval.max_steps": 0}, "eval.max_steps must be an integer >= 1, got 0."),
    ((), {"network.scale_lb": -1e-4}, "network.scale_lb must be a finite number > 0, got -0.0001."),
    ((), {"network.activation": "gelu"}, ("network.activation must be one of 'relu'", ", got 'gelu'.")),
    ((), {"dataset.fraction_seed": -1}, "dataset.fraction_seed must be an integer >= 0, got -1."),
    (
        (),
        {"dataset.ref_min_score": 0.0, "dataset.ref_max_score": None},
        "dataset.ref_min_score and dataset.ref_max_score must be set together (or both null).",
    ),
    (
        (),
        {"dataset.ref_min_score": "low", "dataset.ref_max_score": 1.0},
        "dataset.ref_min_score must be a finite number, got 'low'.",
    ),
    (
        (),
        {"dataset.ref_min_score": 5.0, "dataset.ref_max_score": 5.0},
        "dataset.ref_max_score (5.0) must be larger than dataset.ref_min_score (5.0).",
    ),
    (("algo=cql",), {"algo.min_q_weight": -1.0}, "algo.min_q_weight must be a finite number >= 0, got -1.0."),
    (("algo=cql",), {"algo.lagrange_thresh": math.nan}, "algo.lagrange_thresh must be a finite number, got nan."),
    (("algo=iql",), {"algo.num_qvalue_nets": 0}, "algo.num_qvalue_nets must be an integer >= 1, got 0."),
    (
        (),
        {"eval.interval_updates": 0},
        "scheduler.feed='eval' needs evaluations during training: set eval.interval_updates > 0 "
        "(or scheduler.feed='dataset', or a fixed estimator.base_level).",
    ),
]


def _case_id(case) -> str:
    groups, changes, _ = case
    return " ".join([*groups, *(f"{k}={v!r}" for k, v in changes.items())])


def _check_refused(recipe, check, groups, changes, expected):
    cfg = _base(recipe, groups)
    check(cfg)  # the config without the change is valid: the refusal below is the change's
    _set(cfg, changes)
    lines = _refusal_lines(check, cfg)
    assert len(lines) == 1, lines  # exactly the one problem made, nothing else
    if isinstance(expected, str):
        assert lines[0] == expected
    else:
        pos = 0
        for part in expected:
            pos = lines[0].find(part, pos)
            assert pos >= 0, (part, lines[0])


@pytest.mark.parametrize("groups, changes, expected", ONLINE, ids=map(_case_id, ONLINE))
def test_online_bad_value_is_refused_with_its_message(groups, changes, expected):
    _check_refused("online", check_online_config, groups, changes, expected)


@pytest.mark.parametrize("groups, changes, expected", OFFLINE, ids=map(_case_id, OFFLINE))
def test_offline_bad_value_is_refused_with_its_message(groups, changes, expected):
    _check_refused("offline", check_offline_config, groups, changes, expected)


def test_cudagraphs_off_a_cuda_device_is_refused():
    cfg = _base("online", ("estimator=sac",))
    _set(cfg, {"compile.cudagraphs": True, "device": "cpu"})
    assert _refusal_lines(check_online_config, cfg) == ["compile.cudagraphs=true needs a CUDA device."]


def test_every_bad_value_is_reported_at_once():
    """The refusals do not stop at the first: one message, one line per wrong key, in the check's order."""
    cfg = _base("online", ())
    bad = {"checkpoint.keep": 0, "optim.gamma": 1.5, "optim.utd_ratio": -1, "replay_buffer.size": 0}
    _set(cfg, bad)
    lines = _refusal_lines(check_online_config, cfg)
    assert [line.split(" ", 1)[0] for line in lines] == [
        "replay_buffer.size",
        "optim.utd_ratio",
        "optim.gamma",
        "checkpoint.keep",
    ]


def _env():
    env = {k: v for k, v in os.environ.items() if k != "PYTHONPATH"}
    env.update(HYDRA_FULL_ERROR="1", PYTHONWARNINGS="ignore", OMP_NUM_THREADS="1")
    return env


@pytest.mark.slow
def test_the_online_script_refuses_bad_values_before_it_writes_anything(tmp_path):
    run_dir = tmp_path / "run"
    bad = ["checkpoint.keep=0", "optim.gamma=1.5", "network.activation=sigmoid", "collector.num_workers=0"]
    proc = subprocess.run(
        [sys.executable, str(ROOT / "sota_scripts" / "atq_sac_online.py"), *bad, f"hydra.run.dir={run_dir}"],
        capture_output=True,
        text=True,
        env=_env(),
        cwd=tmp_path,
        timeout=300,
    )
    out = proc.stdout + proc.stderr
    assert proc.returncode != 0
    for line in (
        "collector.num_workers must be an integer >= 1, got 0.",
        "optim.gamma must be a finite number > 0 and <= 1, got 1.5.",
        "network.activation must be one of 'relu'",
        "checkpoint.keep must be an integer >= 1, got 0.",
    ):
        assert line in out, out[-3000:]
    written = sorted(p.name for p in run_dir.iterdir()) if run_dir.exists() else []
    assert not set(written) & {"config.yaml", "checkpoints", "logs", "evaluations.jsonl", "summary.json"}, written


def test_the_offline_train_refuses_bad_values_before_it_writes_anything(tmp_path):
    spec = importlib.util.spec_from_file_location("atq_sac_offline", ROOT / "sota_scripts" / "atq_sac_offline.py")
    offline = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(offline)
    with initialize_config_dir(config_dir=conf_dir("offline"), version_base="1.3"):
        cfg = compose("offline", overrides=["optim.target_update_polyak=1", "checkpoint.keep=0"])
    with pytest.raises(ConfigError) as err:
        offline.train(cfg, tmp_path / "run")
    assert "optim.target_update_polyak must be a finite number >= 0 and < 1, got 1." in str(err.value)
    assert "checkpoint.keep must be an integer >= 1, got 0." in str(err.value)
    assert not (tmp_path / "run").exists()
