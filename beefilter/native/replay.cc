// A season replay (beefilter/replay.py) in one pass over the time-ordered stream.
//
// Cells are independent, so the replay is exactly each cell's events applied one at a time.
// The jitted replay needs a host plan to batch them (waves, chunks, padded arrays, ~1 us per
// event in numpy).  Here each core owns a range of cells and reads the whole stream in time
// order, applying the events of its own cells to their beliefs (kept in the final-state array)
// and clocks, with the cells of upcoming events prefetched; when the stream crosses a day
// boundary it takes that day's snapshot of all its observed cells.  No sort, no plan, and the
// stream is read sequentially.  The rules are those of replay.py and schedule.py, both filters:
// the clock (k = floor(t - anchor) - days done; an E above its gate resets the anchor),
// snapshots before observations at the same time, the gates read from the predicted belief,
// the uniform mixture, and z <= 1e-30 or non-finite leaving the mixed prior.  Called through
// ctypes on numpy arrays (beefilter/native/replay.py), one piece of the stream at a time.
#include "vec.h"

namespace {

using namespace beefilter;

constexpr int kLarva = 2, kCapped = 3;
constexpr int kSensorB = 0, kSensorC = 1, kSensorE = 2;
// rows of Model::rows beyond 2 * sensor + (negative), as beefilter/outcomes.py orders them
constexpr int kAgreesOffset = 6, kDiffersOffset = 10, kUntrackedOffset = 10, kERepeat = 16, kERepeatUntracked = 17;

// Everything a replay reads besides the stream: see beefilter/native/replay.py.
struct Model {
  const float* advance;      // (43,) the chain's path form
  const float* to_other;     // (43,)
  const float* entry;        // (43,)
  const float* start;        // (G, 43) first beliefs: row start_group[cell] (row 0 without groups)
  const float* storage_start;   // (G, 3) the storage lanes' weights beside each (generative)
  const int32_t* start_group;   // (N,) a cell's row of start, or null for row 0 for every cell
  const float* day_weight;   // (43,) per-day weight, or null
  const float* rows;         // (18, 43) likelihood of each outcome of beefilter/outcomes.py's
                             // REPLAY_OUTCOMES: B+, B-, C+, C-, E+, E-, then B+, B-, C+, C- as
                             // echoes that agree with the previous row of their sensor in the scan
                             // and the same four as echoes that differ (beefilter/echo.py), E+ and
                             // E- in an untracked clock step (beefilter/untracked.py), and an E+
                             // after an E+ in the same clock step (a repeat) in a tracked and in
                             // an untracked step, at position confidence 0
  const float* egg_slope;    // (18,) d(egg day 1's likelihood)/d(confidence): it is affine in it
  const float* storage_rows; // (18, 3) likelihood of each outcome for a storage cell, or null
  const float* storage_step; // (3, 3) one day of the storage lanes (open storage, capped honey,
                             // back-filled nectar), rows from, columns to
  const float* free_storage_step;  // (3, 3) the same on an untracked day, without its day weight
  const double* untracked_start;   // (U,) sorted starts of the robot's down-times (beefilter/untracked.py)
  const double* untracked_end;     // (U,) their ends: a clock step whose midpoint lies in one has no day weight
  int64_t num_untracked;
  float uncertainty;
  float backfill;       // share of each day's emptied cells back-filled with nectar (generative)
  float b_positive, c_positive, c_if_larva, c_otherwise, c_if_capped, e_positive;
  double scan_days;     // a B or C row this soon after one of its sensor on the cell is an echo
  int32_t gated;        // 1: the paper's gates and mixture; 0: every row integrated (generative)
  int32_t egg_first;    // index of egg day 1
  int32_t normalise_class;  // report class probabilities normalised (sub-stochastic beliefs)
};

struct Stream {
  const double* t;
  const int64_t* cell;
  const uint8_t* sensor;
  const float* score;
  const float* confidence;
  const double* days;  // (D,) snapshot times
  int64_t num_cells, num_days;
};

// Outputs, and the replay's state between pieces of the stream.
struct Outputs {
  float* posterior;      // (M, 4)
  uint8_t* integrated;   // (M,)
  float* log_normalizer; // (M,)
  float* daily;          // (D, N, 4): every entry written (by the cores that own the cells)
  uint8_t* daily_observed;  // (D, N)
  float* state;          // (N, 48) 64-byte aligned: each cell's belief and clock (CellState);
                         // the anchor is NaN before the cell's first event
  int64_t* next_day;     // (1,) the first snapshot not yet taken
  double* echo;          // (N, 4) each cell's last B row's time and outcome (1 positive), then
                         // its last C row's (time -inf before any), or null: no echoes scored
  float* filled;         // (N,) each cell's back-filled lane (generative): its 48-float row is full
};

// Class sums for the state order of states.py (checked by replay.py): other = 0, egg = 1-3,
// larva = 4-15, capped = 16-42.
// A storage cell (generative filter), open, capped honey or back-filled, is *other*.
inline void ClassProbs(const Vec& b, float storage, bool normalise, float* out) {
  V larva = b.v[0];
  for (int l = 0; l < W; ++l)
    if (l < 4) larva[l] = 0.f;
  float acc[4] = {b.v[0][0] + storage, b.v[0][1] + b.v[0][2] + b.v[0][3], Sum(larva), Sum(b.v[1] + b.v[2])};
  if (normalise) {
    const float s = std::max(acc[0] + acc[1] + acc[2] + acc[3], 1e-30f);
    for (float& a : acc) a /= s;
  }
  std::copy(acc, acc + 4, out);
}

inline int Argmax(const float* p) {
  int best = 0;
  for (int c = 1; c < 4; ++c)
    if (p[c] > p[best]) best = c;
  return best;
}

inline void PredictDays(Vec& b, int64_t days, const ChainV& c, const Vec* weight) {
  Vec m;
  for (int64_t d = 0; d < days; ++d) {
    b = Predict(b, c, m);
    if (weight)
      for (int k = 0; k < NV; ++k) b.v[k] *= weight->v[k];
  }
}

// Whether time `mid` lies in one of the robot's down-times (start <= mid < end).
inline bool Untracked(const Model& md, double mid) {
  const double* s = md.untracked_start;
  const int64_t i = std::upper_bound(s, s + md.num_untracked, mid) - s - 1;
  return i >= 0 && mid < md.untracked_end[i];
}

// One cell's state while its events are applied.  In memory it is one 64-byte aligned row of
// 48 floats: the belief in lanes 0-42, the storage lanes (generative filter) in lanes 43 (open
// storage) and 47 (capped honey), and the clock in the other pad lanes (the anchor, a double,
// in lanes 44-45, the days done, an int32, in 46, times 4, plus 2 while in the cell's first
// clock step, plus 1 where an E row above its gate came since the clock's last whole day), so an
// event touches three cache lines; the back-filled lane is the cell's float in Outputs::filled.
struct CellState {
  Vec b;
  double anchor;
  int32_t done;
  float storage, honey, filled;
  bool laid;  // a positive E row came in the current clock step: the next one is a repeat
  bool first;  // still in the cell's first clock step (its weight is in the first belief)

