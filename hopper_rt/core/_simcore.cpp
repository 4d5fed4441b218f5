// The compiled step of the simulator (hopper_rt/core/sim.py): one control step of integration,
// with the foot's touchdowns and take-offs on the rigid ground located and switched in it.
//
// hopper_rt.core.sim.Simulator is the reference and keeps every other decision: it calls
// SimCore.advance() for each control step and takes the result only when the core took the
// whole step (no guard crossed but a flight touchdown on the rigid ground or a stick take-off,
// no contact or clutch event, no stiff or out-of-tolerance sub-step, a finite state; out of
// mode switches it finishes the step in one mode, as sim.py does); otherwise nothing has
// changed and the Python path integrates the step itself. The switches the core made come back
// as transitions (time, kind, the foot's clearance before it) that the Python path turns into
// its foot events, as its own _touchdown would. A run as fast as possible takes blocks of
// control periods here instead (plant_period(), _plant_abi.hpp: the torque path and the
// measurement too, for what Simulator.block_ready() admits).
//
// The laws are those of sim.py, line for line, on the same Pinocchio algorithms (header-only,
// compiled in), except two solves of the same equations: where sim.py calls
// pin.forwardDynamics (stick, trampoline, clamped), this takes Pinocchio's CRBA and RNEA and
// solves the KKT system by its Schur complement on fixed-size matrices (forwardDynamics'
// computeAllTerms and dynamic-size KKT matrices were 3/4 of the step); where it calls pin.aba
// (flight), this solves M a = f - b by CRBA, RNEA and a 3x3 Cholesky (ABA's 6x6 articulated
// inertias were most of a flight step). tests/test_simcore.py checks that both paths agree to
// 1e-9 over every contact mode, event and force effect; whole runs drift apart from rounding
// over seconds of hops (1e-9 m at 5 s of jumping, a grazing re-touch counted differently at
// 20 s), as any two orders of the same arithmetic do.
//
// Units: SI; angles in rad; q = (rail height, hip, knee).

#include "_pinmodel.hpp"
#include "_plant_abi.hpp"

#include <nanobind/nanobind.h>
#include <nanobind/ndarray.h>
#include <nanobind/stl/string.h>
#include <nanobind/stl/tuple.h>

#include <pinocchio/multibody.hpp>
#include <pinocchio/algorithm/aba.hpp>
#include <pinocchio/algorithm/crba.hpp>
#include <pinocchio/algorithm/frames.hpp>
#include <pinocchio/algorithm/jacobian.hpp>
#include <pinocchio/algorithm/kinematics.hpp>
#include <pinocchio/algorithm/rnea.hpp>

#include <Eigen/Cholesky>

#include <algorithm>
#include <array>
#include <cmath>
#include <cstdint>
#include <limits>
#include <stdexcept>
#include <string>
#include <utility>
#include <vector>

namespace nb = nanobind;
namespace pin = pinocchio;

namespace {

using Vec3 = Eigen::Vector3d;
using Vec = Eigen::VectorXd;
using Arr3 = nb::ndarray<const double, nb::numpy, nb::shape<3>, nb::c_contig, nb::device::cpu>;
using Arr2 = nb::ndarray<const double, nb::numpy, nb::shape<2>, nb::c_contig, nb::device::cpu>;
using Out11 = nb::ndarray<double, nb::numpy, nb::shape<11>, nb::c_contig, nb::device::cpu>;
using Commands2 = nb::ndarray<const double, nb::ndim<2>, nb::c_contig, nb::device::cpu>;

enum Mode { FLIGHT = 0, STICK = 1, SLIDE = 2, TRAMP = 3, CLAMPED = 4, COMPLIANT = 5 };

double get(const nb::dict &d, const char *key) { return nb::cast<double>(d[key]); }

struct Accel {
  Vec3 a;
  double lam0 = 0.0, lam1 = 0.0;
};

struct Step {
  Vec3 q, v, a;
  double lam0, lam1;
  double err;
  Vec3 a_end;
  double lam_end0, lam_end1;
  double stiffness;
};

// Why an advance gave the step back to the Python path.
enum Bail { NONE = 0, PULL, CROSSING, STIFF, TOLERANCE, NONFINITE, CONE, CONTACT, FOOT_SLIP,
            CLUTCH, KNEE, CHATTER };
const char *BAIL_NAMES[] = {"", "pull", "crossing", "stiff", "tolerance", "non-finite", "cone",
                            "contact", "foot-slip", "clutch", "knee", "chatter"};

// The switches advance() makes (sim.py's _switch and _touchdown on the rigid ground), replayed
// by Simulator._core_transitions into the foot events.
enum Switch { TAKEOFF = 0, TOUCHDOWN_STICK, TOUCHDOWN_SLIDE, TOUCHDOWN_PULL_SLIDE,
              TOUCHDOWN_PULL_FLIGHT, TAKEOFF_SLIDING, STICKS, CONE_SLIP, CHATTER_SWITCHES };
// their names, in the enum's order: the module's SWITCHES, which sim.py checks against its own
// CORE_SWITCHES before it uses the core
const char *SWITCH_NAMES[] = {"takeoff", "touchdown:stick", "touchdown:slide",
                              "touchdown:pull_slide", "touchdown:pull_flight", "takeoff_sliding",
                              "stick", "cone_slip", "mode_chatter"};

constexpr double EVENT_TIME_TOL_S = 1e-9;  // sim.py's
constexpr int MAX_SWITCHES_PER_STEP = 8;
constexpr int ZERO_TIME_SWITCHES = 3;

class SimCore {
 public:
  SimCore(nb::dict model_desc, nb::dict p) {
    // --- the Pinocchio tree of HopperModel, rebuilt from its pin.Model's numbers -------------
    model_ = hopper_rt::build_model(model_desc);
    foot_ = model_.getFrameId("foot");
    knee_ = model_.getFrameId("knee");
    const Eigen::VectorXd arm = model_.armature;
    data_ = pin::Data(model_);
    rotor_ = {arm(1), arm(2)};

    // --- the simulator's parameters (sim.py's names) ------------------------------------------
    br_ = get(p, "br"); bh_ = get(p, "bh"); bk_ = get(p, "bk");
    lo_ = {0.0, get(p, "lo_hip"), get(p, "lo_knee")};
    hi_ = {0.0, get(p, "hi_hip"), get(p, "hi_knee")};
    stop_k_ = get(p, "stop_stiffness"); stop_c_ = get(p, "stop_damping");
    jc_ = {get(p, "jc_hip"), get(p, "jc_knee")}; jc_on_ = nb::cast<bool>(p["jc_on"]);
    jc_vs_ = get(p, "jc_velocity_scale"); jc_stiction_ = nb::cast<bool>(p["jc_stiction"]);
    jc_ratio_ = get(p, "jc_stiction_ratio"); jc_stribeck_ = get(p, "jc_stribeck_velocity");
    rc_on_ = nb::cast<bool>(p["rc_on"]); rc_f_ = get(p, "rc_f"); rc_vs_ = get(p, "rc_velocity_scale");
    js_on_ = nb::cast<bool>(p["js_on"]);
    js_k_ = {get(p, "js_hip"), get(p, "js_knee")}; js_rest_ = {get(p, "js_rest_hip"), get(p, "js_rest_knee")};
    effect_order_ = nb::cast<std::string>(p["effect_order"]);
    mu_ = get(p, "mu"); k_tramp_ = get(p, "k_tramp"); c_tramp_ = get(p, "c_tramp");
    h_tramp_ = get(p, "h_tramp");
    foot_hc_ = nb::cast<bool>(p["foot_hunt_crossley"]);
    foot_k_ = get(p, "foot_k"); foot_n_ = get(p, "foot_n"); foot_c_ = get(p, "foot_c");
    foot_lambda_ = get(p, "foot_lambda"); shear_k_ = get(p, "shear_k"); shear_c_ = get(p, "shear_c");
    tau_slip_ = get(p, "tau_slip");
    clutch_inertia_ = {get(p, "clutch_inertia_hip"), get(p, "clutch_inertia_knee")};
    thesis_ = nb::cast<bool>(p["thesis"]); limits_on_ = nb::cast<bool>(p["limits_on"]);
    rigid_ = nb::cast<bool>(p["rigid"]);
    decouples_ = nb::cast<bool>(p["decouples_on_impact"]);
    weight_ = get(p, "weight");
    atol_q_ = get(p, "atol_q"); atol_v_ = get(p, "atol_v"); rtol_ = get(p, "rtol");
    min_step_ = get(p, "min_step"); stiff_steps_ = get(p, "stiff_steps");
    stiff_rho_h_ = get(p, "stiff_rho_h"); hysteresis_ = get(p, "guard_hysteresis");
    slide_start_ = get(p, "slide_start_speed"); foot_slip_ = get(p, "foot_slip_distance");
    limits_all_ = nb::cast<bool>(p["limits_all"]);
    speed_max_ = get(p, "speed_max");
    step_s_ = get(p, "step");
    // the leg at an impact where the clutches decouple the rotors (HopperModel.model_no_rotor)
    no_rotor_ = model_;
    no_rotor_.armature = Vec3::Zero();
    no_rotor_data_ = pin::Data(no_rotor_);
    // the rotor variants of the clutch law: joint j bound -> its rotor inertia less d_j
    for (int hb = 0; hb < 2; ++hb)
      for (int kb = 0; kb < 2; ++kb) {
        pin::Model m = model_;
        m.armature = Vec3(arm(0), arm(1) - (hb ? clutch_inertia_[0] : 0.0),
                          arm(2) - (kb ? clutch_inertia_[1] : 0.0));
        variants_[hb * 2 + kb] = m;
        variant_data_[hb * 2 + kb] = pin::Data(m);
      }
  }

