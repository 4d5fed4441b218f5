// The compiled tick's phase controller: hopper_rt/control/controller.py::Controller in C++.
//
// The Python source is the reference and the fallback. Every expression below is the Python
// one in the same order of operations (the build has no fused multiply-add; Python's min/max
// are mirrored by py_min/py_max, which differ from std::min/max on NaN), so both paths give
// bit-equal torques and state: tests/test_tick_controller.py compares them tick by tick on
// every phase, transition and mode.
//
// The per-tick methods (kinematics, update, force_safe, reset) allocate nothing, throw
// nothing and touch no Python object; the Python-facing binding (construction from a
// Controller, load/store of its state) is in _tick_controller.cpp.
//
// Units: SI; angles in rad; torques in N m.

#pragma once

#include "_tick.hpp"

#include <cstddef>
#include <cstdint>

namespace nanobind {
class handle;
}

namespace hopper_tick {

class ControllerCore {
 public:
  // hopper_rt.control.controller.Phase
  enum Phase : int { IDLE = 0, STANDING = 1, FLIGHT = 2, TOUCHDOWN = 3, LIFTOFF = 4, SAFE = 5 };

  // The controller's constants: its ControllerConfig and the numbers Controller.__init__
  // derives from the model (copied from the Python object, not recomputed).
  struct Params {
    // config.flight
    double flight_kp_nm_rad = 0.0, flight_kd_nm_s_rad = 0.0, flight_angle_rad = 0.0;
    double flight_blend_s = 0.0;
    // config.touchdown
    double td_start_angle_rad = 0.0, td_velocity_threshold_m_s = 0.0, td_min_stance_s = 0.0;
    bool td_brake = true;
    // config.foot
    double foot_offset_m = 0.0;
    // config.liftoff
    double lo_k_rel_min = 0.0, lo_k_rel_max = 0.0, lo_max_force_n = 0.0, lo_adapt_gain = 0.0;
    bool lo_adapt_e_mult = false;
    // config.trampoline
    bool tramp_enabled = false;
    double tramp_stiffness_n_m = 0.0, tramp_height_m = 0.0;
    bool contact_mode = true;  // stance_force_mode == "contact" (else "thesis")
    bool debounced = true;     // contact.mode == "debounced" (else "raw")
    // Controller's attributes
    double m_tot = 0.0, g = 0.0, k_leg = 0.0, d_leg = 0.0, k_foot = 0.0, d_foot = 0.0;
    double y_liftoff_m = 0.0, y_start_m = 0.0, tau_limit_nm = 0.0, i_act = 0.0;
    double viscous[3] = {0.0, 0.0, 0.0};  // rail, hip, knee
    std::size_t foot_frame = 0;           // HopperModel.foot_frame
    // controller.py's module constants (START_ANGLE_MARGIN_RAD, ...: read from the module)
    double start_angle_margin_rad = 0.0, min_stance_force_fraction = 0.0;
    double min_touchdown_s = 0.0, min_flight_s = 0.0, flight_grounded_s = 0.0;
    double torque_budget = 0.0, liftoff_open_s = 0.0, min_stroke_m = 0.0;
  };

  // hopper_rt.control.controller.ControllerState, plus the controller's private per-tick
  // state (Controller._q3, _v3, _Jx, _Jy; kin is ControllerCore::kin()).
  struct State {
    int phase = IDLE;
    double phase_start_s = 0.0;
    double stance_start_s = -1e9;
    double takeoff_angle_rad = NaN;
    bool airborne = false;
    double stand_angle_rad = 1.0;
    double stand_k = 0.0;
    double stand_d = 0.0;
    bool pushed = false;
    double min_vy_m_s = 0.0;
    double k_rel = 1.0;
    double e_mult = 1.0;
    double target_m = 1.0;
    double last_apex_m = NaN;
    std::int64_t apex_count = 0;
    double f_step_n = 0.0;
    std::int64_t budget_clips = 0;
    double open_since_s = NaN;
    double tau_nm[2] = {0.0, 0.0};
    double q3[3] = {0.0, 0.0, 0.0};  // Controller._q3 (the stance model's hip keeps q3[0])
    double v3[3] = {0.0, 0.0, 0.0};
    double Jx[3] = {0.0, 0.0, 0.0};  // the last kinematics' foot Jacobian rows
    double Jy[3] = {0.0, 0.0, 0.0};
  };

  ControllerCore(const Params &params, Terms &terms) : p_(params), terms_(&terms) {}

  // Controller.kinematics: leg height, hip vertical velocity, foot x (one Terms call).
  const LegKin &kinematics(const double q[2], const double dq[2]);
  // Controller.update: returns tau[2] (the state's array). A `kin` other than kinematics()'s
  // own result is ignored and recomputed from q, dq (as the Python reference does).
  const double *update(double t_s, const double q[2], const double dq[2], bool contact,
                       const Estimate &est, const LegKin &kin);
  void force_safe(double t_s) { enter(SAFE, t_s); }
  // Controller.reset: enter `phase` (the only way out of SAFE), zero torque.
  void reset(int phase, double t_s);
  int phase() const { return s_.phase; }
  double target_m() const { return s_.target_m; }
  void set_target_m(double target_m) { s_.target_m = target_m; }

  const Params &params() const { return p_; }
  State &state() { return s_; }
  const State &state() const { return s_; }
  LegKin &kin() { return kin_; }
  const LegKin &kin() const { return kin_; }

 private:
  void enter(int phase, double t_s);
  void on_touchdown(double t_s, const Estimate &est);
  // _stance_maps: lam_x imposed (x0, x1 of 6) or free (x0, g_hip, g_knee of 5).
  void stance_maps(double dh, double dk, const LegKin &kin, bool lam_x_free, double *x0,
                   double *x1, double *x2);
  void null_horizontal_force(double dh, double dk, const LegKin &kin);
  void contact_consistent(double dh, double dk, const LegKin &kin, double f_up);
  void add_foot(const LegKin &kin);
  double touchdown_min_force_n(const LegKin &kin) const;
  double current_height_m(const LegKin &kin, const Estimate &est) const;
  double energy_shaping_force(const LegKin &kin, const Estimate &est);

  Params p_;
  Terms *terms_;
  State s_;
  LegKin kin_;
};

// The binding's side of the state round-trip (for the fused tick too): `controller` is a
// hopper_rt.control.controller.Controller whose model's terms are the core's.
ControllerCore::Params controller_params(nanobind::handle controller);
// State only, Python -> C++ (ControllerState's fields, _q3, _v3, _Jx, _Jy, kin).
void load_controller(ControllerCore &core, nanobind::handle controller);
// State only, C++ -> Python: continuing in Python gives what continuing in C++ gives.
void store_controller(const ControllerCore &core, nanobind::handle controller);

}  // namespace hopper_tick
