#!/usr/bin/env bash
# GPU benchmarks for device calls on one H100/H200 (jax 0.11 / CUDA, Python 3.12, no network).
# Run from the repository root:  bash benchmarks/gpu.sh PART   (results land in $OUT, default ./out)
#   latency : single step, h=32, N=256, impls xla (baseline), pallas, fast; + xla with the
#             whole scan captured as a CUDA graph (XLA command buffers incl. WHILE)
#   batch   : batched throughput, B in {1, 1024, 4096}, impls xla, pallas, fast
#   sim     : closed-loop simulation throughput (benchmarks/sim_throughput.py), B in {1024, 4096}
#   cpu     : the host CPU's kernel paths (AVX-512, AVX512-BF16, AMX where it has them) against
#             float64: tests/test_kernels_paths.py + tests/test_fused.py on JAX's CPU backend
#   all     : latency, batch, sim in turn
# Seconds per part: LATENCY_S, GRAPH_S, BATCH_S, SIM_S, CPU_S (defaults below); SIM_IMPLS:
# the controller impls of the sim part (default "fast xla").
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

cpu() {
  grep -m1 "model name" /proc/cpuinfo; grep -m1 -o -w -E "avx512f|avx512_bf16|amx_tile" /proc/cpuinfo \
    | sort -u | tr "\n" " "; echo
  JAX_PLATFORMS=cpu timeout "${CPU_S:-200}" python3 -m pytest -q -p no:cacheprovider \
    tests/test_kernels_paths.py tests/test_fused.py -k "not pallas and not gpu" \
    > "$OUT/gpu_host_cpu_paths.txt" 2>&1
  echo "host CPU kernel paths rc=$?"; tail -5 "$OUT/gpu_host_cpu_paths.txt"
  JAX_PLATFORMS=cpu python3 -c "from jexo.models import cpu_kernels as c; print(c.kernel_info())"
}

latency() {
  timeout "${LATENCY_S:-240}" python3 -m jexo.cli bench latency --impl xla,pallas,fast --h 32 --n 256 \
    --baselines none --repeats 100 --rounds 3 --json "$OUT/gpu_latency.json" \
    > "$OUT/gpu_latency.txt" 2>&1
  echo "latency rc=$?"; grep -E "^ +(xla|pallas|fast) " "$OUT/gpu_latency.txt"
  XLA_FLAGS="$GRAPH_FLAGS" timeout "${GRAPH_S:-120}" python3 -m jexo.cli bench latency --impl xla,pallas \
    --h 32 --n 256 --baselines none --repeats 100 --rounds 3 --unroll 30 \
    --json "$OUT/gpu_latency_graph.json" > "$OUT/gpu_latency_graph.txt" 2>&1
  echo "latency (CUDA graphs, unroll 30) rc=$?"
  grep -E "^ +(xla|pallas) .* step " "$OUT/gpu_latency_graph.txt"
}

batch() {
  timeout "${BATCH_S:-200}" python3 -m jexo.cli bench throughput --impl xla,pallas,fast --h 32 --n 256 \
    --batches 1,1024,4096 --repeats 20 --rounds 2 --json "$OUT/gpu_throughput.json" \
    > "$OUT/gpu_throughput.txt" 2>&1
  echo "throughput rc=$?"; grep -E "^ +(xla|pallas|fast) " "$OUT/gpu_throughput.txt"
}

sim() {
  for impl in ${SIM_IMPLS:-fast xla}; do
    timeout "${SIM_S:-200}" python3 benchmarks/sim_throughput.py --batches 1024,4096 --duration 2 \
      --repeats 1 --controller-impl "$impl" --arch "${SIM_ARCH:-paper}" \
      --json "$OUT/gpu_sim_throughput_${SIM_ARCH:-paper}_$impl.json" 2>&1 \
      | grep -v -i "warp"
    echo "sim ($impl) rc=$?"
  done
}

case "$PART" in
  latency) latency ;;
  batch) batch ;;
  sim) sim ;;
  cpu) cpu ;;
  all) latency; batch; sim ;;
  *) echo "usage: bash benchmarks/gpu.sh [latency|batch|sim|cpu|all]"; exit 2 ;;
esac
