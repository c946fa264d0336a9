#!/usr/bin/env bash
# One GPU check, under 10 minutes on one GPU (each step has a time cap; the caps add up to 570 s): the CUDA tests, the update cost on CUDA (fp32 / bf16 /
# TF32; vmap vs one call per critic; 2 and 10 critics; n up to 1024), torch.compile and CUDA graphs
# (inductor's reduce-overhead mode) for fixed-n estimators, and a 2-minute HalfCheetah-v5 ATQ run with
# the paper's M=10. Writes CSV + markdown under $OUT (default benchmarks/results/gpu/).
#
#   bash benchmarks/gpu_check.sh                         # from the repository root, on a CUDA machine
#   DEVICE=cpu QUICK=1 bash benchmarks/gpu_check.sh      # dry run of the plumbing on a CPU
set -uo pipefail
cd "$(dirname "$0")/.."
OUT=${OUT:-benchmarks/results/gpu}
DEVICE=${DEVICE:-cuda}
QUICK=${QUICK:-0}          # 1: tiny sizes (CPU dry run)
RUN_S=${RUN_S:-100}
mkdir -p "$OUT"
status=0
step() { echo; echo "=== $* ($(date +%T))"; }
if [ "$DEVICE" = cuda ]; then
  python -c "import torch, sys; sys.exit(0 if torch.cuda.is_available() else 'gpu_check.sh: no CUDA device')" || exit 1
  nvidia-smi --query-gpu=name,memory.total,driver_version --format=csv,noheader | tee "$OUT/device.txt"
fi
python -c "import torch, torchrl, tensordict; print('torch', torch.__version__, 'torchrl', torchrl.__version__, 'tensordict', tensordict.__version__)" | tee -a "$OUT/device.txt"

if [ "$QUICK" = 1 ]; then
  POINTS="1 16"; BIG_POINTS="1"; ROUNDS=2; CRITICS10_POINTS="16"; RUN_S=${RUN_S_QUICK:-40}
else
  POINTS="1 16 64 256 1024"; BIG_POINTS="64"; ROUNDS=7; CRITICS10_POINTS="1 16 64 256 1024"
fi

step "CUDA tests (every test named *cuda*), then the actor-term and update-step tests"
timeout 60 python -m pytest -q -x -k cuda tests/ 2>&1 | tail -3 | tee "$OUT/tests.txt"
[ "${PIPESTATUS[0]}" -eq 0 ] || status=1
timeout 60 python -m pytest -q -x tests/test_loss_precision.py tests/test_update_step.py 2>&1 | tail -3 | tee -a "$OUT/tests.txt"
[ "${PIPESTATUS[0]}" -eq 0 ] || status=1

step "update cost, 2 critics: fp32 / bf16 / TF32, vmap vs loop"
timeout 90 python benchmarks/update_cost.py --device "$DEVICE" --critics 2 --points $POINTS --dtypes float32 bfloat16 tf32 \
  --critic-calls loop vmap --rounds $ROUNDS --out "$OUT/critics2" || status=1

step "update cost, 10 critics (SAC-N): fp32 / bf16, vmap vs loop"
timeout 60 python benchmarks/update_cost.py --device "$DEVICE" --critics 10 --points $CRITICS10_POINTS --dtypes float32 bfloat16 \
  --critic-calls loop vmap --rounds $ROUNDS --out "$OUT/critics10" || status=1

step "torch.compile (inductor) and CUDA graphs of the loss and of the whole update, fixed n"
timeout 200 python benchmarks/update_cost.py --device "$DEVICE" --compile --critics 2 --points $BIG_POINTS --dtypes bfloat16 \
  --rounds $ROUNDS --out "$OUT/compile" || status=1

step "HalfCheetah-v5 ATQ, M=10 (Table 2 beta), ${RUN_S}s"
timeout --preserve-status -s TERM -k 60 "$RUN_S" python sota_scripts/atq_sac_online.py \
  env=halfcheetah estimator=atq seed=0 device="$DEVICE" num_threads=null loss.actor_critic_dtype=bfloat16 \
  collector.total_frames=1000000 collector.init_random_frames=5000 eval.interval_frames=10000 eval.episodes=3 \
  checkpoint.interval_frames=0 logger.log_interval_frames=1000 progress_bar=false hydra.run.dir="$OUT/halfcheetah_atq"
rc=$?
if [ "$rc" -ne 0 ] && [ "$rc" -ne 75 ]; then echo "HalfCheetah run failed with status $rc"; status=1; fi
python - "$OUT" <<'PY' || status=1
import json, sys
from pathlib import Path
from torchrl_atq.recipes.logging import read_scalars
out = Path(sys.argv[1])
run = out / "halfcheetah_atq"
s = json.loads((run / "summary.json").read_text())
sc = read_scalars(run / "logs")
ups = [v for _, v in sc.get("train_updates_per_s", []) if v > 0]
row = {"frames": s["frames"], "updates": s["updates"], "updates_per_s": round(sum(ups) / max(len(ups), 1), 1),
       "mean_points_per_update": round(s["mean_points_per_update"], 2), "best_eval": s.get("best_eval")}
(out / "halfcheetah_atq.md").write_text("| " + " | ".join(row) + " |\n|" + "---|" * len(row) + "\n| "
                                        + " | ".join(str(v) for v in row.values()) + " |\n")
print(row)
PY
step "done: status $status; results under $OUT"
exit $status
