// The fixed-step filter (beefilter/fixed_step.py) as one fused CPU pass, an XLA FFI target.
//
// XLA:CPU runs the filter's step as separate loops (the prediction, the weighting, the
// normaliser, the division, the history write), each over every cell's belief.  Here each
// block of cells goes through all T days with its beliefs in L1: per cell-step the only
// memory traffic is one likelihood row read and one history row written, and the blocks are
// shared out over the cores.  The prediction is the chain's path form (transition.py): a shift
// along each stage's days plus one dot product for *other*, O(43) per cell and vectorisable.
//
// Built and loaded at run time by beefilter/native.py, which checks kRuns against
// transition.PREDECESSOR before registering anything.
#include <algorithm>
#include <cmath>
#include <cstdint>
#include <cstdlib>
#include <cstring>
#ifdef __AVX512F__
#include <immintrin.h>
#endif
#ifdef __SSE__
#include <xmmintrin.h>
#endif
#include <thread>
#include <vector>

#include "xla/ffi/api/ffi.h"

namespace ffi = xla::ffi;

namespace {

constexpr int K = 43;
#ifndef BEEFILTER_BLOCK
#define BEEFILTER_BLOCK 1024
#endif
constexpr int kBlock = BEEFILTER_BLOCK;  // cells per block: their beliefs (1024 x 192 bytes) stay in L2

// p[dst + k] = advance[src + k] * b[src + k] * entry[dst + k]: the path successors in runs.
struct Run {
  int dst, src, len;
};
constexpr Run kRuns[] = {{1, 0, 8}, {9, 3, 1}, {10, 9, 6}, {16, 8, 1}, {17, 16, 12}, {29, 15, 1}, {30, 29, 13}};

// Beliefs are held padded to 48 floats, three 16-lane vectors (GCC vector extensions: one
// AVX-512 register each here, two AVX2 registers elsewhere).  The pad lanes stay zero.
typedef float V __attribute__((vector_size(64)));
typedef int VI __attribute__((vector_size(64)));
constexpr int W = 16, NV = 3;
struct Vec {
  V v[NV];
};

// A fixed permutation of the 48 lanes, as one two-source shuffle per output vector:
// out[k][l] = valid[k][l] * concat(in[base[k]], in[base[k] + 1])[idx[k][l]].
struct Perm {
  int base[NV];
  int idx[NV][W];
  float valid[NV][W];
};

constexpr int Pred(int j) {
  int p = -1;
  if (j == 0) p = 0;
  for (const Run& r : kRuns)
    if (j >= r.dst && j < r.dst + r.len) p = r.src + j - r.dst;
  return p;
}

// entered[j] = m[pred(j)] (the prediction's gather).
constexpr Perm GatherPerm() {
  Perm p{};
  for (int k = 0; k < NV; ++k) {
    int lo = NV;
    for (int l = 0; l < W; ++l)
      if (k * W + l < K && Pred(k * W + l) >= 0) lo = std::min(lo, Pred(k * W + l) / W);
    p.base[k] = std::min(lo, NV - 2);
    for (int l = 0; l < W; ++l) {
      const int j = k * W + l, s = j < K ? Pred(j) : -1;
      p.idx[k][l] = s >= 0 ? s - p.base[k] * W : 0;
      p.valid[k][l] = s >= 0 ? 1.f : 0.f;
    }
  }
  return p;
}

// onward[i] = sum of v[j] over the path successors j of i (the reverse of the gather); the
// last egg day has two (the worker and drone larvae), *other* has itself (entry[0]) and egg_d1.
constexpr Perm SuccessorPerm(int which) {
  Perm p{};
  for (int k = 0; k < NV; ++k) {
    int lo = NV;
    int succ[W] = {};
    for (int l = 0; l < W; ++l) {
      const int i = k * W + l;
      int found = 0;
      succ[l] = -1;
      for (int j = 0; j < K && i < K; ++j)
        if (Pred(j) == i && found++ == which) succ[l] = j;
      if (succ[l] >= 0) lo = std::min(lo, succ[l] / W);
    }
    p.base[k] = std::min(lo, NV - 2);
    for (int l = 0; l < W; ++l) {
      p.idx[k][l] = succ[l] >= 0 ? succ[l] - p.base[k] * W : 0;
      p.valid[k][l] = succ[l] >= 0 ? 1.f : 0.f;
    }
  }
  return p;
}

constexpr bool Fits(const Perm& p) {
  for (int k = 0; k < NV; ++k)
    for (int l = 0; l < W; ++l)
      if (p.valid[k][l] != 0.f && (p.idx[k][l] < 0 || p.idx[k][l] >= 2 * W)) return false;
  return true;
}

constexpr Perm kGather = GatherPerm(), kSuccA = SuccessorPerm(0), kSuccB = SuccessorPerm(1);
static_assert(Fits(kGather) && Fits(kSuccA) && Fits(kSuccB), "a path step spans more than two vectors");
static_assert(SuccessorPerm(2).valid[0][0] == 0.f, "a state with three path successors");

struct PermV {  // the same as vectors
  int base[NV];
  VI idx[NV];
  V valid[NV];
};

PermV Load(const Perm& p) {
  PermV q;
  for (int k = 0; k < NV; ++k) {
    q.base[k] = p.base[k];
    for (int l = 0; l < W; ++l) {
      q.idx[k][l] = p.idx[k][l];
      q.valid[k][l] = p.valid[k][l];
    }
  }
  return q;
}

inline Vec Apply(const PermV& p, const Vec& x) {
  Vec r;
  for (int k = 0; k < NV; ++k) r.v[k] = __builtin_shuffle(x.v[p.base[k]], x.v[p.base[k] + 1], p.idx[k]) * p.valid[k];
  return r;
}

// A horizontal sum as a tree of shuffles (a scalar loop would be a 16-add dependency chain).
inline float Sum(V v) {
  v += __builtin_shuffle(v, VI{8, 9, 10, 11, 12, 13, 14, 15, 0, 1, 2, 3, 4, 5, 6, 7});
  v += __builtin_shuffle(v, VI{4, 5, 6, 7, 0, 1, 2, 3, 12, 13, 14, 15, 8, 9, 10, 11});
  v += __builtin_shuffle(v, VI{2, 3, 0, 1, 6, 7, 4, 5, 10, 11, 8, 9, 14, 15, 12, 13});
  v += __builtin_shuffle(v, VI{1, 0, 3, 2, 5, 4, 7, 6, 9, 8, 11, 10, 13, 12, 15, 14});
  return v[0];
}

#ifdef __AVX512F__
// 43 = 16 + 16 + 11 lanes: the third vector is loaded and stored under a mask.
inline Vec LoadRow(const float* x) {
  Vec r;
  r.v[0] = (V)_mm512_loadu_ps(x);
  r.v[1] = (V)_mm512_loadu_ps(x + W);
  r.v[2] = (V)_mm512_maskz_loadu_ps(0x7ff, x + 2 * W);
  return r;
}

inline void StoreRow(const Vec& v, float* x) {
  _mm512_storeu_ps(x, (__m512)v.v[0]);
  _mm512_storeu_ps(x + W, (__m512)v.v[1]);
  _mm512_mask_storeu_ps(x + 2 * W, 0x7ff, (__m512)v.v[2]);
}
#else
inline Vec LoadRow(const float* x) {
  Vec r{};
  std::memcpy(&r, x, K * sizeof(float));
  return r;
}

inline void StoreRow(const Vec& v, float* x) { std::memcpy(x, &v, K * sizeof(float)); }
#endif
static_assert(K == 2 * W + 11, "LoadRow's mask assumes 43 states");

inline Vec Zero() { return Vec{}; }

// The chain's vectors, padded with zeros, and the prediction as vector operations.
struct ChainV {
  Vec advance, to_other, entry, lane0;
  PermV gather, succ_a, succ_b;
};

ChainV MakeChain(const float* advance, const float* to_other, const float* entry) {
  ChainV c;
  c.advance = LoadRow(advance);
  c.to_other = LoadRow(to_other);
  c.entry = LoadRow(entry);
  c.lane0 = Zero();
  c.lane0.v[0][0] = 1.f;
  c.gather = Load(kGather);
  c.succ_a = Load(kSuccA);
  c.succ_b = Load(kSuccB);
  return c;
}

// One day's prediction (transition.predict_one_day); m receives advance * b.
inline Vec Predict(const Vec& b, const ChainV& c, Vec& m) {
  V o = b.v[0] * c.to_other.v[0];
  for (int k = 0; k < NV; ++k) m.v[k] = b.v[k] * c.advance.v[k];
  for (int k = 1; k < NV; ++k) o += b.v[k] * c.to_other.v[k];
  Vec p = Apply(c.gather, m);
  const float other = Sum(o);
  for (int k = 0; k < NV; ++k) p.v[k] = p.v[k] * c.entry.v[k];
  p.v[0] += c.lane0.v[0] * other;
  return p;
}

// A running sum of log normalisers without a log per step: the normalisers' mantissas are
// multiplied in double and their binary exponents added, folded into the sum every 32 steps
// (32 mantissas in [0.5, 1) cannot underflow a double).  Subnormal normalisers (reached only
// where subnormals are not flushed to zero) take a log.
struct LogSum {
  double sum = 0.0, mant = 1.0;
  int64_t expo = 0;
  int count = 0;
  inline void Add(float z) {
    uint32_t bits;
    std::memcpy(&bits, &z, sizeof bits);
    const int field = static_cast<int>((bits >> 23) & 0xff);
    if (field == 0) {
      sum += std::log(static_cast<double>(z));
      return;
    }
    bits = (bits & 0x807fffffu) | (126u << 23);
    float m;
    std::memcpy(&m, &bits, sizeof m);
    mant *= m;
    expo += field - 126;
    if (++count == 32) Fold();
  }
  inline void Fold() {
    sum += std::log(mant) + static_cast<double>(expo) * 0.6931471805599453;
    mant = 1.0;
    expo = 0;
    count = 0;
  }
  inline double Total() {
    Fold();
    return sum;
  }
};

// Weight by the likelihood and normalise (fixed_step._observe): an all-zero product stays zero.
// Returns the normaliser used (1 where the product is all zero).
inline float Observe(const Vec& p, const Vec& lik, Vec& out) {
  V zv = p.v[0] * lik.v[0];
  Vec j;
  j.v[0] = zv;
  for (int k = 1; k < NV; ++k) {
    j.v[k] = p.v[k] * lik.v[k];
    zv += j.v[k];
  }
  const float z = Sum(zv);
  const float safe = z > 0.f ? z : 1.f;
  const float inv = 1.f / safe;
  for (int k = 0; k < NV; ++k) out.v[k] = j.v[k] * inv;
  return safe;
}

int NumThreads(int64_t cells) {
  int n = static_cast<int>(std::thread::hardware_concurrency());
  if (const char* env = std::getenv("BEEFILTER_NATIVE_THREADS")) n = std::atoi(env);
  n = std::max(1, n);
  return static_cast<int>(std::max<int64_t>(1, std::min<int64_t>(n, (cells + 4095) / 4096)));
}

// Runs body(first_cell, end_cell, thread) over contiguous cell ranges, one per thread.
template <typename F>
void ParallelCells(int64_t cells, int threads, F&& body) {
  if (threads == 1) {
    body(0, cells, 0);
    return;
  }
  std::vector<std::thread> pool;
  const int64_t per = (cells + threads - 1) / threads;
#ifdef __SSE__
  // XLA's threads flush subnormals to zero; the workers do what the calling thread does, so
  // that the result never depends on the number of threads.
  const unsigned int csr = _mm_getcsr();
#endif
  for (int t = 0; t < threads; ++t) {
    const int64_t lo = t * per, hi = std::min(cells, lo + per);
    if (lo < hi)
      pool.emplace_back([&, lo, hi, t] {
#ifdef __SSE__
        _mm_setcsr(csr);
#endif
        body(lo, hi, t);
      });
  }
  for (auto& th : pool) th.join();
}

// history: (T, B, 43) when keep_all, else (B, 43) (the last day only).
void Forward(const float* init, const ChainV& c, const float* lik, int64_t steps, int64_t cells, bool keep_all,
             float* history, float* loglik) {
  const int64_t row = cells * K;
  ParallelCells(cells, NumThreads(cells), [&](int64_t lo, int64_t hi, int) {
    std::vector<Vec> b(kBlock);
    std::vector<LogSum> ll(kBlock);
    Vec m;
    for (int64_t c0 = lo; c0 < hi; c0 += kBlock) {
      const int n = static_cast<int>(std::min<int64_t>(kBlock, hi - c0));
      for (int i = 0; i < n; ++i) {
        ll[i] = LogSum();
        ll[i].Add(Observe(LoadRow(init + (c0 + i) * K), LoadRow(lik + (c0 + i) * K), b[i]));
      }
      for (int64_t t = 0; t < steps; ++t) {
        const float* lt = lik + t * row + c0 * K;
        const bool write = keep_all || t == steps - 1;
        float* dst = (keep_all ? history + t * row : history) + c0 * K;
        for (int i = 0; i < n; ++i) {
          if (t > 0) ll[i].Add(Observe(Predict(b[i], c, m), LoadRow(lt + i * K), b[i]));
          if (write) StoreRow(b[i], dst + i * K);
        }
      }
      for (int i = 0; i < n; ++i) loglik[c0 + i] = static_cast<float>(ll[i].Total());
    }
  });
}

// Reverse pass of Forward (keep_all history as its residual).  Cotangents in: g_hist
// (T, B, 43) on the history or null, g_last (B, 43) on the last beliefs or null, g_ll (B,).
// Out: d_init (B, 43) or null, d_lik (T, B, 43) or null, d_chain (3, 43): advance, to_other, entry.
void Backward(const float* init, const ChainV& c, const float* lik, const float* history, int64_t steps,
              int64_t cells, const float* g_hist, const float* g_last, const float* g_ll, float* d_init, float* d_lik,
              float* d_chain) {
  const int64_t row = cells * K;
  const int threads = NumThreads(cells);
  std::vector<double> partial(static_cast<size_t>(threads) * 3 * K, 0.0);
  ParallelCells(cells, threads, [&](int64_t lo, int64_t hi, int th) {
    double* acc = partial.data() + static_cast<size_t>(th) * 3 * K;
    for (int64_t cell = lo; cell < hi; ++cell) {
      const float gll = g_ll ? g_ll[cell] : 0.f;
      Vec g = g_last ? LoadRow(g_last + cell * K) : Zero();
      Vec acc_a = Zero(), acc_o = Zero(), acc_e = Zero(), m, pv, p;
      for (int64_t t = steps - 1; t >= 0; --t) {
        const int64_t at = t * row + cell * K;
        const Vec lt = LoadRow(lik + at);
        if (g_hist) {
          const Vec gh = LoadRow(g_hist + at);
          for (int k = 0; k < NV; ++k) g.v[k] += gh.v[k];
        }
        if (t > 0) {
          pv = LoadRow(history + at - row);
          p = Predict(pv, c, m);
        } else {
          p = LoadRow(init + cell * K);
        }
        Vec j;
        V zv = Zero().v[0];
        for (int k = 0; k < NV; ++k) {
          j.v[k] = p.v[k] * lt.v[k];
          zv += j.v[k];
        }
        const float z = Sum(zv);
        const bool pos = z > 0.f;
        const float inv = 1.f / (pos ? z : 1.f);
        // b = j / z and ll += log z: dj = (g - g.b + g_ll) / z; with z <= 0, b = j and dj = g.
        V gb = Zero().v[0];
        for (int k = 0; k < NV; ++k) gb += g.v[k] * j.v[k];
        const float shift = pos ? gll - Sum(gb) * inv : 0.f;
        Vec pbar;
        for (int k = 0; k < NV; ++k) {
          const V jbar = (g.v[k] + shift) * inv;
          pbar.v[k] = jbar * lt.v[k];
          j.v[k] = jbar * p.v[k];  // the likelihood's cotangent
        }
        if (d_lik) StoreRow(j, d_lik + at);
        if (t == 0) {
          if (d_init) StoreRow(pbar, d_init + cell * K);
          break;
        }
        // through p = gather(advance * prev) * entry + (to_other . prev) e_other
        const float p0 = pbar.v[0][0];
        const Vec gm = Apply(c.gather, m);
        Vec pe;
        for (int k = 0; k < NV; ++k) {
          acc_e.v[k] += pbar.v[k] * gm.v[k];
          pe.v[k] = pbar.v[k] * c.entry.v[k];
        }
        const Vec ma = Apply(c.succ_a, pe), mb = Apply(c.succ_b, pe);
        for (int k = 0; k < NV; ++k) {
          const V mbar = ma.v[k] + mb.v[k];
          acc_a.v[k] += mbar * pv.v[k];
          acc_o.v[k] += p0 * pv.v[k];
          g.v[k] = mbar * c.advance.v[k] + p0 * c.to_other.v[k];
        }
      }
      for (int i = 0; i < K; ++i) {
        acc[i] += acc_a.v[i / W][i % W];
        acc[K + i] += acc_o.v[i / W][i % W];
        acc[2 * K + i] += acc_e.v[i / W][i % W];
      }
    }
  });
  for (int i = 0; i < 3 * K; ++i) {
    double s = 0.0;
    for (int th = 0; th < threads; ++th) s += partial[static_cast<size_t>(th) * 3 * K + i];
    d_chain[i] = static_cast<float>(s);
  }
}

ChainV View(ffi::Buffer<ffi::F32>& a, ffi::Buffer<ffi::F32>& o, ffi::Buffer<ffi::F32>& e) {
  return MakeChain(a.typed_data(), o.typed_data(), e.typed_data());
}

ffi::Error CheckShapes(ffi::Buffer<ffi::F32>& init, ffi::Buffer<ffi::F32>& lik) {
  auto d = lik.dimensions();
  if (d.size() != 3 || d[2] != K || init.dimensions().size() != 2 || init.dimensions()[0] != d[1])
    return ffi::Error(ffi::ErrorCode::kInvalidArgument, "beefilter fixed step: expected init (B, 43), lik (T, B, 43)");
  return ffi::Error::Success();
}

ffi::Error ForwardImpl(ffi::Buffer<ffi::F32> init, ffi::Buffer<ffi::F32> advance, ffi::Buffer<ffi::F32> to_other,
                       ffi::Buffer<ffi::F32> entry, ffi::Buffer<ffi::F32> lik, ffi::ResultBuffer<ffi::F32> history,
                       ffi::ResultBuffer<ffi::F32> loglik, int64_t keep_all) {
  if (auto err = CheckShapes(init, lik); err.failure()) return err;
  auto d = lik.dimensions();
  Forward(init.typed_data(), View(advance, to_other, entry), lik.typed_data(), d[0], d[1], keep_all != 0,
          history->typed_data(), loglik->typed_data());
  return ffi::Error::Success();
}

// The same with the history written into a donated buffer (aliased to the first result).
ffi::Error ForwardIntoImpl(ffi::Buffer<ffi::F32> init, ffi::Buffer<ffi::F32> advance, ffi::Buffer<ffi::F32> to_other,
                           ffi::Buffer<ffi::F32> entry, ffi::Buffer<ffi::F32> lik, ffi::Buffer<ffi::F32> /*buffer*/,
                           ffi::ResultBuffer<ffi::F32> history, ffi::ResultBuffer<ffi::F32> loglik) {
  return ForwardImpl(init, advance, to_other, entry, lik, history, loglik, 1);
}

// Zero-size cotangent or flag buffers stand for "none" (symbolic zeros, unperturbed inputs).
template <typename B>
auto OrNull(B& buf) -> decltype(buf.typed_data()) {
  return buf.element_count() == 0 ? nullptr : buf.typed_data();
}

ffi::Error BackwardImpl(ffi::Buffer<ffi::F32> init, ffi::Buffer<ffi::F32> advance, ffi::Buffer<ffi::F32> to_other,
                        ffi::Buffer<ffi::F32> entry, ffi::Buffer<ffi::F32> lik, ffi::Buffer<ffi::F32> history,
                        ffi::Buffer<ffi::F32> g_hist, ffi::Buffer<ffi::F32> g_last, ffi::Buffer<ffi::F32> g_ll,
                        ffi::ResultBuffer<ffi::F32> d_init, ffi::ResultBuffer<ffi::F32> d_lik,
                        ffi::ResultBuffer<ffi::F32> d_chain) {
  if (auto err = CheckShapes(init, lik); err.failure()) return err;
  auto d = lik.dimensions();
  Backward(init.typed_data(), View(advance, to_other, entry), lik.typed_data(), history.typed_data(), d[0], d[1],
           OrNull(g_hist), OrNull(g_last), OrNull(g_ll), OrNull(*d_init), OrNull(*d_lik), d_chain->typed_data());
  return ffi::Error::Success();
}

}  // namespace

