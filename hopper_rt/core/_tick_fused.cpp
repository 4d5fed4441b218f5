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
#include "_tick_py.hpp"
#include "_tick_supervisor.hpp"
#include "_plant_abi.hpp"

#include <nanobind/nanobind.h>
#include <nanobind/ndarray.h>
#include <nanobind/stl/string.h>

#include <cstddef>
#include <cstring>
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

using Rows = nb::ndarray<const double, nb::ndim<2>, nb::c_contig, nb::device::cpu>;
using Commands = nb::ndarray<double, nb::ndim<2>, nb::c_contig, nb::device::cpu>;
using Vector = nb::ndarray<const double, nb::ndim<1>, nb::c_contig, nb::device::cpu>;
using Block = nb::ndarray<double, nb::ndim<2>, nb::c_contig, nb::device::cpu>;

// Driver.read's sequence checks (hopper_rt/drivers/base.py), over the driver's state in the
// dict `seq` (taken in, then stored back).
struct SeqCheck {
  explicit SeqCheck(nb::dict seq) {
    nb::object last = seq["last_seq"];
    has_last = !last.is_none();
    last_seq = has_last ? nb::cast<std::int64_t>(last) : 0;
    repeats = nb::cast<std::int64_t>(seq["repeats"]);
    missed = nb::cast<std::int64_t>(seq["missed_frames"]);
    out_of_order = nb::cast<std::int64_t>(seq["out_of_order"]);
  }
  void read(std::int64_t s) {
    last_gap = 0;
    went_back = false;
    if (has_last) {
      if (s == last_seq) {
        ++repeats;
      } else if (s < last_seq) {
        ++out_of_order;
        went_back = true;
        repeats = 0;
      } else {
        repeats = 0;
        if (s > last_seq + 1) {
          last_gap = s - last_seq - 1;
          missed += last_gap;
        }
      }
    }
    last_seq = s;
    has_last = true;
  }
  // Supervisor.check's sequence inputs of this read (no timing on a fake clock)
  void inputs(CheckInputs &in) const {
    in.missed_frames = last_gap;
    in.stale_ticks = repeats;
    in.out_of_order = went_back;
  }
  void store(nb::dict seq) const {
    seq["last_seq"] = has_last ? nb::object(nb::int_(last_seq)) : nb::none();
    seq["repeats"] = repeats;
    seq["missed_frames"] = missed;
    seq["out_of_order"] = out_of_order;
    seq["last_gap"] = last_gap;
    seq["went_back"] = went_back;
  }
  bool has_last = false, went_back = false;
  std::int64_t last_seq = 0, repeats = 0, missed = 0, out_of_order = 0, last_gap = 0;
};

// A measurement from 9 doubles: t_s, seq, q (2), dq (2), tau_nm (2), contact (a replay row's
// first columns, the plant's PlantPeriod::meas).
void read_meas(Meas &m, const double *r) {
  m.t_s = r[0];
  m.seq = static_cast<std::int64_t>(r[1]);
  m.q[0] = r[2];
  m.q[1] = r[3];
  m.dq[0] = r[4];
  m.dq[1] = r[5];
  m.tau_nm[0] = r[6];
  m.tau_nm[1] = r[7];
  m.contact = r[8] > 0.5;
}

