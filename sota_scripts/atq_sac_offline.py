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
evaluation history and networks as an uninterrupted one. The run's step is the update count
(logs, checkpoints, intervals); counters, clock and evaluations are a ``RunState`` shared with the
online recipe. Writes ``<run dir>/logs`` (TorchRL logger), ``evaluations.jsonl`` and ``summary.json``.
"""

from __future__ import annotations

import json
from pathlib import Path

import hydra
from hydra.core.hydra_config import HydraConfig
from omegaconf import DictConfig

from torchrl_atq.recipes.algorithms import ALGORITHMS
from torchrl_atq.recipes.data.replay import make_replay_buffer
from torchrl_atq.recipes.data.scores import normalized_score
from torchrl_atq.recipes.factories import (
    algo_label,
    algo_settings,
    eval_video_path,
    make_loss_module,
    make_models,
    make_scheduler,
    make_update,
)
from torchrl_atq.recipes.offline import (
    check_offline_config,
    dataset_from_config,
    offline_resume_metadata,
    reference_scores_from_config,
)
from torchrl_atq.recipes.run.logging import LOGGED_LOSS_KEYS, MetricAverager, ProgressBar
from torchrl_atq.recipes.run.loop import Interval, RunLoop
from torchrl_atq.recipes.run.run_context import RunContext, exit_if_interrupted, exit_on_fault, skip_if_sweep_stopped
from torchrl_atq.recipes.training.envs import env_specs, make_env
from torchrl_atq.recipes.training.evaluation import GymnasiumEvalEnv, evaluate

#: the loss outputs averaged into the training log (those a loss does not have are skipped), and each
#: algorithm's own (recipes/algorithms/: CQL's penalty, IQL's value loss, EDAC's diversity, ...)
OFFLINE_LOGGED_KEYS = (
    *LOGGED_LOSS_KEYS,
    "base_level",
    *dict.fromkeys(k for a in ALGORITHMS.values() for k in a.logged_keys),
)


@hydra.main(config_path="../conf/offline", config_name="offline", version_base="1.3")
def main(cfg: DictConfig) -> None:
    if skip_if_sweep_stopped():  # a job of a joblib sweep stopped before it began: it starts next launch
        return
    # a full disk (74), a diverged update (65) or a refused setting, dataset, checkpoint or run dir (2): the
    # message without a traceback (HYDRA_FULL_ERROR=1 shows it), no requeue; in a multirun a refusal fails its job
    with exit_on_fault():
        exit_if_interrupted(train(cfg, Path(HydraConfig.get().runtime.output_dir)))  # exit status 75 if stopped


def train(cfg: DictConfig, run_dir: Path) -> dict:
    """One offline run in ``run_dir`` (or, with ``cfg.resume``, in the checkpoint's run dir).
    Returns the run summary (also written to ``summary.json``)."""
    # ------------------------------------------------------------------ setup: eval env, dataset, SAC-N
    check_offline_config(cfg)  # every bad value is reported here, before anything is built
    # device, threads, seeds; a resumed run continues in its dir; prints the run dir (first) and, on a CPU, a
    # line if the preset is sized for a GPU
    run = RunContext(cfg, run_dir, unit="updates", announce=True)
    state, est, device = run.state, cfg.estimator, run.device
    probe_env = make_env(cfg.env.name)
    specs = env_specs(probe_env)
    probe_env.close()
    # Gymnasium stepped directly, eval.num_envs copies side by side
    num_eval_envs = int(cfg.eval.get("num_envs", 1))
    eval_env = GymnasiumEvalEnv(cfg.env.name, seed=cfg.seed + 10_000, device=device, num_envs=num_eval_envs)
    if cfg.eval.get("video"):
        eval_env.render()  # eval.video where MuJoCo cannot render offscreen (no EGL): refused before training
    dataset = dataset_from_config(
        cfg.dataset, seed=cfg.seed, obs_dim=specs["obs_dim"], action_dim=specs["action_dim"], env_id=cfg.env.name
    )
    ref_min, ref_max, ref_origin = reference_scores_from_config(cfg.dataset, dataset)  # normalized scores
    algorithm, settings = ALGORITHMS[str(cfg.algo.name)], algo_settings(cfg)
    if algorithm.make_batches is None:  # transitions, uniformly
        batches = make_replay_buffer(dataset, cfg.optim.batch_size, device=device)
    else:  # the algorithm's own batches (DT: trajectory segments), seeded and checkpointed; may refuse the data
        batches = algorithm.make_batches(
            settings,
            dataset,
            batch_size=int(cfg.optim.batch_size),
            device=device,
            seed=int(cfg.seed),
            max_episode_steps=eval_env.env.spec.max_episode_steps,
        )
    actor, qvalue = make_models(cfg, specs, device)
    loss = make_loss_module(cfg, actor, qvalue, device, specs=specs)  # ATQSACLoss, or CQL/IQL/BC (algo=)
    scheduler = make_scheduler(cfg, loss)
    if scheduler is not None and cfg.scheduler.feed == "dataset":
        scheduler.observe(float(dataset.episode_returns().mean()))
    if algorithm.make_update is None:
        update = make_update(cfg, loss)  # loss, backward, clipping, Adam, soft target update
    else:  # the algorithm's own optimization (DT: its lr, weight decay, warm-up and clipping)
        update = algorithm.make_update(settings, loss)
    # what the evaluations run: the actor, or the algorithm's policy (DT: conditioned on a target return)
    policy = actor if algorithm.make_eval_policy is None else algorithm.make_eval_policy(settings, loss, dataset)

    # ------------------------------------------------------------------ resume, logger
    total = int(cfg.optim.num_updates)
    own_batches = batches if algorithm.make_batches is not None else None  # the replay buffer holds no state
    run.restore(
        {"loss": loss, "update": update, "scheduler": scheduler, "batches": own_batches},
        metadata=offline_resume_metadata(cfg, specs, dataset),  # the settings and data a resume must share
        total=total,
        total_key="optim.num_updates",
    )
    if run.already_finished:  # launched again in the run dir of a finished run: left as it is
        return run.finished_summary()
    run.open_logger()
    print(dataset.summary(), f"| scores normalized by {ref_origin}: [{ref_min:g}, {ref_max:g}]", flush=True)
    sampler = getattr(loss, "sampler", None)  # the SAC-N family's point sets; None for CQL / IQL / BC
    averages = MetricAverager()
    bar = ProgressBar(total=total, initial=state.updates, disable=not cfg.progress_bar, unit="update")
    interval = Interval()
    state.start_clock()
    # the schedule (log, stop, evaluate, checkpoint), the owed evaluation of a resumed run, the final one;
    # the time left, once the first 1000 updates are timed: updates left x measured cost of an update
    loop = RunLoop(
        run,
        total=total,
        log_interval=cfg.logger.log_interval_updates,
        eval_interval=cfg.eval.interval_updates,
        checkpoint_interval=cfg.checkpoint.interval_updates,
        work="updates",
        bar=bar,
        close=(bar.close, eval_env.close),
    )
    stop, eta = loop.stop, loop.eta

    def run_eval(num_episodes: int) -> dict:
        # seeded by the update count: the same rollouts whether or not the run was resumed
        eval_env.set_seed(cfg.seed + 10_000 + state.updates)
        with eta.excluded("evaluation"):
            video = eval_video_path(cfg, run.run_dir, state.updates)  # eval.video: the first episode as an mp4
            out = evaluate(eval_env, policy, num_episodes=num_episodes, max_steps=cfg.eval.max_steps, video=video)
        if scheduler is not None and cfg.scheduler.feed == "eval":
            scheduler.observe(out["return"])
        row = {
            "updates": state.updates,
            "return": out["return"],
            "return_std": out["return_std"],
            "normalized_score": float(normalized_score(out["return"], ref_min, ref_max)),
            "normalized_score_std": float(100.0 * out["return_std"] / (ref_max - ref_min)),
            "episodes": num_episodes,
            "length": out["length"],
            "base_level": None if sampler is None or est.kind == "sac" else int(sampler.effective_base_level),
        }
        run.record_eval(row)
        run.log(
            {
                "eval/return": row["return"],
                "eval/normalized_score": row["normalized_score"],
                "eval/base_level": row["base_level"],
                "time/elapsed_s": state.elapsed(),
            }
        )
        return row

    def periodic_eval() -> None:
        row = run_eval(cfg.eval.episodes)
        score = f"return {row['return']:.1f} score {row['normalized_score']:.1f} b {row['base_level']}"
        bar.write(f"update {state.updates}: {score}")

    def steps():
        # one step: one gradient update (a stop ends the run before the next one)
        while state.updates < total and not stop.requested:
            out = update(batches.sample())
            run.finite(out)  # a non-finite loss term or gradient norm stops the run (on a GPU: read every K updates)
            averages.add_td(out, OFFLINE_LOGGED_KEYS, prefix="train/")
            state.updates += 1
            interval.updates += 1
            yield

    def log() -> None:
        updates_since = interval.updates
        metrics = averages.pop_means()
        metrics["train/updates_per_s"] = interval.rates()["train/updates_per_s"]
        metrics["train/cum_points"] = sampler.total_evaluated if sampler is not None else None  # not logged
        metrics["train/updates"] = state.updates
        metrics["time/elapsed_s"] = state.elapsed()
        run.log(metrics)
        last = state.evaluations[-1] if state.evaluations else {}
        postfix = {"score": last.get("normalized_score"), "b": metrics.get("train/base_level")}
        postfix.update({"points": metrics.get("train/num_points"), "upd/s": metrics["train/updates_per_s"]})
        bar.update(updates_since, postfix)

    finals = []  # the final evaluation's row (none for a stopped run)

    def final_eval() -> None:
        finals.append(run_eval(cfg.eval.final_episodes))

    # ------------------------------------------------------------------ training loop
    # a full disk or a diverged update: the pieces closed, the records back to the last checkpoint, then exit
    loop.run(steps(), log=log, evaluate=periodic_eval, final_evaluate=final_eval)

    # ------------------------------------------------------------------ wrap up
    final = finals[0] if finals else None
    summary = {
        "dataset": dataset.name,
        "dataset_name": cfg.dataset.name,
        "source": dataset.source,
        "transitions": len(dataset),
        "episodes": dataset.num_episodes,
        "fraction": float(cfg.dataset.fraction),
        "algo": algo_label(cfg),
        "estimator": est.kind,
        "max_level": int(est.max_level),
        "num_qvalue_nets": getattr(loss, "num_qvalue_nets", None),  # CQL: 2, IQL: algo.num_qvalue_nets, BC: none
        "seed": int(cfg.seed),
        "final_return": final["return"] if final else None,
        "final_normalized_score": final["normalized_score"] if final else None,
        "final_episodes": final["episodes"] if final else None,
        "best_normalized_score": max((r["normalized_score"] for r in state.evaluations), default=None),
        "mean_points_per_update": None if sampler is None else sampler.total_evaluated / max(sampler.num_draws, 1),
        "ref_min_score": ref_min,
        "ref_max_score": ref_max,
        "ref_origin": ref_origin,
    }
    summary = loop.finish(summary)
    if loop.interrupted is None:
        print(json.dumps(summary), flush=True)
    return summary


if __name__ == "__main__":
    main()
