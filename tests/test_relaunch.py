"""Launching a run again never loses or mixes records: real runs, real signals, both recipes, and
Hydra's submitit launcher (``submitit_local``: the pickling, job and requeue machinery SLURM uses).

* a finished run launched again is left as it is (exit 0, one line);
* a run stopped by SIGTERM / SIGUSR2 and launched again with the same command continues from its
  checkpoint: every evaluation exactly once, no frames or updates lost;
* a run dir with records but no usable checkpoint is refused (``restart=true`` moves them aside);
* a submitit job stopped mid-run by the scheduler's signals is requeued by submitit and finishes in
  its own run dir; the same sweep launched again leaves every record as it was.
"""

from __future__ import annotations

import json
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
from conf_dirs import ONLINE_CONF

from torchrl_atq.recipes.run.checkpoint import read_manifest
from torchrl_atq.recipes.run.relaunch import LOCK_FILE, RESTARTED_DIR, RunDirError
from torchrl_atq.recipes.run.run_state import EXIT_INTERRUPTED
from torchrl_atq.recipes.run.sweep_signals import STOP_FILE, child_pids

ROOT = Path(__file__).resolve().parents[1]
ONLINE = ROOT / "sota_scripts" / "atq_sac_online.py"
OFFLINE = ROOT / "sota_scripts" / "atq_sac_offline.py"

pytestmark = pytest.mark.slow

# a tiny online run: InvertedPendulum, updates from frame 100, an evaluation and a checkpoint every 100 frames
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
    "progress_bar=false",
    "estimator.max_level=4",
    "num_threads=1",
]


def _env():
    env = {k: v for k, v in os.environ.items() if k != "PYTHONPATH"}
    env.update(HYDRA_FULL_ERROR="1", PYTHONWARNINGS="ignore", OMP_NUM_THREADS="1")
    return env


def _launch(args, cwd, timeout=300):
    return subprocess.run(
        [sys.executable, *map(str, args)], capture_output=True, text=True, env=_env(), cwd=cwd, timeout=timeout
    )


def _evals(run_dir, unit="frames"):
    return [json.loads(line)[unit] for line in (run_dir / "evaluations.jsonl").read_text().splitlines()]


def _snapshot(run_dir):
    """Every file of a run's records (not Hydra's own .hydra/ and job log, nor the lock) with its bytes."""
    out = {}
    for p in sorted(run_dir.rglob("*")):
        rel = p.relative_to(run_dir)
        if p.is_file() and rel.parts[0] != ".hydra" and p.suffix != ".log" and p.name != LOCK_FILE:
            out[str(rel)] = p.read_bytes()
    return out


def _wait_for_text(path_glob, needle, proc=None, timeout=240):
    t0 = time.time()
    while time.time() - t0 < timeout:
        for path in path_glob():
            if path.is_file() and needle in path.read_text(errors="replace"):
                return path
        if proc is not None and proc.poll() is not None:
            return None
        time.sleep(0.2)
    return None


# ------------------------------------------------------------------------------------ online recipe
def test_online_finished_run_launched_again_is_kept(tmp_path):
    run_dir = tmp_path / "run"
    cmd = [ONLINE, *TINY, "collector.total_frames=200", f"hydra.run.dir={run_dir}"]
    first = _launch(cmd, tmp_path)
    assert first.returncode == 0, first.stderr[-3000:]
    assert _evals(run_dir) == [100, 200]
    before = _snapshot(run_dir)
    again = _launch(cmd, tmp_path)
    assert again.returncode == 0, again.stderr[-3000:]
    assert "Already finished" in again.stdout
    assert _snapshot(run_dir) == before  # not a byte of the records changed


