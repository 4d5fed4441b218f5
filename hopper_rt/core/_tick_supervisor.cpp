// The compiled tick's safety supervisor (see _tick_supervisor.hpp): the checks, then the
// Python binding (SupervisorCore in hopper_rt.core._modelcore).
//
// Each block below mirrors the `# check: NAME` block of safety/supervisor.py of the same name,
// expression by expression (same order of floating-point operations; Python's min(a, b) is
// `b < a ? b : a` and max(a, b) is `b > a ? b : a`, which differ from std::min/max with NaN
// and signed zeros).

#include "_tick_supervisor.hpp"
#include "_tick_py.hpp"

#include <nanobind/nanobind.h>
#include <nanobind/ndarray.h>
#include <nanobind/stl/string.h>

#include <algorithm>
#include <chrono>
#include <cmath>
#include <cstring>
#include <stdexcept>

namespace hopper_tick {

namespace {

inline double py_min(double a, double b) { return b < a ? b : a; }
inline double py_max(double a, double b) { return b > a ? b : a; }

}  // namespace

SupervisorCore::SupervisorCore(const SupLimits &limits, double period, std::int64_t records)
    : lim(limits), period_s(period), max_records(records) {
  faults.reserve(FAULT_RESERVE);
  clamps.reserve(static_cast<std::size_t>(
      std::min<std::int64_t>(std::max<std::int64_t>(records, 0), CLAMP_RESERVE)));
  texts.reserve(16);
  dump.resize(static_cast<std::size_t>(RING_TICKS) * RING_COLS);
}

void SupervisorCore::clear_records() {
  faults.clear();
  clamps.clear();
  texts.clear();
  dump_rows = -1;
}

void SupervisorCore::trip(int code, int joint, double value, double limit, double t_s,
                          int detail, double a, double b, const std::string *text,
                          std::int64_t tick) {
  if (tick < 0) tick = tick_;
  int text_index = -1;
  if (text != nullptr) {
    if (texts.empty() || texts.back() != *text) texts.push_back(*text);
    text_index = static_cast<int>(texts.size()) - 1;
  }
  faults.push_back(FaultRec{code, joint, value, limit, tick, t_s, detail, a, b, text_index});
  if (first_code_ == TRIP_NONE) first_code_ = code;
  if (code == TRIP_STALE_DATA || code == TRIP_DRIVER || code == TRIP_WATCHDOG) {
    trusted_[0] = trusted_[1] = false;
  } else if ((code == TRIP_NON_FINITE || code == TRIP_VELOCITY || code == TRIP_ENCODER_JUMP ||
              code == TRIP_ENCODER_FROZEN) &&
             joint >= 0) {
    trusted_[joint] = false;
  }
  if (!latched_) {
    latched_ = true;
    latch_tick_ = tick;
    pre_trip_[0] = std::fabs(prev_out_[0]);
    pre_trip_[1] = std::fabs(prev_out_[1]);
    // Supervisor.ring_snapshot: the ring in time order (oldest first)
    const std::int64_t n = std::min<std::int64_t>(tick_, RING_TICKS);
    if (n < RING_TICKS) {
      std::memcpy(dump.data(), ring_, sizeof(double) * RING_COLS * static_cast<std::size_t>(n));
    } else {
      for (int i = 0; i < RING_TICKS; ++i)
        std::memcpy(dump.data() + static_cast<std::size_t>(i) * RING_COLS,
                    ring_[(i + ring_pos_) % RING_TICKS], sizeof(double) * RING_COLS);
    }
    dump_rows = static_cast<int>(n);
  }
}

void SupervisorCore::report_driver_fault(const std::string &detail, double t_s) {
  trip(TRIP_DRIVER, -1, 1.0, 0.0, t_s, DETAIL_TEXT, 0.0, 0.0, &detail,
       std::max<std::int64_t>(tick_ - 1, 0));
  out_[0] = out_[1] = 0.0;
  prev_out_[0] = prev_out_[1] = 0.0;
}

void SupervisorCore::clamp(int kind, int j, double value, double limit) {
  clamp_counts_[kind] += 1;
  if (n_clamps_ < max_records) {
    clamps.push_back(ClampRec{tick_, kind, j, value, limit});
    ++n_clamps_;
  }
}

const double *SupervisorCore::check(const Meas &m, const double cmd[2], const CheckInputs &in) {
  const double q0 = m.q[0], q1 = m.q[1], v0 = m.dq[0], v1 = m.dq[1];
  const double m0 = m.tau_nm[0], m1 = m.tau_nm[1], c0 = cmd[0], c1 = cmd[1];
  const double t = m.t_s;
  const double dt = period_s;
  bool finite = true;
  double cmd0, cmd1;
  // 1. finite values (one sum is finite only if every term is)
  // check: finite
  if (!std::isfinite(q0 + q1 + v0 + v1 + m0 + m1 + c0 + c1)) {
    const double values[2][4] = {{q0, v0, m0, c0}, {q1, v1, m1, c1}};
    for (int j = 0; j < 2; ++j)
      for (int i = 0; i < 4; ++i) {
        const double x = values[j][i];
        if (!std::isfinite(x)) {
          trip(TRIP_NON_FINITE, j, x, 0.0, t, DETAIL_NON_FINITE_Q + i, x);
          finite = false;
        }
      }
  }
  cmd0 = std::isfinite(c0) ? c0 : 0.0;
  cmd1 = std::isfinite(c1) ? c1 : 0.0;
  // end check: finite
  q_[0] = q0, q_[1] = q1;
  v_[0] = v0, v_[1] = v1;
  m_[0] = m0, m_[1] = m1;
  outs_[0] = cmd0, outs_[1] = cmd1;
  block_[0] = block_[1] = 0;
  // 2. envelope
  if (finite) {
    const double d = lim.brake_distance_rad;
    const double vmax = lim.velocity_limit_rad_s;
    for (int j = 0; j < 2; ++j) {
      const double lo = j == 0 ? lim.hip_rad[0] : lim.knee_rad[0];
      const double hi = j == 0 ? lim.hip_rad[1] : lim.knee_rad[1];
      const double x = q_[j], v = v_[j];
      // check: envelope_limit
      if (x >= hi)
        block_[j] = 1;
      else if (x <= lo)
        block_[j] = -1;
      // end check: envelope_limit
      // check: envelope_brake
      if (d > 0.0 && !block_[j]) {
        const double room_hi = hi - x, room_lo = x - lo;
        if (v > 0.0 && room_hi < d && v > vmax * room_hi / d)
          block_[j] = 1;
        else if (v < 0.0 && room_lo < d && -v > vmax * room_lo / d)
          block_[j] = -1;
      }
      // end check: envelope_brake
      if (block_[j] && outs_[j] * block_[j] > 0.0) {
        clamp(CLAMP_ENVELOPE, j, outs_[j], 0.0);
        outs_[j] = 0.0;
      }
    }
  }
  // 3. torque clamp
  const double tl = lim.torque_limit_nm;
  // check: torque_clamp
  for (int j = 0; j < 2; ++j) {
    const double u = outs_[j];
    if (u > tl || u < -tl) {
      clamp(CLAMP_TORQUE, j, u, tl);
      outs_[j] = u > 0 ? tl : -tl;
    }
  }
  // end check: torque_clamp
  // 4. rate limit; then the envelope again on what it let through
  const double step = lim.rate_limit_nm_s * dt;
  // check: rate_limit
  for (int j = 0; j < 2; ++j) {
    const double p = prev_out_[j];
    const double d = outs_[j] - p;
    if (d > step || d < -step) {
      clamp(CLAMP_RATE, j, outs_[j], step);
      outs_[j] = p + (d > 0 ? step : -step);
    }
  }
  // end check: rate_limit
  for (int j = 0; j < 2; ++j)
    if (block_[j] && outs_[j] * block_[j] > 0.0) outs_[j] = 0.0;
  // 5. trips
  v_pos_[0] = v_pos_[1] = NaN;
  const bool fresh = in.stale_ticks == 0 && in.missed_frames == 0 && !in.out_of_order;
  if (finite) {
    for (int j = 0; j < 2; ++j) {
      const double x = q_[j], v = v_[j], tau = m_[j];
      const double lo = j == 0 ? lim.hip_rad[0] : lim.knee_rad[0];
      const double hi = j == 0 ? lim.hip_rad[1] : lim.knee_rad[1];
      // check: trip_torque
      if (std::fabs(tau) > lim.trip_torque_nm)
        trip(TRIP_TORQUE, j, tau, lim.trip_torque_nm, t, DETAIL_NONE);
      // end check: trip_torque
      // check: trip_position
      if (x > hi + lim.brake_distance_rad || x < lo - lim.brake_distance_rad)
        trip(TRIP_POSITION, j, x, x > hi ? hi : lo, t, DETAIL_NONE);
      // end check: trip_position
      // check: trip_velocity
      if (std::fabs(v) > lim.velocity_limit_rad_s)
        trip(TRIP_VELOCITY, j, v, lim.velocity_limit_rad_s, t, DETAIL_NONE);
      // end check: trip_velocity
      const double prev = prev_q_[j];
      if (std::isfinite(prev)) {
        const double step_q = std::fabs(x - prev);
        if (fresh) v_pos_[j] = (x - prev) / dt;
        const double bound = lim.encoder_jump_rad *
                             static_cast<double>(1 + std::max<std::int64_t>(in.missed_frames, 0));
        // check: trip_encoder_jump
        if (step_q > bound) trip(TRIP_ENCODER_JUMP, j, step_q, bound, t, DETAIL_NONE);
        // end check: trip_encoder_jump
        if (x == prev) {
          if (frozen_[j] == 0) frozen_tau_[j] = tau;
          frozen_[j] += 1;
          const bool inconsistent = std::fabs(v) > lim.frozen_speed_rad_s ||
                                    std::fabs(tau - frozen_tau_[j]) > lim.frozen_torque_nm;
          // check: trip_frozen
          if (frozen_[j] >= lim.frozen_ticks && inconsistent)
            trip(TRIP_ENCODER_FROZEN, j, static_cast<double>(frozen_[j]),
                 static_cast<double>(lim.frozen_ticks), t, DETAIL_FROZEN, v, tau);
          // end check: trip_frozen
        } else {
          frozen_[j] = 0;
        }
      }
      prev_q_[j] = x;
    }
  } else {
    for (int j = 0; j < 2; ++j) {  // a non-finite position has no successor to compare with
      const double x = q_[j];
      prev_q_[j] = std::isfinite(x) ? x : NaN;
    }
  }
  // check: trip_missed_frames
  if (in.missed_frames > lim.max_missed_frames)
    trip(TRIP_STALE_DATA, -1, static_cast<double>(in.missed_frames),
         static_cast<double>(lim.max_missed_frames), t, DETAIL_MISSED_FRAMES);
  // end check: trip_missed_frames
  // check: trip_stale
  if (in.stale_ticks > lim.max_missed_frames)
    trip(TRIP_STALE_DATA, -1, static_cast<double>(in.stale_ticks),
         static_cast<double>(lim.max_missed_frames), t, DETAIL_STREAM_STALLED);
  // end check: trip_stale
  // check: trip_out_of_order
  if (in.out_of_order)
    trip(TRIP_STALE_DATA, -1, static_cast<double>(m.seq), 0.0, t, DETAIL_BACKWARDS);
  // end check: trip_out_of_order
  overruns_ = in.overrun ? overruns_ + 1 : 0;
  // check: trip_overrun
  if (overruns_ >= lim.overrun_trip_ticks)
    trip(TRIP_OVERRUN, -1, static_cast<double>(overruns_),
         static_cast<double>(lim.overrun_trip_ticks), t, DETAIL_OVERRUNS,
         static_cast<double>(overruns_), dt * 1e3);
  // end check: trip_overrun
  // check: trip_stall
  if (in.stall_s > lim.stall_limit_s)
    trip(TRIP_OVERRUN, -1, in.stall_s, lim.stall_limit_s, t, DETAIL_STALL, in.stall_s * 1e3,
         lim.stall_limit_s * 1e3);
  // end check: trip_stall
  // check: trip_estop
  if (m.estop) trip(TRIP_ESTOP, -1, 1.0, 0.0, t, DETAIL_NONE);
  // end check: trip_estop
  // check: trip_driver
  if (!m.fault.empty()) trip(TRIP_DRIVER, -1, 1.0, 0.0, t, DETAIL_TEXT, 0.0, 0.0, &m.fault);
  // end check: trip_driver
  // check: trip_watchdog
  if (!in.watchdog_ok) trip(TRIP_WATCHDOG, -1, 1.0, 0.0, t, DETAIL_NONE);
  // end check: trip_watchdog
  // latch action
  double o0 = outs_[0], o1 = outs_[1];
  if (latched_) {
    o0 = o1 = 0.0;
    // check: latch_damp
    const double since = static_cast<double>(tick_ - latch_tick_) * dt;
    if (lim.damp && since < lim.damp_s) {
      const double decay = 1.0 - since / lim.damp_s;
      const bool trusted = fresh && in.watchdog_ok && m.fault.empty();
      o0 = damp(0, q0, v0, v_pos_[0], trusted, decay, step);
      o1 = damp(1, q1, v1, v_pos_[1], trusted, decay, step);
    }
    // end check: latch_damp
  } else if (needs_enable_) {
    // check: needs_enable
    o0 = o1 = 0.0;
    // end check: needs_enable
  }
  prev_out_[0] = o0;
  prev_out_[1] = o1;
  out_[0] = o0;
  out_[1] = o1;
  // ring buffer: t, q(2), dq(2), tau_meas(2), cmd(2), out(2), lateness
  double *r = ring_[ring_pos_];
  r[0] = t, r[1] = q0, r[2] = q1, r[3] = v0, r[4] = v1;
  r[5] = m0, r[6] = m1, r[7] = cmd0, r[8] = cmd1;
  r[9] = o0, r[10] = o1, r[11] = in.lateness_s;
  ring_pos_ = (ring_pos_ + 1) % RING_TICKS;
  tick_ += 1;
  return out_;
}

double SupervisorCore::damp(int j, double x, double v, double v_pos, bool fresh, double decay,
                            double step) {
  // check: damp_trust
  const double tol = TRUST_TOLERANCE_RAD_S + TRUST_TOLERANCE_REL * std::fabs(v);
  if (!(fresh && std::isfinite(x) && std::isfinite(v) && std::isfinite(v_pos) &&
        std::fabs(v - v_pos) <= tol))
    trusted_[j] = false;
  if (!trusted_[j]) return 0.0;
  // end check: damp_trust
  double u = -lim.damp_nm_s_rad * v;
  // check: damp_energy
  if (u * v_pos > 0.0 || v * v_pos <= 0.0) return 0.0;
  // end check: damp_energy
  // check: damp_bound
  const double bound = py_min(lim.damp_max_nm, pre_trip_[j]) * decay;
  u = py_max(-bound, py_min(bound, u));
  // end check: damp_bound
  const double p = prev_out_[j];
  // check: damp_rate
  const bool towards_zero = u * p >= 0.0 && std::fabs(u) <= std::fabs(p);
  if (!towards_zero) u = py_max(p - step, py_min(p + step, u));
  // end check: damp_rate
  return u;
}

// --- the Python binding ---------------------------------------------------------------------
namespace nb = nanobind;

namespace {

using Ring = nb::ndarray<const double, nb::shape<RING_TICKS, RING_COLS>, nb::c_contig,
                         nb::device::cpu>;
using Pair = nb::ndarray<nb::numpy, double, nb::shape<2>, nb::c_contig>;
using Table = nb::ndarray<nb::numpy, double, nb::ndim<2>, nb::c_contig>;
using Column = nb::ndarray<const double, nb::ndim<1>, nb::device::cpu>;
using Rows = nb::ndarray<const double, nb::shape<-1, 2>, nb::device::cpu>;

SupLimits limits_of(nb::handle lim) {
  SupLimits l;
  auto num = [&](const char *name) { return nb::cast<double>(nb::float_(lim.attr(name))); };
  auto count = [&](const char *name) { return nb::cast<std::int64_t>(lim.attr(name)); };
  l.torque_limit_nm = num("torque_limit_nm");
  l.trip_torque_nm = num("trip_torque_nm");
  l.velocity_limit_rad_s = num("velocity_limit_rad_s");
  l.brake_distance_rad = num("brake_distance_rad");
  l.rate_limit_nm_s = num("rate_limit_nm_s");
  read2(lim.attr("hip_rad"), l.hip_rad);
  read2(lim.attr("knee_rad"), l.knee_rad);
  l.encoder_jump_rad = num("encoder_jump_rad");
  l.frozen_ticks = count("frozen_ticks");
  l.frozen_torque_nm = num("frozen_torque_nm");
  l.frozen_speed_rad_s = num("frozen_speed_rad_s");
  l.max_missed_frames = count("max_missed_frames");
  l.overrun_trip_ticks = count("overrun_trip_ticks");
  l.stall_limit_s = num("stall_limit_s");
  l.reset_speed_rad_s = num("reset_speed_rad_s");
  l.damp = nb::cast<std::string>(nb::str(lim.attr("trip_action"))) == "damp";
  l.damp_nm_s_rad = num("damp_nm_s_rad");
  l.damp_s = num("damp_s");
  l.damp_max_nm = num("damp_max_nm");
  return l;
}

// A numpy copy of rows x cols doubles (owned by the array).
Table copy_of(const double *data, std::size_t rows, std::size_t cols) {
  const std::size_t n = rows * cols;
  double *copy = new double[n > 0 ? n : 1];
  std::memcpy(copy, data, sizeof(double) * n);
  nb::capsule owner(copy, [](void *p) noexcept { delete[] static_cast<double *>(p); });
  return Table(copy, {rows, cols}, owner);
}

}  // namespace

// Parameters and state from a Supervisor (load; the constructor too): the limits, period and
// max_records are read again (a caller may have replaced them between runs).
void load_supervisor(SupervisorCore &c, nb::handle sup) {
  c.lim = limits_of(sup.attr("limits"));
  c.period_s = nb::cast<double>(nb::float_(sup.attr("period_s")));
  c.max_records = nb::cast<std::int64_t>(sup.attr("max_records"));
  nb::dict s = nb::cast<nb::dict>(sup.attr("export_state")());
  auto pair = [&](const char *k, double out[2]) { read2(s[k], out); };
  pair("prev_out", c.prev_out_);
  pair("prev_q", c.prev_q_);
  pair("frozen_tau", c.frozen_tau_);
  pair("pre_trip", c.pre_trip_);
  nb::object fr = s["frozen"], tr = s["trusted"];
  for (int j = 0; j < 2; ++j) {
    c.frozen_[j] = nb::cast<std::int64_t>(fr[j]);
    c.trusted_[j] = nb::cast<bool>(tr[j]);
  }
  c.overruns_ = nb::cast<std::int64_t>(s["overruns"]);
  c.reset_prev_ = nb::cast<bool>(s["reset_prev"]);
  c.latched_ = nb::cast<bool>(s["latched"]);
  c.latch_tick_ = nb::cast<std::int64_t>(s["latch_tick"]);
  c.tick_ = nb::cast<std::int64_t>(s["tick"]);
  c.needs_enable_ = nb::cast<bool>(s["needs_enable"]);
  c.ring_pos_ = nb::cast<int>(s["ring_pos"]);
  if (c.ring_pos_ < 0 || c.ring_pos_ >= RING_TICKS)
    throw nb::value_error("SupervisorCore.load: ring_pos outside the ring");
  Ring ring;
  if (!nb::try_cast<Ring>(s["ring"], ring))
    throw nb::type_error("SupervisorCore.load: the ring is a C-contiguous (200, 12) float64 array");
  std::memcpy(c.ring_, ring.data(), sizeof(c.ring_));
  read2(s["out"], c.out_);
  nb::object counts = s["clamp_counts"];
  for (int k = 0; k < 3; ++k) c.clamp_counts_[k] = nb::cast<std::int64_t>(counts[k]);
  c.n_clamps_ = nb::cast<std::int64_t>(s["n_clamps"]);
  c.first_code_ = nb::cast<int>(s["first_code"]);
  c.clear_records();
}

// State and the records since the last load/store back into the Supervisor.
void store_supervisor(SupervisorCore &c, nb::handle sup) {
  nb::dict s;
  s["prev_out"] = nb::make_tuple(c.prev_out_[0], c.prev_out_[1]);
  s["prev_q"] = nb::make_tuple(c.prev_q_[0], c.prev_q_[1]);
  s["frozen"] = nb::make_tuple(c.frozen_[0], c.frozen_[1]);
  s["frozen_tau"] = nb::make_tuple(c.frozen_tau_[0], c.frozen_tau_[1]);
  s["trusted"] = nb::make_tuple(c.trusted_[0], c.trusted_[1]);
  s["pre_trip"] = nb::make_tuple(c.pre_trip_[0], c.pre_trip_[1]);
  s["overruns"] = c.overruns_;
  s["reset_prev"] = c.reset_prev_;
  s["latched"] = c.latched_;
  s["latch_tick"] = c.latch_tick_;
  s["tick"] = c.tick_;
  s["needs_enable"] = c.needs_enable_;
  s["ring_pos"] = c.ring_pos_;
  s["ring"] = copy_of(&c.ring_[0][0], RING_TICKS, RING_COLS);
  s["out"] = nb::make_tuple(c.out_[0], c.out_[1]);
  s["clamp_counts"] = nb::make_tuple(c.clamp_counts_[0], c.clamp_counts_[1], c.clamp_counts_[2]);
  s["n_clamps"] = c.n_clamps_;
  s["first_code"] = c.first_code_;
  nb::list faults, clamps, dumps;
  for (const FaultRec &f : c.faults)
    faults.append(nb::make_tuple(f.code, f.joint, f.value, f.limit, f.tick, f.t_s, f.detail, f.a,
                                 f.b, f.text >= 0 ? c.texts[f.text] : std::string()));
  for (const ClampRec &k : c.clamps)
    clamps.append(nb::make_tuple(k.tick, k.kind, k.joint, k.value, k.limit));
  if (c.dump_rows >= 0)
    dumps.append(copy_of(c.dump.data(), static_cast<std::size_t>(c.dump_rows), RING_COLS));
  sup.attr("import_state")(s, faults, clamps, dumps);
  c.clear_records();
}

namespace {

// A measurement's fields as the tick reads them.
void read_meas(nb::handle meas, Meas &m) {
  m.t_s = nb::cast<double>(nb::float_(meas.attr("t_s")));
  m.seq = nb::cast<std::int64_t>(meas.attr("seq"));
  read2(meas.attr("q"), m.q);
  read2(meas.attr("dq"), m.dq);
  read2(meas.attr("tau_nm"), m.tau_nm);
  m.contact = nb::cast<bool>(nb::bool_(meas.attr("contact")));
  m.estop = nb::cast<bool>(nb::bool_(meas.attr("estop")));
  nb::object fault = meas.attr("fault");
  if (nb::cast<bool>(nb::bool_(fault)))
    m.fault = nb::cast<std::string>(nb::str(fault));
  else
    m.fault.clear();
}

}  // namespace

void bind_supervisor(nb::module_ &m) {
  m.attr("SUPERVISOR_RING_TICKS") = RING_TICKS;
  nb::class_<SupervisorCore>(m, "SupervisorCore",
                             "The compiled twin of hopper_rt.safety.supervisor.Supervisor.")
      .def(
          "__init__",
          [](SupervisorCore *self, nb::handle sup) {
            new (self) SupervisorCore(limits_of(sup.attr("limits")),
                                      nb::cast<double>(nb::float_(sup.attr("period_s"))),
                                      nb::cast<std::int64_t>(sup.attr("max_records")));
            load_supervisor(*self, sup);
          },
          nb::arg("supervisor"),
          "Copy the limits, period, max_records and the state of a Supervisor.")
      .def("load", &load_supervisor,
           nb::arg("supervisor"),
           "Take the Supervisor's state (and its limits, period and max_records again); forget "
           "records not stored.")
      .def("store", &store_supervisor, nb::arg("supervisor"),
          "Put the state back into the Supervisor and append the faults, clamps and dump made "
          "since the last load/store.")
      .def(
          "check",
          [](nb::handle self, nb::handle meas, nb::handle command, std::int64_t missed_frames,
             std::int64_t stale_ticks, bool out_of_order, bool overrun, double lateness_s,
             bool watchdog_ok, double stall_s) {
            SupervisorCore &c = nb::cast<SupervisorCore &>(self);
            Meas m;  // its fault text allocates only beyond the short-string buffer
            read_meas(meas, m);
            double cmd[2];
            read2(command, cmd);
            c.check(m, cmd,
                    CheckInputs{missed_frames, stale_ticks, out_of_order, overrun, lateness_s,
                                watchdog_ok, stall_s});
            return Pair(c.out_, {2}, self);
          },
          nb::arg("meas"), nb::arg("command"), nb::kw_only(), nb::arg("missed_frames") = 0,
          nb::arg("stale_ticks") = 0, nb::arg("out_of_order") = false,
          nb::arg("overrun") = false, nb::arg("lateness_s") = 0.0,
          nb::arg("watchdog_ok") = true, nb::arg("stall_s") = 0.0,
          "Supervisor.check: returns the output (a view of the core's buffer).")
      .def(
          "bench",
          [](SupervisorCore &c, Column t, Rows q, Rows dq, Rows tau, Rows cmd) {
            // check() on each row, on a copy of the core (the core itself is left as it was)
            const std::size_t n = t.shape(0);
            if (q.shape(0) != n || dq.shape(0) != n || tau.shape(0) != n || cmd.shape(0) != n)
              throw nb::value_error("SupervisorCore.bench: the columns differ in length");
            SupervisorCore copy = c;
            const CheckInputs in;
            Meas m;
            double sink = 0.0;
            const auto t0 = std::chrono::steady_clock::now();
            for (std::size_t k = 0; k < n; ++k) {
              m.t_s = t(k);
              m.seq = static_cast<std::int64_t>(k);
              m.q[0] = q(k, 0), m.q[1] = q(k, 1);
              m.dq[0] = dq(k, 0), m.dq[1] = dq(k, 1);
              m.tau_nm[0] = tau(k, 0), m.tau_nm[1] = tau(k, 1);
              const double u[2] = {cmd(k, 0), cmd(k, 1)};
              sink += copy.check(m, u, in)[0];
            }
            const auto t1 = std::chrono::steady_clock::now();
            (void)sink;
            return std::chrono::duration<double>(t1 - t0).count();
          },
          nb::arg("t"), nb::arg("q"), nb::arg("dq"), nb::arg("tau"), nb::arg("command"),
          "Seconds that check() takes in C++ on these rows (t (n,), the others (n, 2); seq = "
          "row, no other inputs), on a copy of the core: the per-tick cost without Python.")
      .def("report_driver_fault", &SupervisorCore::report_driver_fault, nb::arg("detail"),
           nb::arg("t_s"))
      .def("hold", &SupervisorCore::hold)
      .def("enable", &SupervisorCore::enable)
      .def_prop_ro("latched", &SupervisorCore::latched)
      .def_prop_ro("first_code", &SupervisorCore::first_code)
      .def_prop_ro("tick", [](const SupervisorCore &c) { return c.tick_; })
      .def_prop_ro(
          "out", [](nb::handle self) {
            return Pair(nb::cast<SupervisorCore &>(self).out_, {2}, self);
          });
}

}  // namespace hopper_tick