XLA_FFI_DEFINE_HANDLER_SYMBOL(BeefilterFixedStepForward, ForwardImpl,
                              ffi::Ffi::Bind()
                                  .Arg<ffi::Buffer<ffi::F32>>()
                                  .Arg<ffi::Buffer<ffi::F32>>()
                                  .Arg<ffi::Buffer<ffi::F32>>()
                                  .Arg<ffi::Buffer<ffi::F32>>()
                                  .Arg<ffi::Buffer<ffi::F32>>()
                                  .Ret<ffi::Buffer<ffi::F32>>()
                                  .Ret<ffi::Buffer<ffi::F32>>()
                                  .Attr<int64_t>("keep_all"));

XLA_FFI_DEFINE_HANDLER_SYMBOL(BeefilterFixedStepForwardInto, ForwardIntoImpl,
                              ffi::Ffi::Bind()
                                  .Arg<ffi::Buffer<ffi::F32>>()
                                  .Arg<ffi::Buffer<ffi::F32>>()
                                  .Arg<ffi::Buffer<ffi::F32>>()
                                  .Arg<ffi::Buffer<ffi::F32>>()
                                  .Arg<ffi::Buffer<ffi::F32>>()
                                  .Arg<ffi::Buffer<ffi::F32>>()
                                  .Ret<ffi::Buffer<ffi::F32>>()
                                  .Ret<ffi::Buffer<ffi::F32>>());

