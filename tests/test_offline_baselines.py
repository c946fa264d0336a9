"""The offline baselines (algo=cql|iql|bc: TorchRL's CQLLoss, IQLLoss, BCLoss) through the offline
recipe: configs, refusals, short real runs on a HalfCheetah-v5 file made here, exact resume."""

from __future__ import annotations

import importlib.util
import json
from pathlib import Path

import numpy as np
import pytest
import torch
from conf_dirs import OFFLINE_CONF
from hydra import compose, initialize_config_dir
from hydra.errors import MissingConfigException
from tensordict import TensorDict
from torchrl.objectives import BCLoss, CQLLoss, IQLLoss, TD3BCLoss

from torchrl_atq import ATQCQLLoss, ATQEDACLoss
from torchrl_atq.objectives import AWACLoss
from torchrl_atq.recipes.config import ConfigError
from torchrl_atq.recipes.data.rollouts import collect_episodes, episodes_to_rows
from torchrl_atq.recipes.data.writers import write_d4rl_hdf5
from torchrl_atq.recipes.factories import make_loss_module, make_models, make_scheduler, make_update
from torchrl_atq.recipes.run.logging import read_scalars

ROOT = Path(__file__).resolve().parents[1]
CONF = str(OFFLINE_CONF)

pytestmark = pytest.mark.slow


