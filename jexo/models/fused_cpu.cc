// CPU kernels for the stacked FEM/CPM ensembles, called from JAX through the XLA FFI.
//
// Why a kernel (../../shared/DESIGN.md, traps): XLA-CPU runs a recurrent step of all 144
// LSTMs as one batched matvec that streams 2.4 MB of weights per step (~80-140 us, 60 steps),
// and the 48 small CPM MLPs at 40-60 GFLOP/s. Here the loop order is turned around: one work
// item is ONE net (one LSTM direction of one head, or one MLP), run start to end while its
// weights (16-48 KB) sit in L1/L2; items are spread over XLA's intra-op thread pool.
//
// Layouts are the stacked params' own (jexo/models/ensemble.py) with the (member, head) axes
// merged into one G axis, so JAX passes them with a free reshape:
//   jexo_bilstm: x (Gx, T, I) with Gx in {1, G}; w_in (G, 2, I, 4H); w_rec (G, 2, H, 4H);
//                b (G, 2, 4H) -> y (G, T, 2H) = [forward, backward] states at each time.
//                Gates (i, f, g, o), Keras order; direction 1 reads time reversed.
//   jexo_mlp:    x (Gx, N, I) with Gx in {1, G}; then pairs w_l (G, in_l, out_l), b_l (G, out_l)
//                -> y (G, N, out_last); ReLU after hidden layers, tanh after the last.
#include <immintrin.h>
#include <sched.h>
#include <sys/syscall.h>
#include <unistd.h>

#include <algorithm>
#include <atomic>
#include <chrono>
#include <condition_variable>
#include <cmath>
#include <cstdint>
#include <cstdlib>
#include <cstring>
#include <functional>
#include <memory>
#include <mutex>
#include <thread>
#include <vector>

#include "xla/ffi/api/ffi.h"

namespace ffi = xla::ffi;

namespace {

enum Act { kNone = 0, kRelu = 1, kTanh = 2 };

// ---- threading: items pulled from an atomic counter by the caller and helper threads ----
// XLA's intra-op pool (ffi::ThreadPool) ran a task scheduled from inside a kernel only after
// the kernel's own thread had finished (measured: all items on one thread), so the kernels
// keep their own helpers: cores - 1 threads that spin briefly after a job (a step makes
// two kernel calls, FEM and CPM), then sleep on a condition variable.
struct ForState {
  std::atomic<int64_t> next{0};
  std::atomic<int64_t> finished{0};
};

int Cores() {
  static const int cores = [] {
    if (const char* env = std::getenv("JEXO_KERNEL_THREADS")) return std::max(1, atoi(env));
    cpu_set_t set;
    if (sched_getaffinity(0, sizeof(set), &set) == 0) return std::max(1, CPU_COUNT(&set));
    return std::max(1, static_cast<int>(std::thread::hardware_concurrency()));
  }();
  return cores;
}

// A pause that yields the core now and then: on an oversubscribed machine a pure spin
// would burn the time slice the thread it waits for needs.
inline void Relax() {
  thread_local unsigned spins = 0;
  if (++spins % 64 == 0) sched_yield();
  else _mm_pause();
}

// How long an idle helper spins before it sleeps: a step's FEM and CPM calls are ~0.3 ms
// of XLA work apart (sampling, fits), and a sleeping thread wakes up late.
constexpr int kSpinMicros = 1000;

class Helpers {
 public:
  static Helpers& Get() {
    static Helpers* helpers = new Helpers(Cores() - 1);  // leaked: threads outlive main
    return *helpers;
  }
  int size() const { return static_cast<int>(threads_); }
  void Post(std::shared_ptr<std::function<void()>> job) {
    {
      std::lock_guard<std::mutex> lock(mu_);
      job_ = std::move(job);
      epoch_.fetch_add(1, std::memory_order_release);
    }
    cv_.notify_all();
  }