def test_online_sigterm_then_the_same_command_continues(tmp_path):
    run_dir = tmp_path / "run"
    cmd = [ONLINE, *TINY, "estimator=atq", "collector.total_frames=400", f"hydra.run.dir={run_dir}"]
    log = tmp_path / "first.txt"
    with open(log, "w") as f:
        proc = subprocess.Popen([sys.executable, *map(str, cmd)], stdout=f, stderr=subprocess.STDOUT, env=_env())
    try:
        assert _wait_for_text(lambda: [log], "frames=200", proc), log.read_text()[-3000:]
        proc.send_signal(signal.SIGTERM)
        assert proc.wait(timeout=120) == EXIT_INTERRUPTED, log.read_text()[-3000:]
    finally:
        if proc.poll() is None:
            proc.kill()
    stopped_at = read_manifest(run_dir)["step"]
    assert 200 <= stopped_at < 400
    again = _launch(cmd, tmp_path)  # the same command, no resume=
    assert again.returncode == 0, again.stderr[-3000:]
    assert "launched again in its run dir" in again.stdout
    summary = json.loads((run_dir / "summary.json").read_text())
    assert summary["finished"] and summary["frames"] == 400 and summary["replay_buffer_len"] == 400
    assert summary["updates"] == 400 - 100 + 50  # one update per frame from the batch that reaches frame 100
    assert _evals(run_dir) == [100, 200, 300, 400]  # each evaluation exactly once


def test_a_second_launch_into_a_live_run_is_refused(tmp_path):
    """Two processes never write one run: the same command while the run is alive (a second shell,
    orphaned workers of a stopped launcher) is refused and writes nothing; once the run has stopped,
    launching again continues it."""
    from torchrl_atq.recipes.run.relaunch import plan_launch

    run_dir = tmp_path / "run"
    cmd = [ONLINE, *TINY, "collector.total_frames=1000000", f"hydra.run.dir={run_dir}"]  # alive throughout
    log = tmp_path / "first.txt"
    with open(log, "w") as f:
        proc = subprocess.Popen([sys.executable, *map(str, cmd)], stdout=f, stderr=subprocess.STDOUT, env=_env())
    try:
        assert _wait_for_text(lambda: [run_dir / "evaluations.jsonl"], "return", proc), log.read_text()[-3000:]
        busy = _launch([*cmd, "restart=true"], tmp_path)  # not even restart=true may touch it
        assert proc.poll() is None
        assert busy.returncode != 0 and f"is in use: pid {proc.pid} " in busy.stderr, busy.stderr[-3000:]
        assert not (run_dir / RESTARTED_DIR).exists()
        proc.send_signal(signal.SIGTERM)
        assert proc.wait(timeout=120) == EXIT_INTERRUPTED, log.read_text()[-3000:]
    finally:
        if proc.poll() is None:
            proc.kill()
    assert plan_launch(run_dir).kind == "continue"  # the lock went with the process


def _stop_when(proc, ready, log, settle=0.0, timeout=240):
    """Send SIGTERM to ``proc`` ``settle`` seconds after ``ready()`` holds; it must exit with status 75."""
    try:
        t0 = time.time()
        while not ready() and proc.poll() is None and time.time() - t0 < timeout:
            time.sleep(0.05)
        time.sleep(settle)
        proc.send_signal(signal.SIGTERM)
        assert proc.wait(timeout=120) == EXIT_INTERRUPTED, log.read_text()[-3000:]
    finally:
        if proc.poll() is None:
            proc.kill()