def _load_script(name):
    spec = importlib.util.spec_from_file_location(f"{name}_baselines", ROOT / "sota_scripts" / f"{name}.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


offline = _load_script("atq_sac_offline")

TINY = [
    "dataset=local_halfcheetah_medium",
    "network.num_cells=32",
    "network.depth=2",
    "dataset.num_qvalue_nets=3",
    "dataset.max_level=3",
    "optim.batch_size=64",
    "eval.episodes=1",
    "eval.final_episodes=1",
    "eval.max_steps=30",
    "logger.log_interval_updates=10",
    "progress_bar=false",
    "checkpoint.interval_updates=0",
]
#: per baseline, an output that must fall as it trains on a fixed dataset: CQL's conservative penalty
#: (the critics learn to rank the dataset's actions above sampled ones), IQL's advantage-weighted actor
#: NLL (weights exp(3 (Q - V)) stay near 1 while Q and V are small: close to BC), BC's NLL
TRAINED_TERM = {"cql": "loss_cql", "iql": "loss_actor", "bc": "loss_bc", "awac": "loss_actor", "td3_bc": "loss_actor"}
#: EDAC's ensemble-gradient diversity, which its critics' loss minimizes (eta = 1); TD3+BC's actor loss
#: (-lambda Q + BC, lambda = alpha / mean|Q|: it falls as the critics rank the actor's actions; its BC
#: term rises meanwhile, as the Q term pulls the actor off the data)
TRAINED_TERM["edac"] = "ensemble_diversity"


def _cfg(*overrides):
    with initialize_config_dir(config_dir=CONF, version_base="1.3"):
        return compose(config_name="offline", overrides=list(overrides))


@pytest.fixture(scope="module")
def cheetah_file(tmp_path_factory):
    """A HalfCheetah-v5 file of 2000 transitions from a fixed noisy policy: actions near
    0.6 tanh(obs[:6]), not uniform. (On uniform-random actions CQL's penalty, logsumexp over sampled
    actions minus Q on the data's, is at its minimum from the start: data and samples coincide.)"""
    rng = np.random.default_rng(3)

    def act(obs):
        return np.clip(0.6 * np.tanh(obs[:, :6]) + 0.1 * rng.standard_normal((len(obs), 6)), -1.0, 1.0)

    episodes = collect_episodes("HalfCheetah-v5", 2000, seed=3, act_fn=act)
    path = tmp_path_factory.mktemp("data") / "hc-scripted.hdf5"
    refs = {"env_id": "HalfCheetah-v5", "ref_min_score": -280.178953, "ref_max_score": 12135.0}
    write_d4rl_hdf5(path, metadata=refs, **episodes_to_rows(episodes))
    return path


def test_algo_group_composes_with_the_published_settings():
    cql = _cfg("algo=cql")
    assert cql.estimator.kind == "sac" and cql.algo.min_q_weight == 10.0 and cql.algo.num_random == 10
    assert cql.optim.actor_lr == 3e-5 and cql.optim.critic_lr == 3e-4  # CORL's policy_lr / qf_lr
    assert cql.algo.deterministic_backup and not cql.algo.with_lagrange
    iql = _cfg("algo=iql")
    assert (iql.algo.temperature, iql.algo.expectile, iql.algo.num_qvalue_nets) == (3.0, 0.7, 2)
    assert _cfg("algo=bc").algo.name == "bc"
    assert _cfg().algo.name == "atq" and _cfg().estimator.kind == "atq"  # the default: the paper's method
    assert _cfg("algo=sac_n").estimator.kind == "sac"


def test_bad_algo_settings_are_refused_with_what_is_accepted(tmp_path):
    with pytest.raises(ConfigError) as err:
        offline.train(_cfg("algo=cql", "algo.num_random=0", "algo.temperature=-1"), tmp_path)
    msg = str(err.value)
    assert "algo.num_random must be an integer >= 1" in msg and "algo.temperature must be a finite number > 0" in msg
    with pytest.raises(ConfigError) as err:
        offline.train(_cfg("algo=iql", "estimator=atq", "algo.expectile=1.0"), tmp_path)
    msg = str(err.value)
    assert "algo=iql trains its own actor term (IQL: " in msg and "estimator.kind must be 'sac'" in msg
    assert "The ATQ actor term is offered for atq, sac_n, cql, edac (e.g. algo=cql estimator=atq)." in msg
    assert "algo.expectile must be a finite number > 0 and < 1, got 1.0" in msg
    with pytest.raises(
        ConfigError,
        match="algo.name must be one of 'atq', 'sac_n', 'cql', 'iql', 'bc', 'edac', 'awac', 'td3_bc', 'dt', got 'td3'",
    ):
        offline.train(_cfg("algo.name=td3"), tmp_path)
    with pytest.raises(ConfigError, match="algo=td3 is an algorithm of the online recipe"):
        offline.train(_cfg("algo.name=td3"), tmp_path)  # an online algorithm's name: the check names its recipe
    with pytest.raises(MissingConfigException, match="Could not find 'algo/td3'") as err:
        _cfg("algo=td3")  # the online algorithms' files are in conf/online/algo/, not in this recipe's dir
    assert "Available options in 'algo':\n\tatq\n" in str(err.value) and "\tppo" not in str(err.value)


@pytest.mark.parametrize(
    "algo, loss_class, groups",
    [
        ("cql", CQLLoss, ["actor", "critic", "alpha"]),
        ("iql", IQLLoss, ["actor", "critic", "value"]),
        ("bc", BCLoss, ["actor"]),
        ("cql estimator=atq", ATQCQLLoss, ["actor", "critic", "alpha"]),  # CQL with the ATQ actor term
        ("edac", ATQEDACLoss, ["actor", "critic", "alpha"]),  # estimator=sac: exactly EDACLoss
        ("edac estimator=atq", ATQEDACLoss, ["actor", "critic", "alpha"]),
        ("awac", AWACLoss, ["actor", "critic"]),  # no temperature: AWAC has no entropy term
        ("td3_bc", TD3BCLoss, ["actor", "critic"]),
    ],
)
def test_the_loss_is_torchrls_and_the_update_steps_what_it_has(algo, loss_class, groups):
    """TorchRL's own loss object; the one update step optimizes exactly its parameter groups."""
    from torchrl.data import Bounded

    cfg = _cfg(*(f"algo={algo}".split()), *TINY[1:])
    specs = {"obs_dim": 17, "action_dim": 6, "action_spec": Bounded(-torch.ones(6), torch.ones(6), (6,))}
    actor, qvalue = make_models(cfg, specs)
    loss = make_loss_module(cfg, actor, qvalue, specs=specs)
    assert type(loss) is loss_class
    update = make_update(cfg, loss)
    assert [g["name"] for g in update.optimizer.param_groups] == groups
    assert update.optimizer.param_groups[0]["lr"] == cfg.optim.actor_lr
    assert (update.target_updater is None) == (algo == "bc")  # BC has no target networks
    assert (make_scheduler(cfg, loss) is not None) == ("estimator=atq" in algo)  # eq. 11 drives the ATQ term
    if algo.startswith("edac"):
        assert loss.eta == cfg.algo.eta == 1.0 and loss.num_qvalue_nets == cfg.network.num_qvalue_nets
        assert loss.estimator == ("atq" if "atq" in algo else "sac")
    if algo == "td3_bc":  # TD3's delayed actor and targets, TorchRL's loss with the paper's alpha
        assert (update.policy_delay, update.delayed_target_update, loss.alpha) == (2, True, 2.5)
    if algo == "awac":
        assert loss.awac_lambda == pytest.approx(1 / 3, abs=1e-4) and loss.exp_adv_max == 100.0
        assert type(actor.get_dist(TensorDict({"observation": torch.zeros(17)}, [])).base_dist).__name__ == "Normal"
        # CORL's actor: one log-std per action, clamped to [-20, 2] on both sides
        (log_std,) = [p for n, p in actor.named_parameters() if n.endswith("state_independent_scale")]
        with torch.no_grad():
            log_std.copy_(torch.tensor([-30.0, -20.0, 0.0, 1.5, 2.0, 5.0]))
        scale = actor.get_dist(TensorDict({"observation": torch.zeros(17)}, [])).base_dist.scale
        expected = torch.tensor([-20.0, -20.0, 0.0, 1.5, 2.0, 2.0]).exp()
        torch.testing.assert_close(scale, expected)


def test_atq_cql_resolves_the_recipes_actor_critic_dtype_like_atq():
    """``loss.actor_critic_dtype=auto`` means the same for ATQ-CQL as for ATQ on the SAC-N backbone."""
    from torchrl.data import Bounded

    from torchrl_atq.recipes.training.models import resolve_actor_critic_dtype

    specs = {"obs_dim": 17, "action_dim": 6, "action_spec": Bounded(-torch.ones(6), torch.ones(6), (6,))}
    losses = {}
    for algo in ("cql", "atq"):
        cfg = _cfg(f"algo={algo}", "estimator=atq", "loss.actor_critic_dtype=auto", *TINY[1:])
        losses[algo] = make_loss_module(cfg, *make_models(cfg, specs), specs=specs)
    assert type(losses["cql"]) is ATQCQLLoss
    want = resolve_actor_critic_dtype("auto", "cpu")
    assert (
        losses["cql"].actor_critic_dtype
        == losses["atq"].actor_critic_dtype
        == (None if want is None else getattr(torch, want))
    )
    assert losses["cql"].sampler.max_level == losses["atq"].sampler.max_level == 3


@pytest.mark.parametrize("algo", ["cql", "iql", "bc", "cql-atq", "edac", "edac-atq", "awac", "td3_bc"])
def test_baseline_trains_and_resumes_exactly(tmp_path, cheetah_file, algo):
    name, _, estimator = algo.partition("-")  # cql-atq: algo=cql estimator=atq (ATQCQLLoss)
    overrides = [f"algo={name}", *([f"estimator={estimator}"] if estimator else []), *TINY]
    overrides += [f"dataset.path={cheetah_file}", "eval.interval_updates=150"]
    straight = offline.train(_cfg(*overrides, "optim.num_updates=300"), tmp_path / "straight")
    assert straight["finished"] and straight["updates"] == 300 and straight["algo"] == algo
    if estimator:  # the shared points of the ATQ actor term: between 2^0 and 2^M (M = 3 here) per update
        assert 1.0 <= straight["mean_points_per_update"] <= 8.0
    elif name == "edac":  # EDAC's loss is the SAC family's: SAC's one-sample draw per update
        assert straight["mean_points_per_update"] == 1.0
    else:
        assert straight["mean_points_per_update"] is None  # no QMC point sets outside the SAC-N family
    assert np.isfinite(straight["final_normalized_score"])
    scalars = read_scalars(tmp_path / "straight" / "logs")
    term = [v for _, v in scalars[f"train_{TRAINED_TERM[name]}"]]
    assert len(term) == 30 and all(np.isfinite(term))
    assert np.mean(term[-10:]) < np.mean(term[:10]), term  # what the algorithm minimizes goes down
    # 150 updates, then a resume to 300: the same evaluations and networks as the straight run
    first = offline.train(_cfg(*overrides, "optim.num_updates=150"), tmp_path / "resumed")
    assert first["updates"] == 150
    resumed = offline.train(_cfg(*overrides, "optim.num_updates=300", f"resume={tmp_path / 'resumed'}"), tmp_path)
    assert resumed["updates"] == 300 and resumed["final_return"] == straight["final_return"]

    def evals(run):
        return [json.loads(line) for line in (run / "evaluations.jsonl").read_text().splitlines()]

    assert evals(tmp_path / "resumed") == evals(tmp_path / "straight")
    a = torch.load(tmp_path / "straight" / "checkpoints" / "step_000000000300" / "state.pt", weights_only=True)
    b = torch.load(tmp_path / "resumed" / "checkpoints" / "step_000000000300" / "state.pt", weights_only=True)
    tensors = [k for k, v in a["loss"].items() if isinstance(v, torch.Tensor)]
    assert tensors and all(torch.equal(a["loss"][k], b["loss"][k]) for k in tensors)