  // One control step h [s] in mode `mode` from the state given; None if the Python path must
  // take it (the reason in last_bail), else the new state (q, v, a, then the contact force
  // (fx, fy) written into `out`, a fresh array of the caller's) and, as a tuple, what the Python
  // path records. (Numpy arrays cost more to pass and to make than this arithmetic: the
  // two-element inputs come as floats, the outputs go into one array.)
  nb::object advance(Out11 out, Arr3 q_in, Arr3 v_in, Arr3 a_in, double t, int mode, double cp_x,
                     double cp_y, double slide_sign, double tau_hip, double tau_knee,
                     double ext_hip, double ext_knee, double h, double h_period, double h_next,
                     double anchor_x, double slid_m, bool loaded, bool clutch_slipping) {
    Vec3 q(q_in(0), q_in(1), q_in(2)), v(v_in(0), v_in(1), v_in(2)), a(a_in(0), a_in(1), a_in(2));
    mode_ = static_cast<Mode>(mode);
    cp_ = Eigen::Vector2d(cp_x, cp_y);
    slide_sign_ = slide_sign;
    tau_ = {tau_hip, tau_knee};
    ext_ = {ext_hip, ext_knee};
    anchor_ = anchor_x;
    slid_ = slid_m;
    loaded_ = loaded;
    slipping_ = clutch_slipping;
    h_period_ = h_period;
    h_next_ = h_next;
    Advanced r;
    if (!integrate(q, v, a, t, h, r)) return nb::none();
    double *o = out.data();
    for (int i = 0; i < 3; ++i) {
      o[i] = q[i];
      o[3 + i] = v[i];
      o[6 + i] = a[i];
    }
    o[9] = r.grf0;
    o[10] = r.grf1;
    nb::object switched = nb::none();
    if (!transitions_.empty()) {
      nb::list l;
      for (const Transition &tr : transitions_)
        l.append(nb::make_tuple(tr.t, tr.kind, tr.foot_max, tr.x, tr.y));
      switched = l;
    }
    return nb::make_tuple(t, h_next_, integrations_, rejected_, r.foot_max, r.slipped_any,
                          anchor_, slid_, slipping_, static_cast<int>(mode_), cp_[0], cp_[1],
                          slide_sign_, switched);
  }

  // What integrate() found besides the state.
  struct Advanced {
    double grf0 = 0.0, grf1 = 0.0;  // the contact force at the end (x, y)
    double foot_max = -std::numeric_limits<double>::infinity();  // FootEvents.airborne's
    bool slipped_any = false;       // the clutch law bound in the step (the thesis's plant)
  };

  // sim.py _advance of h [s] as the core takes it, from (q, v, a, t) and the members' mode,
  // contact point, slide sign, drive and external torques, anchor, slid distance, load, clutch
  // state, control step and proposed sub-step: false if the Python path must take the step
  // (bail_ says why; the arguments and members may have moved: the caller restores them).
  bool integrate(Vec3 &q, Vec3 &v, Vec3 &a, double &t, double h, Advanced &r) {
    slipping_now_ = false;
    bool &slipped_any = r.slipped_any;
    integrations_ = 0;
    rejected_ = 0;
    // the foot's highest point in flight since the last switch (sim.py FootEvents.airborne)
    double &foot_max = r.foot_max;
    double g0 = 1.0, &grf0 = r.grf0, &grf1 = r.grf1;
    double remaining = h;
    bail_ = NONE;
    transitions_.clear();
    int switches = 0, switches_now = 0;  // sim.py _advance's counts
    double t_switch = std::numeric_limits<double>::quiet_NaN();
    // sim.py _commit of a (sub-)step to (qn, vn) over hs (false: the Python path takes the step)
    auto commit = [&](const Vec3 &qn, const Vec3 &vn, const Step &st, double hs) -> bool {
      Vec3 qc = qn, vc = vn;
      if (mode_ == STICK) {
        Eigen::Vector2d err = foot_position(qc) - cp_;
        Eigen::Matrix<double, 2, 3> J = foot_jacobian(qc);
        qc = qc - J.transpose() * solve_spd(J * J.transpose(), err);
        J = foot_jacobian(qc);
        vc = vc - J.transpose() * solve_spd(J * J.transpose(), J * vc);
      } else if (mode_ == CLAMPED) {
        vc[0] = 0.0;
      }
      if (!std::isfinite(qc.sum() + vc.sum())) return fail(NONFINITE);
      q = qc;
      v = vc;
      a = st.a;
      t += hs;
      if (mode_ == STICK || mode_ == SLIDE || mode_ == TRAMP) {
        grf0 = st.lam0;
        grf1 = st.lam1;
        if (mode_ == STICK && grf1 > 0.02 * weight_ && std::abs(grf0) > mu_ * grf1)
          start_slide(q, v, t, foot_max, grf0, grf1);  // sim.py _check_stance
      } else if (mode_ == COMPLIANT) {
        Eigen::Vector2d p = foot_position(q);
        Eigen::Matrix<double, 2, 3> Jf = foot_jacobian(q);
        Eigen::Vector2d vel = Jf * v;
        double fx, fy;
        foot_force(p, vel, fx, fy);
        bool now_loaded = fy > 0.0;
        if (slipping_now_ && !slipping_) return fail(CLUTCH);
        slipping_ = slipping_now_;
        slipping_now_ = false;
        if (now_loaded != loaded_) return fail(CONTACT);
        if (now_loaded) {
          double stretch = p[0] - anchor_;
          double limit = mu_ * fy / shear_k_;
          if (std::abs(stretch) > limit) {
            double moved = p[0] - std::copysign(limit, stretch);
            double before = slid_;
            slid_ += std::abs(moved - anchor_);
            if (before < foot_slip_ && foot_slip_ <= slid_) return fail(FOOT_SLIP);
            anchor_ = moved;
          }
        } else {
          foot_max = std::max(foot_max, p[1]);
        }
        grf0 = fx;
        grf1 = fy;
      } else {
        grf0 = grf1 = 0.0;
        if (mode_ == FLIGHT) foot_max = std::max(foot_max, foot_position(q)[1]);
      }
      if (knee_height(q) < 0.0) return fail(KNEE);
      slipped_any = slipped_any || slipping_now_;
      return true;
    };
    while (remaining > 1e-12) {
      if (t == t_switch) ++switches_now;
      else switches_now = 0;
      // out of mode switches, or cycling through modes at one instant: finish the step in
      // the current mode, locating no guard (sim.py _advance)
      if (switches >= MAX_SWITCHES_PER_STEP || switches_now >= ZERO_TIME_SWITCHES) {
        bool at_instant = switches_now >= ZERO_TIME_SWITCHES;
        transitions_.push_back({t, CHATTER_SWITCHES, foot_max,
                                at_instant ? switches_now + 1.0 : double(MAX_SWITCHES_PER_STEP),
                                at_instant ? 1.0 : 0.0});
        foot_max = -std::numeric_limits<double>::infinity();
        while (remaining > 1e-12) {
          Accel first = accel(q, v);
          double hs;
          Step st;
          if (!substep(q, v, a, remaining, first, st, hs)) return false;
          if (!commit(st.q, st.v, st, hs)) return false;
          remaining -= hs;
        }
        break;
      }
      Accel first = accel(q, v);
      if (mode_ == STICK || mode_ == SLIDE || mode_ == TRAMP) {
        g0 = event_value(q, v, &first);
        if (g0 < -1e-9) {  // the ground already pulls: take off (or stick) now
          if (mode_ == TRAMP) return fail(PULL);
          t_switch = t;
          ++switches;
          switch_mode(q, v, t, foot_max);
          continue;
        }
      } else {
        g0 = event_value(q, v, nullptr);
      }
      double hs;
      Step st;
      if (!substep(q, v, a, remaining, first, st, hs)) return false;
      bool crossed = false;
      if (mode_ != CLAMPED) {
        Accel end{st.a_end, st.lam_end0, st.lam_end1};
        double g1 = event_value(st.q, st.v, &end);
        if (g0 >= -1e-9 && g1 < 0.0) {
          if (!(mode_ == STICK || mode_ == SLIDE || (mode_ == FLIGHT && rigid_)))
            return fail(CROSSING);
          crossed = true;
          hs = locate(q, v, first, hs, g0, g1, st);  // st.q, st.v: the state there
        }
      }
      if (!commit(st.q, st.v, st, hs)) return false;
      remaining -= hs;
      if (crossed) {  // sim.py _switch (of the mode the commit left: a cone may have slid it)
        t_switch = t;
        ++switches;
        switch_mode(q, v, t, foot_max);
      }
    }
    slipped_any = slipped_any || slipping_now_;  // (a touchdown's pull check evaluates the law)
    return true;
  }

