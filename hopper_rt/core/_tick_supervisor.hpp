// The compiled tick's safety supervisor: the C++ twin of safety/supervisor.py::Supervisor.
//
// safety/supervisor.py is the reference (and the fallback): SupervisorCore::check runs every
// `# check: NAME` block of Supervisor._check in the same order with the same floating-point
// operations (the build has no fused multiply-add; Python's min/max and abs are mirrored
// exactly), so both paths give bit-identical outputs, faults, clamps, counts and ring buffers
// (tests/test_tick_supervisor.py). request_reset stays Python only (it runs between runs).
//
// Records: the core keeps the faults, clamps and ring-buffer dump made since the last
// load/store as numbers (no strings formatted, no Python objects); the binding's store() hands
// them to Supervisor.import_state, which words the fault details (safety/supervisor.py's
// fault_detail is the one place that defines them). The per-tick path (check, trip, hold,
// enable, report_driver_fault) allocates nothing except when a record vector outgrows its
// reserve (faults: a fault held for thousands of ticks after a latch; clamps: beyond
// min(max_records, CLAMP_RESERVE)) or a driver reports a new fault text.
//
// Units: SI; angles in rad; torques in N m; times in s.

#pragma once

#include "_tick.hpp"

#include <cstdint>
#include <string>
#include <vector>

namespace nanobind {
class handle;
}

namespace hopper_tick {

// safety/supervisor.py::TripCode
enum TripCode : int {
  TRIP_NONE = 0,
  TRIP_NON_FINITE = 1,
  TRIP_TORQUE = 2,
  TRIP_POSITION = 3,
  TRIP_VELOCITY = 4,
  TRIP_ENCODER_JUMP = 5,
  TRIP_ENCODER_FROZEN = 6,
  TRIP_STALE_DATA = 7,
  TRIP_OVERRUN = 8,
  TRIP_ESTOP = 9,
  TRIP_DRIVER = 10,
  TRIP_WATCHDOG = 11,
};

// safety/supervisor.py::Detail (which words a fault's detail has; a, b: its numbers)
enum Detail : int {
  DETAIL_NONE = 0,
  DETAIL_NON_FINITE_Q = 1,  // + 0..3: q, dq, tau, command
  DETAIL_FROZEN = 5,
  DETAIL_MISSED_FRAMES = 6,
  DETAIL_STREAM_STALLED = 7,
  DETAIL_BACKWARDS = 8,
  DETAIL_OVERRUNS = 9,
  DETAIL_STALL = 10,
  DETAIL_TEXT = 11,
};

// safety/supervisor.py::CLAMP_KINDS
enum ClampKind : int { CLAMP_ENVELOPE = 0, CLAMP_TORQUE = 1, CLAMP_RATE = 2 };

constexpr int RING_TICKS = 200;     // safety/supervisor.py::RING_TICKS
constexpr int RING_COLS = 12;       // t, q(2), dq(2), tau_meas(2), cmd(2), out(2), lateness
constexpr double TRUST_TOLERANCE_RAD_S = 0.5;  // safety/supervisor.py
constexpr double TRUST_TOLERANCE_REL = 0.25;
constexpr std::size_t FAULT_RESERVE = 4096;
constexpr std::size_t CLAMP_RESERVE = 16384;

// safety/config.py::StageLimits, as the checks read it
struct SupLimits {
  double torque_limit_nm = 0.0;
  double trip_torque_nm = 0.0;
  double velocity_limit_rad_s = 0.0;
  double brake_distance_rad = 0.0;
  double rate_limit_nm_s = 0.0;
  double hip_rad[2] = {0.0, 0.0};
  double knee_rad[2] = {0.0, 0.0};
  double encoder_jump_rad = 0.0;
  std::int64_t frozen_ticks = 0;
  double frozen_torque_nm = 0.0;
  double frozen_speed_rad_s = 0.0;
  std::int64_t max_missed_frames = 0;
  std::int64_t overrun_trip_ticks = 0;
  double stall_limit_s = 0.0;
  double reset_speed_rad_s = 0.0;
  bool damp = false;  // trip_action == "damp"
  double damp_nm_s_rad = 0.0;
  double damp_s = 0.0;
  double damp_max_nm = 0.0;
};

// safety/supervisor.py::Fault as numbers (detail: a Detail with its numbers or a text index)
struct FaultRec {
  int code = 0;
  int joint = -1;  // 0 hip, 1 knee, -1 "-"
  double value = 0.0;
  double limit = 0.0;
  std::int64_t tick = 0;
  double t_s = 0.0;
  int detail = DETAIL_NONE;
  double a = 0.0;
  double b = 0.0;
  int text = -1;  // index into SupervisorCore::texts (DETAIL_TEXT)
};

// safety/supervisor.py::Clamp
struct ClampRec {
  std::int64_t tick = 0;
  int kind = 0;
  int joint = 0;
  double value = 0.0;
  double limit = 0.0;
};

class SupervisorCore {
 public:
  SupervisorCore(const SupLimits &limits, double period_s, std::int64_t max_records);

