// The compiled tick: what its parts share (the estimator, the phase controller and the safety
// supervisor, each in its own translation unit of the hopper_rt.core._modelcore extension, and
// the fused tick that runs them in the runtime's order).
//
// The Python sources are the reference: hopper_rt/control/kalman.py + contact.py (estimator),
// hopper_rt/control/controller.py (controller), safety/supervisor.py (supervisor). Each C++
// part computes the same numbers in the same order of operations (the build has no fused
// multiply-add), and tests compare both paths on every phase, mode and trip path.
//
// Units: SI; angles in rad; torques in N m.

#pragma once

#include <cmath>
#include <cstddef>
#include <cstdint>
#include <limits>
#include <string>

namespace nanobind {
class module_;
}

namespace hopper_tick {

constexpr double NaN = std::numeric_limits<double>::quiet_NaN();

// hopper_rt.control.estimator.LegKinematics
struct LegKin {
  double height_m = 0.0;
  double vy_m_s = 0.0;
  double foot_x_m = 0.0;
  double foot_vx_m_s = 0.0;
  double com_offset_m = 0.0;
  double com_rate_m_s = 0.0;
};

// hopper_rt.control.estimator.HeightEstimate
struct Estimate {
  double y_m = 0.0;
  double dy_m_s = 0.0;
  double var_y = 0.0;
  double last_apex_m = NaN;
  bool flight = false;
  double var_dy = 0.0;
  double rail_friction_n_s_m = NaN;
};

// hopper_rt.core.types.Measurement, as the tick reads it. `fault` is the driver's fault text
// ("" when none).
struct Meas {
  double t_s = 0.0;
  std::int64_t seq = 0;
  double q[2] = {0.0, 0.0};
  double dq[2] = {0.0, 0.0};
  double tau_nm[2] = {0.0, 0.0};
  bool contact = false;
  bool estop = false;
  std::string fault;
};

// The keyword arguments of Supervisor.check besides the measurement and the command.
struct CheckInputs {
  std::int64_t missed_frames = 0;
  std::int64_t stale_ticks = 0;
  bool out_of_order = false;
  bool overrun = false;
  double lateness_s = 0.0;
  bool watchdog_ok = true;
  double stall_s = 0.0;
};

// HopperModel's per-tick Pinocchio terms (implemented by _modelcore.cpp's ModelCore), with the
// layout of HopperModel.leg_terms / pinned_foot_terms on the compiled path:
// - leg_terms: foot (x, y - q_rail) [0:2], Jx [2:5], Jy [5:8], com_y - q_rail [8], vcom_y [9];
// - pinned_foot_terms: M^-1 [0:9] (row-major, both triangles), h [9:12], Jx [12:15],
//   Jy [15:18], J_dot v (x, y) [18:20].
// The pointer is to the core's own buffer: valid until its next call.
class Terms {
 public:
  virtual ~Terms() = default;
  virtual const double *leg_terms(const double *q3, const double *v3, std::size_t foot) = 0;
  virtual const double *pinned_foot_terms(const double *q3, const double *v3,
                                          std::size_t foot) = 0;
};

// Each part binds its classes into the extension module (called by _modelcore.cpp's NB_MODULE).
void bind_estimator(nanobind::module_ &m);
void bind_controller(nanobind::module_ &m);
void bind_supervisor(nanobind::module_ &m);
void bind_tick(nanobind::module_ &m);
void bind_logformat(nanobind::module_ &m);  // the log CSV's rows (_logformat.cpp)

}  // namespace hopper_tick