  // sim.py's _accel at (q, v) in `mode` for the drive torque `tau` (for the equality tests).
  nb::tuple accel_at(Arr3 q_in, Arr3 v_in, int mode, Arr2 tau_in, Arr2 ext_in, double slide_sign,
                     double anchor_x) {
    Vec3 q(q_in(0), q_in(1), q_in(2)), v(v_in(0), v_in(1), v_in(2));
    mode_ = static_cast<Mode>(mode);
    tau_ = {tau_in(0), tau_in(1)};
    ext_ = {ext_in(0), ext_in(1)};
    slide_sign_ = slide_sign;
    anchor_ = anchor_x;
    Accel r = accel(q, v);
    return nb::make_tuple(vec_out(r.a), r.lam0, r.lam1);
  }

  std::string last_bail() const { return BAIL_NAMES[bail_]; }

  // --- a block of control periods (Runtime.run on the simulated rig, _plant_abi.hpp) ----------
  // The block owns the plant's state from begin() to end(). Each period() is Simulator.step on
  // what sim.py's Simulator.block_ready() admits: one integration step a period, no delay, no
  // actuation or sensing effect, perfect sensors, no contact switches, our clutch (not the
  // thesis's). A period the core cannot take goes to the Python path: the state and the events
  // so far go back to the Simulator, its own step runs, and the state comes in again.

  // The capsule of this core's PlantPeriod for the Simulator `sim` (valid while both live).
  nb::capsule plant_period(nb::handle sim) {
    sim_ = nb::weakref(sim);  // (the Simulator holds this core: no cycle)
    api_.self = this;
    api_.begin = [](void *self) { return static_cast<SimCore *>(self)->guarded(&SimCore::begin); };
    api_.end = [](void *self) { return static_cast<SimCore *>(self)->guarded(&SimCore::end); };
    api_.step = [](void *self, double hip, double knee) {
      return static_cast<SimCore *>(self)->period(hip, knee);
    };
    api_.error = [](void *self) { return static_cast<SimCore *>(self)->error_.c_str(); };
    api_.meas = bs_.meas;
    api_.q = bs_.q;
    api_.v = bs_.v;
    api_.applied = bs_.applied;
    api_.grf = bs_.grf;
    return nb::capsule(&api_, HOPPER_PLANT_CAPSULE);
  }

  // For the tests: each row of `commands` (hip, knee [N m]) held for one control period, as a
  // block of TickCore.simulate steps the plant (begin, the periods, end); returns how many of
  // them ran on the Python path.
  std::int64_t run_periods(nb::handle sim, Commands2 commands) {
    if (commands.shape(1) != 2) throw std::invalid_argument("SimCore.run_periods: n x 2 commands");
    plant_period(sim);
    if (guarded(&SimCore::begin) != hopper_plant::OK) throw nb::python_error();
    std::int64_t python = 0;
    const double *c = commands.data();
    for (std::size_t i = 0; i < commands.shape(0); ++i) {
      int status = period(c[2 * i], c[2 * i + 1]);
      if (status == hopper_plant::PYTHON_ERROR) throw nb::python_error();
      if (status != hopper_plant::OK) ++python;
    }
    if (guarded(&SimCore::end) != hopper_plant::OK) throw nb::python_error();
    return python;
  }

 private:
  // The Simulator's attributes a block owns, in the order of sim.py's BLOCK_STATE.
  struct BlockState {
    double q[3] = {}, v[3] = {}, a[3] = {};
    double t = 0.0;
    Mode mode = FLIGHT;
    double cp[2] = {}, slide_sign = 0.0, h_next = 0.0, anchor = 0.0, slid = 0.0;
    bool loaded = false, slipping = false, slipping_now = false;
    double grf[2] = {}, applied[2] = {}, drive[2] = {}, reported[2] = {}, ext[2] = {};
    std::int64_t stiff_periods = 0, seq = 0;
    double meas[9] = {};  // Simulator.measurement: t_s, seq, q (2), dq (2), tau_nm (2), contact
  };
  static constexpr std::size_t BLOCK_STATE_SIZE = 41;
  // An event of the block, replayed by Simulator._block_store in order.
  enum BlockEvent { EV_SWITCH = 0, EV_AIRBORNE = 1, EV_CLUTCH_SLIP = 2 };

  template <typename F>
  int guarded(F f) {
    try {
      (this->*f)();
      return hopper_plant::OK;
    } catch (nb::python_error &e) {
      e.restore();
    } catch (const std::exception &e) {
      PyErr_SetString(PyExc_RuntimeError, e.what());
    }
    return hopper_plant::PYTHON_ERROR;
  }

