#!/usr/bin/env bash
# One GPU check, inside 10 minutes on one GPU: what no CPU can show. Each step has a time cap (the caps
# add up to 570 s), prints its time, and appends `step,status,seconds` to $OUT/steps.csv as it ends, so
# a timeout keeps what ran. Steps:
#   1. the CUDA tests (every test named *cuda*) and tests/test_gpu_path.py;
#   2. host syncs per update counted with torch.cuda.set_sync_debug_mode (benchmarks/gpu_syncs.py);
#   3. an online ATQ run on the GPU with memmap replay, stopped by SIGTERM (checkpoint, exit 75);
#   4. its GPU checkpoint loaded on the CPU (load_actor, make_dataset.py medium), with no GPU visible;
#   5. the same run resumed on the CPU, then again on the GPU: every evaluation frame once;
#   6. compile.cudagraphs=true with estimator=sac and with qmc at a fixed base level;
#   7. CrossQ and TQC with ATQ on the GPU;
#   8. the offline recipe on the GPU on the dataset of step 4, its checkpoint loaded on the CPU;
#   9. the update cost on CUDA (fp32 / bf16, vmap vs loop, 2 and 10 critics).
# Results (CSV, markdown, logs, run dirs) under $OUT (default benchmarks/results/gpu/).
#
#   bash benchmarks/gpu_check.sh                         # from the repository root, on a CUDA machine
#   DEVICE=cpu QUICK=1 bash benchmarks/gpu_check.sh      # dry run of the plumbing on a CPU
set -uo pipefail
cd "$(dirname "$0")/.."
OUT=${OUT:-benchmarks/results/gpu}
DEVICE=${DEVICE:-cuda}
QUICK=${QUICK:-0}          # 1: tiny sizes (CPU dry run)
mkdir -p "$OUT"
echo "step,status,seconds" > "$OUT/steps.csv"
status=0
T0=$SECONDS
# run NAME CAP_S CMD...: one step with its time cap; its output in $OUT/NAME.log, its line in steps.csv
run() {
  local name=$1 cap=$2; shift 2
  local start=$SECONDS
  echo; echo "=== $name (cap ${cap}s, $(date +%T), ${start}s in)"
  timeout -k 10 "$cap" "$@" > "$OUT/$name.log" 2>&1
  local rc=$?
  tail -5 "$OUT/$name.log"
  echo "$name,$rc,$((SECONDS - start))" >> "$OUT/steps.csv"
  echo "--- $name: status $rc in $((SECONDS - start))s"
  return $rc
}
# a run stopped by SIGTERM after CAP_S seconds: 75 (checkpointed and stopped) or 0 (finished) are success
stopped_run() {
  local name=$1 cap=$2; shift 2
  local start=$SECONDS
  echo; echo "=== $name (SIGTERM after ${cap}s, $(date +%T))"
  timeout --preserve-status -s TERM -k 60 "$cap" "$@" > "$OUT/$name.log" 2>&1
  local rc=$?
  tail -3 "$OUT/$name.log"
  echo "$name,$rc,$((SECONDS - start))" >> "$OUT/steps.csv"
  echo "--- $name: status $rc in $((SECONDS - start))s"
  [ "$rc" -eq 0 ] || [ "$rc" -eq 75 ]
}
# a GPU image without the project's packages: the wheels benchmarks/gpu_wheels.py downloaded, carried here
if ! python -c "import torchrl, tensordict, gymnasium, hydra" 2>/dev/null && [ -d .gpu_wheels ]; then
  pip install -q --no-index --find-links .gpu_wheels -r .gpu_wheels/requirements.txt || exit 1
fi
export PYTHONPATH="$PWD${PYTHONPATH:+:$PYTHONPATH}"   # the project from this tree, installed or not
if [ "$DEVICE" = cuda ]; then
  python -c "import torch, sys; sys.exit(0 if torch.cuda.is_available() else 'gpu_check.sh: no CUDA device')" || exit 1
  nvidia-smi --query-gpu=name,memory.total,driver_version --format=csv,noheader | tee "$OUT/device.txt"
fi
python -c "import torch, torchrl, tensordict; print('torch', torch.__version__, 'torchrl', torchrl.__version__, 'tensordict', tensordict.__version__)" | tee -a "$OUT/device.txt"

if [ "$QUICK" = 1 ]; then
  RUN_S=25; SHORT_S=15; POINTS="1 16"; ROUNDS=2; CELLS=32; UPDATES=200; SMALL=(env.max_level=3)
  CROSSQ_CELLS=64
else
  RUN_S=45; SHORT_S=25; POINTS="1 16 64 256 1024"; ROUNDS=5; CELLS=256; UPDATES=1000; SMALL=()
  CROSSQ_CELLS=2048
