#!/usr/bin/env bash
# GPU benchmarks for ONE device call on an H100 (jax 0.11 / CUDA, Python 3.12, no network).
# Run from the repository root:  bash benchmarks/gpu.sh   (results land in $OUT, default ./out)
#   - single-step latency, h=32, N in {32, 256, 1024}: impls xla + reference (unroll 1), xla (30)
#   - batched throughput, B in {1, 64, 1024, 4096}, impl xla (the batched layout), unroll 1, 30
set -euo pipefail
OUT=${OUT:-out}
mkdir -p "$OUT"
export PYTHONPATH="$PWD${PYTHONPATH:+:$PYTHONPATH}"
export JEXO_CACHE_DIR="${TMPDIR:-/tmp}/jexo-cache"
python3 - <<'PY'
import jax
print("jax", jax.__version__, "devices", jax.devices())
PY
nvidia-smi --query-gpu=name,driver_version,memory.total --format=csv,noheader || true
# unroll 1 with both impls; unroll 30 (one straight-line step body) with the xla impl only.
for u in 1 30; do
  impls=$([ "$u" = 1 ] && echo xla,reference || echo xla)
  python3 -m jexo.cli bench latency --impl "$impls" --h 32 --n 32,256,1024 \
    --baselines none --unroll "$u" --repeats 100 --rounds 3 \
    --json "$OUT/gpu_latency_unroll$u.json" | tee "$OUT/gpu_latency_unroll$u.txt"
  python3 -m jexo.cli bench throughput --impl xla --h 32 --n 256 --batches 1,64,1024,4096 \
    --unroll "$u" --repeats 50 --rounds 3 \
    --json "$OUT/gpu_throughput_unroll$u.json" | tee "$OUT/gpu_throughput_unroll$u.txt"
done
