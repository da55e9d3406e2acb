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
#include <cmath>
#include <cstdint>
#include <cstdlib>
#include <memory>
#include <thread>
#include <vector>

#include "xla/ffi/api/ffi.h"

namespace ffi = xla::ffi;

namespace {

enum Act { kNone = 0, kRelu = 1, kTanh = 2 };

// ---- threading: items pulled from an atomic counter by the caller and pool threads -----
struct ForState {
  std::atomic<int64_t> next{0};
  std::atomic<int64_t> finished{0};
};

int Workers(int64_t items) {
  static const int cores = [] {
    if (const char* env = std::getenv("JEXO_KERNEL_THREADS")) return std::max(1, atoi(env));
    cpu_set_t set;
    if (sched_getaffinity(0, sizeof(set), &set) == 0) return std::max(1, CPU_COUNT(&set));
    return std::max(1, static_cast<int>(std::thread::hardware_concurrency()));
  }();
  return static_cast<int>(std::min<int64_t>(items, cores));
}

template <typename F>
void ParallelFor(ffi::ThreadPool& pool, int64_t items, const F& body) {
  auto state = std::make_shared<ForState>();
  // A late pool task finds no item left and touches only `state` (kept alive by its copy).
  auto work = [state, items, &body] {
    for (int64_t i; (i = state->next.fetch_add(1)) < items;) {
      body(i);
      state->finished.fetch_add(1, std::memory_order_release);
    }
  };
  const int workers = Workers(items);
  for (int w = 1; w < workers; ++w) pool.Schedule(decltype(work)(work));
  work();
  while (state->finished.load(std::memory_order_acquire) < items) _mm_pause();
}

// ---- C[r, :] = act(bias + A[r, :] @ W) for a tile of R rows ------------------------------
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
  for (; r < rows; ++r) GemmTile<1>(a + r * lda, lda, w, bias, k_dim, n_dim, c + r * ldc, ldc, act);
}

inline float Sigmoid(float z) { return 1.0f / (1.0f + std::exp(-z)); }

// One LSTM direction over T steps. proj (T, 4H) holds bias + input projection in time order
// of the sequence; direction 1 walks it backwards. Writes h_t into y[t * ldy].
template <int H>
void Recurrence(const float* proj, const float* w_rec, int64_t steps, int reverse, float* y,
                int64_t ldy, int64_t hidden_rt) {
  const int64_t hidden = H > 0 ? H : hidden_rt;
  const int64_t g4 = 4 * hidden;
  std::vector<float> state(2 * hidden + g4, 0.0f);
  float* h = state.data();
  float* c = h + hidden;
  float* z = c + hidden;
  for (int64_t s = 0; s < steps; ++s) {
    const int64_t t = reverse ? steps - 1 - s : s;
#if defined(__AVX512F__)
    if constexpr (H > 0 && (4 * H) % 16 == 0) {
      constexpr int kV = 4 * H / 16;
      __m512 acc[kV];
      for (int v = 0; v < kV; ++v) acc[v] = _mm512_loadu_ps(proj + t * g4 + 16 * v);
      for (int k = 0; k < H; ++k) {
        const __m512 hk = _mm512_set1_ps(h[k]);
        for (int v = 0; v < kV; ++v)
          acc[v] = _mm512_fmadd_ps(hk, _mm512_loadu_ps(w_rec + k * g4 + 16 * v), acc[v]);
      }
      for (int v = 0; v < kV; ++v) _mm512_storeu_ps(z + 16 * v, acc[v]);
    } else
#endif
    {
      for (int64_t j = 0; j < g4; ++j) z[j] = proj[t * g4 + j];
      for (int64_t k = 0; k < hidden; ++k)
        for (int64_t j = 0; j < g4; ++j) z[j] += h[k] * w_rec[k * g4 + j];
    }
    for (int64_t j = 0; j < hidden; ++j) {
      const float i = Sigmoid(z[j]);
      const float f = Sigmoid(z[hidden + j]);
      const float g = std::tanh(z[2 * hidden + j]);
      const float o = Sigmoid(z[3 * hidden + j]);
      c[j] = f * c[j] + i * g;
      h[j] = o * std::tanh(c[j]);
    }
    for (int64_t j = 0; j < hidden; ++j) y[t * ldy + j] = h[j];
  }
}

void RunRecurrence(const float* proj, const float* w_rec, int64_t steps, int reverse, float* y,
                   int64_t ldy, int64_t hidden) {
  switch (hidden) {
    case 16: return Recurrence<16>(proj, w_rec, steps, reverse, y, ldy, hidden);
    case 32: return Recurrence<32>(proj, w_rec, steps, reverse, y, ldy, hidden);
    case 64: return Recurrence<64>(proj, w_rec, steps, reverse, y, ldy, hidden);
    default: return Recurrence<0>(proj, w_rec, steps, reverse, y, ldy, hidden);
  }
}

ffi::Error BiLstmImpl(ffi::ThreadPool pool, ffi::Buffer<ffi::F32> x, ffi::Buffer<ffi::F32> w_in,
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
  ParallelFor(pool, heads * 2, [&](int64_t item) {
    const int64_t g = item / 2;
    const int dir = static_cast<int>(item % 2);
    std::vector<float> proj(steps * g4);
    Gemm(xp + (gx == 1 ? 0 : g * steps * in), in, steps, wi + item * in * g4, bp + item * g4, in,
         g4, proj.data(), g4, kNone);
    RunRecurrence(proj.data(), wr + item * hidden * g4, steps, dir,
                  yp + g * steps * 2 * hidden + dir * hidden, 2 * hidden, hidden);
  });
  return ffi::Error::Success();
}

ffi::Error MlpImpl(ffi::ThreadPool pool, ffi::Buffer<ffi::F32> x, ffi::RemainingArgs layers,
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
  ParallelFor(pool, heads * tiles, [&](int64_t item) {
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
                                  .Ctx<ffi::ThreadPool>()
                                  .Arg<ffi::Buffer<ffi::F32>>()
                                  .Arg<ffi::Buffer<ffi::F32>>()
                                  .Arg<ffi::Buffer<ffi::F32>>()
                                  .Arg<ffi::Buffer<ffi::F32>>()
                                  .Ret<ffi::Buffer<ffi::F32>>());

XLA_FFI_DEFINE_HANDLER_SYMBOL(JexoMlp, MlpImpl,
                              ffi::Ffi::Bind()
                                  .Ctx<ffi::ThreadPool>()
                                  .Arg<ffi::Buffer<ffi::F32>>()
                                  .RemainingArgs()
                                  .Ret<ffi::Buffer<ffi::F32>>());