def test_online_stops_mid_run_and_in_the_last_batch_keep_every_evaluation_on_its_frame(tmp_path):
    """A stop during a batch's updates leaves a checkpoint at that batch with updates owed and the
    evaluation it was due not done. Launched again, the run does the owed updates, then that evaluation,
    then collects on: the evaluations fall on the same frames as an uninterrupted run's. A stop during
    the last batch leaves a checkpoint at total_frames that is not a finished run: launched again, it
    does the owed updates and the final evaluation (once), and only then counts as finished."""
    from torchrl_atq.analysis.study import resume_commands
    from torchrl_atq.recipes.run.run_state import checkpoint_is_final

    run_dir = tmp_path / "sweep" / "run"
    # 100-frame batches, 10 updates per frame: each batch's 1000 updates give the signal a wide window
    cmd = [ONLINE, *TINY, "collector.frames_per_batch=100", "optim.utd_ratio=10", "collector.total_frames=400"]
    cmd.append(f"hydra.run.dir={run_dir}")
    log = tmp_path / "first.txt"
    with open(log, "w") as f:
        proc = subprocess.Popen([sys.executable, *map(str, cmd)], stdout=f, stderr=subprocess.STDOUT, env=_env())
    _stop_when(proc, lambda: bool(list((run_dir / "checkpoints").glob("step_*200"))), log)  # in batch 300
    manifest = read_manifest(run_dir)
    assert manifest["step"] == 300 and manifest["counters"]["update_credit"] > 0, manifest["counters"]
    assert _evals(run_dir) == [100, 200]  # the stop came before the evaluation at 300

    log = tmp_path / "second.txt"
    with open(log, "w") as f:
        proc = subprocess.Popen([sys.executable, *map(str, cmd)], stdout=f, stderr=subprocess.STDOUT, env=_env())
    # 0.3 s after the evaluation at 300: collecting the last batch (~0.1 s) or in its 1000 updates (~1-2 s)
    _stop_when(proc, lambda: _evals(run_dir)[-1] == 300, log, settle=0.3)
    assert "launched again in its run dir" in log.read_text()
    manifest = read_manifest(run_dir)
    assert manifest["step"] == 400 and not checkpoint_is_final(manifest, 400)  # stopped in the last batch
    assert not json.loads((run_dir / "summary.json").read_text())["finished"]
    assert _evals(run_dir) == [100, 200, 300]
    assert len(resume_commands(tmp_path / "sweep")) == 1  # study.py resume continues it too

    again = _launch(cmd, tmp_path)
    assert again.returncode == 0, again.stderr[-3000:]
    summary = json.loads((run_dir / "summary.json").read_text())
    assert summary["finished"] and summary["frames"] == 400
    assert summary["updates"] == (400 - 100 + 100) * 10  # every owed update done, none twice
    assert _evals(run_dir) == [100, 200, 300, 400]
    assert checkpoint_is_final(read_manifest(run_dir), 400) and resume_commands(tmp_path / "sweep") == []
    third = _launch(cmd, tmp_path)
    assert third.returncode == 0 and "Already finished" in third.stdout, third.stderr[-3000:]