  void begin() {
    nb::tuple st = nb::cast<nb::tuple>(simulator().attr("_block_state")());
    if (st.size() != BLOCK_STATE_SIZE)
      throw std::invalid_argument("SimCore: Simulator._block_state() has the wrong length");
    std::size_t i = 0;
    auto f = [&]() { return nb::cast<double>(st[i++]); };
    BlockState &b = bs_;
    for (double &x : b.q) x = f();
    for (double &x : b.v) x = f();
    for (double &x : b.a) x = f();
    b.t = f();
    b.mode = static_cast<Mode>(static_cast<int>(f()));
    for (double &x : b.cp) x = f();
    b.slide_sign = f(); b.h_next = f(); b.anchor = f(); b.slid = f();
    b.loaded = f() != 0.0; b.slipping = f() != 0.0; b.slipping_now = f() != 0.0;
    for (double &x : b.grf) x = f();
    for (double &x : b.applied) x = f();
    for (double &x : b.drive) x = f();
    for (double &x : b.reported) x = f();
    for (double &x : b.ext) x = f();
    b.stiff_periods = static_cast<std::int64_t>(f());
    b.seq = static_cast<std::int64_t>(f());
    for (double &x : b.meas) x = f();
    events_.clear();
    core_steps_ = core_event_steps_ = integrations_total_ = rejected_total_ = 0;
  }

  void end() {
    const BlockState &b = bs_;
    nb::list st;
    for (double x : b.q) st.append(x);
    for (double x : b.v) st.append(x);
    for (double x : b.a) st.append(x);
    st.append(b.t);
    st.append(static_cast<double>(b.mode));
    for (double x : b.cp) st.append(x);
    for (double x : {b.slide_sign, b.h_next, b.anchor, b.slid, b.loaded ? 1.0 : 0.0,
                     b.slipping ? 1.0 : 0.0, b.slipping_now ? 1.0 : 0.0})
      st.append(x);
    for (double x : b.grf) st.append(x);
    for (double x : b.applied) st.append(x);
    for (double x : b.drive) st.append(x);
    for (double x : b.reported) st.append(x);
    for (double x : b.ext) st.append(x);
    st.append(static_cast<double>(b.stiff_periods));
    st.append(static_cast<double>(b.seq));
    for (double x : b.meas) st.append(x);
    nb::list events;
    for (const auto &e : events_) events.append(nb::make_tuple(e[0], e[1], e[2], e[3], e[4], e[5]));
    simulator().attr("_block_store")(nb::tuple(st), events,
                              nb::make_tuple(integrations_total_, rejected_total_, core_steps_,
                                             core_event_steps_));
    events_.clear();
    core_steps_ = core_event_steps_ = integrations_total_ = rejected_total_ = 0;
  }

  // Simulator.step(tau_cmd) of one control period.
  int period(double tau_hip, double tau_knee) {
    BlockState &b = bs_;
    if (!(std::isfinite(tau_hip) && std::isfinite(tau_knee)) || b.stiff_periods > 0)
      return python_period(tau_hip, tau_knee);
    // sim.py _actuate, with the clutch law one step late (our clutch off the compliant floor)
    const double cmd[2] = {tau_hip, tau_knee};
    double drive[2];
    bool slipping = false;
    const bool late = limits_on_ && !thesis_ && b.mode != COMPLIANT;
    for (int j = 0; j < 2; ++j) {
      double x = cmd[j];
      if (late) {
        const double rotor = clutch_inertia_[j] * b.a[1 + j];
        const double lo = -tau_slip_ + rotor, hi = tau_slip_ + rotor;
        if (x > hi || x < lo) {
          slipping = true;
          x = std::min(std::max(x, lo), hi);
        }
      }
      if (limits_all_) {  // the speed governor
        const double w = b.v[1 + j];
        if (x * w > 0.0) {
          const double band = 0.05 * speed_max_;
          x *= std::min(std::max((speed_max_ - std::abs(w)) / band, 0.0), 1.0);
        }
      }
      drive[j] = x;
    }
    // sim.py _compiled_advance
    Vec3 q(b.q[0], b.q[1], b.q[2]), v(b.v[0], b.v[1], b.v[2]), a(b.a[0], b.a[1], b.a[2]);
    double t = b.t;
    mode_ = b.mode;
    cp_ = Eigen::Vector2d(b.cp[0], b.cp[1]);
    slide_sign_ = b.slide_sign;
    tau_ = {drive[0], drive[1]};
    ext_ = {b.ext[0], b.ext[1]};
    anchor_ = b.anchor;
    slid_ = b.slid;
    loaded_ = b.loaded;
    slipping_ = slipping;
    h_period_ = step_s_;
    h_next_ = b.h_next;
    Advanced r;
    if (!integrate(q, v, a, t, step_s_, r)) return python_period(tau_hip, tau_knee);
    if (slipping && !b.slipping) events_.push_back({EV_CLUTCH_SLIP, b.t, tau_hip, tau_knee, 0, 0});
    b.slipping = slipping;
    for (int j = 0; j < 2; ++j) b.drive[j] = b.applied[j] = drive[j];
    b.t = t;
    b.h_next = h_next_;
    integrations_total_ += integrations_;
    rejected_total_ += rejected_;
    for (int i = 0; i < 3; ++i) {
      b.q[i] = q[i];
      b.v[i] = v[i];
      b.a[i] = a[i];
    }
    b.grf[0] = r.grf0;
    b.grf[1] = r.grf1;
    if (!transitions_.empty()) {
      for (const Transition &tr : transitions_)
        events_.push_back({EV_SWITCH, tr.t, static_cast<double>(tr.kind), tr.foot_max, tr.x, tr.y});
      b.mode = mode_;
      b.cp[0] = cp_[0];
      b.cp[1] = cp_[1];
      b.slide_sign = slide_sign_;
      ++core_event_steps_;
    }
    if (r.foot_max > -std::numeric_limits<double>::infinity()) {
      // FootEvents.airborne keeps the highest: one record for a run of flight steps
      if (!events_.empty() && events_.back()[0] == EV_AIRBORNE)
        events_.back()[3] = std::max(events_.back()[3], r.foot_max);
      else
        events_.push_back({EV_AIRBORNE, 0.0, 0.0, r.foot_max, 0.0, 0.0});
    }
    if (b.mode == COMPLIANT) {
      b.anchor = anchor_;
      b.slid = slid_;
      b.slipping = slipping_;
    } else {
      b.slipping_now = b.slipping_now || r.slipped_any;
    }
    ++core_steps_;
    // Simulator.step's end: the measurement (perfect sensors, sim.py _fill_measurement)
    ++b.seq;
    double *m = b.meas;
    m[0] = b.t;
    m[1] = static_cast<double>(b.seq);
    m[2] = b.q[1];
    m[3] = b.q[2];
    m[4] = b.v[1];
    m[5] = b.v[2];
    m[6] = b.reported[0] = tau_hip;
    m[7] = b.reported[1] = tau_knee;
    const bool contact = b.mode == STICK || b.mode == SLIDE || b.mode == TRAMP ||
                         (b.mode == COMPLIANT && b.loaded);
    m[8] = contact ? 1.0 : 0.0;
    return hopper_plant::OK;
  }

  // The period on the Python path: Simulator._block_python_step (the state handed over and
  // taken in again around it).
  int python_period(double tau_hip, double tau_knee) {
    if (guarded(&SimCore::end) != hopper_plant::OK) return hopper_plant::PYTHON_ERROR;
    bool failed = false;
    try {  // None, or the message of what the step raised
      nb::object err = simulator().attr("_block_python_step")(tau_hip, tau_knee);
      failed = !err.is_none();
      if (failed) error_ = nb::cast<std::string>(err);
    } catch (nb::python_error &e) {
      e.restore();
      return hopper_plant::PYTHON_ERROR;
    }
    if (guarded(&SimCore::begin) != hopper_plant::OK) return hopper_plant::PYTHON_ERROR;
    return failed ? hopper_plant::WRITE_FAILED : hopper_plant::PYTHON_STEP;
  }

  nb::object simulator() {
    nb::object sim = sim_();
    if (sim.is_none()) throw std::runtime_error("SimCore: the block's Simulator is gone");
    return sim;
  }

