"""Offline ATQ (or plain SAC-N) on a D4RL-format / Minari dataset, configured with Hydra.

    python sota_scripts/atq_sac_offline.py                                  # halfcheetah-medium, ATQ, M=8
    python sota_scripts/atq_sac_offline.py estimator=sac                    # SAC-N through the same code
    python sota_scripts/atq_sac_offline.py dataset=local_halfcheetah_medium dataset.fraction=0.1
    python sota_scripts/atq_sac_offline.py resume=runs/offline/.../seed0/2026...   # continue a run

One run, top to bottom: dataset -> TensorDictReplayBuffer -> SAC-N actor and N critics ->
ATQSACLoss (estimator=sac is exactly TorchRL's SACLoss with N critics, min over the ensemble) ->
gradient steps; every ``eval.interval_updates`` deterministic rollouts in the matching Gymnasium
env give the return, its D4RL-normalized score and (``scheduler.feed=eval``) the base level of
eq. 11. Checkpoints every ``checkpoint.interval_updates``, at the end and on SIGTERM / Ctrl-C
(exit status 75); a resumed run ends at exactly ``optim.num_updates`` with the same counters,
evaluation history and networks as an uninterrupted one.
Writes ``<run dir>/logs`` (TorchRL logger), ``evaluations.jsonl`` and ``summary.json``.
"""
from __future__ import annotations

import json
import sys
import time
from pathlib import Path

import hydra
import torch
from omegaconf import DictConfig, OmegaConf

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

from torchrl.objectives import SoftUpdate  # noqa: E402

from torchrl_atq import BaseLevelScheduler  # noqa: E402
from torchrl_atq.recipes.checkpoint import (  # noqa: E402
    CheckpointError,
    Checkpointer,
    GracefulInterrupt,
    find_checkpoint,
)
from torchrl_atq.recipes.config import ADAPTIVE, resolve_device, resume_metadata  # noqa: E402
from torchrl_atq.recipes.envs import env_specs, make_env  # noqa: E402
from torchrl_atq.recipes.evaluation import evaluate  # noqa: E402
from torchrl_atq.recipes.logging import ProgressBar, log_metrics, make_logger, truncate_csv_logs  # noqa: E402
from torchrl_atq.recipes.models import make_atq_loss, make_sac_models  # noqa: E402
from torchrl_atq.recipes.offline import check_offline_config, dataset_from_config  # noqa: E402
from torchrl_atq.recipes.replay import make_replay_buffer  # noqa: E402
from torchrl_atq.recipes.scores import normalized_score, reference_scores  # noqa: E402


class _History:
    """Evaluation rows and running totals; checkpointed so a resumed run loses nothing."""

    def __init__(self) -> None:
        self.evaluations: list[dict] = []
        self.total_points = 0.0

    def state_dict(self) -> dict:
        return {"evaluations": json.dumps(self.evaluations), "total_points": self.total_points}

    def load_state_dict(self, state: dict) -> None:
        self.evaluations = json.loads(state["evaluations"])
        self.total_points = float(state["total_points"])


