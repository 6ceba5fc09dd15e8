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
#include "vec.h"
#include "xla/ffi/api/ffi.h"
#ifdef __linux__
#include <sys/mman.h>
#endif

namespace ffi = xla::ffi;

namespace {

using namespace beefilter;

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
  if (d.size() != 3 || d[0] < 1 || d[2] != K || init.dimensions().size() != 2 || init.dimensions()[0] != d[1])
    return ffi::Error(ffi::ErrorCode::kInvalidArgument,
                      "beefilter fixed step: expected init (B, 43), lik (T, B, 43) with T >= 1");
  return ffi::Error::Success();
}

// A fresh output of XLA's is first touched here, 4 KiB page by page, which cost more than the
// filter itself (benchmarks/peers.py); asking for huge pages on it (this machine's THP mode is
// "madvise") turns 512 faults into one.  Untouched memory only; harmless elsewhere.
void AdviseHugePages(void* data, size_t bytes) {
#ifdef __linux__
  constexpr uintptr_t kHuge = uintptr_t{1} << 21;
  const uintptr_t lo = (reinterpret_cast<uintptr_t>(data) + kHuge - 1) & ~(kHuge - 1);
  const uintptr_t hi = (reinterpret_cast<uintptr_t>(data) + bytes) & ~(kHuge - 1);
  if (hi > lo) madvise(reinterpret_cast<void*>(lo), hi - lo, MADV_HUGEPAGE);
#endif
}

ffi::Error ForwardImpl(ffi::Buffer<ffi::F32> init, ffi::Buffer<ffi::F32> advance, ffi::Buffer<ffi::F32> to_other,
                       ffi::Buffer<ffi::F32> entry, ffi::Buffer<ffi::F32> lik, ffi::ResultBuffer<ffi::F32> history,
                       ffi::ResultBuffer<ffi::F32> loglik, int64_t keep_all) {
  if (auto err = CheckShapes(init, lik); err.failure()) return err;
  auto d = lik.dimensions();
  AdviseHugePages(history->untyped_data(), history->size_bytes());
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

// Every buffer of these targets is float32.
#define F32_ARG .Arg<ffi::Buffer<ffi::F32>>()
#define F32_RET .Ret<ffi::Buffer<ffi::F32>>()

// init, advance, to_other, entry, lik -> history, loglik
XLA_FFI_DEFINE_HANDLER_SYMBOL(BeefilterFixedStepForward, ForwardImpl,
                              ffi::Ffi::Bind() F32_ARG F32_ARG F32_ARG F32_ARG F32_ARG F32_RET F32_RET
                                  .Attr<int64_t>("keep_all"));
// the same plus the donated buffer
XLA_FFI_DEFINE_HANDLER_SYMBOL(BeefilterFixedStepForwardInto, ForwardIntoImpl,
                              ffi::Ffi::Bind() F32_ARG F32_ARG F32_ARG F32_ARG F32_ARG F32_ARG F32_RET F32_RET);
// init, advance, to_other, entry, lik, history, g_hist, g_last, g_ll -> d_init, d_lik, d_chain
XLA_FFI_DEFINE_HANDLER_SYMBOL(BeefilterFixedStepBackward, BackwardImpl,
                              ffi::Ffi::Bind() F32_ARG F32_ARG F32_ARG F32_ARG F32_ARG F32_ARG F32_ARG F32_ARG F32_ARG
                                  F32_RET F32_RET F32_RET);

// The predecessor table the kernel's runs encode, for the loader's check: pred[43].
extern "C" void beefilter_fixed_step_predecessors(int64_t* pred) {
  for (int i = 0; i < K; ++i) pred[i] = Pred(i);
}

extern "C" int64_t beefilter_fixed_step_num_states() { return K; }