  nb::object sim_;  // a weakref.ref to the Simulator
  hopper_plant::PlantPeriod api_{};
  BlockState bs_;
  std::vector<std::array<double, 6>> events_;
  long core_steps_ = 0, core_event_steps_ = 0, integrations_total_ = 0, rejected_total_ = 0;
  std::string error_;
  bool limits_all_ = false;
  double speed_max_ = 0.0, step_s_ = 0.0;

 public:

 private:
  struct Transition {
    double t;
    int kind;         // Switch
    double foot_max;  // the foot's highest point in flight before it (-inf: none)
    double x = 0.0, y = 0.0;  // what its event says (CONE_SLIP: |Fx|, mu Fy)
  };

  bool fail(Bail why) {
    bail_ = why;
    return false;
  }

  // sim.py _switch: leave the current mode at a located guard crossing (or a pull)
  void switch_mode(const Vec3 &q, Vec3 &v, double t, double &foot_max) {
    if (mode_ == FLIGHT) touchdown(q, v, t, foot_max);
    else if (mode_ == STICK) take_off(t, foot_max);
    else slide_ends(q, v, t, foot_max);
  }

  // The sliding foot's guard crossed: it leaves the ground, or it sticks.
  void slide_ends(const Vec3 &q, Vec3 &v, double t, double &foot_max) {
    if (accel(q, v).lam1 <= 0.0) {
      mode_ = FLIGHT;
      transitions_.push_back({t, TAKEOFF_SLIDING, foot_max});
    } else {
      Eigen::Matrix<double, 2, 3> J = foot_jacobian(q);
      v = v - J.transpose() * solve_spd(J * J.transpose(), J * v);
      cp_ = foot_position(q);
      mode_ = STICK;
      transitions_.push_back({t, STICKS, foot_max});
    }
    foot_max = -std::numeric_limits<double>::infinity();
  }

  // sim.py _start_slide: the pinned foot's force left the friction cone (|fx| > mu fy).
  void start_slide(const Vec3 &q, const Vec3 &v, double t, double &foot_max, double fx,
                   double fy) {
    double vt = foot_jacobian(q).row(0).dot(v);
    Accel r = accel(q, v);  // (in STICK)
    slide_sign_ = std::copysign(1.0, std::abs(vt) > 1e-6 ? vt : -r.lam0);
    mode_ = SLIDE;
    transitions_.push_back({t, CONE_SLIP, foot_max, std::abs(fx), mu_ * fy});
    foot_max = -std::numeric_limits<double>::infinity();
  }

  // --- switches (sim.py _switch, _touchdown on the rigid ground) --------------------------------
  // The pinned foot leaves the ground at t.
  void take_off(double t, double &foot_max) {
    mode_ = FLIGHT;
    transitions_.push_back({t, TAKEOFF, foot_max});
    foot_max = -std::numeric_limits<double>::infinity();
  }

  // The free foot reaches the rigid ground at (q, v): the impact (Pinocchio's impulseDynamics
  // law with no restitution: M (v+ - v-) = J^T L, J v+ = 0), the friction cone, then the
  // pull check of a pinned foot. v becomes the velocity after the impact.
  void touchdown(const Vec3 &q, Vec3 &v, double t, double &foot_max) {
    Transition tr{t, TOUCHDOWN_STICK, foot_max};
    foot_max = -std::numeric_limits<double>::infinity();
    cp_ = foot_position(q);
    Eigen::Matrix<double, 2, 3> J = foot_jacobian(q);
    const pin::Model &m = decouples_ ? no_rotor_ : model_;
    pin::Data &d = decouples_ ? no_rotor_data_ : data_;
    pin::crba(m, d, q);
    Eigen::Matrix3d M = d.M.selfadjointView<Eigen::Upper>();
    Eigen::LLT<Eigen::Matrix3d> llt(M);
    Eigen::Matrix<double, 3, 2> minv_jt = llt.solve(J.transpose());
    Eigen::Matrix2d schur = J * minv_jt;
    Eigen::Vector2d impulse = schur.llt().solve(-(J * v));
    double tiny = 1e-3 * weight_ * h_period_;  // a re-touch at zero relative speed
    if (std::abs(impulse[0]) <= mu_ * impulse[1] || impulse.cwiseAbs().maxCoeff() < tiny) {
      v = v + minv_jt * impulse;
      mode_ = STICK;
    } else {  // outside the cone: the normal impulse alone, the foot slides
      Vec3 jn = J.row(1).transpose();
      Vec3 minv_jn = llt.solve(jn);
      double normal = -jn.dot(v) / jn.dot(minv_jn);
      v = v + minv_jn * normal;
      slide_sign_ = std::copysign(1.0, J.row(0).dot(v));
      mode_ = SLIDE;
      tr.kind = TOUCHDOWN_SLIDE;
    }
    // a leg that pulls up right after the impact: the pinned foot slides off, or takes off
    Accel r = accel(q, v);
    if (mode_ == STICK && r.lam1 < 0.0) {
      slide_sign_ = std::copysign(1.0, -r.lam0);
      mode_ = SLIDE;
      if (accel(q, v).lam1 >= 0.0) {
        tr.kind = TOUCHDOWN_PULL_SLIDE;
      } else {
        mode_ = FLIGHT;
        tr.kind = TOUCHDOWN_PULL_FLIGHT;
      }
    }
    transitions_.push_back(tr);
  }

  // --- event location (sim.py _locate, _illinois) ----------------------------------------------
  // The zero of the guard in [lo, hi] (glo >= 0 > ghi) by the Illinois method; the last point
  // evaluated is the one returned.
  template <class G>
  static double illinois(G &&g, double lo, double hi, double glo, double ghi, double g_tol) {
    double s = hi;
    int side = 0;
    for (int k = 0; k < 30; ++k) {
      s = hi - ghi * (hi - lo) / (ghi - glo);
      double gs = g(s);
      if (std::abs(gs) < g_tol || hi - lo < EVENT_TIME_TOL_S) break;
      if (gs < 0.0) {
        hi = s;
        ghi = gs;
        if (side == -1) glo *= 0.5;
        side = -1;
      } else {
        lo = s;
        glo = gs;
        if (side == 1) ghi *= 0.5;
        side = 1;
      }
    }
    return s;
  }

  // Where the guard crosses zero inside the sub-step h from (q0, v0): returns the step to it,
  // and the integrated state there in st.q, st.v (st's other fields stay the sub-step's).
  double locate(const Vec3 &q0, const Vec3 &v0, const Accel &first, double h, double g0,
                double g1, Step &st) {
    const double g_tol = std::max(EVENT_TIME_TOL_S * std::abs(g1 - g0) / h, 1e-12);
    const Vec3 a0 = st.a, qn = st.q, vn = st.v, an = st.a_end;
    const bool flight = mode_ == FLIGHT;
    auto interpolated = [&](double s) {
      double th = s / h;
      double t2 = th * th, t3 = th * th * th;
      double h00 = 2 * t3 - 3 * t2 + 1, h10 = t3 - 2 * t2 + th, h01 = 3 * t2 - 2 * t3,
             h11 = t3 - t2;
      Vec3 qi, vi;
      for (int i = 0; i < 3; ++i) {
        qi[i] = h00 * q0[i] + h10 * h * v0[i] + h01 * qn[i] + h11 * h * vn[i];
        vi[i] = flight ? (1 - th) * v0[i] + th * vn[i]
                       : h00 * v0[i] + h10 * h * a0[i] + h01 * vn[i] + h11 * h * an[i];
      }
      return event_value(qi, vi, nullptr);
    };
    Vec3 qs = qn, vs = vn;  // the last point integrated
    auto integrated = [&](double s) {
      rk4_states(q0, v0, s, first, qs, vs);
      return event_value(qs, vs, nullptr);
    };
    double s = illinois(interpolated, 0.0, h, g0, g1, g_tol);
    // polish on RK4 states: the estimate, then a point just across the zero from it
    double lo = 0.0, hi = h, glo = g0, ghi = g1;
    const double rate = (g1 - g0) / h;
    bool done = false;
    for (int k = 0; k < 2 && !done; ++k) {
      double gs = integrated(s);
      if (std::abs(gs) < g_tol) {
        done = true;
        break;
      }
      if (gs < 0.0) {
        hi = s;
        ghi = gs;
      } else {
        lo = s;
        glo = gs;
      }
      if (hi - lo < EVENT_TIME_TOL_S) {
        done = true;
        break;
      }
      s = rate != 0.0 ? s - 2.0 * gs / rate : 0.5 * (lo + hi);
      if (!(lo < s && s < hi)) s = 0.5 * (lo + hi);
    }
    if (!done) s = illinois(integrated, lo, hi, glo, ghi, g_tol);
    st.q = qs;
    st.v = vs;
    return s;
  }