 private:
  explicit Helpers(int n) : threads_(std::max(0, n)) {
    for (int i = 0; i < threads_; ++i) std::thread([this, i] { Pin(i); Loop(); }).detach();
  }
  // JEXO_PIN_THREADS=1: helper i stays on the (i+1)-th allowed core, so that on a quiet
  // machine its weights' cache lines stay where it runs (off by default: on a shared,
  // loaded machine a pinned thread cannot move away from a busy core).
  static void Pin(int i) {
    const char* env = std::getenv("JEXO_PIN_THREADS");
    if (env == nullptr || env[0] != '1') return;
    cpu_set_t allowed, one;
    if (sched_getaffinity(0, sizeof(allowed), &allowed) != 0) return;
    std::vector<int> cores;
    for (int c = 0; c < CPU_SETSIZE; ++c)
      if (CPU_ISSET(c, &allowed)) cores.push_back(c);
    if (cores.empty()) return;
    CPU_ZERO(&one);
    CPU_SET(cores[(i + 1) % cores.size()], &one);
    sched_setaffinity(0, sizeof(one), &one);  // 0: the calling (helper) thread
  }
  void Loop() {
    uint64_t seen = 0;
    for (;;) {
      const auto spin_until =
          std::chrono::steady_clock::now() + std::chrono::microseconds(kSpinMicros);
      while (epoch_.load(std::memory_order_acquire) == seen &&
             std::chrono::steady_clock::now() < spin_until)
        Relax();
      std::shared_ptr<std::function<void()>> job;
      {
        std::unique_lock<std::mutex> lock(mu_);
        cv_.wait(lock, [&] { return epoch_.load(std::memory_order_acquire) != seen; });
        seen = epoch_.load(std::memory_order_acquire);
        job = job_;
      }
      if (job) (*job)();
    }
  }
  const int threads_;
  std::mutex mu_;
  std::condition_variable cv_;
  std::atomic<uint64_t> epoch_{0};
  std::shared_ptr<std::function<void()>> job_;
};

template <typename F>
void ParallelFor(int64_t items, const F& body) {
  auto state = std::make_shared<ForState>();
  // A late helper finds no item left and touches only `state` (kept alive by its copy).
  auto work = [state, items, &body] {
    for (int64_t i; (i = state->next.fetch_add(1)) < items;) {
      body(i);
      state->finished.fetch_add(1, std::memory_order_release);
    }
  };
  Helpers& helpers = Helpers::Get();
  if (items > 1 && helpers.size() > 0)
    helpers.Post(std::make_shared<std::function<void()>>(work));
  work();
  while (state->finished.load(std::memory_order_acquire) < items) Relax();
}

// ---- C[r, :] = act(bias + A[r, :] @ W) for a tile of R rows ------------------------------
inline float Sigmoid(float z) { return 1.0f / (1.0f + std::exp(-z)); }

#ifdef __AVX512F__
// exp(x) to ~2 ulp: 2^n * 2^f, f in [-0.5, 0.5], degree-6 polynomial (Cephes coefficients).
inline __m512 Exp(__m512 x) {
  x = _mm512_min_ps(_mm512_max_ps(x, _mm512_set1_ps(-87.0f)), _mm512_set1_ps(87.0f));
  const __m512 t = _mm512_mul_ps(x, _mm512_set1_ps(1.44269504088896341f));
  const __m512 n = _mm512_roundscale_ps(t, _MM_FROUND_TO_NEAREST_INT | _MM_FROUND_NO_EXC);
  // r = x - n ln2 in two steps for accuracy, then e^r by its Taylor/minimax polynomial.
  __m512 r = _mm512_fnmadd_ps(n, _mm512_set1_ps(0.693359375f), x);
  r = _mm512_fnmadd_ps(n, _mm512_set1_ps(-2.12194440e-4f), r);
  __m512 p = _mm512_set1_ps(1.9875691500e-4f);
  p = _mm512_fmadd_ps(p, r, _mm512_set1_ps(1.3981999507e-3f));
  p = _mm512_fmadd_ps(p, r, _mm512_set1_ps(8.3334519073e-3f));
  p = _mm512_fmadd_ps(p, r, _mm512_set1_ps(4.1665795894e-2f));
  p = _mm512_fmadd_ps(p, r, _mm512_set1_ps(1.6666665459e-1f));
  p = _mm512_fmadd_ps(p, r, _mm512_set1_ps(5.0000001201e-1f));
  p = _mm512_fmadd_ps(p, _mm512_mul_ps(r, r), _mm512_add_ps(r, _mm512_set1_ps(1.0f)));
  return _mm512_scalef_ps(p, n);
}

// 1 / d by the 14-bit estimate plus one Newton step (~1e-7 relative; d >= 1 here).
inline __m512 Reciprocal(__m512 d) {
  const __m512 r = _mm512_rcp14_ps(d);
  return _mm512_mul_ps(r, _mm512_fnmadd_ps(d, r, _mm512_set1_ps(2.0f)));
}

inline __m512 SigmoidV(__m512 z) {
  const __m512 one = _mm512_set1_ps(1.0f);
  return Reciprocal(_mm512_add_ps(one, Exp(_mm512_sub_ps(_mm512_setzero_ps(), z))));
}

// tanh(z) = 1 - 2 / (1 + e^{2z}): no cancellation for large |z|, ~1e-7 absolute near 0.
inline __m512 TanhV(__m512 z) {
  const __m512 one = _mm512_set1_ps(1.0f);
  const __m512 e = Exp(_mm512_add_ps(z, z));
  return _mm512_fnmadd_ps(_mm512_set1_ps(2.0f), Reciprocal(_mm512_add_ps(one, e)), one);
}
#endif

#ifndef __AVX512F__
// ---- portable SIMD (every path without AVX-512): GCC/Clang vector extensions ----------------
// One source for AVX2 + FMA (8 lanes, one ymm register), NEON and the x86-64 baseline SSE2
// (4 lanes): the compiler lowers the vector types to the ISA it is told (-march), a * b + c
// to an FMA where there is one (-ffast-math contracts). 16 vector registers on all three,
// which sets the blockings below (at most 12 accumulators).
#define JEXO_PORTABLE_SIMD 1
#ifdef __AVX2__
constexpr int kLanes = 8;
#else
constexpr int kLanes = 4;
#endif
typedef float VF __attribute__((vector_size(4 * kLanes)));
typedef int32_t VI __attribute__((vector_size(4 * kLanes)));
typedef uint16_t VH __attribute__((vector_size(2 * kLanes)));

inline VF LoadV(const float* p) {
  VF v;
  std::memcpy(&v, p, sizeof v);
  return v;
}
inline VF LoadV(const uint16_t* p) {  // bf16 storage: the high half of an f32
  VH h;
  std::memcpy(&h, p, sizeof h);
  return (VF)(__builtin_convertvector(h, VI) << 16);
}
inline void StoreV(float* p, VF v) { std::memcpy(p, &v, sizeof v); }
inline VF Splat(float s) { return VF{} + s; }
inline VF MaxV(VF a, VF b) { return a > b ? a : b; }
inline VF MinV(VF a, VF b) { return a < b ? a : b; }

// exp(x) to ~2 ulp: 2^n * e^r, n = round(x / ln2), |r| <= ln2 / 2, the Cephes polynomial.
inline VF ExpV(VF x) {
  x = MinV(MaxV(x, Splat(-87.0f)), Splat(87.0f));
  const VF t = x * 1.44269504088896341f + 0.5f;
  VI n = __builtin_convertvector(t, VI);  // truncates: floor(t) for t >= 0, one more below
  n += (VI)(__builtin_convertvector(n, VF) > t);  // true is -1: floor(t) everywhere
  const VF fn = __builtin_convertvector(n, VF);
  VF r = x - fn * 0.693359375f;
  r = r - fn * -2.12194440e-4f;
  VF p = Splat(1.9875691500e-4f);
  p = p * r + 1.3981999507e-3f;
  p = p * r + 8.3334519073e-3f;
  p = p * r + 4.1665795894e-2f;
  p = p * r + 1.6666665459e-1f;
  p = p * r + 5.0000001201e-1f;
  p = p * (r * r) + (r + 1.0f);
  return p * (VF)((n + 127) << 23);
}

// 1 / d for d >= 1: the hardware estimate and one Newton step (~1e-7 relative) where there
// is one (a divide is ~4x its cost on AVX2 and sits on the LSTM's critical path), else 1 / d.
inline VF Reciprocal(VF d) {
#ifdef __AVX2__
  const VF r = (VF)_mm256_rcp_ps((__m256)d);
  return r * (2.0f - d * r);
#else
  return 1.0f / d;
#endif
}
inline VF SigmoidPV(VF z) { return Reciprocal(1.0f + ExpV(-z)); }
inline VF TanhPV(VF z) { return 1.0f - 2.0f * Reciprocal(1.0f + ExpV(z + z)); }

inline VF ActV(VF v, int act) {
  if (act == kRelu) return MaxV(v, VF{});
  if (act == kTanh) return TanhPV(v);
  return v;
}
inline float ActS(float v, int act) {
  return act == kRelu ? std::max(v, 0.0f) : (act == kTanh ? std::tanh(v) : v);
}

inline float WeightF(float w) { return w; }
inline float WeightF(uint16_t h) {
  const uint32_t u = static_cast<uint32_t>(h) << 16;
  float f;
  std::memcpy(&f, &u, 4);
  return f;
}

// R rows x NV vectors of c = act(bias + a @ w) from column j0: broadcasts of a meet weight
// vectors loaded once per k for all R rows.
template <int R, int NV, typename W>
inline void TileP(const float* a, int64_t lda, const W* w, int64_t ldw, const float* bias,
                  int64_t k_dim, int64_t j0, float* c, int64_t ldc, int act) {
  VF acc[R][NV];
  for (int v = 0; v < NV; ++v) {
    const VF b = LoadV(bias + j0 + kLanes * v);
    for (int r = 0; r < R; ++r) acc[r][v] = b;
  }
  const W* wj = w + j0;
  for (int64_t k = 0; k < k_dim; ++k) {
    VF wv[NV];
    for (int v = 0; v < NV; ++v) wv[v] = LoadV(wj + k * ldw + kLanes * v);
    for (int r = 0; r < R; ++r) {
      const VF av = Splat(a[r * lda + k]);
      for (int v = 0; v < NV; ++v) acc[r][v] = av * wv[v] + acc[r][v];
    }
  }
  for (int r = 0; r < R; ++r)
    for (int v = 0; v < NV; ++v) StoreV(c + r * ldc + j0 + kLanes * v, ActV(acc[r][v], act));
}

// R rows (R <= 6) over all n_dim columns: blocks of kNv vectors, then single vectors,
// then a scalar tail for columns past the last full vector.
template <int R, typename W>
void RowsP(const float* a, int64_t lda, const W* w, const float* bias, int64_t k_dim,
           int64_t n_dim, float* c, int64_t ldc, int act) {
  // 6 rows x 2 vectors (12 accumulators, 8 loads per 12 FMAs: FMA-bound) divides every CPM
  // and LSTM width; one row: 8 accumulators hide the FMA latency.
  constexpr int kNv = R == 1 ? 8 : (R >= 4 ? 2 : 4);
  constexpr int64_t kBlock = kNv * kLanes;
  int64_t j0 = 0;
  for (; j0 + kBlock <= n_dim; j0 += kBlock)
    TileP<R, kNv>(a, lda, w, n_dim, bias, k_dim, j0, c, ldc, act);
  for (; j0 + kLanes <= n_dim; j0 += kLanes)
    TileP<R, 1>(a, lda, w, n_dim, bias, k_dim, j0, c, ldc, act);
  for (int r = 0; r < R; ++r)
    for (int64_t j = j0; j < n_dim; ++j) {
      float s = bias[j];
      for (int64_t k = 0; k < k_dim; ++k) s += a[r * lda + k] * WeightF(w[k * n_dim + j]);
      c[r * ldc + j] = ActS(s, act);
    }
}

#endif

#ifdef __AVX512F__
// 16 weights as f32, from f32 or bf16 storage (bf16 = the high half of an f32).
inline __m512 LoadW(__mmask16 m, const float* p) { return _mm512_maskz_loadu_ps(m, p); }
inline __m512 LoadW(__mmask16 m, const uint16_t* p) {
  const __m256i h = _mm256_maskz_loadu_epi16(m, p);
  return _mm512_castsi512_ps(_mm512_slli_epi32(_mm512_cvtepu16_epi32(h), 16));
}

// One row: c = act(bias + a @ w), 64 columns a pass, k split over two accumulator sets to
// break the FMA dependency chain (the FEM dense layer: K = 1920, memory-bound). W is float
// or uint16_t (bf16 storage, f32 accumulation).
template <typename W>
void GemvRowT(const float* a, const W* w, const float* bias, int64_t k_dim, int64_t n_dim,
              float* c, int act) {
  for (int64_t j0 = 0; j0 < n_dim; j0 += 64) {
    __mmask16 m[4];
    __m512 acc[2][4];
    for (int v = 0; v < 4; ++v) {
      const int64_t left = n_dim - j0 - 16 * v;
      m[v] = left >= 16 ? 0xFFFF : (left <= 0 ? 0 : static_cast<__mmask16>((1u << left) - 1));
      acc[0][v] = _mm512_maskz_loadu_ps(m[v], bias + j0 + 16 * v);
      acc[1][v] = _mm512_setzero_ps();
    }
    int64_t k = 0;
    for (; k + 2 <= k_dim; k += 2)
      for (int s = 0; s < 2; ++s) {
        const __m512 av = _mm512_set1_ps(a[k + s]);
        const W* wr = w + (k + s) * n_dim + j0;
        for (int v = 0; v < 4; ++v)
          acc[s][v] = _mm512_fmadd_ps(av, LoadW(m[v], wr + 16 * v), acc[s][v]);
      }
    for (; k < k_dim; ++k) {
      const __m512 av = _mm512_set1_ps(a[k]);
      for (int v = 0; v < 4; ++v)
        acc[0][v] = _mm512_fmadd_ps(av, LoadW(m[v], w + k * n_dim + j0 + 16 * v),
                                    acc[0][v]);
    }
    for (int v = 0; v < 4; ++v) {
      __m512 r = _mm512_add_ps(acc[0][v], acc[1][v]);
      if (act == kRelu) r = _mm512_max_ps(r, _mm512_setzero_ps());
      if (act == kTanh) r = TanhV(r);
      _mm512_mask_storeu_ps(c + j0 + 16 * v, m[v], r);
    }
  }
}

void GemvRow(const float* a, const float* w, const float* bias, int64_t k_dim, int64_t n_dim,
             float* c, int act) {
  GemvRowT(a, w, bias, k_dim, n_dim, c, act);
}
#endif

template <int R>
void GemmTile(const float* a, int64_t lda, const float* w, const float* bias, int64_t k_dim,
              int64_t n_dim, float* c, int64_t ldc, int act) {
#ifdef __AVX512F__
  for (int64_t j0 = 0; j0 < n_dim; j0 += 32) {
    const int64_t left = n_dim - j0;
    const __mmask16 m0 = left >= 16 ? 0xFFFF : static_cast<__mmask16>((1u << left) - 1);
    const __mmask16 m1 =
        left >= 32 ? 0xFFFF : (left <= 16 ? 0 : static_cast<__mmask16>((1u << (left - 16)) - 1));
    const __m512 b0 = _mm512_maskz_loadu_ps(m0, bias + j0);
    const __m512 b1 = _mm512_maskz_loadu_ps(m1, bias + j0 + 16);
    __m512 acc0[R], acc1[R];
    for (int r = 0; r < R; ++r) acc0[r] = b0, acc1[r] = b1;
    for (int64_t k = 0; k < k_dim; ++k) {
      const __m512 w0 = _mm512_maskz_loadu_ps(m0, w + k * n_dim + j0);
      const __m512 w1 = _mm512_maskz_loadu_ps(m1, w + k * n_dim + j0 + 16);
      for (int r = 0; r < R; ++r) {
        const __m512 av = _mm512_set1_ps(a[r * lda + k]);
        acc0[r] = _mm512_fmadd_ps(av, w0, acc0[r]);
        acc1[r] = _mm512_fmadd_ps(av, w1, acc1[r]);
      }
    }
    for (int r = 0; r < R; ++r) {
      if (act == kRelu) {
        acc0[r] = _mm512_max_ps(acc0[r], _mm512_setzero_ps());
        acc1[r] = _mm512_max_ps(acc1[r], _mm512_setzero_ps());
      }
      _mm512_mask_storeu_ps(c + r * ldc + j0, m0, acc0[r]);
      _mm512_mask_storeu_ps(c + r * ldc + j0 + 16, m1, acc1[r]);
    }
  }
  if (act == kTanh)
    for (int r = 0; r < R; ++r)
      for (int64_t j = 0; j < n_dim; ++j) c[r * ldc + j] = std::tanh(c[r * ldc + j]);
#else
  RowsP<R>(a, lda, w, bias, k_dim, n_dim, c, ldc, act);
#endif
}

// All rows: tiles of 8 (6 with the portable SIMD: its 16 registers), then 4, 2, 1 rows.
void Gemm(const float* a, int64_t lda, int64_t rows, const float* w, const float* bias,
          int64_t k_dim, int64_t n_dim, float* c, int64_t ldc, int act) {
  int64_t r = 0;
#ifdef JEXO_PORTABLE_SIMD
  for (; r + 6 <= rows; r += 6)
    GemmTile<6>(a + r * lda, lda, w, bias, k_dim, n_dim, c + r * ldc, ldc, act);
#endif
  for (; r + 8 <= rows; r += 8)
    GemmTile<8>(a + r * lda, lda, w, bias, k_dim, n_dim, c + r * ldc, ldc, act);
  if (r + 4 <= rows) {
    GemmTile<4>(a + r * lda, lda, w, bias, k_dim, n_dim, c + r * ldc, ldc, act);
    r += 4;
  }
  if (r + 2 <= rows) {
    GemmTile<2>(a + r * lda, lda, w, bias, k_dim, n_dim, c + r * ldc, ldc, act);
    r += 2;
  }
#ifdef __AVX512F__
  for (; r < rows; ++r) GemvRow(a + r * lda, w, bias, k_dim, n_dim, c + r * ldc, act);
#else
  for (; r < rows; ++r) GemmTile<1>(a + r * lda, lda, w, bias, k_dim, n_dim, c + r * ldc, ldc, act);
#endif
}

// The MLPs' output layer: y = tanh(b + h @ w) for `rows` rows of h (row stride ldh), w (k,
// out). The usual 16 -> 1 as 16 rows at a time (a dot per row, one vector tanh), else Gemm.
void OutputLayer(const float* h, int64_t ldh, int64_t rows, int64_t k, int64_t out,
                 const float* w, const float* b, float* y) {
#ifdef __AVX512F__
  if (out == 1 && k <= 16) {
    const __mmask16 m = static_cast<__mmask16>((1u << k) - 1);
    const __m512 wv = _mm512_maskz_loadu_ps(m, w);
    for (int64_t r0 = 0; r0 < rows; r0 += 16) {
      const int64_t n = std::min<int64_t>(16, rows - r0);
      alignas(64) float dots[16] = {};
      for (int64_t r = 0; r < n; ++r)
        dots[r] = _mm512_reduce_add_ps(_mm512_mul_ps(_mm512_maskz_loadu_ps(m, h + (r0 + r) * ldh),
                                                     wv));
      const __m512 v = TanhV(_mm512_add_ps(_mm512_load_ps(dots), _mm512_set1_ps(b[0])));
      _mm512_mask_storeu_ps(y + r0, static_cast<__mmask16>((1u << n) - 1), v);
    }
    return;
  }
#else
  if (out == 1) {
    for (int64_t r0 = 0; r0 < rows; r0 += kLanes) {
      const int64_t n = std::min<int64_t>(kLanes, rows - r0);
      alignas(64) float dots[kLanes] = {};
      for (int64_t r = 0; r < n; ++r) {
        const float* hr = h + (r0 + r) * ldh;
        VF acc{};
        int64_t j = 0;
        for (; j + kLanes <= k; j += kLanes) acc = LoadV(hr + j) * LoadV(w + j) + acc;
        float s = b[0];
        for (int l = 0; l < kLanes; ++l) s += acc[l];
        for (; j < k; ++j) s += hr[j] * w[j];
        dots[r] = s;
      }
      const VF v = TanhPV(LoadV(dots));
      for (int64_t r = 0; r < n; ++r) y[r0 + r] = v[r];
    }
    return;
  }
#endif
  Gemm(h, ldh, rows, w, b, k, out, y, out, kTanh);
}

#ifdef JEXO_PORTABLE_SIMD
// One direction's gate pre-activations of one step: z = p + h @ w, w (H, 4H), in column
// blocks of NV vectors (8 accumulators: two FMA ports x four cycles of latency in flight;
// the broadcast of h[k] and the weight loads are memory operands of the FMAs).
template <int H>
inline void RecurrentStepP(const float* p, const float* w, const float* h, float* z) {
  constexpr int kG4 = 4 * H, kVecs = kG4 / kLanes, kNv = kVecs < 8 ? kVecs : 8;
  static_assert(kVecs % kNv == 0, "4H must be a multiple of the block");
  for (int j0 = 0; j0 < kG4; j0 += kNv * kLanes) {
    VF acc[kNv];
    for (int v = 0; v < kNv; ++v) acc[v] = LoadV(p + j0 + kLanes * v);
    for (int k = 0; k < H; ++k) {
      const VF hk = Splat(h[k]);
      const float* wk = w + k * kG4 + j0;
      for (int v = 0; v < kNv; ++v) acc[v] = hk * LoadV(wk + kLanes * v) + acc[v];
    }
    for (int v = 0; v < kNv; ++v) StoreV(z + j0 + kLanes * v, acc[v]);
  }
}
#endif

#ifdef JEXO_PORTABLE_SIMD
// One direction over all T steps: its recurrent kernel (16 KB at H = 32) stays in a 32 KB
// L1, where both directions' interleaved (32 KB) streamed from L2 every step; with 16
// registers the matvec is throughput-bound already, so the interleave bought nothing.
template <int H>
void RecurrenceDirP(const float* proj, const float* w, int64_t steps, int d, float* y,
                    int64_t ldy) {
  constexpr int kG4 = 4 * H;
  alignas(64) float h[H] = {}, c[H] = {}, z[kG4];
  for (int64_t s = 0; s < steps; ++s) {
    const int64_t t = d == 0 ? s : steps - 1 - s;
    RecurrentStepP<H>(proj + (d * steps + t) * kG4, w, h, z);
    for (int j = 0; j < H; j += kLanes) {
      const VF i = SigmoidPV(LoadV(z + j));
      const VF f = SigmoidPV(LoadV(z + H + j));
      const VF g = TanhPV(LoadV(z + 2 * H + j));
      const VF o = SigmoidPV(LoadV(z + 3 * H + j));
      const VF cj = f * LoadV(c + j) + i * g;
      StoreV(c + j, cj);
      const VF hj = o * TanhPV(cj);
      StoreV(h + j, hj);
      StoreV(y + t * ldy + d * H + j, hj);
    }
  }
}
#endif

// Both directions of one bidirectional layer over T steps, interleaved so that one
// direction's gates overlap the other's matvec (a lone step is latency-bound). proj
// (2, T, 4H) holds bias + input projection per direction in sequence time order; direction
// 1 walks it backwards. Writes direction d's h_t into y[t * ldy + d * H].
template <int H>
void Recurrence(const float* proj, const float* w_rec, int64_t steps, float* y, int64_t ldy,
                int64_t hidden_rt) {
#ifdef JEXO_PORTABLE_SIMD
  if constexpr (H > 0 && H % kLanes == 0) {
    for (int d = 0; d < 2; ++d) RecurrenceDirP<H>(proj, w_rec + d * H * 4 * H, steps, d, y, ldy);
    return;
  }
#endif
  const int64_t hidden = H > 0 ? H : hidden_rt;
  const int64_t g4 = 4 * hidden;
  std::vector<float> state(2 * (2 * hidden + g4), 0.0f);
  float* hs[2] = {state.data(), state.data() + hidden};
  float* cs[2] = {state.data() + 2 * hidden, state.data() + 3 * hidden};
  float* zs[2] = {state.data() + 4 * hidden, state.data() + 4 * hidden + g4};
  for (int64_t s = 0; s < steps; ++s) {
    const int64_t ts[2] = {s, steps - 1 - s};
#if defined(__AVX512F__)
    if constexpr (H > 0 && (4 * H) % 16 == 0) {
      constexpr int kV = 4 * H / 16;
      __m512 acc[2][kV];
      for (int d = 0; d < 2; ++d)
        for (int v = 0; v < kV; ++v)
          acc[d][v] = _mm512_loadu_ps(proj + (d * steps + ts[d]) * g4 + 16 * v);
      for (int k = 0; k < H; ++k)
        for (int d = 0; d < 2; ++d) {
          const __m512 hk = _mm512_set1_ps(hs[d][k]);
          const float* wk = w_rec + (d * H + k) * g4;
          for (int v = 0; v < kV; ++v)
            acc[d][v] = _mm512_fmadd_ps(hk, _mm512_loadu_ps(wk + 16 * v), acc[d][v]);
        }
      for (int d = 0; d < 2; ++d)
        for (int v = 0; v < kV; ++v) _mm512_storeu_ps(zs[d] + 16 * v, acc[d][v]);
    } else
#elif defined(JEXO_PORTABLE_SIMD)
    if constexpr (H > 0 && (4 * H) % kLanes == 0) {
      for (int d = 0; d < 2; ++d)
        RecurrentStepP<H>(proj + (d * steps + ts[d]) * g4, w_rec + d * H * g4, hs[d], zs[d]);
    } else
#endif
    {
      for (int d = 0; d < 2; ++d) {
        for (int64_t j = 0; j < g4; ++j) zs[d][j] = proj[(d * steps + ts[d]) * g4 + j];
        for (int64_t k = 0; k < hidden; ++k)
          for (int64_t j = 0; j < g4; ++j)
            zs[d][j] += hs[d][k] * w_rec[(d * hidden + k) * g4 + j];
      }
    }
    for (int d = 0; d < 2; ++d) {
      float *h = hs[d], *c = cs[d], *z = zs[d];
      int64_t j = 0;
#ifdef __AVX512F__
      for (; j + 16 <= hidden; j += 16) {
        const __m512 i = SigmoidV(_mm512_loadu_ps(z + j));
        const __m512 f = SigmoidV(_mm512_loadu_ps(z + hidden + j));
        const __m512 g = TanhV(_mm512_loadu_ps(z + 2 * hidden + j));
        const __m512 o = SigmoidV(_mm512_loadu_ps(z + 3 * hidden + j));
        const __m512 cj = _mm512_fmadd_ps(f, _mm512_loadu_ps(c + j), _mm512_mul_ps(i, g));
        _mm512_storeu_ps(c + j, cj);
        _mm512_storeu_ps(h + j, _mm512_mul_ps(o, TanhV(cj)));
      }
#elif defined(JEXO_PORTABLE_SIMD)
      for (; j + kLanes <= hidden; j += kLanes) {
        const VF i = SigmoidPV(LoadV(z + j));
        const VF f = SigmoidPV(LoadV(z + hidden + j));
        const VF g = TanhPV(LoadV(z + 2 * hidden + j));
        const VF o = SigmoidPV(LoadV(z + 3 * hidden + j));
        const VF cj = f * LoadV(c + j) + i * g;
        StoreV(c + j, cj);
        StoreV(h + j, o * TanhPV(cj));
      }
#endif
      for (; j < hidden; ++j) {
        const float i = Sigmoid(z[j]);
        const float f = Sigmoid(z[hidden + j]);
        const float g = std::tanh(z[2 * hidden + j]);
        const float o = Sigmoid(z[3 * hidden + j]);
        c[j] = f * c[j] + i * g;
        h[j] = o * std::tanh(c[j]);
      }
      for (int64_t k = 0; k < hidden; ++k) y[ts[d] * ldy + d * hidden + k] = h[k];
    }
  }
}

void RunRecurrence(const float* proj, const float* w_rec, int64_t steps, float* y, int64_t ldy,
                   int64_t hidden) {
  switch (hidden) {
    case 8: return Recurrence<8>(proj, w_rec, steps, y, ldy, hidden);
    case 16: return Recurrence<16>(proj, w_rec, steps, y, ldy, hidden);
    case 32: return Recurrence<32>(proj, w_rec, steps, y, ldy, hidden);
    case 64: return Recurrence<64>(proj, w_rec, steps, y, ldy, hidden);
    default: return Recurrence<0>(proj, w_rec, steps, y, ldy, hidden);
  }
}

ffi::Error BiLstmImpl(ffi::Buffer<ffi::F32> x, ffi::Buffer<ffi::F32> w_in,
                      ffi::Buffer<ffi::F32> w_rec, ffi::Buffer<ffi::F32> b,
                      ffi::ResultBuffer<ffi::F32> y) {
  const auto xd = x.dimensions();
  const auto wd = w_rec.dimensions();
  if (xd.size() != 3 || wd.size() != 4 || w_in.dimensions().size() != 4)
    return ffi::Error::InvalidArgument("jexo_bilstm: bad ranks");
  const int64_t gx = xd[0], steps = xd[1], in = xd[2];
  const int64_t heads = wd[0], hidden = wd[2], g4 = wd[3];
  if ((gx != 1 && gx != heads) || g4 != 4 * hidden || w_in.dimensions()[2] != in)
    return ffi::Error::InvalidArgument("jexo_bilstm: inconsistent shapes");
  const float* xp = x.typed_data();
  const float* wi = w_in.typed_data();
  const float* wr = w_rec.typed_data();
  const float* bp = b.typed_data();
  float* yp = y->typed_data();
  ParallelFor(heads, [&](int64_t g) {
    std::vector<float> proj(2 * steps * g4);
    for (int64_t d = 0; d < 2; ++d)
      Gemm(xp + (gx == 1 ? 0 : g * steps * in), in, steps, wi + (2 * g + d) * in * g4,
           bp + (2 * g + d) * g4, in, g4, proj.data() + d * steps * g4, g4, kNone);
    RunRecurrence(proj.data(), wr + 2 * g * hidden * g4, steps, yp + g * steps * 2 * hidden,
                  2 * hidden, hidden);
  });
  return ffi::Error::Success();
}

// The operands of a jexo_mlp call: x (Gx, N, I), then (w (G, in, out), b (G, out)) pairs.
struct MlpArgs {
  int64_t gx = 0, rows = 0, in = 0, heads = -1;
  std::vector<int64_t> widths;  // in, out_0, out_1, ...
  std::vector<const float*> ws, bs;
};

ffi::Error ParseMlp(ffi::Buffer<ffi::F32> x, ffi::RemainingArgs layers, MlpArgs& m) {
  const auto xd = x.dimensions();
  if (xd.size() != 3 || layers.size() < 2 || layers.size() % 2 != 0)
    return ffi::Error::InvalidArgument("jexo_mlp: want x (Gx, N, I) and (w, b) pairs");
  m.gx = xd[0], m.rows = xd[1], m.in = xd[2];
  m.widths = {m.in};
  for (size_t l = 0; l < layers.size(); l += 2) {
    auto w = layers.get<ffi::Buffer<ffi::F32>>(l);
    auto bb = layers.get<ffi::Buffer<ffi::F32>>(l + 1);
    if (!w.has_value() || !bb.has_value())
      return ffi::Error::InvalidArgument("jexo_mlp: weights must be float32");
    const auto wd = w->dimensions();
    if (wd.size() != 3 || wd[1] != m.widths.back() || (m.heads >= 0 && wd[0] != m.heads))
      return ffi::Error::InvalidArgument("jexo_mlp: layer shapes do not chain");
    m.heads = wd[0];
    m.widths.push_back(wd[2]);
    m.ws.push_back(w->typed_data());
    m.bs.push_back(bb->typed_data());
  }
  if (m.gx != 1 && m.gx != m.heads) return ffi::Error::InvalidArgument("jexo_mlp: bad x heads");
  return ffi::Error::Success();
}

ffi::Error MlpImpl(ffi::Buffer<ffi::F32> x, ffi::RemainingArgs layers,
                   ffi::ResultBuffer<ffi::F32> y) {
  MlpArgs m;
  if (auto err = ParseMlp(x, layers, m); !err.success()) return err;
  const int64_t gx = m.gx, rows = m.rows, in = m.in, heads = m.heads;
  const std::vector<int64_t>& widths = m.widths;
  const std::vector<const float*>&ws = m.ws, &bs = m.bs;
  const int64_t n_layers = static_cast<int64_t>(ws.size());
  const int64_t widest = *std::max_element(widths.begin() + 1, widths.end());
  const int64_t out = widths.back();
  const float* xp = x.typed_data();
  float* yp = y->typed_data();
  constexpr int64_t kTile = 64;  // rows per work item: enough to amortise the weight reads
  const int64_t tiles = (rows + kTile - 1) / kTile;
  ParallelFor(heads * tiles, [&](int64_t item) {
    const int64_t g = item / tiles;
    const int64_t r0 = (item % tiles) * kTile;
    const int64_t n = std::min(kTile, rows - r0);
    std::vector<float> buf(2 * kTile * widest);
    const float* cur = xp + (gx == 1 ? 0 : g * rows * in) + r0 * in;
    int64_t ld = in;
    for (int64_t l = 0; l < n_layers; ++l) {
      const int64_t k_dim = widths[l], n_dim = widths[l + 1];
      const bool last = l == n_layers - 1;
      float* dst = last ? yp + (g * rows + r0) * out : buf.data() + (l % 2) * kTile * widest;
      const int64_t ldd = last ? out : n_dim;
      if (last)
        OutputLayer(cur, ld, n, k_dim, n_dim, ws[l] + g * k_dim * n_dim, bs[l] + g * n_dim, dst);
      else
        Gemm(cur, ld, n, ws[l] + g * k_dim * n_dim, bs[l] + g * n_dim, k_dim, n_dim, dst, ldd,
             kRelu);
      cur = dst;
      ld = ldd;
    }
  });
  return ffi::Error::Success();
}

// ---- bf16 storage and AMX (the "fast" impl) ----------------------------------------------
// The FEM dense layer after the flatten is 80 % of the FEM's weight bytes and is read once
// per call (a memory-bound matvec): storing it in bf16 halves the stream; each weight is
// widened to f32 in registers and accumulated in f32. The CPM MLPs are GEMMs of N rows: with
// AMX (16x16 f32 tiles of bf16 x bf16 products, f32 accumulation) their arithmetic becomes
// cheap next to the bias/ReLU epilogue.
inline uint16_t ToBf16(float f) {  // round to nearest even, as _mm512_cvtne2ps_pbh
  uint32_t u;
  std::memcpy(&u, &f, 4);
  u += 0x7FFFu + ((u >> 16) & 1u);
  return static_cast<uint16_t>(u >> 16);
}

inline float FromBf16(uint16_t h) {
  const uint32_t u = static_cast<uint32_t>(h) << 16;
  float f;
  std::memcpy(&f, &u, 4);
  return f;
}

// c = act(bias + a @ w) for one row with w (K, N) stored as bf16, f32 accumulation.
void GemvRowBf16(const float* a, const uint16_t* w, const float* bias, int64_t k_dim,
                 int64_t n_dim, float* c, int act) {
#ifdef __AVX512F__
  GemvRowT(a, w, bias, k_dim, n_dim, c, act);
#else
  RowsP<1>(a, k_dim, w, bias, k_dim, n_dim, c, n_dim, act);
#endif
}

void Gemv(const float* a, const float* w, const float* bias, int64_t k_dim, int64_t n_dim,
          float* c, int act) {
#ifdef __AVX512F__
  GemvRow(a, w, bias, k_dim, n_dim, c, act);
#else
  RowsP<1>(a, k_dim, w, bias, k_dim, n_dim, c, n_dim, act);
#endif
}

// ---- AVX512-BF16 dot products (vdpbf16ps): the "fast" numerics without AMX ----------------
// One vdpbf16ps multiplies 16 pairs of bf16 and adds them to 16 f32 lanes: 32 products per
// instruction, twice the f32 FMA's. B operands are packed in pairs of K rows, (Kp / 2, Np,
// 2), so that one 32-bit broadcast of A's pair (a[k], a[k+1]) meets 16 columns. Weights are
// packed per work item from the f32 params (a few % of the item's time), activations are
// written as bf16 rows by the layer before, sums and gates stay f32.
inline int64_t RoundUp(int64_t v, int64_t m) { return (v + m - 1) / m * m; }

#ifdef __AVX512F__
inline __mmask16 Mask16(int64_t left) {
  return left >= 16 ? 0xFFFF : (left <= 0 ? 0 : static_cast<__mmask16>((1u << left) - 1));
}
#endif

#ifdef __AVX512BF16__
#define JEXO_BF16_DOT 1

// w (K, N) f32 -> pairs (kp / 2, Np, 2) bf16, zero padded: kp (even, >= K) given, Np = N up
// to 16. (AMX tiles want kp up to 32, the dot products up to 2.)
void PackVnni(const float* w, int64_t k_dim, int64_t n_dim, int64_t kp, uint16_t* out) {
  const int64_t np = RoundUp(n_dim, 16);
  alignas(64) static const uint16_t kIdx[32] = {0, 16, 1, 17, 2, 18, 3, 19, 4, 20, 5, 21,
                                                6, 22, 7, 23, 8, 24, 9, 25, 10, 26, 11, 27,
                                                12, 28, 13, 29, 14, 30, 15, 31};
  const __m512i idx = _mm512_load_si512(kIdx);
  for (int64_t k = 0; k < kp; k += 2)
    for (int64_t j = 0; j < np; j += 16) {
      const __mmask16 m = Mask16(n_dim - j);
      const __m512 r0 = k < k_dim ? _mm512_maskz_loadu_ps(m, w + k * n_dim + j)
                                  : _mm512_setzero_ps();
      const __m512 r1 = k + 1 < k_dim ? _mm512_maskz_loadu_ps(m, w + (k + 1) * n_dim + j)
                                      : _mm512_setzero_ps();
      const __m512i both = (__m512i)_mm512_cvtne2ps_pbh(r1, r0);  // words: row k, row k+1
      _mm512_storeu_si512(out + (k / 2) * np * 2 + j * 2, _mm512_permutexvar_epi16(idx, both));
    }
}

inline __m512i BroadcastPair(const uint16_t* p) {
  int32_t v;
  std::memcpy(&v, p, 4);
  return _mm512_set1_epi32(v);
}

// f32 rows (rows, n) -> bf16 rows (rows, ldo), columns n..ldo-1 zero.
void RowsToBf16(const float* x, int64_t rows, int64_t n, int64_t ld_in, uint16_t* out,
                int64_t ldo) {
  for (int64_t r = 0; r < rows; ++r)
    for (int64_t j = 0; j < ldo; j += 16) {
      const __m512 v = _mm512_maskz_loadu_ps(Mask16(n - j), x + r * ld_in + j);
      _mm256_mask_storeu_epi16(out + r * ldo + j, Mask16(ldo - j),
                               (__m256i)_mm512_cvtneps_pbh(v));
    }
}

// R rows x NV 16-column vectors of c = act(bias + a @ w): a bf16 rows (stride lda), w packed
// pairs from column j0 on. Writes f32 (cf, ldc) and/or bf16 rows (cb, ldb: columns up to
// the next even count, the pad zero) where not null.
template <int R, int NV>
void DotBlock(const uint16_t* a, int64_t lda, const uint16_t* w, int64_t np, int64_t kp,
              int64_t j0, int64_t n_dim, const float* bias, int act, float* cf, int64_t ldc,
              uint16_t* cb, int64_t ldb) {
  __m512 acc[R][NV];
  __mmask16 m[NV];
  for (int v = 0; v < NV; ++v) {
    m[v] = Mask16(n_dim - j0 - 16 * v);
    const __m512 b = _mm512_maskz_loadu_ps(m[v], bias + j0 + 16 * v);
    for (int r = 0; r < R; ++r) acc[r][v] = b;
  }
  const uint16_t* wj = w + j0 * 2;
  for (int64_t p = 0; p < kp / 2; ++p) {
    __m512bh wv[NV];
    for (int v = 0; v < NV; ++v)
      wv[v] = (__m512bh)_mm512_loadu_si512(wj + (p * np + 16 * v) * 2);
    for (int r = 0; r < R; ++r) {
      const __m512bh av = (__m512bh)BroadcastPair(a + r * lda + 2 * p);
      for (int v = 0; v < NV; ++v) acc[r][v] = _mm512_dpbf16_ps(acc[r][v], av, wv[v]);
    }
  }
  const int64_t even = RoundUp(n_dim, 2);
  for (int r = 0; r < R; ++r)
    for (int v = 0; v < NV; ++v) {
      __m512 z = acc[r][v];
      if (act == kRelu) z = _mm512_max_ps(z, _mm512_setzero_ps());
      const int64_t col = j0 + 16 * v;
      if (cf != nullptr) _mm512_mask_storeu_ps(cf + r * ldc + col, m[v], z);
      if (cb != nullptr)
        _mm256_mask_storeu_epi16(cb + r * ldb + col, Mask16(even - col),
                                 (__m256i)_mm512_cvtneps_pbh(z));
    }
}

template <int NV>
void DotRows(const uint16_t* a, int64_t lda, int64_t rows, const uint16_t* w, int64_t np,
             int64_t kp, int64_t j0, int64_t n_dim, const float* bias, int act, float* cf,
             int64_t ldc, uint16_t* cb, int64_t ldb) {
  constexpr int kR = 6;  // 6 rows x 4 vectors = 24 accumulators, 10 loads per 24 products
  int64_t r = 0;
  for (; r + kR <= rows; r += kR)
    DotBlock<kR, NV>(a + r * lda, lda, w, np, kp, j0, n_dim, bias, act,
                     cf ? cf + r * ldc : cf, ldc, cb ? cb + r * ldb : cb, ldb);
  const uint16_t* ar = a + r * lda;
  float* cfr = cf ? cf + r * ldc : cf;
  uint16_t* cbr = cb ? cb + r * ldb : cb;
  switch (rows - r) {
    case 5: return DotBlock<5, NV>(ar, lda, w, np, kp, j0, n_dim, bias, act, cfr, ldc, cbr, ldb);
    case 4: return DotBlock<4, NV>(ar, lda, w, np, kp, j0, n_dim, bias, act, cfr, ldc, cbr, ldb);
    case 3: return DotBlock<3, NV>(ar, lda, w, np, kp, j0, n_dim, bias, act, cfr, ldc, cbr, ldb);
    case 2: return DotBlock<2, NV>(ar, lda, w, np, kp, j0, n_dim, bias, act, cfr, ldc, cbr, ldb);
    case 1: return DotBlock<1, NV>(ar, lda, w, np, kp, j0, n_dim, bias, act, cfr, ldc, cbr, ldb);
    default: return;
  }
}

// c = act(bias + a @ w) for all rows: a bf16 (rows, kp) stride lda, w packed by PackVnni.
void DotGemm(const uint16_t* a, int64_t lda, int64_t rows, const uint16_t* w, int64_t kp,
             int64_t n_dim, const float* bias, int act, float* cf, int64_t ldc, uint16_t* cb,
             int64_t ldb) {
  const int64_t np = RoundUp(n_dim, 16);
  for (int64_t j0 = 0; j0 < np; j0 += 64) {
    switch (std::min<int64_t>(4, (np - j0) / 16)) {
      case 4: DotRows<4>(a, lda, rows, w, np, kp, j0, n_dim, bias, act, cf, ldc, cb, ldb); break;
      case 3: DotRows<3>(a, lda, rows, w, np, kp, j0, n_dim, bias, act, cf, ldc, cb, ldb); break;
      case 2: DotRows<2>(a, lda, rows, w, np, kp, j0, n_dim, bias, act, cf, ldc, cb, ldb); break;
      default: DotRows<1>(a, lda, rows, w, np, kp, j0, n_dim, bias, act, cf, ldc, cb, ldb);
    }
  }
}

// The MLP of net g on `rows` rows with bf16 dot products: xb bf16 rows (rows, RoundUp(in,
// 2)); all layers but the last through bf16 activations, the last hidden layer's output and
// the last layer (N -> out, tanh) in f32.
void MlpRowsBf16(const uint16_t* xb, int64_t rows, const std::vector<int64_t>& widths,
                 const std::vector<const float*>& ws, const std::vector<const float*>& bs,
                 int64_t g, float* y) {
  const int64_t layers = static_cast<int64_t>(ws.size());
  thread_local std::vector<uint16_t> packed, abuf;
  thread_local std::vector<float> last;
  std::vector<int64_t> offsets(layers, 0);
  int64_t total = 0, widest = 2;
  for (int64_t l = 0; l + 1 < layers; ++l) {
    offsets[l] = total;
    total += RoundUp(widths[l], 2) * RoundUp(widths[l + 1], 16);
    widest = std::max(widest, RoundUp(widths[l + 1], 16));
  }
  constexpr int64_t kRows = 48;  // rows through all layers at a time: activations stay in L1
  packed.resize(total);
  abuf.resize(2 * kRows * widest);
  last.resize(kRows * widest);
  for (int64_t l = 0; l + 1 < layers; ++l)
    PackVnni(ws[l] + g * widths[l] * widths[l + 1], widths[l], widths[l + 1],
             RoundUp(widths[l], 2), packed.data() + offsets[l]);
  const int64_t out = widths[layers], k_last = widths[layers - 1];
  for (int64_t r0 = 0; r0 < rows; r0 += kRows) {
    const int64_t n = std::min(kRows, rows - r0);
    const uint16_t* a = xb + r0 * RoundUp(widths[0], 2);
    for (int64_t l = 0; l + 1 < layers; ++l) {
      const int64_t kp = RoundUp(widths[l], 2), ldo = RoundUp(widths[l + 1], 2);
      const bool to_last = l + 2 == layers;
      uint16_t* next = abuf.data() + (l % 2) * kRows * widest;
      DotGemm(a, kp, n, packed.data() + offsets[l], kp, widths[l + 1],
              bs[l] + g * widths[l + 1], kRelu, to_last ? last.data() : nullptr, k_last,
              to_last ? nullptr : next, ldo);
      a = next;
    }
    OutputLayer(last.data(), k_last, n, k_last, out, ws[layers - 1] + g * k_last * out,
                bs[layers - 1] + g * out, y + r0 * out);
  }
}

// Both directions of one bidirectional layer with bf16 dot products: proj (2, T, 4H) f32
// (bias + input projection), wp[d] direction d's packed recurrent kernel (H / 2, 4H, 2).
// Direction d's h_t goes to yf[t * ldy + d * H] (f32) and/or yb (bf16) where not null.
template <int H>
void RecurrenceBf16(const float* proj, const uint16_t* const* wp, int64_t steps, float* yf,
                    uint16_t* yb, int64_t ldy) {
  constexpr int kG4 = 4 * H, kV = kG4 / 16, kHV = H / 16;
  alignas(64) uint16_t hb[2][H] = {};
  __m512 c[2][kHV];
  for (int d = 0; d < 2; ++d)
    for (int j = 0; j < kHV; ++j) c[d][j] = _mm512_setzero_ps();
  for (int64_t s = 0; s < steps; ++s) {
    const int64_t ts[2] = {s, steps - 1 - s};
    __m512 acc[2][kV];
    for (int d = 0; d < 2; ++d)
      for (int v = 0; v < kV; ++v)
        acc[d][v] = _mm512_loadu_ps(proj + (d * steps + ts[d]) * kG4 + 16 * v);
    for (int p = 0; p < H / 2; ++p)
      for (int d = 0; d < 2; ++d) {
        const __m512bh hv = (__m512bh)BroadcastPair(hb[d] + 2 * p);
        const uint16_t* wr = wp[d] + p * kG4 * 2;
        for (int v = 0; v < kV; ++v)
          acc[d][v] = _mm512_dpbf16_ps(acc[d][v], hv,
                                       (__m512bh)_mm512_loadu_si512(wr + 32 * v));
      }
    for (int d = 0; d < 2; ++d)
      for (int j = 0; j < kHV; ++j) {
        const __m512 i = SigmoidV(acc[d][j]);
        const __m512 f = SigmoidV(acc[d][kHV + j]);
        const __m512 g = TanhV(acc[d][2 * kHV + j]);
        const __m512 o = SigmoidV(acc[d][3 * kHV + j]);
        c[d][j] = _mm512_fmadd_ps(f, c[d][j], _mm512_mul_ps(i, g));
        const __m512 h = _mm512_mul_ps(o, TanhV(c[d][j]));
        const __m256i hbv = (__m256i)_mm512_cvtneps_pbh(h);
        _mm256_store_si256(reinterpret_cast<__m256i*>(hb[d] + 16 * j), hbv);
        if (yf != nullptr) _mm512_storeu_ps(yf + ts[d] * ldy + d * H + 16 * j, h);
        if (yb != nullptr)
          _mm256_storeu_si256(reinterpret_cast<__m256i*>(yb + ts[d] * ldy + d * H + 16 * j),
                              hbv);
      }
  }
}

bool RecurrenceBf16Supported(int64_t hidden) {
  return hidden == 16 || hidden == 32 || hidden == 64;
}

void RunRecurrenceBf16(const float* proj, const uint16_t* const* wp, int64_t steps, float* yf,
                       uint16_t* yb, int64_t ldy, int64_t hidden) {
  switch (hidden) {
    case 16: return RecurrenceBf16<16>(proj, wp, steps, yf, yb, ldy);
    case 32: return RecurrenceBf16<32>(proj, wp, steps, yf, yb, ldy);
    default: return RecurrenceBf16<64>(proj, wp, steps, yf, yb, ldy);
  }
}

// Pairs per direction of a bi-LSTM layer's packed kernels: the input kernel's (I up to even)
// then the recurrent kernel's (jexo.models.fused.pack_lstm, the "fast" prepared params).
inline int64_t LstmPairs(int64_t in, int64_t hidden) { return RoundUp(in, 2) / 2 + hidden / 2; }

// Head g's packed bi-LSTM layer: direction d's (LstmPairs, 4H, 2) bf16 block from pre (packed
// once by prepare_params), or packed now from the f32 kernels into `scratch`.
const uint16_t* LayerPacked(const uint16_t* pre, const float* w_in, const float* w_rec,
                            int64_t g, int64_t in, int64_t hidden, std::vector<uint16_t>& scratch) {
  const int64_t g4 = 4 * hidden, per_dir = LstmPairs(in, hidden) * g4 * 2;
  if (pre != nullptr) return pre + g * 2 * per_dir;
  scratch.resize(2 * per_dir);
  for (int64_t d = 0; d < 2; ++d) {
    uint16_t* dst = scratch.data() + d * per_dir;
    PackVnni(w_in + (2 * g + d) * in * g4, in, g4, RoundUp(in, 2), dst);
    PackVnni(w_rec + (2 * g + d) * hidden * g4, hidden, g4, hidden,
             dst + RoundUp(in, 2) / 2 * g4 * 2);
  }
  return scratch.data();
}

// One bi-LSTM layer on a sequence of bf16 rows xb (T, RoundUp(I, 2)): the input projection of
// both directions (one dot-product GEMM each), then the recurrence.
void BiLstmLayerBf16(const uint16_t* xb, int64_t steps, int64_t in, const uint16_t* packed,
                     const float* b, int64_t g, int64_t hidden, float* proj, float* yf,
                     uint16_t* yb) {
  const int64_t g4 = 4 * hidden, kp = RoundUp(in, 2), per_dir = LstmPairs(in, hidden) * g4 * 2;
  const uint16_t* rec[2];
  for (int64_t d = 0; d < 2; ++d) {
    const uint16_t* wd = packed + d * per_dir;
    DotGemm(xb, kp, steps, wd, kp, g4, b + (2 * g + d) * g4, kNone, proj + d * steps * g4, g4,
            nullptr, 0);
    rec[d] = wd + kp / 2 * g4 * 2;
  }
  RunRecurrenceBf16(proj, rec, steps, yf, yb, 2 * hidden, hidden);
}

// Head g's two bi-LSTM layers on `windows` windows x (T, C) with bf16 dot products; y2 (per
// window T x 2H, f32) for the dense layer. pre1/pre2: the prepared packed kernels or null.
void FemLstmsBf16(const float* x, int64_t windows, int64_t steps, int64_t in,
                  const float* w_in1, const float* w_rec1, const float* b1, const float* w_in2,
                  const float* w_rec2, const float* b2, const uint16_t* pre1,
                  const uint16_t* pre2, int64_t g, int64_t hidden, float* y2) {
  const int64_t g4 = 4 * hidden, kp1 = RoundUp(in, 2);
  thread_local std::vector<uint16_t> scratch1, scratch2, xb, y1;
  thread_local std::vector<float> proj;
  const uint16_t* l1 = LayerPacked(pre1, w_in1, w_rec1, g, in, hidden, scratch1);
  const uint16_t* l2 = LayerPacked(pre2, w_in2, w_rec2, g, 2 * hidden, hidden, scratch2);
  xb.resize(steps * kp1);
  y1.resize(steps * 2 * hidden);
  proj.resize(2 * steps * g4);
  for (int64_t w = 0; w < windows; ++w) {
    RowsToBf16(x + w * steps * in, steps, in, in, xb.data(), kp1);
    BiLstmLayerBf16(xb.data(), steps, in, l1, b1, g, hidden, proj.data(), nullptr, y1.data());
    BiLstmLayerBf16(y1.data(), steps, 2 * hidden, l2, b2, g, hidden, proj.data(),
                    y2 + w * steps * 2 * hidden, nullptr);
  }
}
#endif  // __AVX512BF16__

// One bidirectional layer of head g on one sequence x (T, I): y (T, 2H). proj: 2 T 4H scratch.
void BiLstmHead(const float* x, int64_t steps, int64_t in, const float* w_in,
                const float* w_rec, const float* b, int64_t g, int64_t hidden, float* proj,
                float* y) {
  const int64_t g4 = 4 * hidden;
  for (int64_t d = 0; d < 2; ++d)
    Gemm(x, in, steps, w_in + (2 * g + d) * in * g4, b + (2 * g + d) * g4, in, g4,
         proj + d * steps * g4, g4, kNone);
  RunRecurrence(proj, w_rec + 2 * g * hidden * g4, steps, y, 2 * hidden, hidden);
}

// The whole paper FEM head in one work item: bi-LSTM -> bi-LSTM -> flatten -> dense ReLU ->
// dense tanh. x (B, T, C) windows; weights as jexo_bilstm/jexo_mlp with G heads; the dense
// kernel (G, T 2H, D) in f32 or bf16 -> y (B, G, O). Items are (head, block of windows)
// pairs. `reduced` = 1 (the "fast" impl): the bi-LSTMs on bf16 dot products where the CPU
// has them (AVX512-BF16), f32 elsewhere.
ffi::Error FemImpl(ffi::Buffer<ffi::F32> x, ffi::Buffer<ffi::F32> w_in1,
                   ffi::Buffer<ffi::F32> w_rec1, ffi::Buffer<ffi::F32> b1,
                   ffi::Buffer<ffi::F32> w_in2, ffi::Buffer<ffi::F32> w_rec2,
                   ffi::Buffer<ffi::F32> b2, ffi::AnyBuffer w_dense,
                   ffi::Buffer<ffi::F32> b_dense, ffi::Buffer<ffi::F32> w_out,
                   ffi::Buffer<ffi::F32> b_out, ffi::AnyBuffer packed1,
                   ffi::AnyBuffer packed2, ffi::ResultBuffer<ffi::F32> y, int64_t reduced) {
  const auto xd = x.dimensions();
  const auto r1 = w_rec1.dimensions();
  const auto dd = w_dense.dimensions();
  const auto od = w_out.dimensions();
  if (xd.size() != 3 || r1.size() != 4 || dd.size() != 3 || od.size() != 3 ||
      w_in1.dimensions().size() != 4 || w_in2.dimensions().size() != 4)
    return ffi::Error::InvalidArgument("jexo_fem: bad ranks");
  const int64_t batch = xd[0], steps = xd[1], in = xd[2];
  const int64_t heads = r1[0], hidden = r1[2], g4 = 4 * hidden;
  const int64_t flat = dd[1], dense = dd[2], outs = od[2];
  if (w_in1.dimensions()[2] != in || w_in2.dimensions()[2] != 2 * hidden ||
      flat != steps * 2 * hidden || dd[0] != heads || od[0] != heads || od[1] != dense)
    return ffi::Error::InvalidArgument("jexo_fem: inconsistent shapes");
  const bool bf16 = w_dense.element_type() == ffi::DataType::BF16;
  if (!bf16 && w_dense.element_type() != ffi::DataType::F32)
    return ffi::Error::InvalidArgument("jexo_fem: dense kernel must be float32 or bfloat16");
  const float* xp = x.typed_data();
  float* yp = y->typed_data();
  // packed1/2: prepare_params' bf16 kernels (G, 2, LstmPairs, 4H, 2), or empty (pack here).
  const bool prepacked = packed1.element_count() > 0 && packed2.element_count() > 0;
  if (prepacked && (packed1.element_type() != ffi::DataType::BF16 ||
                    packed2.element_type() != ffi::DataType::BF16 ||
                    packed1.element_count() != heads * 2 * ((in + 1) / 2 + hidden / 2) * g4 * 2 ||
                    packed2.element_count() != heads * 2 * (hidden + hidden / 2) * g4 * 2))
    return ffi::Error::InvalidArgument("jexo_fem: packed bi-LSTM kernels of the wrong shape");
#ifdef JEXO_BF16_DOT
  const bool dots = reduced != 0 && RecurrenceBf16Supported(hidden);
  const uint16_t* pre1 = prepacked ? static_cast<const uint16_t*>(packed1.untyped_data()) : nullptr;
  const uint16_t* pre2 = prepacked ? static_cast<const uint16_t*>(packed2.untyped_data()) : nullptr;
#else
  const bool dots = false;
  (void)reduced;
#endif
  // A block of windows shares one packing of the head's kernels (bf16 dot products only).
  const int64_t per_item = dots ? std::min<int64_t>(batch, 8) : 1;
  const int64_t blocks = (batch + per_item - 1) / per_item;
  ParallelFor(heads * blocks, [&](int64_t item) {
    const int64_t g = item / blocks, b0 = (item % blocks) * per_item;
    const int64_t nw = std::min(per_item, batch - b0);
    thread_local std::vector<float> buf;
    buf.resize(2 * steps * g4 + 2 * steps * 2 * hidden + dense + per_item * steps * 2 * hidden);
    float* proj = buf.data();
    float* y1 = proj + 2 * steps * g4;
    float* hid = y1 + steps * 2 * hidden;
    float* y2s = hid + dense;
#ifdef JEXO_BF16_DOT
    if (dots)
      FemLstmsBf16(xp + b0 * steps * in, nw, steps, in, w_in1.typed_data(), w_rec1.typed_data(),
                   b1.typed_data(), w_in2.typed_data(), w_rec2.typed_data(), b2.typed_data(),
                   pre1, pre2, g, hidden, y2s);
#endif
    for (int64_t w = 0; w < nw; ++w) {
      float* y2 = y2s + w * steps * 2 * hidden;
      if (!dots) {
        BiLstmHead(xp + (b0 + w) * steps * in, steps, in, w_in1.typed_data(),
                   w_rec1.typed_data(), b1.typed_data(), g, hidden, proj, y1);
        BiLstmHead(y1, steps, 2 * hidden, w_in2.typed_data(), w_rec2.typed_data(),
                   b2.typed_data(), g, hidden, proj, y2);
      }
      const float* bd = b_dense.typed_data() + g * dense;
      if (bf16)
        GemvRowBf16(y2, static_cast<const uint16_t*>(w_dense.untyped_data()) + g * flat * dense,
                    bd, flat, dense, hid, kRelu);
      else
        Gemv(y2, static_cast<const float*>(w_dense.untyped_data()) + g * flat * dense, bd,
             flat, dense, hid, kRelu);
      Gemv(hid, w_out.typed_data() + g * dense * outs, b_out.typed_data() + g * outs, dense,
           outs, yp + ((b0 + w) * heads + g) * outs, kTanh);
    }
  });
  return ffi::Error::Success();
}

#if defined(__AMX_TILE__) && defined(__AMX_BF16__) && defined(__AVX512BF16__)
#define JEXO_AMX 1
#endif

// AMX needs the kernel's permission for the tile data state, once per process.
bool AmxReady() {
#ifdef JEXO_AMX
  static const bool ok = syscall(SYS_arch_prctl, 0x1023 /* ARCH_REQ_XCOMP_PERM */,
                                 18 /* XFEATURE_XTILEDATA */) == 0;
  return ok;
#else
  return false;
#endif
}

#ifdef JEXO_AMX
struct TileConfig {
  uint8_t palette = 1, start_row = 0;
  uint8_t reserved[14] = {};
  uint16_t colsb[16] = {};
  uint8_t rows[16] = {};
};

// Two 16-row blocks (A tiles 4, 5) times NT 16-column tiles (B tiles 6, 7) -> C tiles
// 0..3, the 2x2 register blocking: every A and B tile load feeds two products.
template <int NT>
void AmxBlock2(const uint16_t* a, int64_t kp, const uint16_t* bp, int64_t np, float* c,
               int64_t ldc) {
  _tile_zero(0);
  _tile_zero(1);
  if constexpr (NT > 1) {
    _tile_zero(2);
    _tile_zero(3);
  }
  const int64_t ldb = np * 4;  // bytes per packed row (Np columns x 2 bf16)
  for (int64_t k = 0; k < kp; k += 32) {
    _tile_loadd(4, a + k, kp * 2);
    _tile_loadd(5, a + 16 * kp + k, kp * 2);
    const uint16_t* b = bp + (k / 2) * np * 2;
    _tile_loadd(6, b, ldb);
    if constexpr (NT > 1) _tile_loadd(7, b + 32, ldb);
    _tile_dpbf16ps(0, 4, 6);
    _tile_dpbf16ps(1, 5, 6);
    if constexpr (NT > 1) {
      _tile_dpbf16ps(2, 4, 7);
      _tile_dpbf16ps(3, 5, 7);
    }
  }
  _tile_stored(0, c, ldc * 4);
  _tile_stored(1, c + 16 * ldc, ldc * 4);
  if constexpr (NT > 1) {
    _tile_stored(2, c + 16, ldc * 4);
    _tile_stored(3, c + 16 * ldc + 16, ldc * 4);
  }
}

constexpr int kAmxRows = 32;  // rows per pass: two 16-row tiles

// f32 rows (32, n) + bias, ReLU -> bf16 rows (32, Kp_next) zero padded, and f32 rows (32, np).
void Epilogue(float* c, int64_t np, int64_t n_dim, const float* bias, uint16_t* a_next,
              int64_t kp_next) {
  for (int r = 0; r < kAmxRows; ++r) {
    float* cr = c + r * np;
    for (int64_t j = 0; j < kp_next; j += 32) {
      __m512 v[2];
      for (int s = 0; s < 2; ++s) {
        const int64_t left = n_dim - j - 16 * s;
        const __mmask16 m =
            left >= 16 ? 0xFFFF : (left <= 0 ? 0 : static_cast<__mmask16>((1u << left) - 1));
        v[s] = _mm512_maskz_add_ps(m, _mm512_maskz_loadu_ps(m, cr + j + 16 * s),
                                   _mm512_maskz_loadu_ps(m, bias + j + 16 * s));
        v[s] = _mm512_max_ps(v[s], _mm512_setzero_ps());
        if (j + 16 * s < np) _mm512_storeu_ps(cr + j + 16 * s, v[s]);
      }
      _mm512_storeu_si512(a_next + r * kp_next + j, (__m512i)_mm512_cvtne2ps_pbh(v[1], v[0]));
    }
  }
}

// All layers but the last on AMX (bf16 operands, f32 accumulation), the last in f32.
void MlpRowsAmx(const float* x, int64_t rows, int64_t in, const std::vector<int64_t>& widths,
                const std::vector<const float*>& ws, const std::vector<const float*>& bs,
                int64_t g, float* y) {
  const int64_t layers = static_cast<int64_t>(ws.size());
  thread_local std::vector<uint16_t> packed, abuf;
  thread_local std::vector<float> cbuf;
  std::vector<int64_t> offsets(layers, 0);
  int64_t total = 0, widest = 32;
  for (int64_t l = 0; l + 1 < layers; ++l) {
    offsets[l] = total;
    total += RoundUp(widths[l], 32) * RoundUp(widths[l + 1], 16);
    widest = std::max({widest, RoundUp(widths[l], 32), RoundUp(widths[l + 1], 32)});
  }
  packed.resize(total);
  abuf.resize(2 * kAmxRows * widest);
  cbuf.resize(kAmxRows * widest);
  for (int64_t l = 0; l + 1 < layers; ++l)
    PackVnni(ws[l] + g * widths[l] * widths[l + 1], widths[l], widths[l + 1],
             RoundUp(widths[l], 32), packed.data() + offsets[l]);
  TileConfig cfg;
  for (int t = 0; t < 8; ++t) cfg.rows[t] = 16, cfg.colsb[t] = 64;
  _tile_loadconfig(&cfg);
  const int64_t out = widths[layers];
  for (int64_t r0 = 0; r0 < rows; r0 += kAmxRows) {
    const int64_t n = std::min<int64_t>(kAmxRows, rows - r0);
    uint16_t* a = abuf.data();
    const int64_t kp0 = RoundUp(in, 32);
    for (int64_t r = 0; r < kAmxRows; ++r)
      for (int64_t j = 0; j < kp0; j += 32) {
        __m512 v[2];
        for (int s = 0; s < 2; ++s) {
          const int64_t left = r < n ? in - j - 16 * s : 0;
          const __mmask16 m =
              left >= 16 ? 0xFFFF : (left <= 0 ? 0 : static_cast<__mmask16>((1u << left) - 1));
          v[s] = _mm512_maskz_loadu_ps(m, x + (r0 + r) * in + j + 16 * s);
        }
        _mm512_storeu_si512(a + r * kp0 + j, (__m512i)_mm512_cvtne2ps_pbh(v[1], v[0]));
      }
    for (int64_t l = 0; l + 1 < layers; ++l) {
      const int64_t kp = RoundUp(widths[l], 32), np = RoundUp(widths[l + 1], 16);
      const uint16_t* bp = packed.data() + offsets[l];
      for (int64_t t = 0; t < np / 16; t += 2) {
        if (np / 16 - t >= 2) AmxBlock2<2>(a, kp, bp + t * 32, np, cbuf.data() + t * 16, np);
        else AmxBlock2<1>(a, kp, bp + t * 32, np, cbuf.data() + t * 16, np);
      }
      uint16_t* a_next = abuf.data() + ((l + 1) % 2) * kAmxRows * widest;
      Epilogue(cbuf.data(), np, widths[l + 1], bs[l] + g * widths[l + 1], a_next,
               RoundUp(widths[l + 1], 32));
      a = a_next;
    }
    // Last layer in f32 on the last hidden layer's f32 rows (cbuf, row stride np).
    const int64_t k_last = widths[layers - 1];
    OutputLayer(cbuf.data(), RoundUp(k_last, 16), n, k_last, out,
                ws[layers - 1] + g * k_last * out, bs[layers - 1] + g * out, y + r0 * out);
  }
  _tile_release();
}
#endif

// jexo_mlp with the "fast" numerics: AMX bf16 where the CPU has it, else the f32 kernel.
ffi::Error MlpBf16Impl(ffi::Buffer<ffi::F32> x, ffi::RemainingArgs layers,
                       ffi::ResultBuffer<ffi::F32> y) {
#if defined(JEXO_AMX) || defined(JEXO_BF16_DOT)
  if (layers.size() >= 4) {  // at least one hidden layer in bf16
    MlpArgs m;
    if (auto err = ParseMlp(x, layers, m); !err.success()) return err;
    const int64_t rows = m.rows, in = m.in, out = m.widths.back();
    const float* xp = x.typed_data();
    float* yp = y->typed_data();
    constexpr int64_t kChunk = 256;  // rows per work item: one weight packing per chunk
    const int64_t chunks = (rows + kChunk - 1) / kChunk;
#ifdef JEXO_AMX
    if (AmxReady()) {
      ParallelFor(m.heads * chunks, [&](int64_t item) {
        const int64_t g = item / chunks, r0 = (item % chunks) * kChunk;
        MlpRowsAmx(xp + (m.gx == 1 ? 0 : g * rows * in) + r0 * in,
                   std::min(kChunk, rows - r0), in, m.widths, m.ws, m.bs, g,
                   yp + (g * rows + r0) * out);
      });
      return ffi::Error::Success();
    }
#endif
#ifdef JEXO_BF16_DOT
    // Every net of a shared input reads the same bf16 rows: converted once, here.
    const int64_t kp0 = RoundUp(in, 2);
    std::vector<uint16_t> xb(m.gx * rows * kp0);
    RowsToBf16(xp, m.gx * rows, in, in, xb.data(), kp0);
    ParallelFor(m.heads * chunks, [&](int64_t item) {
      const int64_t g = item / chunks, r0 = (item % chunks) * kChunk;
      MlpRowsBf16(xb.data() + ((m.gx == 1 ? 0 : g * rows) + r0) * kp0,
                  std::min(kChunk, rows - r0), m.widths, m.ws, m.bs, g,
                  yp + (g * rows + r0) * out);
    });
    return ffi::Error::Success();
#endif
  }
#endif
  return MlpImpl(x, layers, y);
}

// The conv FEM (jexo/models/fem_conv.py), one member's net on one window per work item:
// L valid dilated convolutions (ReLU) -> time-major flatten -> dense ReLU -> dense tanh.
// x (B, T, C); then per layer w (M, K, I, O), b (M, O); dense w (M, T_out O_last, D), b;
// out w (M, D, F), b (M, F) -> y (B, M, F). Dilations: the int64 attribute array.
ffi::Error ConvFemImpl(ffi::Buffer<ffi::F32> x, ffi::RemainingArgs args,
                       ffi::ResultBuffer<ffi::F32> y, ffi::Span<const int64_t> dilations) {
  const auto xd = x.dimensions();
  const int64_t n_conv = static_cast<int64_t>(dilations.size());
  if (xd.size() != 3 || static_cast<int64_t>(args.size()) != 2 * n_conv + 4 || n_conv < 1)
    return ffi::Error::InvalidArgument("jexo_conv_fem: want x (B, T, C), 2 L + 4 weights");
  const int64_t batch = xd[0], steps = xd[1], channels = xd[2];
  std::vector<const float*> ws, bs;
  std::vector<int64_t> kernel, ins, outs, lengths = {steps};
  int64_t members = -1, widest = channels;
  for (int64_t l = 0; l < n_conv + 2; ++l) {
    auto w = args.get<ffi::Buffer<ffi::F32>>(2 * l);
    auto b = args.get<ffi::Buffer<ffi::F32>>(2 * l + 1);
    if (!w.has_value() || !b.has_value())
      return ffi::Error::InvalidArgument("jexo_conv_fem: weights must be float32");
    const auto wd = w->dimensions();
    const bool conv = l < n_conv;
    if (wd.size() != (conv ? 4u : 3u) || (members >= 0 && wd[0] != members))
      return ffi::Error::InvalidArgument("jexo_conv_fem: bad weight ranks");
    members = wd[0];
    kernel.push_back(conv ? wd[1] : 1);
    ins.push_back(conv ? wd[2] : wd[1]);
    outs.push_back(conv ? wd[3] : wd[2]);
    ws.push_back(w->typed_data());
    bs.push_back(b->typed_data());
    if (conv) {
      const int64_t len = lengths.back() - (kernel.back() - 1) * dilations[l];
      if (len < 1 || ins.back() != (l == 0 ? channels : outs[l - 1]))
        return ffi::Error::InvalidArgument("jexo_conv_fem: convolutions do not chain");
      lengths.push_back(len);
    }
    widest = std::max({widest, outs.back(), kernel.back() * ins.back()});
  }
  if (ins[n_conv] != lengths.back() * outs[n_conv - 1] || ins[n_conv + 1] != outs[n_conv])
    return ffi::Error::InvalidArgument("jexo_conv_fem: dense layers do not chain");
  const int64_t features = outs.back();
  const float* xp = x.typed_data();
  float* yp = y->typed_data();
  ParallelFor(members * batch, [&](int64_t item) {
    const int64_t m = item / batch, bi = item % batch;
    thread_local std::vector<float> taps, act[2];
    taps.resize(steps * widest);
    act[0].resize(steps * widest);
    act[1].resize(steps * widest);
    const float* cur = xp + bi * steps * channels;
    for (int64_t l = 0; l < n_conv; ++l) {
      const int64_t k = kernel[l], in = ins[l], len = lengths[l + 1], d = dilations[l];
      for (int64_t t = 0; t < len; ++t)  // row t: x[t], x[t + d], ... (tap-major, as w)
        for (int64_t j = 0; j < k; ++j)
          std::memcpy(taps.data() + (t * k + j) * in, cur + (t + j * d) * in,
                      in * sizeof(float));
      float* dst = act[l % 2].data();
      Gemm(taps.data(), k * in, len, ws[l] + m * k * in * outs[l], bs[l] + m * outs[l], k * in,
           outs[l], dst, outs[l], kRelu);
      cur = dst;
    }
    float* hid = act[n_conv % 2].data();
    Gemv(cur, ws[n_conv] + m * ins[n_conv] * outs[n_conv], bs[n_conv] + m * outs[n_conv],
         ins[n_conv], outs[n_conv], hid, kRelu);
    Gemv(hid, ws[n_conv + 1] + m * ins[n_conv + 1] * features, bs[n_conv + 1] + m * features,
         ins[n_conv + 1], features, yp + (bi * members + m) * features, kTanh);
  });
  return ffi::Error::Success();
}

}  // namespace