def run(cfg: DictConfig, run_dir: Path) -> dict:
    check_offline_config(cfg)
    device = resolve_device(cfg.device)
    run_dir.mkdir(parents=True, exist_ok=True)
    if not (run_dir / "config.yaml").exists():  # read by sota_scripts/plot.py
        (run_dir / "config.yaml").write_text(OmegaConf.to_yaml(cfg, resolve=True))
    if cfg.num_threads is not None and device.type == "cpu":
        torch.set_num_threads(int(cfg.num_threads))
    torch.manual_seed(cfg.seed)

    # ---- environment (evaluation only) and dataset
    eval_env = make_env(cfg.env.name, seed=cfg.seed + 10_000, device=device)
    specs = env_specs(eval_env)
    dataset = dataset_from_config(cfg.dataset, seed=cfg.seed, obs_dim=specs["obs_dim"],
                                  action_dim=specs["action_dim"], env_id=cfg.env.name)
    ref_min, ref_max, ref_origin = reference_scores(
        *(cfg.dataset.get(k) for k in ("name", "dataset_id", "path")), dataset.name, metadata=dataset.metadata,
        ref_min_score=cfg.dataset.ref_min_score, ref_max_score=cfg.dataset.ref_max_score)
    replay_buffer = make_replay_buffer(dataset, cfg.optim.batch_size, device=device)

    # ---- SAC-N: actor, N critics, the ATQ loss, target networks, optimizers
    actor, qvalue = make_sac_models(specs["obs_dim"], specs["action_spec"], num_cells=cfg.network.num_cells,
                                    depth=cfg.network.depth, activation=cfg.network.activation,
                                    scale_lb=cfg.network.scale_lb, device=device)
    est = cfg.estimator
    adaptive = est.base_level == ADAPTIVE
    loss = make_atq_loss(actor, qvalue, estimator=est.kind, max_level=est.max_level,
                         base_level=None if adaptive else int(est.base_level), scramble=est.scramble,
                         level_decay=est.level_decay, num_qvalue_nets=cfg.network.num_qvalue_nets,
                         alpha_init=cfg.optim.alpha_init, gamma=cfg.optim.gamma, seed=cfg.seed,
                         deactivate_vmap=cfg.loss.deactivate_vmap, actor_critic_call=cfg.loss.actor_critic_call,
                         device=device)
    scheduler = BaseLevelScheduler(loss, beta=est.beta, return_reference=est.return_reference) if adaptive else None
    if scheduler is not None and cfg.scheduler.feed == "dataset":
        scheduler.observe(float(dataset.episode_returns().mean()))
    target_updater = SoftUpdate(loss, eps=cfg.optim.target_update_polyak)
    optimizers = {
        "optim_actor": torch.optim.Adam(loss.actor_network_params.flatten_keys().values(), lr=cfg.optim.actor_lr),
        "optim_critic": torch.optim.Adam(loss.qvalue_network_params.flatten_keys().values(), lr=cfg.optim.critic_lr),
        "optim_alpha": torch.optim.Adam([loss.log_alpha], lr=cfg.optim.alpha_lr),
    }
    history = _History()

    # ---- checkpoints, logger; resume
    # a resumed run must share every setting except those of RESUMABLE_CHANGES, optim.num_updates
    # (a run may be extended) and where the dataset lives; the data itself is fingerprinted
    metadata = resume_metadata(cfg, specs, recipe="offline")
    for key in ("optim.num_updates", "dataset.path", "dataset.root", "dataset.download"):
        metadata.pop(key, None)
    metadata.update({"dataset.transitions": len(dataset), "dataset.fingerprint": dataset_fingerprint(dataset)})
    checkpointer = Checkpointer(run_dir / "checkpoints", keep=cfg.checkpoint.keep, metadata=metadata)
    objects = {"loss": loss, "history": history, **optimizers}
    if scheduler is not None:
        objects["scheduler"] = scheduler
    updates = 0
    if cfg.resume:
        counters = checkpointer.load(find_checkpoint(cfg.resume), objects)
        updates = int(counters["updates"])
        if updates >= cfg.optim.num_updates:
            raise CheckpointError(
                f"The checkpoint {cfg.resume!r} is at update {updates}, already >= optim.num_updates="
                f"{cfg.optim.num_updates}: the run is finished (raise optim.num_updates to extend it).")
        truncate_csv_logs(run_dir / "logs", updates)
        _rewrite_evaluations(run_dir, history.evaluations)
        print(f"Resumed {cfg.resume} at update {updates}", flush=True)
    logger = make_logger(cfg.logger.backend, run_dir, project=cfg.logger.project, wandb_mode=cfg.logger.wandb_mode,
                         config=OmegaConf.to_container(cfg, resolve=True))
    print(dataset.summary(), f"| scores normalized by {ref_origin}: [{ref_min:g}, {ref_max:g}]", flush=True)

    def do_eval(num_episodes: int) -> dict:
        # seeded by the update count: the same rollouts whether or not the run was resumed
        eval_env.set_seed(cfg.seed + 10_000 + updates)
        out = evaluate(eval_env, actor, num_episodes=num_episodes, max_steps=cfg.eval.max_steps)
        row = {"updates": updates, "return": out["return"], "return_std": out["return_std"],
               "normalized_score": float(normalized_score(out["return"], ref_min, ref_max)),
               "normalized_score_std": float(100.0 * out["return_std"] / (ref_max - ref_min)),
               "episodes": num_episodes, "length": out["length"]}
        if scheduler is not None and cfg.scheduler.feed == "eval":
            scheduler.observe(out["return"])
        row["base_level"] = int(loss.sampler.base_level) if est.kind != "sac" else None
        history.evaluations.append(row)
        with open(run_dir / "evaluations.jsonl", "a") as f:
            f.write(json.dumps(row) + "\n")
        log_metrics(logger, {"eval/return": row["return"], "eval/normalized_score": row["normalized_score"],
                             "eval/base_level": row["base_level"]}, step=updates)
        return row

    def save() -> None:
        checkpointer.save(updates, objects, counters={"updates": updates})

    # ---- training
    total = int(cfg.optim.num_updates)
    bar = ProgressBar(total=total, initial=updates, disable=not cfg.progress_bar)
    window: dict[str, float] = {}
    window_n, t_window, start_updates = 0, time.time(), updates
    interrupted = None
    with GracefulInterrupt() as stop:
        while updates < total:
            batch = replay_buffer.sample()
            out = loss(batch)
            total_loss = out["loss_actor"] + out["loss_qvalue"] + out["loss_alpha"]
            for opt in optimizers.values():
                opt.zero_grad(set_to_none=True)
            total_loss.backward()
            if cfg.optim.max_grad_norm is not None:
                for opt in optimizers.values():
                    torch.nn.utils.clip_grad_norm_([p for g in opt.param_groups for p in g["params"]],
                                                   cfg.optim.max_grad_norm)
            for opt in optimizers.values():
                opt.step()
            target_updater.step()
            updates += 1
            history.total_points += float(out["num_points"])
            for key in ("loss_actor", "loss_qvalue", "loss_alpha", "alpha", "entropy", "num_points", "base_level"):
                window[key] = window.get(key, 0.0) + float(out[key].detach())
            window_n += 1

            if updates % cfg.logger.log_interval_updates == 0 or updates == total:
                dt = max(time.time() - t_window, 1e-9)
                metrics = {f"train/{k}": v / window_n for k, v in window.items()}
                metrics["train/updates_per_s"] = window_n / dt
                metrics["train/total_points"] = history.total_points
                metrics["train/updates"] = updates  # the step is the update count (plot.py reads it)
                log_metrics(logger, metrics, step=updates)
                last = history.evaluations[-1] if history.evaluations else {}
                bar.update(window_n, {"score": last.get("normalized_score"), "b": metrics["train/base_level"],
                                      "points": metrics["train/num_points"], "upd/s": metrics["train/updates_per_s"]})
                window, window_n, t_window = {}, 0, time.time()
            if cfg.eval.interval_updates and updates % cfg.eval.interval_updates == 0 and updates < total:
                row = do_eval(cfg.eval.episodes)
                bar.write(f"update {updates}: return {row['return']:.1f} score {row['normalized_score']:.1f} "
                          f"b {row['base_level']}")
            if cfg.checkpoint.interval_updates and updates % cfg.checkpoint.interval_updates == 0 and updates < total:
                save()
            if stop.requested:
                interrupted = stop.signal_name
                break
    bar.close()
    if interrupted:
        save()
        print(f"{interrupted}: checkpoint saved at update {updates}; resume with resume={run_dir}", flush=True)
        return {"interrupted": interrupted, "updates": updates}

    final = do_eval(cfg.eval.final_episodes)
    save()
    evals = history.evaluations
    summary = {
        "dataset": dataset.name, "dataset_name": cfg.dataset.name, "source": dataset.source,
        "transitions": len(dataset), "episodes": dataset.num_episodes, "fraction": float(cfg.dataset.fraction),
        "estimator": est.kind, "max_level": int(est.max_level), "num_qvalue_nets": int(cfg.network.num_qvalue_nets),
        "seed": int(cfg.seed), "updates": updates, "final_return": final["return"],
        "final_normalized_score": final["normalized_score"], "final_episodes": final["episodes"],
        "best_normalized_score": max(r["normalized_score"] for r in evals),
        "mean_points_per_update": history.total_points / max(updates, 1),
        "ref_min_score": ref_min, "ref_max_score": ref_max, "ref_origin": ref_origin,
        "wall_s_this_session": round(time.time() - t_start, 1),
        "updates_this_session": updates - start_updates,
    }
    (run_dir / "summary.json").write_text(json.dumps(summary, indent=1))
    print(json.dumps(summary), flush=True)
    eval_env.close()
    if logger is not None and hasattr(logger, "experiment") and hasattr(logger.experiment, "close"):
        try:
            logger.experiment.close()
        except Exception:
            pass
    return summary