  static nb::object vec_out(const Vec3 &x) {
    double *buf = new double[3]{x[0], x[1], x[2]};
    nb::capsule owner(buf, [](void *p) noexcept { delete[] static_cast<double *>(p); });
    return nb::cast(nb::ndarray<nb::numpy, double, nb::shape<3>>(buf, {3}, owner));
  }

  static Eigen::Vector2d solve_spd(const Eigen::Matrix2d &A, const Eigen::Vector2d &b) {
    double a = A(0, 0), c = A(0, 1), d = A(1, 1);
    double det = a * d - c * c;
    return Eigen::Vector2d(d * b[0] - c * b[1], a * b[1] - c * b[0]) / det;
  }

  // --- kinematics (HopperModel's) -------------------------------------------------------------
  // The foot's position and the knee's height at q, from one framesForwardKinematics per q (a
  // step asks for both at the state it commits, and the next step's guard at the same state).
  Eigen::Vector2d foot_position(const Vec3 &q) {
    placements(q);
    return fk_foot_;
  }
  double knee_height(const Vec3 &q) {
    placements(q);
    return fk_knee_;
  }
  void placements(const Vec3 &q) {
    if (fk_valid_ && q == fk_q_) return;
    pin::framesForwardKinematics(model_, data_, q);
    fk_foot_ = data_.oMf[foot_].translation().head<2>();
    fk_knee_ = data_.oMf[knee_].translation()[1];
    fk_q_ = q;
    fk_valid_ = true;
  }
  Eigen::Matrix<double, 2, 3> foot_jacobian(const Vec3 &q) {
    J6_.setZero();
    pin::computeFrameJacobian(model_, data_, q, foot_, pin::LOCAL_WORLD_ALIGNED, J6_);
    return J6_.topRows<2>();
  }
  Eigen::Vector2d foot_drift(const Vec3 &q, const Vec3 &v) {
    pin::forwardKinematics(model_, data_, q, v, Vec3::Zero());
    return pin::getFrameClassicalAcceleration(model_, data_, foot_, pin::LOCAL_WORLD_ALIGNED)
        .linear()
        .head<2>();
  }

  // --- forces (sim.py _gen_force, the effects' force()) ----------------------------------------
  Vec3 gen_force(const Vec3 &q, const Vec3 &v, const std::array<double, 2> &tau) const {
    double qh = q[1], qk = q[2], vr = v[0], vh = v[1], vk = v[2];
    double fh = -bh_ * vh + tau[0] + ext_[0];
    double fk = -bk_ * vk + tau[1] + ext_[1];
    if (qh < lo_[1]) fh += stop_k_ * (lo_[1] - qh) - stop_c_ * std::min(vh, 0.0);
    else if (qh > hi_[1]) fh -= stop_k_ * (qh - hi_[1]) + stop_c_ * std::max(vh, 0.0);
    if (qk < lo_[2]) fk += stop_k_ * (lo_[2] - qk) - stop_c_ * std::min(vk, 0.0);
    else if (qk > hi_[2]) fk -= stop_k_ * (qk - hi_[2]) + stop_c_ * std::max(vk, 0.0);
    Vec3 f(-br_ * vr, fh, fk);
    for (char e : effect_order_) {  // the library's order
      if (e == 'j' && jc_on_) {
        f[1] += -coulomb_shape(vh) * jc_[0] + 0.0;
        f[2] += -coulomb_shape(vk) * jc_[1] + 0.0;
      } else if (e == 'r' && rc_on_) {
        f[0] += -std::tanh(vr / rc_vs_) * rc_f_;
      } else if (e == 's' && js_on_) {
        f[1] += -js_k_[0] * (qh - js_rest_[0]);
        f[2] += -js_k_[1] * (qk - js_rest_[1]);
      }
    }
    return f;
  }
  double coulomb_shape(double v) const {
    double shape = std::tanh(v / jc_vs_);
    if (jc_stiction_) {
      double x = v / jc_stribeck_;
      shape = shape * (1.0 + (jc_ratio_ - 1.0) * std::exp(-(x * x)));
    }
    return shape;
  }
  void foot_force(const Eigen::Vector2d &p, const Eigen::Vector2d &vel, double &fx,
                  double &fy) const {
    fx = fy = 0.0;
    double x = -p[1];
    if (x <= 0.0) return;
    double xdot = -vel[1];
    double fn = foot_hc_ ? foot_k_ * std::pow(x, foot_n_) * (1.0 + foot_lambda_ * xdot)
                         : foot_k_ * x + foot_c_ * xdot;
    if (fn <= 0.0) return;
    double anchor = std::isfinite(anchor_) ? anchor_ : p[0];
    double ft = -shear_k_ * (p[0] - anchor) - shear_c_ * vel[0];
    double cap = mu_ * fn;
    fx = std::min(std::max(ft, -cap), cap);
    fy = fn;
  }

  // --- dynamics (sim.py _accel, _dynamics, _clutch) ---------------------------------------------
  Accel accel(const Vec3 &q, const Vec3 &v) {
    Vec3 f = gen_force(q, v, tau_);
    Accel r = dynamics(q, v, f, model_, data_);
    if (limits_on_ && (thesis_ || mode_ == COMPLIANT)) r = clutch(q, v, f, r);
    return r;
  }

  // M(q) (with the armature on its diagonal) into M_ and the bias b(q, v) = C v + g into b_, by
  // Pinocchio's CRBA and RNEA: what pin.forwardDynamics's computeAllTerms gives sim.py, without
  // the Jacobians, centre of mass and energies it also computes.
  void mass_bias(const pin::Model &model, pin::Data &data, const Vec3 &q, const Vec3 &v) {
    pin::crba(model, data, q);
    M_ = data.M.selfadjointView<Eigen::Upper>();
    b_ = pin::nonLinearEffects(model, data, q, v);
  }

  // pin.forwardDynamics's KKT system with M_ and b_ (mass_bias): M a = f - b + J^T lam,
  // J a + gamma = 0, solved by its Schur complement (K constraints, fixed sizes, no allocation).
  template <int K>
  Vec3 constrained(const Eigen::Matrix<double, K, 3> &J, const Eigen::Matrix<double, K, 1> &gamma,
                   const Vec3 &f, Eigen::Matrix<double, K, 1> &lam) const {
    Eigen::LLT<Eigen::Matrix3d> llt(M_);
    Vec3 a_free = llt.solve(f - b_);
    Eigen::Matrix<double, 3, K> minv_jt = llt.solve(J.transpose());
    Eigen::Matrix<double, K, K> schur = J * minv_jt;
    lam = schur.llt().solve(-(J * a_free + gamma));
    return a_free + minv_jt * lam;
  }