XLA_FFI_DEFINE_HANDLER_SYMBOL(BeefilterFixedStepBackward, BackwardImpl,
                              ffi::Ffi::Bind()
                                  .Arg<ffi::Buffer<ffi::F32>>()
                                  .Arg<ffi::Buffer<ffi::F32>>()
                                  .Arg<ffi::Buffer<ffi::F32>>()
                                  .Arg<ffi::Buffer<ffi::F32>>()
                                  .Arg<ffi::Buffer<ffi::F32>>()
                                  .Arg<ffi::Buffer<ffi::F32>>()
                                  .Arg<ffi::Buffer<ffi::F32>>()
                                  .Arg<ffi::Buffer<ffi::F32>>()
                                  .Arg<ffi::Buffer<ffi::F32>>()
                                  .Ret<ffi::Buffer<ffi::F32>>()
                                  .Ret<ffi::Buffer<ffi::F32>>()
                                  .Ret<ffi::Buffer<ffi::F32>>());

// The predecessor table the kernel's runs encode, for the loader's check: pred[43].
extern "C" void beefilter_fixed_step_predecessors(int64_t* pred) {
  for (int i = 0; i < K; ++i) pred[i] = Pred(i);
}

extern "C" int64_t beefilter_fixed_step_num_states() { return K; }