  // one day of the storage lanes, the back-filled lane taking in `flow` emptied cells (as
  // beefilter.filter.predict_days_storage)
  inline void StorageDay(const float* step, float flow) {
    const float s = storage * step[0] + honey * step[3] + filled * step[6];
    const float h = storage * step[1] + honey * step[4] + filled * step[7];
    filled = storage * step[2] + honey * step[5] + filled * step[8] + flow;
    storage = s;
    honey = h;
  }

  inline void AdvanceTo(double t, const ChainV& chain, const Vec* weight, const Model& md) {
    const int32_t k = static_cast<int32_t>(std::floor(t - anchor)) - done;
    const bool tracking = weight && md.num_untracked > 0;
    if (md.backfill > 0.f || tracking) {
      // day by day: of the cells emptied each day (brood state to *other*, lane 0), the
      // back-filled share goes to the back-filled lane; an untracked day carries no day weight
      Vec m;
      const double grid = anchor + done;
      for (int32_t d = 0; d < k; ++d) {
        const bool untracked = tracking && Untracked(md, grid + d + 1.5);  // the step day d starts
        const Vec* w = untracked ? nullptr : weight;
        float flow = 0.f;
        if (md.backfill > 0.f) {
          float emptied = 0.f;
          for (int i = 1; i < K; ++i) emptied += b.v[i / W][i % W] * md.to_other[i];
          flow = md.backfill * (w ? w->v[0][0] : 1.f) * emptied;
        }
        b = Predict(b, chain, m);
        if (w)
          for (int j = 0; j < NV; ++j) b.v[j] *= w->v[j];
        b.v[0][0] -= flow;
        StorageDay(untracked ? md.free_storage_step : md.storage_step, flow);
      }
    } else {
      PredictDays(b, k, chain, weight);
      if (storage != 0.f || honey != 0.f || filled != 0.f)
        for (int32_t d = 0; d < k; ++d) StorageDay(md.storage_step, 0.f);
    }
    done += k;
    if (k > 0) laid = first = false;
  }
};

constexpr int kRow = NV * W;  // floats per state row

inline CellState Load(const Outputs& o, int64_t cell) {
  CellState c;
  std::memcpy(&c.b, o.state + cell * kRow, sizeof(Vec));
  std::memcpy(&c.anchor, &c.b.v[2][12], sizeof(double));
  std::memcpy(&c.done, &c.b.v[2][14], sizeof(int32_t));
  c.laid = c.done & 1;
  c.first = c.done & 2;
  c.done >>= 2;
  c.storage = c.b.v[2][K - 2 * W];
  c.honey = c.b.v[2][15];
  c.filled = o.filled[cell];
  for (int l = K - 2 * W; l < W; ++l) c.b.v[2][l] = 0.f;
  return c;
}

inline void Store(CellState c, const Outputs& o, int64_t cell) {
  c.b.v[2][K - 2 * W] = c.storage;
  std::memcpy(&c.b.v[2][12], &c.anchor, sizeof(double));
  const int32_t clock = c.done * 4 + (c.first ? 2 : 0) + (c.laid ? 1 : 0);
  std::memcpy(&c.b.v[2][14], &clock, sizeof(int32_t));
  c.b.v[2][15] = c.honey;
  std::memcpy(o.state + cell * kRow, &c.b, sizeof(Vec));
  o.filled[cell] = c.filled;
}

// Observation m on its cell (a cell's first starts from its row of md.start).
void Observe(int64_t m, const Model& md, const ChainV& chain, const Vec* weight, const Stream& s,
             const Outputs& o) {
  const int64_t cell = s.cell[m];
  const double t = s.t[m];
  CellState c = Load(o, cell);
  if (std::isnan(c.anchor)) {
    const int64_t g = md.start_group ? md.start_group[cell] : 0;
    const float* store = md.storage_start + 3 * g;
    c = {LoadRow(md.start + g * K), t, 0, store[0], store[1], store[2], false, true};
  }
  c.AdvanceTo(t, chain, weight, md);
  const int sensor = s.sensor[m];
  const float score = s.score[m];
  int outcome;
  if (sensor == kSensorB) outcome = score > md.b_positive ? 0 : 1;
  else if (sensor == kSensorC) outcome = score > md.c_positive ? 2 : 3;
  else {
    // an E row in an untracked clock step (not the cell's first): a sighting, nothing to swap
    const bool untracked = md.day_weight && md.num_untracked > 0 && !c.first &&
                           Untracked(md, c.anchor + c.done + 0.5);
    if (score > md.e_positive && c.laid) outcome = untracked ? kERepeatUntracked : kERepeat;
    else outcome = (score > md.e_positive ? 4 : 5) + (untracked ? kUntrackedOffset : 0);
  }
  if (o.echo && sensor != kSensorE) {
    double* last = o.echo + cell * 4 + (sensor == kSensorC ? 2 : 0);
    const double positive = (outcome & 1) == 0 ? 1.0 : 0.0;
    if (t - last[0] < md.scan_days) outcome += positive == last[1] ? kAgreesOffset : kDiffersOffset;
    last[0] = t;
    last[1] = positive;
  }
  bool integrate = true;
  if (md.gated) {
    if (sensor == kSensorC) {
      float cls[4];
      ClassProbs(c.b, 0.f, false, cls);
      const int best = Argmax(cls);
      integrate = (best == kLarva && score > md.c_if_larva) || (best != kCapped && score > md.c_otherwise) ||
                  (best == kCapped && score > md.c_if_capped);
    } else if (sensor == kSensorE) {
      integrate = score > md.e_positive;
    }
  }
  float log_z = 0.f;
  if (integrate) {
    Vec lik = LoadRow(md.rows + outcome * K);
    lik.v[md.egg_first / W][md.egg_first % W] += s.confidence[m] * md.egg_slope[outcome];
    Vec mixed, joint;
    const float u = md.uncertainty, keep = 1.f - u, spread = u / K;
    for (int k = 0; k < NV; ++k) mixed.v[k] = keep * c.b.v[k] + spread;
    for (int l = K - 2 * W; l < W; ++l) mixed.v[2][l] = 0.f;  // the pad lanes stay zero
    V zv = Zero().v[0];
    for (int k = 0; k < NV; ++k) {
      joint.v[k] = mixed.v[k] * lik.v[k];
      zv += joint.v[k];
    }
    const float* store = md.storage_rows ? md.storage_rows + 3 * outcome : nullptr;
    const float joint_storage = store ? c.storage * store[0] : 0.f;
    const float joint_honey = store ? c.honey * store[1] : 0.f;
    const float joint_filled = store ? c.filled * store[2] : 0.f;
    const float z = Sum(zv) + joint_storage + joint_honey + joint_filled;
    if (std::isfinite(z) && z > 1e-30f) {
      const float inv = 1.f / z;
      for (int k = 0; k < NV; ++k) c.b.v[k] = joint.v[k] * inv;
      c.storage = joint_storage * inv;
      c.honey = joint_honey * inv;
      c.filled = joint_filled * inv;
      log_z = std::log(z);
    } else {
      c.b = mixed;
    }
  }
  ClassProbs(c.b, c.storage + c.honey + c.filled, md.normalise_class, o.posterior + m * 4);
  o.integrated[m] = integrate;
  o.log_normalizer[m] = log_z;
  if (sensor == kSensorE && score > md.e_positive) {
    c.first = c.first && t == c.anchor;  // a reset at the first row keeps its step
    c.anchor = t;  // egg-laying resets the clock (§5.5.3)
    c.done = 0;
    c.laid = true;
  }
  Store(c, o, cell);
}

// Day d's snapshot of the observed cells in [lo, hi): their prediction, written back.
void Snapshot(int64_t d, int64_t lo, int64_t hi, const Model& md, const ChainV& chain, const Vec* weight,
              const Stream& s, const Outputs& o) {
  const int64_t n = s.num_cells;
  for (int64_t cell = lo; cell < hi; ++cell) {
    CellState c = Load(o, cell);
    if (std::isnan(c.anchor)) {  // not observed before this day: uniform over the classes
      std::fill(o.daily + (d * n + cell) * 4, o.daily + (d * n + cell) * 4 + 4, 0.25f);
      o.daily_observed[d * n + cell] = 0;
      continue;
    }
    c.AdvanceTo(s.days[d], chain, weight, md);
    ClassProbs(c.b, c.storage + c.honey + c.filled, md.normalise_class, o.daily + (d * n + cell) * 4);
    o.daily_observed[d * n + cell] = 1;
    Store(c, o, cell);
  }
}

constexpr int64_t kAhead = 128;  // events looked ahead for prefetching a cell's state

}  // namespace