  Accel dynamics(const Vec3 &q, const Vec3 &v, Vec3 f, const pin::Model &model, pin::Data &data) {
    Accel r;
    if (mode_ == FLIGHT) {  // (sim.py: pin.aba; CRBA + RNEA + a 3x3 Cholesky is the same M a = f - b)
      mass_bias(model, data, q, v);
      r.a = M_.llt().solve(f - b_);
      return r;
    }
    if (mode_ == STICK) {
      Eigen::Matrix<double, 2, 3> J = foot_jacobian(q);
      Eigen::Vector2d gamma = foot_drift(q, v), lam;
      mass_bias(model, data, q, v);
      r.a = constrained<2>(J, gamma, f, lam);
      r.lam0 = lam[0];
      r.lam1 = lam[1];
      return r;
    }
    if (mode_ == CLAMPED) {  // the rail fixed (J = e_rail, no drift): M_jj a_j = f_j - b_j
      mass_bias(model, data, q, v);
      r.a[0] = 0.0;
      r.a.tail<2>() = M_.bottomRightCorner<2, 2>().llt().solve((f - b_).tail<2>());
      return r;
    }
    if (mode_ == COMPLIANT) {
      Eigen::Matrix<double, 2, 3> Jf = foot_jacobian(q);
      Eigen::Vector2d p = foot_position(q);
      Eigen::Vector2d vel = Jf * v;
      double fx, fy;
      foot_force(p, vel, fx, fy);
      if (fy > 0.0) f = f + Jf.row(0).transpose() * fx + Jf.row(1).transpose() * fy;
      r.a = pin::aba(model, data, q, v, f);
      r.lam0 = fx;
      r.lam1 = fy;
      return r;
    }
    if (mode_ == TRAMP) {
      Eigen::Matrix<double, 2, 3> Jf = foot_jacobian(q);
      double y = foot_position(q)[1];
      double fy = k_tramp_ * (h_tramp_ - y) - c_tramp_ * Jf.row(1).dot(v);
      f = f + Jf.row(1).transpose() * fy;
      Eigen::Matrix<double, 1, 1> gamma(foot_drift(q, v)[0]), lam;
      mass_bias(model, data, q, v);
      r.a = constrained<1>(Jf.topRows<1>(), gamma, f, lam);
      r.lam0 = lam[0];
      r.lam1 = fy;
      return r;
    }
    // SLIDE: the normal constraint, Coulomb friction opposing the sliding velocity
    Eigen::Matrix<double, 2, 3> Jf = foot_jacobian(q);
    double vt = Jf.row(0).dot(v);
    double s = std::abs(vt) > slide_start_ ? std::copysign(1.0, vt) : slide_sign_;
    pin::computeMinverse(model, data, q);
    Eigen::Matrix3d Mi = data.Minv;
    Mi(1, 0) = Mi(0, 1);
    Mi(2, 0) = Mi(0, 2);
    Mi(2, 1) = Mi(1, 2);
    Vec3 b = pin::nonLinearEffects(model_, data_, q, v);
    double gamma_n = foot_drift(q, v)[1];
    Vec3 jn = Jf.row(1).transpose(), jt = Jf.row(0).transpose();
    Vec3 minv_f = Mi * (f - b);
    Vec3 minv_d = Mi * (jn - mu_ * s * jt);
    Vec3 minv_n = Mi * jn;
    double denom = jn.dot(minv_d);
    if (denom < 1e-3 * jn.dot(minv_n)) {
      minv_d = minv_n;
      denom = jn.dot(minv_d);
      s = 0.0;
    }
    double lam_n = -(jn.dot(minv_f) + gamma_n) / denom;
    r.a = minv_f + minv_d * lam_n;
    r.lam0 = -mu_ * s * lam_n;
    r.lam1 = lam_n;
    return r;
  }

  std::pair<double, double> clutch_bounds(int j, double a_j) const {
    double rotor = clutch_inertia_[j] * a_j;
    return {-tau_slip_ + rotor, tau_slip_ + rotor};
  }

  // Joints bound (side per joint: +1, -1, 0 free); returns whether `a` obeys the law, and the
  // set its violations point to in `want`.
  bool law_holds(const Vec3 &a, const std::array<double, 2> &bound,
                 std::array<double, 2> &want) const {
    bool ok = true;
    want = {0.0, 0.0};
    for (int j = 0; j < 2; ++j) {
      double x = tau_[j];
      auto [lo, hi] = clutch_bounds(j, a[1 + j]);
      if (bound[j] != 0.0) {
        bool beyond = bound[j] > 0.0 ? (x >= hi - 1e-9 * tau_slip_) : (x <= lo + 1e-9 * tau_slip_);
        if (beyond) want[j] = bound[j];
        else ok = false;
      } else if (x > hi || x < lo) {
        ok = false;
        want[j] = x > hi ? 1.0 : -1.0;
      }
    }
    return ok;
  }

  Accel dynamics_bound(const Vec3 &q, const Vec3 &v, const Vec3 &f,
                       const std::array<double, 2> &bound) {
    Vec3 fb = f;
    for (int j = 0; j < 2; ++j)
      if (bound[j] != 0.0) fb[1 + j] += bound[j] * tau_slip_ - tau_[j];
    int k = (bound[0] != 0.0 ? 2 : 0) + (bound[1] != 0.0 ? 1 : 0);
    return dynamics(q, v, fb, variants_[k], variant_data_[k]);
  }

  Accel clutch(const Vec3 &q, const Vec3 &v, const Vec3 &f, const Accel &free) {
    std::array<double, 2> guess;
    if (law_holds(free.a, {0.0, 0.0}, guess)) return free;
    slipping_now_ = true;
    std::array<double, 2> want;
    Accel first = dynamics_bound(q, v, f, guess);
    if (law_holds(first.a, guess, want)) return first;
    static const double sides[3] = {1.0, -1.0, 0.0};
    for (double s0 : sides)
      for (double s1 : sides) {
        if (s0 == 0.0 && s1 == 0.0) continue;
        std::array<double, 2> bound = {s0, s1};
        if (bound == guess) continue;
        Accel r = dynamics_bound(q, v, f, bound);
        if (law_holds(r.a, bound, want)) return r;
      }
    return first;
  }

  // --- guards (sim.py _event_value) ------------------------------------------------------------
  double event_value(const Vec3 &q, const Vec3 &v, const Accel *known) {
    if (mode_ == FLIGHT) return foot_position(q)[1] - h_tramp_ + hysteresis_;
    if (mode_ == STICK) return known ? known->lam1 : accel(q, v).lam1;
    if (mode_ == TRAMP) {
      Eigen::Matrix<double, 2, 3> Jf = foot_jacobian(q);
      double y = foot_position(q)[1];
      return k_tramp_ * (h_tramp_ - y) - c_tramp_ * Jf.row(1).dot(v);
    }
    if (mode_ == SLIDE) {
      double vt = foot_jacobian(q).row(0).dot(v);
      double lam1 = known ? known->lam1 : accel(q, v).lam1;
      // the slide ends where vt has reversed by the slide's start speed (sim.py)
      return std::min((vt * slide_sign_ + slide_start_) * 1e3, lam1);
    }
    return 1.0;
  }

  // --- integration (sim.py _rk4, _error_norm, _substep) ----------------------------------------
  double error_norm(const Vec3 &dq, const Vec3 &dv, const Vec3 &q0, const Vec3 &v0,
                    const Vec3 &qn, const Vec3 &vn) const {
    double worst = 0.0;
    for (int i = 0; i < 3; ++i) {
      double e = std::abs(dq[i]) / (atol_q_ + rtol_ * std::max(std::abs(q0[i]), std::abs(qn[i])));
      if (e > worst) worst = e;
      e = std::abs(dv[i]) / (atol_v_ + rtol_ * std::max(std::abs(v0[i]), std::abs(vn[i])));
      if (e > worst) worst = e;
    }
    return std::isfinite(worst) ? worst : std::numeric_limits<double>::infinity();
  }

