"""Online ATQ-SAC (and SAC / ablations) on Gymnasium MuJoCo, configured with Hydra.

    python sota_scripts/atq_sac_online.py experiment=quickstart           # a few minutes on 2 CPU cores
    python sota_scripts/atq_sac_online.py env=hopper estimator=sac seed=1
    python sota_scripts/atq_sac_online.py -m seed=0,1,2 estimator=atq,sac
    python sota_scripts/atq_sac_online.py resume=runs/.../checkpoints     # continue a killed run

Configs: conf/online/online.yaml (defaults: the paper's HalfCheetah run), groups algo/, arm/, loss/,
experiment/ there and env/, estimator/ (conf/shared/, linked in). The loop reads top to bottom like
TorchRL's sota-implementations/sac: env -> models -> loss -> collector -> replay buffer -> (collect,
feed the base-level scheduler, update, evaluate, log, checkpoint). Plumbing lives in torchrl_atq/recipes/.

A SIGTERM or a first Ctrl-C stops the run at the next gradient-update boundary and checkpoints it
(exit status 75; the updates still owed for the current batch are carried over, and a resumed run
does them, then the evaluation that batch was due, before it collects again); a second Ctrl-C
aborts at once. ``resume=<run dir>`` continues to exactly ``collector.total_frames`` with the same
replay buffer, optimizer, scheduler, sampler stream, counters and RNG states. The episode that
was running when the run stopped is cut: the envs are made anew, seeded from ``seed + frames``, so
the transitions collected after a resume are not an uninterrupted run's (docs/online.md).
"""

from __future__ import annotations

from pathlib import Path

import hydra
from hydra.core.hydra_config import HydraConfig
from omegaconf import DictConfig

from torchrl_atq.recipes.config import (
    ONLINE_METADATA_DEFAULTS,
    check_online_config,
    resolve_device,
    resume_metadata,
)
from torchrl_atq.recipes.factories import (
    eval_video_path,
    make_collector,
    make_eval_env,
    make_exploration_policy,
    make_learner,
    make_loss_module,
    make_models,
    make_online_replay_buffer,
    make_scheduler,
    make_update,
    make_update_step,
    online_algorithm,
    replay_keys,
)
from torchrl_atq.recipes.run.checkpoint import get_rng_state, set_rng_state
from torchrl_atq.recipes.run.logging import LOGGED_LOSS_KEYS, MetricAverager, ProgressBar
from torchrl_atq.recipes.run.loop import Interval, RunLoop
from torchrl_atq.recipes.run.resources import check_buffer_fits, transition_bytes
from torchrl_atq.recipes.run.run_context import (
    RunContext,
    exit_if_interrupted,
    exit_on_fault,
    shown_path,
    skip_if_sweep_stopped,
)
from torchrl_atq.recipes.training.envs import env_specs, make_env
from torchrl_atq.recipes.training.evaluation import evaluate


@hydra.main(version_base="1.3", config_path="../conf/online", config_name="online")
def main(cfg: DictConfig) -> None:
    if skip_if_sweep_stopped():  # a job of a joblib sweep stopped before it began: it starts next launch
        return
    # a full disk (74), a diverged update (65) or a refused setting, checkpoint or run dir (2): the message
    # without a traceback (HYDRA_FULL_ERROR=1 shows it), no requeue; in a multirun a refusal fails its job only
    with exit_on_fault():
        exit_if_interrupted(train(cfg, Path(HydraConfig.get().runtime.output_dir)))  # exit status 75 if stopped


