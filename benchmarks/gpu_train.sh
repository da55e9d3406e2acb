#!/usr/bin/env bash
# Train the paper-size preset (the paper's 72 bi-LSTMs, h=32, 100 epochs with early stopping)
# on ONE GPU in one device call, evaluate it on unseen subjects, and time the training step of
# both FEM designs there. Self-contained: generates its own cohort (no data travels).
# Run from the repository root:  bash benchmarks/gpu_train.sh   (results land in $OUT)
#   $OUT/gpu_train_paper.txt / .json      jexo train --config paper: log, report, evaluation
#   $OUT/gpu_train_throughput.json/.txt   training windows/s through all nets, both designs
set -euo pipefail
OUT=${OUT:-out}
mkdir -p "$OUT"
export PYTHONPATH="$PWD${PYTHONPATH:+:$PYTHONPATH}"
export JEXO_CACHE_DIR="${TMPDIR:-/tmp}/jexo-cache"
WORK="${TMPDIR:-/tmp}/jexo-gpu-train"
rm -rf "$WORK" && mkdir -p "$WORK"
python3 -c "import jax; print('jax', jax.__version__, jax.devices())" | tee "$OUT/gpu_train_paper.txt"
nvidia-smi --query-gpu=name,driver_version,memory.total --format=csv,noheader | tee -a "$OUT/gpu_train_paper.txt" || true
python3 -m jexo.cli generate --out "$WORK/cohort" >/dev/null
python3 -m jexo.cli generate --out "$WORK/unseen" --subjects 3 --seed 1001 >/dev/null
# 1. Throughput first (short), so a slow training run still leaves numbers behind.
timeout 90 python3 benchmarks/train_throughput.py --impls jexo-batched jexo-conv --h 32 \
  --batch 256 --steps 10 --json "$OUT/gpu_train_throughput.json" \
  | tee "$OUT/gpu_train_throughput.txt" || echo "throughput run failed or timed out" >>"$OUT/gpu_train_throughput.txt"
# 2. The paper-size preset (at most 5.5 minutes; --max-epochs caps the paper's 100 if slower), then its evaluation on the unseen subjects.
start=$(date +%s)
timeout 330 python3 -m jexo.cli train --data "$WORK/cohort" --out "$WORK/paper" --config paper \
  --max-epochs "${PAPER_MAX_EPOCHS:-100}" --quiet 2>&1 | tail -n 5 | tee -a "$OUT/gpu_train_paper.txt" || echo "paper training stopped (timeout 330 s)" | tee -a "$OUT/gpu_train_paper.txt"
echo "paper preset wall: $(( $(date +%s) - start )) s" | tee -a "$OUT/gpu_train_paper.txt"
if [ -f "$WORK/paper/controller/CURRENT" ]; then
  python3 -m jexo.cli evaluate --model "$WORK/paper" --data "$WORK/unseen" \
    --json "$OUT/gpu_train_paper.json" | tee -a "$OUT/gpu_train_paper.txt"
  python3 - "$WORK/paper/train_report.json" "$OUT/gpu_train_paper.txt" <<'PY'
import json, sys
r = json.load(open(sys.argv[1]))
line = (f"train seconds {r['seconds']}, FEM epochs {r['fem']['epochs']} ({r['fem']['seconds']} s), "
        f"CPM epochs {r['cpm']['epochs']} ({r['cpm']['seconds']} s)")
print(line); open(sys.argv[2], "a").write(line + "\n")
PY
fi
