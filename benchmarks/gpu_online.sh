#!/usr/bin/env bash
# GPU check of the online recipe: HalfCheetah-v5 with the paper's settings (Table 2: M=10,
# beta=0.00015; 256x256 networks, batch 256, lr 3e-4), ATQ then SAC, inside a ~12-minute budget.
#
#   bash benchmarks/gpu_online.sh            # from the repository root, on a CUDA machine
#   PER_RUN_S=300 OUT=runs/gpu_online bash benchmarks/gpu_online.sh
#
# Each run is stopped by SIGTERM after PER_RUN_S seconds (the recipe checkpoints at the end of the
# current batch and exits with status 75; `resume=<run dir>` would continue it). Prints, per
# estimator, the frames reached, updates/s over the run, the mean points per actor update and
# the evaluation returns, then writes the plots and a summary table under $OUT/fig.
set -uo pipefail
cd "$(dirname "$0")/.."
PER_RUN_S=${PER_RUN_S:-320}
OUT=${OUT:-runs/gpu_online}
SEED=${SEED:-0}
DEVICE=${DEVICE:-cuda}   # DEVICE=cpu PER_RUN_S=30 checks the plumbing on a machine without a GPU
EXTRA=${EXTRA:-}         # more Hydra overrides, e.g. EXTRA="compile.compile=true"
if [ "$DEVICE" = cuda ]; then
  python -c "import torch, sys; sys.exit(0 if torch.cuda.is_available() else 'gpu_online.sh: no CUDA device')" || exit 1
  nvidia-smi --query-gpu=name,memory.total --format=csv,noheader || true
fi

for est in atq sac; do
  echo "=== HalfCheetah-v5 estimator=$est (M=10) for ${PER_RUN_S}s ==="
  timeout --preserve-status -s TERM -k 90 "$PER_RUN_S" python sota_scripts/atq_sac_online.py \
    env=halfcheetah estimator=$est seed=$SEED device=$DEVICE num_threads=null \
    collector.total_frames=1000000 collector.init_random_frames=5000 \
    eval.interval_frames=10000 eval.episodes=3 checkpoint.interval_frames=0 \
    logger.log_interval_frames=1000 progress_bar=false hydra.run.dir="$OUT/$est" $EXTRA
  rc=$?
  if [ "$rc" -ne 0 ] && [ "$rc" -ne 75 ]; then echo "run $est failed with status $rc"; exit "$rc"; fi
done

python - "$OUT" <<'PY'
import json, sys
from pathlib import Path
from torchrl_atq.recipes.run.logging import read_scalars
out = Path(sys.argv[1])
print(f"{'estimator':10s} {'frames':>8s} {'updates':>8s} {'updates/s':>10s} {'points/upd':>10s}  eval returns (frames: return)")
for est in ("atq", "sac"):
    s = json.loads((out / est / "summary.json").read_text())
    sc = read_scalars(out / est / "logs")
    ups = [v for _, v in sc.get("train_updates_per_s", []) if v > 0]
    evals = ", ".join(f"{f}: {v:.0f}" for f, v in sc.get("eval_return", []))
    print(f"{est:10s} {s['frames']:8d} {s['updates']:8d} {sum(ups) / max(len(ups), 1):10.1f} "
          f"{s['mean_points_per_update']:10.2f}  {evals}")
PY
python sota_scripts/plot.py "$OUT" --out "$OUT/fig" --title "(${PER_RUN_S}s per run)" || true
python sota_scripts/plot.py "$OUT" --out "$OUT/fig_train" --metric train/episode_reward --title "(${PER_RUN_S}s per run)" || true
