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

#include <algorithm>
#include <atomic>
#include <chrono>
#include <condition_variable>
#include <cmath>
#include <cstdint>
#include <cstdlib>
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
// four kernel calls in a row), then sleep on a condition variable.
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
    for (int i = 0; i < threads_; ++i) std::thread([this] { Loop(); }).detach();
  }
  void Loop() {
    uint64_t seen = 0;
    for (;;) {
      const auto spin_until = std::chrono::steady_clock::now() + std::chrono::microseconds(200);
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

#ifdef __AVX512F__
// One row: c = act(bias + a @ w), 64 columns a pass, k split over two accumulator sets to
// break the FMA dependency chain (the FEM dense layer: K = 1920, memory-bound).
void GemvRow(const float* a, const float* w, const float* bias, int64_t k_dim, int64_t n_dim,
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
        const float* wr = w + (k + s) * n_dim + j0;
        for (int v = 0; v < 4; ++v)
          acc[s][v] = _mm512_fmadd_ps(av, _mm512_maskz_loadu_ps(m[v], wr + 16 * v), acc[s][v]);
      }
    for (; k < k_dim; ++k) {
      const __m512 av = _mm512_set1_ps(a[k]);
      for (int v = 0; v < 4; ++v)
        acc[0][v] = _mm512_fmadd_ps(av, _mm512_maskz_loadu_ps(m[v], w + k * n_dim + j0 + 16 * v),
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
#else
  for (int r = 0; r < R; ++r) {
    float* cr = c + r * ldc;
    for (int64_t j = 0; j < n_dim; ++j) cr[j] = bias[j];
    for (int64_t k = 0; k < k_dim; ++k) {
      const float av = a[r * lda + k];
      for (int64_t j = 0; j < n_dim; ++j) cr[j] += av * w[k * n_dim + j];
    }
    if (act == kRelu)
      for (int64_t j = 0; j < n_dim; ++j) cr[j] = std::max(cr[j], 0.0f);
  }
#endif
  if (act == kTanh)
    for (int r = 0; r < R; ++r)
      for (int64_t j = 0; j < n_dim; ++j) c[r * ldc + j] = std::tanh(c[r * ldc + j]);
}

// All rows: tiles of 8, the remainder one row at a time.
void Gemm(const float* a, int64_t lda, int64_t rows, const float* w, const float* bias,
          int64_t k_dim, int64_t n_dim, float* c, int64_t ldc, int act) {
  int64_t r = 0;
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

// Both directions of one bidirectional layer over T steps, interleaved so that one
// direction's gates overlap the other's matvec (a lone step is latency-bound). proj
// (2, T, 4H) holds bias + input projection per direction in sequence time order; direction
// 1 walks it backwards. Writes direction d's h_t into y[t * ldy + d * H].
template <int H>
void Recurrence(const float* proj, const float* w_rec, int64_t steps, float* y, int64_t ldy,
                int64_t hidden_rt) {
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
    case 16: return Recurrence<16>(proj, w_rec, steps, y, ldy, hidden);
    case 32: return Recurrence<32>(proj, w_rec, steps, y, ldy, hidden);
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

ffi::Error MlpImpl(ffi::Buffer<ffi::F32> x, ffi::RemainingArgs layers,
                   ffi::ResultBuffer<ffi::F32> y) {
  const auto xd = x.dimensions();
  if (xd.size() != 3 || layers.size() < 2 || layers.size() % 2 != 0)
    return ffi::Error::InvalidArgument("jexo_mlp: want x (Gx, N, I) and (w, b) pairs");
  const int64_t gx = xd[0], rows = xd[1], in = xd[2];
  std::vector<const float*> ws, bs;
  std::vector<int64_t> widths = {in};
  int64_t heads = -1;
  for (size_t l = 0; l < layers.size(); l += 2) {
    auto w = layers.get<ffi::Buffer<ffi::F32>>(l);
    auto bb = layers.get<ffi::Buffer<ffi::F32>>(l + 1);
    if (!w.has_value() || !bb.has_value())
      return ffi::Error::InvalidArgument("jexo_mlp: weights must be float32");
    const auto wd = w->dimensions();
    if (wd.size() != 3 || wd[1] != widths.back() || (heads >= 0 && wd[0] != heads))
      return ffi::Error::InvalidArgument("jexo_mlp: layer shapes do not chain");
    heads = wd[0];
    widths.push_back(wd[2]);
    ws.push_back(w->typed_data());
    bs.push_back(bb->typed_data());
  }
  if (gx != 1 && gx != heads) return ffi::Error::InvalidArgument("jexo_mlp: bad x heads");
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
      Gemm(cur, ld, n, ws[l] + g * k_dim * n_dim, bs[l] + g * n_dim, k_dim, n_dim, dst, ldd,
           last ? kTanh : kRelu);
      cur = dst;
      ld = ldd;
    }
  });
  return ffi::Error::Success();
}

}  // namespace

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