def test_online_records_without_checkpoint_are_refused_then_restarted(tmp_path):
    """SIGKILL before the first checkpoint: a launch again refuses (nothing appended); restart=true
    moves the records aside and runs anew."""
    run_dir = tmp_path / "run"
    cmd = [ONLINE, *TINY, "collector.total_frames=300", "checkpoint.interval_frames=0", f"hydra.run.dir={run_dir}"]
    proc = subprocess.Popen(
        [sys.executable, *map(str, cmd)], stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, env=_env()
    )
    try:
        assert _wait_for_text(lambda: [run_dir / "evaluations.jsonl"], "return", proc)
        proc.send_signal(signal.SIGKILL)
        proc.wait(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert not (run_dir / "checkpoints").exists() and _evals(run_dir) == [100]
    before = _snapshot(run_dir)
    refused = _launch(cmd, tmp_path)
    assert refused.returncode != 0
    assert "no checkpoint to continue from" in refused.stderr and "restart=true" in refused.stderr
    assert _snapshot(run_dir) == before
    restarted = _launch([*cmd, "restart=true"], tmp_path)
    assert restarted.returncode == 0, restarted.stderr[-3000:]
    moved = [p for p in (run_dir / RESTARTED_DIR).iterdir() if p.is_dir()]
    assert len(moved) == 1 and f"moved to {moved[0]}" in restarted.stdout
    assert _snapshot(moved[0]) == before  # the old records, intact
    assert _evals(run_dir) == [100, 200, 300]


def test_online_corrupt_checkpoint_and_another_config_are_refused(tmp_path):
    import importlib.util

    from hydra import compose, initialize_config_dir

    spec = importlib.util.spec_from_file_location("atq_sac_online", ONLINE)
    script = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(script)

    def train(*overrides):
        with initialize_config_dir(config_dir=str(ONLINE_CONF), version_base="1.3"):
            return script.train(compose("online", overrides=[*TINY, *overrides]), run_dir)

    run_dir = tmp_path / "run"
    train("collector.total_frames=200", "checkpoint.keep=3")
    before = _snapshot(run_dir)
    assert train("collector.total_frames=200")["frames"] == 200  # finished: kept
    with pytest.raises(RunDirError, match=r"already holds another run: .*estimator.kind: checkpoint 'atq'"):
        train("collector.total_frames=200", "estimator=sac")
    assert _snapshot(run_dir) == before
    latest = run_dir / "checkpoints" / "step_000000000200" / "state.pt"
    latest.write_bytes(latest.read_bytes()[:100])  # a truncated latest checkpoint
    before = _snapshot(run_dir)
    with pytest.raises(RunDirError, match=r"cannot be continued: .*is corrupt.*restart=true"):
        train("collector.total_frames=300")
    assert _snapshot(run_dir) == before


# ------------------------------------------------------------------------------------ offline recipe
@pytest.fixture(scope="module")
def cheetah_file(tmp_path_factory):
    path = tmp_path_factory.mktemp("data") / "hc-random.hdf5"
    proc = _launch(
        [ROOT / "sota_scripts" / "make_dataset.py", "random", "--env", "HalfCheetah-v5", "--steps", "1200"]
        + ["--out", path, "--seed", "1", "--num-envs", "1"],
        cwd=path.parent,
    )
    assert proc.returncode == 0, proc.stderr[-3000:]
    return path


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


def test_offline_stop_relaunch_and_finished_relaunch(tmp_path, cheetah_file):
    run_dir = tmp_path / "run"
    cmd = [OFFLINE, *OFFLINE_TINY, f"dataset.path={cheetah_file}", "optim.num_updates=600", f"hydra.run.dir={run_dir}"]
    log = tmp_path / "first.txt"
    with open(log, "w") as f:
        proc = subprocess.Popen([sys.executable, *map(str, cmd)], stdout=f, stderr=subprocess.STDOUT, env=_env())
    try:
        assert _wait_for_text(lambda: [run_dir / "evaluations.jsonl"], '"updates": 200', proc), log.read_text()[-3000:]
        proc.send_signal(signal.SIGUSR2)  # what SLURM sends before a time limit (sbatch --signal=USR2@...)
        assert proc.wait(timeout=120) == EXIT_INTERRUPTED, log.read_text()[-3000:]
    finally:
        if proc.poll() is None:
            proc.kill()
    assert "Stopped by SIGUSR2" in log.read_text()
    assert 200 <= read_manifest(run_dir)["step"] < 600
    again = _launch(cmd, tmp_path)
    assert again.returncode == 0, again.stderr[-3000:]
    summary = json.loads((run_dir / "summary.json").read_text())
    assert summary["finished"] and summary["updates"] == 600
    assert _evals(run_dir, "updates") == [100, 200, 300, 400, 500, 600]
    before = _snapshot(run_dir)
    third = _launch(cmd, tmp_path)
    assert third.returncode == 0 and "Already finished" in third.stdout, third.stderr[-3000:]
    assert _snapshot(run_dir) == before


# ------------------------------------------------------------------------------------ joblib launcher
@pytest.mark.parametrize("stop", ["SIGTERM to the launcher", "Ctrl-C to the process group"])
def test_a_stopped_joblib_sweep_checkpoints_every_running_run_and_the_same_command_finishes_it(tmp_path, stop):
    """A SIGTERM to the joblib_local launcher alone, or a Ctrl-C in its terminal (SIGINT to the launcher
    and its workers at once): every running run stops with its checkpoint (joblib does not end the
    others when the first returns), the job not yet started never starts, the launcher waits for them
    and exits 75; no worker trains on as an orphan. Launched again, the sweep finishes with every
    evaluation of every run exactly once."""
    from torchrl_atq.recipes.run.relaunch import lock_run_dir

    sweep = tmp_path / "sweep"
    jobs = ["-m", "hydra/launcher=joblib_local", "hydra.launcher.n_jobs=2", "seed=0,1,2"]
    cmd = [ONLINE, *jobs, *TINY, "collector.total_frames=600", f"hydra.sweep.dir={sweep}"]
    log = tmp_path / "launcher.txt"
    with open(log, "w") as f:
        launcher = subprocess.Popen(
            [sys.executable, *map(str, cmd)], stdout=f, stderr=subprocess.STDOUT, env=_env(), start_new_session=True
        )
    try:
        t0 = time.time()
        while len(list(sweep.glob("*/evaluations.jsonl"))) < 2 and launcher.poll() is None and time.time() - t0 < 240:
            time.sleep(0.2)
        assert launcher.poll() is None, log.read_text()[-3000:]
        if stop.startswith("SIGTERM"):
            launcher.send_signal(signal.SIGTERM)
        else:
            os.killpg(launcher.pid, signal.SIGINT)  # what a terminal sends on Ctrl-C
        assert launcher.wait(timeout=120) == EXIT_INTERRUPTED, log.read_text()[-3000:]
    finally:
        if launcher.poll() is None:
            os.killpg(launcher.pid, signal.SIGKILL)
    runs = _sweep_runs(sweep)
    assert len(runs) == 2, log.read_text()[-3000:]  # the third job never started
    assert "Not started: the sweep was stopped" in log.read_text()
    name = "SIGTERM" if stop.startswith("SIGTERM") else "SIGINT"
    for run in runs:
        summary = json.loads((run / "summary.json").read_text())
        assert summary["interrupted"] == name and not summary["finished"], summary
        assert read_manifest(run / "checkpoints")["step"] == summary["frames"] < 600  # its stop checkpoint
        t0 = time.time()
        while True:  # the worker has exited: its lock is free
            try:
                lock_run_dir(run).close()
                break
            except RunDirError:
                assert time.time() - t0 < 60, "a worker went on running after its launcher stopped"
                time.sleep(0.2)
    again = _launch(cmd, tmp_path)
    assert again.returncode == 0, again.stdout[-3000:] + again.stderr[-3000:]
    runs = _sweep_runs(sweep)
    assert len(runs) == 3 and not (sweep / STOP_FILE).exists()
    for run in runs:
        summary = json.loads((run / "summary.json").read_text())
        assert summary["finished"] and summary["frames"] == 600 and summary["replay_buffer_len"] == 600
        assert summary["updates"] == 600 - 100 + 50  # from the batch that reaches init_random_frames
        assert _evals(run) == [100, 200, 300, 400, 500, 600]


# ------------------------------------------------------------------------------------ submitit launcher
SUBMITIT = [
    "-m",
    "hydra/launcher=submitit_local",
    "hydra.launcher.timeout_min=10",
    "seed=0,1",
]


def _sweep_runs(root):
    return sorted(p.parent for p in root.rglob("config.yaml") if ".hydra" not in p.parts)


def test_submitit_sweep_launched_again_keeps_both_records(tmp_path):
    sweep = tmp_path / "sweep"
    cmd = [ONLINE, *SUBMITIT, *TINY, "collector.total_frames=200", f"hydra.sweep.dir={sweep}"]
    first = _launch(cmd, tmp_path, timeout=400)
    assert first.returncode == 0, first.stderr[-3000:]
    runs = _sweep_runs(sweep)
    assert len(runs) == 2 and all(_evals(r) == [100, 200] for r in runs)
    before = {r: _snapshot(r) for r in runs}
    again = _launch(cmd, tmp_path, timeout=400)
    assert again.returncode == 0, again.stderr[-3000:]
    assert _sweep_runs(sweep) == runs
    assert {r: _snapshot(r) for r in runs} == before
    logs = "".join(p.read_text() for p in (sweep / ".submitit").rglob("*_log.out"))
    assert logs.count("Already finished") == 2


def test_submitit_jobs_stopped_by_the_scheduler_are_requeued_and_finish(tmp_path):
    """Job 0's task gets SIGUSR2 (a time limit), job 1's controller SIGTERM (forwarded to its task, as at
    a preemption): each checkpoints, submitit requeues it, and the requeued job continues in its own run
    dir, although the sweep dir is timestamped to the microsecond."""
    root = tmp_path / "multirun"
    cmd = [ONLINE, *SUBMITIT, *TINY, "collector.total_frames=500", f"hydra.sweep.dir={root}/" + "${now:%H%M%S-%f}"]
    log = tmp_path / "launcher.txt"
    with open(log, "w") as f:
        launcher = subprocess.Popen(
            [sys.executable, *map(str, cmd)], stdout=f, stderr=subprocess.STDOUT, env=_env(), cwd=tmp_path
        )
    try:
        sent = {}
        t0 = time.time()
        while len(sent) < 2 and time.time() - t0 < 300 and launcher.poll() is None:
            for out in root.glob("*/.submitit/*/*_0_log.out"):
                job = int(out.parent.name)  # submitit_local: the job id is its controller's pid
                if job not in sent and "frames=200" in out.read_text(errors="replace"):
                    if not sent:
                        tasks = child_pids(job)
                        assert len(tasks) == 1
                        os.kill(tasks[0], signal.SIGUSR2)
                        sent[job] = "SIGUSR2"
                    else:
                        os.kill(job, signal.SIGTERM)
                        sent[job] = "SIGTERM"
            time.sleep(0.2)
        assert len(sent) == 2, log.read_text()[-3000:]
        assert launcher.wait(timeout=400) == 0, log.read_text()[-3000:]
    finally:
        if launcher.poll() is None:
            launcher.kill()
    (sweep,) = list(root.iterdir())  # one sweep dir: the requeued jobs did not start a new one
    runs = _sweep_runs(sweep)
    assert len(runs) == 2
    for run in runs:
        summary = json.loads((run / "summary.json").read_text())
        assert summary["finished"] and summary["frames"] == 500 and summary["replay_buffer_len"] == 500
        assert summary["updates"] == 500 - 100 + 50
        assert _evals(run) == [100, 200, 300, 400, 500]
    job_logs = {int(p.parent.name): p.read_text() for p in sweep.glob(".submitit/*/*_0_log.out")}
    for job, name in sent.items():
        assert f"Stopped by {name}" in job_logs[job]
        assert "launched again in its run dir" in job_logs[job]  # the requeued task continued the run
    shutil.rmtree(root)


@pytest.mark.parametrize(
    "script, preset, extra, jobs, timeout_min",
    [
        (ONLINE, "fig2", [], 108, 720),
        (OFFLINE, "data_fraction", ["hydra.launcher.timeout_min=1440"], 18, 1440),
    ],
    ids=["online fig2", "offline data_fraction"],
)
def test_the_cluster_guide_commands_submit_one_slurm_array_with_the_requeue_settings(
    tmp_path, script, preset, extra, jobs, timeout_min
):
    """docs/online.md's SLURM commands, run as written up to the cluster: the ``slurm`` launcher preset
    composes, submitit writes one job array for the whole grid with SLURM's warning signal before the
    time limit, and every job pickles its own overrides and the fixed sweep dir. The ``sbatch`` put on
    PATH keeps the submission file and refuses it, as a machine that is not a cluster would."""
    from submitit.core.utils import DelayedSubmission

    bin_dir, record, sweep = tmp_path / "bin", tmp_path / "submission.sh", tmp_path / "runs" / preset
    bin_dir.mkdir()
    (bin_dir / "sbatch").write_text(
        f'#!/bin/sh\ncp "$1" {record}\necho "sbatch: error: not a cluster (submission kept)" >&2\nexit 1\n'
    )
    (bin_dir / "srun").write_text('#!/bin/sh\necho "srun: not a cluster" >&2\nexit 1\n')  # submitit looks for it
    for tool in bin_dir.iterdir():
        tool.chmod(0o755)
    env = {**_env(), "PATH": f"{bin_dir}{os.pathsep}{os.environ['PATH']}"}
    cmd = [sys.executable, str(script), "-m", f"experiment={preset}", "hydra/launcher=slurm"]
    cmd += ["hydra.launcher.partition=gpu", *extra, f"hydra.sweep.dir={sweep}"]
    out = subprocess.run(cmd, capture_output=True, text=True, env=env, cwd=tmp_path, timeout=300)
    assert out.returncode != 0 and "not a cluster (submission kept)" in out.stderr, out.stderr[-3000:]
    flags = {
        line.split()[1].split("=", 1)[0]: line.split()[1].partition("=")[2]
        for line in record.read_text().splitlines()
        if line.startswith("#SBATCH ")
    }
    assert flags["--array"] == f"0-{jobs - 1}%{min(jobs, 64)}"  # one array, at most 64 at once (array_parallelism)
    assert flags["--signal"] == "USR2@300"  # signal_delay_s: the warning the runs checkpoint on
    assert flags["--time"] == str(timeout_min)
    assert flags["--open-mode"] == "append"  # a requeued job's log goes on after the first attempt's
    assert (flags["--partition"], flags["--gpus-per-node"], flags["--cpus-per-task"]) == ("gpu", "1", "4")
    assert "-m submitit.core._submit" in record.read_text()
    submissions = [DelayedSubmission.load(p) for p in (sweep / ".submitit").glob("*.pkl")]
    assert len(submissions) == jobs
    overrides = {tuple(sorted(s.args[0])) for s in submissions}
    assert len(overrides) == jobs and all(f"experiment={preset}" in o for o in overrides)
    assert sorted(s.args[2] for s in submissions) == list(range(jobs))  # job numbers: one run dir each
    launcher = submissions[0].function
    assert callable(launcher.checkpoint)  # what submitit calls on the signal, to requeue the job
    assert str(launcher.config.hydra.sweep.dir) == str(sweep)
    assert launcher.params["max_num_timeout"] == 3