extern "C" {

// Applies observations [m_lo, m_hi) (and the snapshots due before each, and with `last` all
// remaining ones), the cells split into one contiguous range per core.
void beefilter_replay_piece(const Model* md, const Stream* s, const Outputs* o, int64_t m_lo, int64_t m_hi,
                            int32_t last) {
  const ChainV chain = MakeChain(md->advance, md->to_other, md->entry);
  Vec wv;
  const Vec* weight = nullptr;
  if (md->day_weight) {
    wv = LoadRow(md->day_weight);
    weight = &wv;
  }
  const int64_t first_day = *o->next_day;
  const int threads = NumThreads(std::max<int64_t>(s->num_cells, (m_hi - m_lo) / 8));
  ParallelCells(s->num_cells, threads, [&](int64_t lo, int64_t hi, int) {
    int64_t d = first_day;
    for (int64_t m = m_lo; m < m_hi; ++m) {
      const int64_t ahead = m + kAhead;
      if (ahead < m_hi) {
        const int64_t c = s->cell[ahead];
        if (c >= lo && c < hi) {
          const char* row = reinterpret_cast<const char*>(o->state + c * kRow);
          for (int line = 0; line < kRow * 4; line += 64) __builtin_prefetch(row + line, 1);
          __builtin_prefetch(o->filled + c, 1);
          if (o->echo) __builtin_prefetch(o->echo + c * 4, 1);
        }
      }
      while (d < s->num_days && s->days[d] <= s->t[m]) Snapshot(d++, lo, hi, *md, chain, weight, *s, *o);
      const int64_t c = s->cell[m];
      if (c >= lo && c < hi) Observe(m, *md, chain, weight, *s, *o);
    }
    if (last)
      while (d < s->num_days) Snapshot(d++, lo, hi, *md, chain, weight, *s, *o);
  });
  // every thread took the same snapshots: those due by the piece's last observation
  int64_t d = first_day;
  if (last) {
    d = s->num_days;
  } else if (m_hi > m_lo) {
    d = std::max(d, static_cast<int64_t>(std::upper_bound(s->days, s->days + s->num_days, s->t[m_hi - 1]) - s->days));
  }
  *o->next_day = d;
}

// The initial state rows (N, 48) and back-filled lanes (N,): uniform belief lanes (the final
// state of a cell never observed), NaN anchor (a cell takes `start` at its first event).
void beefilter_replay_init(float* state, float* filled, int64_t n) {
  CellState c;
  c.b = Zero();
  for (int i = 0; i < K; ++i) c.b.v[i / W][i % W] = 1.f / K;
  c.anchor = std::nan("");
  c.done = 0;
  c.storage = 0.f;
  c.honey = 0.f;
  c.filled = 0.f;
  c.laid = false;
  c.first = false;
  Outputs o{};
  o.state = state;
  o.filled = filled;
  for (int64_t i = 0; i < n; ++i) Store(c, o, i);
}

int64_t beefilter_replay_abi() { return (sizeof(Model) << 16) | (sizeof(Stream) << 8) | sizeof(Outputs); }

}  // extern "C"