fi
ONLINE=(python sota_scripts/atq_sac_online.py env=halfcheetah estimator=atq seed=0 num_threads=null
  network.num_cells=$CELLS collector.total_frames=1000000 collector.init_random_frames=1000
  eval.interval_frames=1000 eval.episodes=1 checkpoint.interval_frames=1000 logger.log_interval_frames=500
  progress_bar=false "${SMALL[@]}")
RUN="$OUT/online_atq"

CUDA_TESTS=(tests/test_gpu_path.py tests/test_loss_precision.py tests/test_config_refusals.py)
python -c "import scipy" 2>/dev/null && CUDA_TESTS+=(tests/test_qmc.py)   # gpu_wheels.py --skip scipy leaves it out
run tests 60 python -m pytest -q -x -k cuda "${CUDA_TESTS[@]}" || status=1
run gpu_path_tests 40 python -m pytest -q -x tests/test_gpu_path.py || status=1
run syncs 40 python benchmarks/gpu_syncs.py --device "$DEVICE" --out "$OUT/syncs" || status=1
cat "$OUT/syncs.log" | grep '^|' > "$OUT/syncs.md"

stopped_run online_gpu_memmap "$RUN_S" "${ONLINE[@]}" device="$DEVICE" replay_buffer.storage=memmap \
  replay_buffer.scratch_dir="$RUN/buffer" hydra.run.dir="$RUN" || status=1

run load_on_cpu 30 env CUDA_VISIBLE_DEVICES= python - "$RUN" <<'PY' || status=1
import sys, torch
from torchrl_atq.recipes.trained_models import load_actor
actor, checkpoint = load_actor(sys.argv[1])
print("loaded", checkpoint.path, "on", next(actor.parameters()).device, "cuda visible:", torch.cuda.is_available())
PY
run dataset_on_cpu 45 env CUDA_VISIBLE_DEVICES= python sota_scripts/make_dataset.py medium --policy "$RUN" \
  --steps 2000 --out "$OUT/hc-medium.hdf5" || status=1

stopped_run resume_on_cpu "$SHORT_S" "${ONLINE[@]}" device=cpu replay_buffer.storage=memmap \
  replay_buffer.scratch_dir="$RUN/buffer" hydra.run.dir="$RUN" || status=1
stopped_run resume_on_gpu "$SHORT_S" "${ONLINE[@]}" device="$DEVICE" replay_buffer.storage=memmap \
  replay_buffer.scratch_dir="$RUN/buffer" hydra.run.dir="$RUN" || status=1
run evaluations_once 15 python - "$RUN" <<'PY' || status=1
import json, sys
from pathlib import Path
frames = [json.loads(line)["frames"] for line in (Path(sys.argv[1]) / "evaluations.jsonl").read_text().splitlines()]
print("evaluation frames:", frames)
assert len(frames) == len(set(frames)) and frames == sorted(frames), "an evaluation repeated or out of order"
PY

if [ "$DEVICE" = cuda ]; then
  stopped_run cudagraphs_sac "$SHORT_S" "${ONLINE[@]}" device=cuda estimator=sac compile.cudagraphs=true \
    hydra.run.dir="$OUT/cudagraphs_sac" || status=1
  stopped_run cudagraphs_qmc "$SHORT_S" "${ONLINE[@]}" device=cuda estimator=qmc estimator.base_level=4 \
    estimator.max_level=5 compile.cudagraphs=true hydra.run.dir="$OUT/cudagraphs_qmc" || status=1
fi
stopped_run crossq_atq "$SHORT_S" "${ONLINE[@]}" device="$DEVICE" loss=crossq loss.critic_num_cells=$CROSSQ_CELLS hydra.run.dir="$OUT/crossq_atq" || status=1
stopped_run tqc_atq "$SHORT_S" "${ONLINE[@]}" device="$DEVICE" loss=tqc hydra.run.dir="$OUT/tqc_atq" || status=1

stopped_run offline_gpu 45 python sota_scripts/atq_sac_offline.py dataset=local_halfcheetah_medium \
  dataset.path="$OUT/hc-medium.hdf5" device="$DEVICE" num_threads=null optim.num_updates=$UPDATES \
  eval.interval_updates=$((UPDATES / 2)) eval.episodes=1 eval.final_episodes=1 eval.max_steps=200 \
  checkpoint.interval_updates=$((UPDATES / 2)) progress_bar=false hydra.run.dir="$OUT/offline_atq" || status=1
run offline_load_on_cpu 25 env CUDA_VISIBLE_DEVICES= python -c \
  "import sys; from torchrl_atq.recipes.trained_models import load_actor; load_actor(sys.argv[1]); print('loaded')" \
  "$OUT/offline_atq" || status=1

run update_cost 75 python benchmarks/update_cost.py --device "$DEVICE" --critics 2 10 --points $POINTS \
  --dtypes float32 bfloat16 --critic-calls loop vmap --rounds $ROUNDS --out "$OUT/update_cost" || status=1

echo; echo "=== done in $((SECONDS - T0))s: status $status; per step:"; column -s, -t "$OUT/steps.csv"
exit $status