def train(cfg: DictConfig, run_dir: Path) -> dict:
    """One training run in ``run_dir`` (or, with ``cfg.resume``, in the checkpoint's run dir).
    Returns the run summary (also written to ``summary.json``)."""
    # ------------------------------------------------------------------ setup: env, models, loss, update
    check_online_config(cfg)  # every bad value is reported here, before anything is built
    algorithm = online_algorithm(cfg)  # algo=: its module of torchrl_atq/recipes/algorithms/
    probe_env = make_env(cfg.env.name)
    specs = env_specs(probe_env)
    per_transition = transition_bytes(probe_env.fake_tensordict())
    probe_env.close()
    # a replay buffer that cannot fit in the memory (or disk, or GPU) the run may use: refused, nothing written
    if not algorithm.on_policy:
        check_buffer_fits(
            cfg.replay_buffer, per_transition, resolve_device(cfg.device), filled=cfg.collector.total_frames
        )
    # device, threads, seeds; a resumed run continues in its dir; prints the run dir (first) and, on a CPU, a
    # line if the preset is sized for a GPU
    run = RunContext(cfg, run_dir, unit="frames", announce=True)
    state, est, device = run.state, cfg.estimator, run.device
    actor, qvalue = make_models(cfg, specs, device)
    loss = make_loss_module(cfg, actor, qvalue, device, specs=specs)
    policy = make_exploration_policy(cfg, actor, specs, device)  # the collector's: TD3's noise, or the actor
    scheduler = make_scheduler(cfg, loss)  # eq. 11 on the latest episodic return; None for a fixed b
    learner = make_learner(cfg, loss, specs, device)  # on-policy (PPO): trains on each batch; else None
    total_frames = cfg.collector.total_frames
    if learner is None:  # off-policy: a replay buffer, updates per frame
        update = make_update(cfg, loss)  # loss, backward, clipping, Adam, soft target update
        update_step = make_update_step(cfg, update)  # the update, or it in a CUDA graph (compile.cudagraphs)
        replay_buffer = make_online_replay_buffer(cfg, device)
        stored = replay_keys(loss)  # the batch entries the buffer keeps
        batches = {}
    else:  # whole batches of the learner's size, no random frames (as CleanRL: total // batch of them)
        update, replay_buffer = learner, None
        total_frames = (total_frames // learner.frames_per_batch) * learner.frames_per_batch
        batches = {"frames_per_batch": learner.frames_per_batch, "total_frames": total_frames, "init_random_frames": 0}
    logged_keys = tuple(dict.fromkeys((*LOGGED_LOSS_KEYS, *algorithm.logged_keys)))

    # ------------------------------------------------------------------ resume, logger, collector
    run.restore(
        {"loss": loss, "update": update, "scheduler": scheduler},
        metadata=resume_metadata(cfg, specs, recipe="online"),
        buffers=None if replay_buffer is None else {"replay_buffer": replay_buffer},
        total=total_frames,
        total_key="collector.total_frames",
        metadata_defaults=ONLINE_METADATA_DEFAULTS,  # a checkpoint from before algo=: SAC's
    )
    if run.already_finished:  # launched again in the run dir of a finished run: left as it is
        return run.finished_summary()
    label = algorithm.label(est.kind)  # sac, atq, qmc, ... for the SAC family; td3, ddpg, ppo, rpo
    run.open_logger(group=f"{cfg.env.name}-{label}")
    rng = get_rng_state()  # TorchRL's Collector() draws from torch's generator: a resumed run's continues as saved
    # the remaining frames only (None: all done)
    collector = make_collector(cfg, policy, state.frames, device, **batches)
    if run.resuming:
        set_rng_state(rng)
    eval_env = make_eval_env(cfg, state.frames, device)  # Gymnasium stepped directly: no TorchRL env
    if cfg.eval.get("video"):
        eval_env.render()  # eval.video where MuJoCo cannot render offscreen (no EGL): refused before training
    sampler = getattr(loss, "sampler", None)  # the SAC family's point sets; None for TD3, DDPG, PPO
    averages = MetricAverager()
    bar = ProgressBar(total_frames, initial=state.frames, disable=not cfg.progress_bar)
    latest_return = scheduler.last_return if scheduler is not None else None
    interval = Interval()
    state.start_clock()
    # the schedule (log, stop, evaluate, checkpoint), the owed work of a resumed run, the final evaluation;
    # the time left, once the first 1000 updates are timed: frames left x measured cost of a frame
    loop = RunLoop(
        run,
        total=total_frames,
        log_interval=cfg.logger.log_interval_frames,
        eval_interval=cfg.eval.interval_frames,
        checkpoint_interval=cfg.checkpoint.interval_frames,
        work="collection and updates",
        bar=bar,
        close=(bar.close, collector and collector.shutdown, eval_env.close),
    )
    stop, eta = loop.stop, loop.eta

    def run_eval():
        with eta.excluded("evaluation"):
            video = eval_video_path(cfg, run.run_dir, state.frames)  # eval.video: the first episode as an mp4
            out = evaluate(
                eval_env, actor, num_episodes=cfg.eval.episodes, max_steps=cfg.collector.max_episode_steps, video=video
            )
        run.record_eval({k: out[k] for k in ("return", "return_std", "length")}, solved_return=cfg.env.solved_return)
        run.log(
            {
                "eval/return": out["return"],
                "eval/return_std": out["return_std"],
                "eval/episode_length": out["length"],
                "time/elapsed_s": state.elapsed(),
            }
        )
        bar.write(
            f"[eval] frames={state.frames} return={out['return']:.1f} +- {out['return_std']:.1f} "
            f"length={out['length']:.0f} elapsed={state.elapsed():.0f}s"
        )

    def run_updates(n_updates: int) -> None:
        # gradient updates; a stop between two of them leaves the rest owed in update_credit
        for i in range(n_updates):
            if stop.requested:
                state.update_credit += n_updates - i
                n_updates = i
                break
            out = update_step(replay_buffer.sample().to(device))
            run.finite(out)  # a non-finite loss term or gradient norm stops the run (on a GPU: read every K updates)
            averages.add_td(out, logged_keys, prefix="train/")
            if sampler is not None:
                averages.add("train/points_drawn", sampler.last_num_points)
        state.updates += n_updates
        interval.updates += n_updates

    def owed_updates() -> None:
        # a run resumed from a stop: the updates its last batch still owed (then the loop does the
        # evaluation that batch was due), as an uninterrupted run does them before collecting on
        owed = int(state.update_credit)
        state.update_credit -= owed
        run_updates(owed)
        if owed and collector is not None:
            collector.update_policy_weights_()

    def steps():
        # one step: a collected batch stored, its finished episodes fed to the scheduler, its updates
        nonlocal latest_return
        for batch in collector if collector is not None else ():
            # --- store the batch, feed the base-level scheduler with its finished episodes (eq. 11)
            n_frames = batch.numel()
            state.frames += n_frames
            interval.frames += n_frames
            run.check_batch(batch)  # non-finite rewards: a diverged actor's actions, or the environment
            if scheduler is not None:
                scheduler.update(batch)
            done = batch["next", "done"].squeeze(-1)  # [time] or [envs, time]
            if done.any():
                returns = batch["next", "episode_reward"].squeeze(-1)[done]
                latest_return = float(returns[done.nonzero()[:, -1].argmax()])  # the last to finish in time
                state.episodes += int(done.sum())
                averages.add_many("train/episode_reward", returns.tolist())
                lengths = batch["next", "step_count"].squeeze(-1)[done].float()
                averages.add_many("train/episode_length", lengths.tolist())
            if learner is not None:  # on-policy: epochs of minibatches on this batch, then the next batch
                updates_before = learner.num_updates
                out = learner.learn(batch)
                run.finite(out)
                averages.add_td(out, logged_keys, prefix="train/")
                state.updates += learner.num_updates - updates_before
                interval.updates += learner.num_updates - updates_before
                collector.update_policy_weights_()
            else:
                replay_buffer.extend(batch.reshape(-1).select(*stored))  # what the loss reads (and truncation)

            # --- gradient updates (utd_ratio per frame, fractional credit carried over)
            if learner is None and state.frames >= cfg.collector.init_random_frames:
                state.update_credit += n_frames * cfg.optim.utd_ratio
                n_updates = int(state.update_credit)
                state.update_credit -= n_updates
                run_updates(n_updates)
                collector.update_policy_weights_()
            shown_b = None if sampler is None or est.kind == "sac" else sampler.effective_base_level
            points = None if sampler is None else sampler.last_num_evaluated
            bar.update(n_frames, {"return": latest_return, "b": shown_b, "points": points})
            yield

    def log() -> None:
        metrics = {**averages.pop_means(), **interval.rates(), "train/updates": state.updates}
        metrics["train/episodes"] = state.episodes
        if sampler is not None:
            metrics["train/cum_points"] = sampler.total_evaluated
        metrics["time/elapsed_s"] = state.elapsed()
        if sampler is not None and est.kind != "sac":
            metrics["train/base_level"] = sampler.effective_base_level  # 0 for stochastic_qmc
        run.log(metrics)
        if not cfg.progress_bar:
            print(
                f"frames={state.frames} return={latest_return} b={metrics.get('train/base_level')} "
                f"points/update={metrics.get('train/num_points')} "
                f"updates/s={metrics['train/updates_per_s']:.1f}",
                flush=True,
            )

    def final_eval() -> None:
        if state.last_eval != state.frames:  # the last batch's evaluation, unless it was recorded there
            run_eval()

    # ------------------------------------------------------------------ training loop
    # a full disk or a diverged update: the pieces closed, the records back to the last checkpoint, then exit
    loop.run(steps(), log=log, evaluate=run_eval, final_evaluate=final_eval, owed=owed_updates)

    # ------------------------------------------------------------------ wrap up
    summary = {"env": cfg.env.name, "estimator": est.kind, "seed": cfg.seed}
    summary["replay_buffer_len"] = None if replay_buffer is None else len(replay_buffer)
    summary["mean_points_per_update"] = None if sampler is None else sampler.total_evaluated / max(sampler.num_draws, 1)
    if algorithm.name != "sac":  # the SAC family's summaries stay as they were
        summary["algo"] = label
    summary.update(solved_at_frames=state.solved_at, solved_at_s=state.solved_at_s)
    done = (
        f"Done: {state.frames} frames, {state.updates} updates, best eval {state.best_eval}, "
        f"solved at {state.solved_at} frames. Run dir: {shown_path(run.run_dir)}"
    )
    return loop.finish(summary, done=done)


if __name__ == "__main__":
    main()