extern "C" int jexo_has_amx() { return AmxReady() ? 1 : 0; }

// The code path this library was compiled for (jexo.models.cpu_kernels.PATHS), and whether
// its "fast" impl computes in bf16 (AMX tiles or AVX512-BF16 dot products).
#ifndef JEXO_PATH_NAME
#define JEXO_PATH_NAME "native"
#endif
extern "C" const char* jexo_kernel_path() { return JEXO_PATH_NAME; }
extern "C" int jexo_fast_is_bf16() {
#if defined(JEXO_BF16_DOT) || defined(JEXO_AMX)
  return 1;
#else
  return 0;
#endif
}

XLA_FFI_DEFINE_HANDLER_SYMBOL(JexoFem, FemImpl,
                              ffi::Ffi::Bind()
                                  .Arg<ffi::Buffer<ffi::F32>>()
                                  .Arg<ffi::Buffer<ffi::F32>>()
                                  .Arg<ffi::Buffer<ffi::F32>>()
                                  .Arg<ffi::Buffer<ffi::F32>>()
                                  .Arg<ffi::Buffer<ffi::F32>>()
                                  .Arg<ffi::Buffer<ffi::F32>>()
                                  .Arg<ffi::Buffer<ffi::F32>>()
                                  .Arg<ffi::AnyBuffer>()
                                  .Arg<ffi::Buffer<ffi::F32>>()
                                  .Arg<ffi::Buffer<ffi::F32>>()
                                  .Arg<ffi::Buffer<ffi::F32>>()
                                  .Arg<ffi::AnyBuffer>()
                                  .Arg<ffi::AnyBuffer>()
                                  .Ret<ffi::Buffer<ffi::F32>>()
                                  .Attr<int64_t>("reduced"));