  // The stages of one classical RK4 step of h from (q0, v0) (sim.py _rk4).
  struct Stages {
    Vec3 q2, v2, q3, v3, q4, v4, k2, k3, k4, qn, vn;
  };
  Stages stages(const Vec3 &q0, const Vec3 &v0, double h, const Accel &first) {
    ++integrations_;
    Stages r;
    const Vec3 &k1 = first.a;
    double hh = 0.5 * h;
    for (int i = 0; i < 3; ++i) { r.q2[i] = q0[i] + hh * v0[i]; r.v2[i] = v0[i] + hh * k1[i]; }
    r.k2 = accel(r.q2, r.v2).a;
    for (int i = 0; i < 3; ++i) { r.q3[i] = q0[i] + hh * r.v2[i]; r.v3[i] = v0[i] + hh * r.k2[i]; }
    r.k3 = accel(r.q3, r.v3).a;
    for (int i = 0; i < 3; ++i) { r.q4[i] = q0[i] + h * r.v3[i]; r.v4[i] = v0[i] + h * r.k3[i]; }
    r.k4 = accel(r.q4, r.v4).a;
    double h6 = h / 6.0;
    for (int i = 0; i < 3; ++i) {
      r.qn[i] = q0[i] + h6 * (v0[i] + 2.0 * r.v2[i] + 2.0 * r.v3[i] + r.v4[i]);
      r.vn[i] = v0[i] + h6 * (k1[i] + 2.0 * r.k2[i] + 2.0 * r.k3[i] + r.k4[i]);
    }
    return r;
  }

  // sim.py _rk4 without the error estimate (the stepper of _locate): the end state only.
  void rk4_states(const Vec3 &q0, const Vec3 &v0, double h, const Accel &first, Vec3 &qn,
                  Vec3 &vn) {
    Stages r = stages(q0, v0, h, first);
    qn = r.qn;
    vn = r.vn;
  }

  // sim.py _rk4 with its error estimate (the embedded third-order solution) and stiffness.
  Step rk4(const Vec3 &q0, const Vec3 &v0, double h, const Accel &first) {
    const Stages r = stages(q0, v0, h, first);
    const Vec3 &v2 = r.v2, &v3 = r.v3, &v4 = r.v4, &q2 = r.q2, &q3 = r.q3, &k2 = r.k2,
               &k3 = r.k3, &k4 = r.k4, &qn = r.qn, &vn = r.vn;
    double h6 = h / 6.0;
    Accel end = accel(qn, vn);
    Vec3 dq, dv;
    for (int i = 0; i < 3; ++i) { dq[i] = h6 * (v4[i] - vn[i]); dv[i] = h6 * (k4[i] - end.a[i]); }
    double err = error_norm(dq, dv, q0, v0, qn, vn);
    double num = 0.0, den = 0.0;
    for (int i = 0; i < 3; ++i) {
      num += (v3[i] - v2[i]) * (v3[i] - v2[i]) + (k3[i] - k2[i]) * (k3[i] - k2[i]);
      den += (q3[i] - q2[i]) * (q3[i] - q2[i]) + (v3[i] - v2[i]) * (v3[i] - v2[i]);
    }
    double rho_h = den > 0.0 ? h * std::sqrt(num / den) : 0.0;
    return Step{qn, vn, first.a, first.lam0, first.lam1, err, end.a, end.lam0, end.lam1, rho_h};
  }

  // An error-controlled sub-step of at most `remaining`; false (and bail_) where the Python
  // path must take it: a stiff step (ROS2) or one above the tolerance at the shortest step.
  bool substep(const Vec3 &q, const Vec3 &v, const Vec3 &, double remaining, const Accel &first,
               Step &st, double &h_out) {
    double h = std::min(remaining, h_next_);
    if (remaining - h < 0.05 * h) h = remaining;
    bool rejected = false;
    double err;
    while (true) {
      st = rk4(q, v, h, first);
      err = st.err;
      if (err <= 1.0 || h <= min_step_) break;
      ++rejected_;
      rejected = true;
      h = std::max(min_step_, h * std::max(0.1, 0.9 * std::pow(err, -1.0 / 4.0)));
      if (h < h_period_ / stiff_steps_ && st.stiffness > stiff_rho_h_) {
        bail_ = STIFF;
        return false;
      }
    }
    if (err > 1.0) {
      bail_ = TOLERANCE;
      return false;
    }
    double grow = err < 1e-4 ? 5.0 : std::min(5.0, 0.9 * std::pow(err, -1.0 / 4.0));
    double proposal = std::min(h_period_, std::max(h * grow, min_step_));
    h_next_ = rejected ? proposal : std::max(h_next_, proposal);
    h_out = h;
    return true;
  }

  pin::Model model_;
  pin::Data data_;
  pin::Model no_rotor_;
  pin::Data no_rotor_data_;
  std::array<pin::Model, 4> variants_;
  std::array<pin::Data, 4> variant_data_;
  pin::FrameIndex foot_ = 0, knee_ = 0;
  Vec3 fk_q_ = Vec3::Zero();  // the q of the cached placements (placements())
  Eigen::Vector2d fk_foot_ = Eigen::Vector2d::Zero();
  double fk_knee_ = 0.0;
  bool fk_valid_ = false;
  pin::Data::Matrix6x J6_ = pin::Data::Matrix6x::Zero(6, 3);
  Eigen::Matrix3d M_ = Eigen::Matrix3d::Zero();
  Vec3 b_ = Vec3::Zero();
  std::array<double, 2> rotor_{}, clutch_inertia_{}, tau_{}, ext_{}, jc_{}, js_k_{}, js_rest_{};
  std::array<double, 3> lo_{}, hi_{};
  double br_ = 0, bh_ = 0, bk_ = 0, stop_k_ = 0, stop_c_ = 0;
  bool jc_on_ = false, jc_stiction_ = false, rc_on_ = false, js_on_ = false;
  double jc_vs_ = 1, jc_ratio_ = 1, jc_stribeck_ = 1, rc_f_ = 0, rc_vs_ = 1;
  std::string effect_order_;
  double mu_ = 0, k_tramp_ = 0, c_tramp_ = 0, h_tramp_ = 0;
  bool foot_hc_ = false;
  double foot_k_ = 0, foot_n_ = 1, foot_c_ = 0, foot_lambda_ = 0, shear_k_ = 1, shear_c_ = 0;
  double tau_slip_ = 0, weight_ = 0;
  bool thesis_ = false, limits_on_ = false, rigid_ = false, decouples_ = false;
  double atol_q_ = 0, atol_v_ = 0, rtol_ = 0, min_step_ = 0, stiff_steps_ = 1, stiff_rho_h_ = 0;
  double hysteresis_ = 0, slide_start_ = 0, foot_slip_ = 0;
  // the state of one advance
  Mode mode_ = FLIGHT;
  Eigen::Vector2d cp_ = Eigen::Vector2d::Zero();
  double slide_sign_ = 0, anchor_ = 0, slid_ = 0, h_period_ = 0, h_next_ = 0;
  bool loaded_ = false, slipping_ = false, slipping_now_ = false;
  long integrations_ = 0, rejected_ = 0;
  Bail bail_ = NONE;
  std::vector<Transition> transitions_;
};

}  // namespace

NB_MODULE(_simcore, m) {
  m.doc() = "The compiled step of hopper_rt.core.sim (C++, Pinocchio, nanobind).";
  nb::list names;
  for (const char *name : SWITCH_NAMES) names.append(name);
  m.attr("SWITCHES") = nb::tuple(names);
  nb::class_<SimCore>(m, "SimCore")
      .def(nb::init<nb::dict, nb::dict>(), nb::arg("model"), nb::arg("params"))
      .def("advance", &SimCore::advance)
      .def("accel_at", &SimCore::accel_at)
      .def_prop_ro("last_bail", &SimCore::last_bail)
      .def("plant_period", &SimCore::plant_period, nb::arg("sim"),
           "The PlantPeriod capsule (_plant_abi.hpp) of a block over the Simulator `sim`.")
      .def("run_periods", &SimCore::run_periods, nb::arg("sim"), nb::arg("commands"),
           "For the tests: the commands' rows as a block's periods; returns the Python ones.");
}
