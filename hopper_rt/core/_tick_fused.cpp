// The fused tick: kinematics -> estimator -> controller -> supervisor in one C++ call, in the order
// and with the decisions of the Python tick in hopper_rt/runtime/loop.py::Runtime.run (which
// calls this instead of the three Python parts when all three have their compiled twin:
// hopper_rt/runtime/tick.py). The driver's read and write, the clock and the log stay in Python.
//
// Result layout (TickCore.result, a numpy view of the core's memory), see RESULT_FIELDS:
// out (2), command (2), phase, y_m, dy_m_s, var_y, target_m, latched, first fault code, var_dy,
// rail_friction_n_s_m, flight.

#include "_tick.hpp"
#include "_tick_controller.hpp"
#include "_tick_estimator.hpp"
#include "_tick_supervisor.hpp"

#include <nanobind/nanobind.h>
#include <nanobind/ndarray.h>
#include <nanobind/stl/string.h>

#include <cstddef>
#include <stdexcept>

namespace nb = nanobind;

namespace hopper_tick {

namespace {

constexpr int SAFE_PHASE = 5;  // hopper_rt.control.controller.Phase.SAFE
constexpr std::size_t RESULT_SIZE = 14;
const char *const RESULT_FIELDS[RESULT_SIZE] = {
    "out_hip",  "out_knee", "command_hip", "command_knee", "phase",
    "y_m",      "dy_m_s",   "var_y",       "target_m",     "latched",
    "fault_code", "var_dy", "rail_friction_n_s_m", "flight"};

// Two float64 values of a Python sequence/array (a measurement's q, dq or tau_nm).
void pair(nb::handle h, double *out) {
  Py_buffer b;
  if (PyObject_GetBuffer(h.ptr(), &b, PyBUF_RECORDS_RO) == 0) {
    const char *f = b.format ? b.format : "";
    if (*f == '<' || *f == '=' || *f == '@') ++f;
    if (b.ndim == 1 && b.shape[0] == 2 && b.itemsize == 8 && f[0] == 'd' && f[1] == '\0') {
      const char *p = static_cast<const char *>(b.buf);
      out[0] = *reinterpret_cast<const double *>(p);
      out[1] = *reinterpret_cast<const double *>(p + b.strides[0]);
      PyBuffer_Release(&b);
      return;
    }
    PyBuffer_Release(&b);
  } else {
    PyErr_Clear();
  }
  out[0] = nb::cast<double>(h[0]);
  out[1] = nb::cast<double>(h[1]);
}

class TickCore {
 public:
  TickCore(ControllerCore &ctl, EstimatorPart &est, SupervisorCore &sup)
      : ctl_(ctl), est_(est), sup_(sup) {}

  // One tick of Runtime.run between the driver's read and its write.
  // False when the estimator stopped where the Python one raises (the tick is not finished).
  bool tick(const Meas &m, const CheckInputs &in) {
    const LegKin &kin = ctl_.kinematics(m.q, m.dq);
    const Estimate &e = est_.update(m.t_s, m.contact, kin);
    if (est_.failed()) return false;  // where the Python estimator raises
    if (sup_.latched() && ctl_.phase() != SAFE_PHASE) ctl_.force_safe(m.t_s);
    const double *tau = ctl_.update(m.t_s, m.q, m.dq, m.contact, e, kin);
    const double cmd[2] = {tau[0], tau[1]};
    const double *out = sup_.check(m, cmd, in);
    double *r = result_;
    r[0] = out[0];
    r[1] = out[1];
    r[2] = cmd[0];
    r[3] = cmd[1];
    r[4] = ctl_.phase();
    r[5] = e.y_m;
    r[6] = e.dy_m_s;
    r[7] = e.var_y;
    r[8] = ctl_.target_m();
    r[9] = sup_.latched() ? 1.0 : 0.0;
    r[10] = sup_.first_code();
    r[11] = e.var_dy;
    r[12] = e.rail_friction_n_s_m;
    r[13] = e.flight ? 1.0 : 0.0;
    return true;
  }

