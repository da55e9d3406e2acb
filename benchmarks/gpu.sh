#!/usr/bin/env bash
# GPU benchmarks for device calls on one H100/H200 (jax 0.11 / CUDA, Python 3.12, no network).
# Run from the repository root:  bash benchmarks/gpu.sh PART   (results land in $OUT, default ./out)
#   latency : single step, h=32, N=256, impls xla (baseline), pallas, fast; + xla with the
#             whole scan captured as a CUDA graph (XLA command buffers incl. WHILE)
#   batch   : batched throughput, B in {1, 1024, 4096}, impls xla, pallas, fast
#   sim     : closed-loop simulation throughput (benchmarks/sim_throughput.py), B in {1024, 4096}
#   all     : the three in turn
# Each part is bounded by `timeout` so that what finished still comes back.
set -uo pipefail
OUT=${OUT:-out}
PART=${1:-all}
mkdir -p "$OUT"
export PYTHONPATH="$PWD${PYTHONPATH:+:$PYTHONPATH}" PYTHONUNBUFFERED=1
export JEXO_CACHE_DIR="${TMPDIR:-/tmp}/jexo-cache"
GRAPH_FLAGS="--xla_gpu_enable_command_buffer=FUSION,CUBLAS,CUBLASLT,CUSTOM_CALL,CUDNN,WHILE,CONDITIONAL --xla_gpu_graph_min_graph_size=1"
python3 -c "import jax; print('jax', jax.__version__, 'devices', jax.devices())"
nvidia-smi --query-gpu=name,driver_version,memory.total --format=csv,noheader || true

latency() {
  timeout 240 python3 -m jexo.cli bench latency --impl xla,pallas,fast --h 32 --n 256 \
    --baselines none --repeats 100 --rounds 3 --json "$OUT/gpu_latency.json" \
    > "$OUT/gpu_latency.txt" 2>&1
  echo "latency rc=$?"; grep -E "^ +(xla|pallas|fast) " "$OUT/gpu_latency.txt"
  XLA_FLAGS="$GRAPH_FLAGS" timeout 120 python3 -m jexo.cli bench latency --impl xla,pallas \
    --h 32 --n 256 --baselines none --repeats 100 --rounds 3 --unroll 30 \
    --json "$OUT/gpu_latency_graph.json" > "$OUT/gpu_latency_graph.txt" 2>&1
  echo "latency (CUDA graphs, unroll 30) rc=$?"
  grep -E "^ +(xla|pallas) .* step " "$OUT/gpu_latency_graph.txt"
}

batch() {
  timeout 200 python3 -m jexo.cli bench throughput --impl xla,pallas,fast --h 32 --n 256 \
    --batches 1,1024,4096 --repeats 20 --rounds 2 --json "$OUT/gpu_throughput.json" \
    > "$OUT/gpu_throughput.txt" 2>&1
  echo "throughput rc=$?"; grep -E "^ +(xla|pallas|fast) " "$OUT/gpu_throughput.txt"
}

sim() {
  for impl in fast xla; do
    timeout 200 python3 benchmarks/sim_throughput.py --batches 1024,4096 --duration 2 \
      --repeats 1 --controller-impl "$impl" --json "$OUT/gpu_sim_throughput_$impl.json" 2>&1 \
      | grep -v -i "warp"
    echo "sim ($impl) rc=$?"
  done
}

case "$PART" in
  latency) latency ;;
  batch) batch ;;
  sim) sim ;;
  all) latency; batch; sim ;;
  *) echo "usage: bash benchmarks/gpu.sh [latency|batch|sim|all]"; exit 2 ;;
esac