  // Supervise one tick; returns the torque to send (out[2], the core's own buffer).
  const double *check(const Meas &m, const double cmd[2], const CheckInputs &in);
  bool latched() const { return latched_; }
  int first_code() const { return first_code_; }  // TripCode of the first fault (0: none)
  // A driver failure found after this tick's check (a failed write): trips on that tick and
  // zeroes this tick's output.
  void report_driver_fault(const std::string &detail, double t_s);
  void hold() { needs_enable_ = true; }
  void enable() {
    if (!latched_) needs_enable_ = false;
  }
  const double *out() const { return out_; }

  // Forget the records made since the last store (the binding's load/store call it).
  void clear_records();

  // --- parameters and state (public for the binding's load/store) ---------------------------
  SupLimits lim;
  double period_s = 1e-3;
  std::int64_t max_records = 10000;

  double out_[2] = {0.0, 0.0};
  double prev_out_[2] = {0.0, 0.0};
  double prev_q_[2] = {NaN, NaN};
  std::int64_t frozen_[2] = {0, 0};
  double frozen_tau_[2] = {0.0, 0.0};
  bool trusted_[2] = {true, true};
  double pre_trip_[2] = {0.0, 0.0};
  std::int64_t overruns_ = 0;
  bool reset_prev_ = false;  // request_reset's edge memory (kept for the round trip)
  bool latched_ = false;
  std::int64_t latch_tick_ = -1;
  std::int64_t tick_ = 0;
  bool needs_enable_ = false;
  double ring_[RING_TICKS][RING_COLS] = {};
  int ring_pos_ = 0;
  std::int64_t clamp_counts_[3] = {0, 0, 0};
  std::int64_t n_clamps_ = 0;  // clamp records kept in all (the Python list's and the new)
  int first_code_ = 0;

  // records since the last load/store
  std::vector<FaultRec> faults;
  std::vector<ClampRec> clamps;
  std::vector<std::string> texts;  // the fault texts the records point to
  std::vector<double> dump;        // the ring dump at the latch (rows x RING_COLS)
  int dump_rows = -1;              // -1: no dump

 private:
  void trip(int code, int joint, double value, double limit, double t_s, int detail,
            double a = 0.0, double b = 0.0, const std::string *text = nullptr,
            std::int64_t tick = -1);
  void clamp(int kind, int j, double value, double limit);
  double damp(int j, double x, double v, double v_pos, bool fresh, double decay, double step);

  // this tick's values per joint
  double q_[2] = {0.0, 0.0};
  double v_[2] = {0.0, 0.0};
  double m_[2] = {0.0, 0.0};
  double outs_[2] = {0.0, 0.0};
  int block_[2] = {0, 0};
  double v_pos_[2] = {NaN, NaN};
};

// The state round trip with the Python object (a safety/supervisor.py::Supervisor; the fused
// tick calls them at the start of a run and at its end or trip; the binding's load/store):
// - load_supervisor: the Supervisor's state (Supervisor.export_state) into the core, and its
//   limits, period and max_records again; records not stored are forgotten;
// - store_supervisor: the core's state and the records since the last load/store into the
//   Supervisor (Supervisor.import_state, which words the faults' details).
void load_supervisor(SupervisorCore &core, nanobind::handle supervisor);
void store_supervisor(SupervisorCore &core, nanobind::handle supervisor);

}  // namespace hopper_tick
