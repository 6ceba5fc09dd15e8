// Shared by the compiled kernels: 43-state beliefs as three 16-lane vectors, the chain's path
// form as fixed lane permutations, and the filter's one-day prediction and normalisation.
#pragma once

#include <algorithm>
#include <cmath>
#include <cstdint>
#include <cstring>
#include <thread>
#include <vector>
#ifdef __AVX512F__
#include <immintrin.h>
#endif
#ifdef __SSE__
#include <xmmintrin.h>
#endif

namespace beefilter {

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

inline PermV Load(const Perm& p) {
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

inline ChainV MakeChain(const float* advance, const float* to_other, const float* entry) {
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

inline int NumThreads(int64_t cells) {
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

}  // namespace beefilter