XLA_FFI_DEFINE_HANDLER_SYMBOL(JexoMlpBf16, MlpBf16Impl,
                              ffi::Ffi::Bind()
                                  .Arg<ffi::Buffer<ffi::F32>>()
                                  .RemainingArgs()
                                  .Ret<ffi::Buffer<ffi::F32>>());

XLA_FFI_DEFINE_HANDLER_SYMBOL(JexoBiLstm, BiLstmImpl,
                              ffi::Ffi::Bind()
                                  .Arg<ffi::Buffer<ffi::F32>>()
                                  .Arg<ffi::Buffer<ffi::F32>>()
                                  .Arg<ffi::Buffer<ffi::F32>>()
                                  .Arg<ffi::Buffer<ffi::F32>>()
                                  .Ret<ffi::Buffer<ffi::F32>>());

XLA_FFI_DEFINE_HANDLER_SYMBOL(JexoMlp, MlpImpl,
                              ffi::Ffi::Bind()
                                  .Arg<ffi::Buffer<ffi::F32>>()
                                  .RemainingArgs()
                                  .Ret<ffi::Buffer<ffi::F32>>());

XLA_FFI_DEFINE_HANDLER_SYMBOL(JexoConvFem, ConvFemImpl,
                              ffi::Ffi::Bind()
                                  .Arg<ffi::Buffer<ffi::F32>>()
                                  .RemainingArgs()
                                  .Ret<ffi::Buffer<ffi::F32>>()
                                  .Attr<ffi::Span<const int64_t>>("dilations"));