  // The Python-facing tick: a Measurement and Supervisor.check's keywords.
  void tick_py(nb::handle meas, std::int64_t missed_frames, std::int64_t stale_ticks,
               bool out_of_order, bool overrun, double lateness_s, double stall_s) {
    Meas &m = meas_;
    m.t_s = nb::cast<double>(meas.attr(s_t_));
    m.seq = nb::cast<std::int64_t>(meas.attr(s_seq_));
    pair(meas.attr(s_q_), m.q);
    pair(meas.attr(s_dq_), m.dq);
    pair(meas.attr(s_tau_), m.tau_nm);
    m.contact = PyObject_IsTrue(meas.attr(s_contact_).ptr()) == 1;
    m.estop = PyObject_IsTrue(meas.attr(s_estop_).ptr()) == 1;
    nb::object fault = meas.attr(s_fault_);
    if (PyObject_IsTrue(fault.ptr()) == 1)
      m.fault = nb::cast<std::string>(fault);
    else
      m.fault.clear();
    CheckInputs &in = in_;
    in.missed_frames = missed_frames;
    in.stale_ticks = stale_ticks;
    in.out_of_order = out_of_order;
    in.overrun = overrun;
    in.lateness_s = lateness_s;
    in.watchdog_ok = true;
    in.stall_s = stall_s;
    if (!tick(m, in)) {  // numpy.linalg.inv's error, as the Python estimator raises it
      nb::object err = nb::module_::import_("numpy.linalg").attr("LinAlgError");
      PyErr_SetString(err.ptr(), "Singular matrix");
      throw nb::python_error();
    }
  }

  // The controller's set-points from the Python controller (a run's target moved them):
  // state.target_m and the standing pose and gains (Controller.stand).
  void load_setpoints(nb::handle controller) {
    nb::handle st = controller.attr(s_state_);
    ControllerCore::State &s = ctl_.state();
    s.target_m = nb::cast<double>(st.attr(s_target_));
    s.stand_angle_rad = nb::cast<double>(st.attr(s_stand_angle_));
    s.stand_k = nb::cast<double>(st.attr(s_stand_k_));
    s.stand_d = nb::cast<double>(st.attr(s_stand_d_));
  }

  nb::ndarray<nb::numpy, double, nb::ndim<1>> result(nb::handle self) {
    return nb::ndarray<nb::numpy, double, nb::ndim<1>>(result_, {RESULT_SIZE}, self);
  }

 private:
  ControllerCore &ctl_;
  EstimatorPart &est_;
  SupervisorCore &sup_;
  Meas meas_;
  CheckInputs in_;
  double result_[RESULT_SIZE] = {};
  nb::str s_t_{"t_s"}, s_seq_{"seq"}, s_q_{"q"}, s_dq_{"dq"}, s_tau_{"tau_nm"},
      s_contact_{"contact"}, s_estop_{"estop"}, s_fault_{"fault"}, s_state_{"state"},
      s_target_{"target_m"}, s_stand_angle_{"stand_angle_rad"}, s_stand_k_{"stand_k"},
      s_stand_d_{"stand_d"};
};

}  // namespace

void bind_tick(nb::module_ &m) {
  nb::list fields;
  for (const char *f : RESULT_FIELDS) fields.append(nb::str(f));
  m.attr("TICK_RESULT_FIELDS") = nb::tuple(fields);
  nb::class_<TickCore>(m, "TickCore",
                       "The fused tick over a ControllerCore, a KalmanCore and a SupervisorCore.")
      .def(nb::init<ControllerCore &, EstimatorPart &, SupervisorCore &>(), nb::arg("controller"),
           nb::arg("estimator"), nb::arg("supervisor"), nb::keep_alive<1, 2>(),
           nb::keep_alive<1, 3>(), nb::keep_alive<1, 4>())
      .def("tick", &TickCore::tick_py, nb::arg("meas"), nb::arg("missed_frames"),
           nb::arg("stale_ticks"), nb::arg("out_of_order"), nb::arg("overrun"),
           nb::arg("lateness_s"), nb::arg("stall_s"),
           "One tick: kinematics, estimator, controller, supervisor; see `result`.")
      .def("load_setpoints", &TickCore::load_setpoints, nb::arg("controller"),
           "The controller's target and standing set-point from the Python controller.")
      .def_prop_ro(
          "result", [](nb::handle self) { return nb::cast<TickCore &>(self).result(self); },
          nb::rv_policy::reference_internal);
}

}  // namespace hopper_tick