// One log row in LOG_COLUMNS order (hopper_rt/logs/store.py) from a tick's measurement `m`,
// the rail's height and speed and the tick's result `o`.
void log_row(double *w, double t_slot, double rail, double drail, const Meas &m,
             const double *o) {
  w[0] = t_slot;
  w[1] = m.t_s;
  w[2] = rail;
  w[3] = m.q[0];
  w[4] = m.q[1];
  w[5] = drail;
  w[6] = m.dq[0];
  w[7] = m.dq[1];
  w[8] = m.tau_nm[0];
  w[9] = m.tau_nm[1];
  w[10] = o[2];
  w[11] = o[3];
  w[12] = m.contact ? 1.0 : 0.0;
  w[13] = o[0];
  w[14] = o[1];
  w[15] = o[4];
  w[16] = o[5];
  w[17] = o[6];
  w[18] = o[7];
  w[19] = o[8];
  w[20] = o[9];
  w[21] = o[10];
  w[22] = static_cast<double>(m.seq);
  w[23] = 0.0;  // lateness, compute, driver time: none on a fake clock
  w[24] = 0.0;
  w[25] = 0.0;
  w[26] = o[11];
  w[27] = o[12];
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
    if (est_.failure() != 0) return false;  // where the Python estimator raises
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
    read2(meas.attr(s_q_), m.q);
    read2(meas.attr(s_dq_), m.dq);
    read2(meas.attr(s_tau_), m.tau_nm);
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
    if (!tick(m, in)) raise_estimator_error(est_.failure());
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

  // Runtime.run's loop over a replay driver's rows, `n` ticks at most (as fast as possible, on a
  // fake clock: no deadlines, no lateness, no timing). Per tick, as the Python loop does it:
  // ReplayDriver's read of row min(i, rows - 1) and Driver.read's sequence checks (`seq`: the
  // driver's state, updated), the run's target (`targets[j]`, or none when empty), the tick,
  // ReplayDriver's write of the output into `commands[i]` (i += 1 while rows remain), and the
  // log row (LOG_COLUMNS) into `block[j]`. Stops after a tick on which the latch tripped or
  // the estimator failed. Returns the ticks done.
  std::int64_t replay(Rows rows, Commands commands, Vector targets, Block block, std::int64_t n,
                      std::int64_t slot0, std::int64_t period_ns, double t_start,
                      nb::dict seq) {
    const std::int64_t nrows = static_cast<std::int64_t>(rows.shape(0));
    if (rows.shape(1) != 10 || commands.shape(0) != rows.shape(0) || block.shape(1) < 28 ||
        static_cast<std::int64_t>(block.shape(0)) < n ||
        (targets.shape(0) != 0 && static_cast<std::int64_t>(targets.shape(0)) < n))
      throw std::invalid_argument("TickCore.replay: arrays of the wrong shape");
    std::int64_t i = nb::cast<std::int64_t>(seq["i"]);
    SeqCheck sc(seq);
    const bool was_latched = sup_.latched();
    Meas &m = meas_;
    m.estop = nb::cast<bool>(seq["estop"]);
    m.fault.clear();
    CheckInputs &in = in_;
    in = CheckInputs();
    const double *R = rows.data();
    double *C = commands.data();
    double *B = block.data();
    const std::size_t bw = block.shape(1);
    std::int64_t j = 0;
    failed_ = false;
    for (; j < n; ++j) {
      // ReplayDriver._read_into
      const double *r = R + 10 * (i < nrows - 1 ? i : nrows - 1);
      read_meas(m, r);
      const double rail = r[9];
      sc.read(m.seq);  // Driver.read
      if (targets.shape(0) != 0) ctl_.set_target_m(targets.data()[j]);
      sc.inputs(in);
      if (!tick(m, in)) {
        failed_ = true;
        break;
      }
      const double *o = result_;
      // ReplayDriver._write (enabled)
      if (i < nrows) {
        C[2 * i] = o[0];
        C[2 * i + 1] = o[1];
        ++i;
      }
      log_row(B + bw * static_cast<std::size_t>(j),
              t_start + static_cast<double>((slot0 + j) * period_ns) * 1e-9, rail, NaN, m, o);
      if (!was_latched && sup_.latched()) {
        ++j;
        break;
      }
    }
    seq["i"] = i;
    sc.store(seq);
    return j;
  }

  // Runtime.run's loop on the simulated rig, `n` ticks at most (as fast as possible, on a fake
  // clock), over the plant of `plant` (a PlantPeriod capsule: _plant_abi.hpp; the simulator's
  // compiled step, its Python path for the periods the core cannot take). Per tick, as the
  // Python loop does it: SimDriver's read of the plant's last measurement with the true rail
  // height and speed, Driver.read's sequence checks (`seq`, updated), the run's target
  // (`target(t_s)` unless None), the tick, SimDriver's write (one control period of the plant),
  // and the log row (LOG_COLUMNS, then, when `block` is wider, the study's plant channels:
  // the true hip and knee angles and speeds at the read, the applied torques and the ground
  // force after the write) into `block[j]`. A write that fails trips the supervisor and zero
  // torque is written, as in Runtime.run (the message in `write_error`). After a period on the
  // plant's Python path it asks `until()` (unless None): the run's stop condition, which only
  // such a period or a trip can make true. Stops after a tick on which the latch tripped, the
  // write failed or `until()` said so (`stopped`), or where the estimator failed. Returns the
  // ticks done. A Python error (the target, `until()`, the plant's Python path) is raised once
  // the plant's state is back in the Simulator; `done` then says how many rows are finished.
  std::int64_t simulate(nb::capsule plant, nb::object target, nb::object until, Block block,
                        std::int64_t n, std::int64_t slot0, std::int64_t period_ns,
                        double t_start, nb::dict seq) {
    namespace hp = hopper_plant;
    if (std::strcmp(plant.name(), HOPPER_PLANT_CAPSULE) != 0)
      throw std::invalid_argument("TickCore.simulate: not a PlantPeriod capsule");
    const std::size_t bw = block.shape(1);
    if ((bw != 28 && bw != 28 + 8) || static_cast<std::int64_t>(block.shape(0)) < n)
      throw std::invalid_argument("TickCore.simulate: a block of the wrong shape");
    const hp::PlantPeriod &p = *static_cast<const hp::PlantPeriod *>(plant.data());
    SeqCheck sc(seq);
    const bool was_latched = sup_.latched();
    Meas &m = meas_;
    m.estop = false;
    m.fault.clear();
    CheckInputs &in = in_;
    in = CheckInputs();
    write_error_.clear();
    failed_ = false;
    stopped_ = false;
    const bool has_target = !target.is_none(), has_until = !until.is_none();
    double *B = block.data();
    if (p.begin(p.self) != hp::OK) throw nb::python_error();
    std::int64_t j = 0;
    int status = hp::OK;
    for (; j < n; ++j) {
      // SimDriver._read_into and Driver.read
      read_meas(m, p.meas);
      const double rail = p.q[0], drail = p.v[0];
      const double truth[4] = {p.q[1], p.q[2], p.v[1], p.v[2]};
      sc.read(m.seq);
      if (has_target) {
        try {
          ctl_.set_target_m(nb::cast<double>(target(m.t_s)));
        } catch (nb::python_error &e) {
          e.restore();
          status = hp::PYTHON_ERROR;
          break;
        } catch (const nb::cast_error &) {
          PyErr_SetString(PyExc_TypeError, "the run's target did not return a float");
          status = hp::PYTHON_ERROR;
          break;
        }
      }
      sc.inputs(in);
      if (!tick(m, in)) {
        failed_ = true;
        break;
      }
      // SimDriver._write (enabled)
      status = p.step(p.self, result_[0], result_[1]);
      if (status == hp::PYTHON_ERROR) break;
      if (status == hp::WRITE_FAILED) {  // Runtime.run's failed write: trip, then zero torque
        write_error_ = std::string("write failed: ") + p.error(p.self);
        sup_.report_driver_fault(write_error_, m.t_s);
        result_[0] = result_[1] = 0.0;
        result_[9] = 1.0;
        result_[10] = sup_.first_code();
        if (p.step(p.self, 0.0, 0.0) == hp::PYTHON_ERROR) PyErr_Clear();  // tripped already
      }
      double *w = B + bw * static_cast<std::size_t>(j);
      log_row(w, t_start + static_cast<double>((slot0 + j) * period_ns) * 1e-9, rail, drail, m,
              result_);
      if (bw > 28) {  // the study's plant channels (hopper_rt.drivers.sim.PlantChannels)
        for (int c = 0; c < 4; ++c) w[28 + c] = truth[c];
        w[32] = p.applied[0];
        w[33] = p.applied[1];
        w[34] = p.grf[0];
        w[35] = p.grf[1];
      }
      if (status == hp::WRITE_FAILED || (!was_latched && sup_.latched())) {
        ++j;
        break;
      }
      if (status == hp::PYTHON_STEP && has_until) {
        bool stop;
        try {
          stop = PyObject_IsTrue(until().ptr()) == 1;
        } catch (nb::python_error &e) {
          e.restore();
          status = hp::PYTHON_ERROR;
          break;
        }
        if (stop) {
          stopped_ = true;
          ++j;
          break;
        }
      }
    }
    sc.store(seq);
    done_ = j;
    if (status == hp::PYTHON_ERROR) {
      // raised once the plant's state is back in Python; the rows before it are `done`
      nb::python_error err;
      if (p.end(p.self) != hp::OK) PyErr_Clear();
      err.restore();
      throw nb::python_error();
    }
    if (p.end(p.self) != hp::OK) throw nb::python_error();
    return j;
  }

  // The ticks the last simulate finished (its rows in `block`), also when it raised.
  std::int64_t done() const { return done_; }

  // Why the last simulate stopped on a failed write ("" if it did not).
  const std::string &write_error() const { return write_error_; }
  // Whether the last simulate stopped because `until()` said so.
  bool stopped() const { return stopped_; }

  // What the last replay's estimator failure was (0: none): see raise_estimator_error.
  int failed() const { return failed_ ? est_.failure() : 0; }

  // The error the Python estimator raises where this one stopped (filterpy inverts with
  // scipy.linalg.inv: ValueError for a non-finite matrix, LinAlgError for a singular one).
  static void raise_estimator_error(int code) {
    if (code == 1) throw nb::value_error("the innovation covariance is not finite");
    nb::object err = nb::module_::import_("numpy.linalg").attr("LinAlgError");
    PyErr_SetString(err.ptr(), "Singular matrix");
    throw nb::python_error();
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
  bool failed_ = false;
  std::string write_error_;
  bool stopped_ = false;
  std::int64_t done_ = 0;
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
      .def("replay", &TickCore::replay, nb::arg("rows"), nb::arg("commands"),
           nb::arg("targets"), nb::arg("block"), nb::arg("n"), nb::arg("slot0"),
           nb::arg("period_ns"), nb::arg("t_start"), nb::arg("seq"),
           "Up to n ticks of a replay driver's rows (see the source); returns the ticks done.")
      .def("simulate", &TickCore::simulate, nb::arg("plant"), nb::arg("target").none(),
           nb::arg("until").none(), nb::arg("block"), nb::arg("n"), nb::arg("slot0"), nb::arg("period_ns"),
           nb::arg("t_start"), nb::arg("seq"),
           "Up to n ticks on the simulated rig (see the source); returns the ticks done.")
      .def_prop_ro("write_error", &TickCore::write_error,
                   "Why the last simulate stopped on a failed write (\"\" if it did not).")
      .def_prop_ro("done", &TickCore::done,
                   "The ticks the last simulate finished (its rows), also when it raised.")
      .def_prop_ro("stopped", &TickCore::stopped,
                   "Whether the last simulate stopped because until() said so.")
      .def_prop_ro("failed", &TickCore::failed,
                   "Where the last replay stopped because the Python estimator raises there: "
                   "0 it did not, 1 ValueError, 2 LinAlgError.")
      .def_static("raise_estimator_error", &TickCore::raise_estimator_error, nb::arg("code"),
                  "Raise the Python estimator's error of that code.")
      .def("load_setpoints", &TickCore::load_setpoints, nb::arg("controller"),
           "The controller's target and standing set-point from the Python controller.")
      .def_prop_ro(
          "result", [](nb::handle self) { return nb::cast<TickCore &>(self).result(self); },
          nb::rv_policy::reference_internal);
}

}  // namespace hopper_tick