def _rewrite_evaluations(run_dir: Path, evaluations: list[dict]) -> None:
    """evaluations.jsonl as of the checkpoint (drops rows a killed run wrote after it)."""
    with open(run_dir / "evaluations.jsonl", "w") as f:
        for row in evaluations:
            f.write(json.dumps(row) + "\n")


def dataset_fingerprint(dataset) -> str:
    """A short hash of the transitions' rewards, done flags and episode ids (resume check)."""
    import hashlib

    h = hashlib.sha256()
    for key in (("next", "reward"), ("next", "terminated"), "episode"):
        h.update(dataset.data[key].contiguous().numpy().tobytes())
    return h.hexdigest()[:16]


t_start = time.time()
EXIT_INTERRUPTED = 75  # as atq_sac_online.py: stopped early with a checkpoint, resumable


@hydra.main(config_path="../conf", config_name="offline", version_base="1.3")
def main(cfg: DictConfig) -> dict:
    from hydra.core.hydra_config import HydraConfig

    run_dir = Path(HydraConfig.get().runtime.output_dir)
    if cfg.resume:
        run_dir = _run_dir_of(Path(cfg.resume))
    run_dir.mkdir(parents=True, exist_ok=True)
    summary = run(cfg, run_dir)
    if "interrupted" in summary:
        sys.exit(EXIT_INTERRUPTED)
    return summary


def _run_dir_of(path: Path) -> Path:
    """The run directory of a resume path (a run dir, its checkpoints/ dir or one checkpoint)."""
    ckpt = find_checkpoint(path)
    return ckpt.parent.parent if ckpt.parent.name == "checkpoints" else ckpt.parent


if __name__ == "__main__":
    main()
