// The compiled tick's estimator: the Python binding of _tick_estimator.hpp's KalmanCore and
// ContactCore (the classes of the same names in hopper_rt.core._modelcore).
//
// - KalmanCore(estimator): the parameters and the state of a
//   hopper_rt.control.kalman.KalmanHeightEstimator; load(estimator) / store(estimator) copy
//   the state only (Python -> C++ / C++ -> Python: the filter's x, P, F, Q, x_prior, P_prior,
//   dt, cdot, flight and ballistic, the estimator's _t, _peak and _c0, its ContactDebounce and
//   its HeightEstimate), so that a run can go on in either language from where the other
//   stopped. filterpy's diagnostics of the last update (K, S, SI, y, z, x_post, P_post) are
//   not kept: no step reads them.
// - update(t_s, contact, kin) with kin a LegKinematics: one tick (returns the estimate as a
//   tuple in HeightEstimate's field order; raises ValueError / numpy.linalg.LinAlgError where
//   the Python update raises them, from scipy.linalg.inv); reset(y_m, contact, com_offset_m).
// - update_many(t_s, contact, kin): update() on a whole stream in one call (the benchmark's
//   per-tick C++ cost, without the binding's).
// - ContactCore(debounce): the same for a hopper_rt.control.contact.ContactDebounce alone.
//
// Only this file talks to Python objects; the per-tick code is in the header.

#include "_tick_estimator.hpp"
#include "_tick_py.hpp"

#include <nanobind/nanobind.h>
#include <nanobind/ndarray.h>

#include <string>

namespace nb = nanobind;

namespace hopper_tick {

namespace {

using Mat = nb::ndarray<const double, nb::ndim<2>, nb::device::cpu>;
using OutMat = nb::ndarray<double, nb::ndim<2>, nb::c_contig, nb::device::cpu>;

double num(nb::handle obj, const char *name) { return nb::cast<double>(obj.attr(name)); }
bool flag(nb::handle obj, const char *name) { return nb::cast<bool>(obj.attr(name)); }

// A rows x cols float matrix from a numpy array attribute (any strides; converted if needed).
void read_matrix(nb::handle obj, const char *name, double *out, std::size_t rows,
                 std::size_t cols) {
  Mat a;
  if (!nb::try_cast<Mat>(obj.attr(name), a) || a.shape(0) != rows || a.shape(1) != cols)
    throw nb::type_error(("KalmanCore: " + std::string(name) + " must be a " +
                          std::to_string(rows) + "x" + std::to_string(cols) +
                          " float array").c_str());
  const double *d = a.data();
  for (std::size_t i = 0; i < rows; ++i)
    for (std::size_t j = 0; j < cols; ++j)
      out[i * cols + j] = d[i * a.stride(0) + j * a.stride(1)];
}

// A new rows x cols numpy float64 array with the values.
nb::object new_matrix(const double *values, std::size_t rows, std::size_t cols) {
  nb::object arr = nb::module_::import_("numpy").attr("empty")(nb::make_tuple(rows, cols));
  OutMat a = nb::cast<OutMat>(arr);
  for (std::size_t k = 0; k < rows * cols; ++k) a.data()[k] = values[k];
  return arr;
}

nb::list as_list(const double *values, std::size_t n) {
  nb::list l;
  for (std::size_t k = 0; k < n; ++k) l.append(values[k]);
  return l;
}

// --- ContactCore <-> ContactDebounce ---------------------------------------------------------

void contact_params(ContactCore &c, nb::handle debounce) {
  c.raw = flag(debounce, "raw");
  nb::handle gains = debounce.attr("gains");
  c.open_s = num(gains, "open_s");
  c.blank_s = num(gains, "blank_s");
}

void contact_load(ContactCore &c, nb::handle debounce) {
  c.stance = flag(debounce, "stance");
  c.touching = flag(debounce, "touching");
  c.last_closed_s = num(debounce, "last_closed_s");
  c.takeoff_s = num(debounce, "takeoff_s");
}

void contact_store(const ContactCore &c, nb::handle debounce) {
  debounce.attr("stance") = c.stance;
  debounce.attr("touching") = c.touching;
  debounce.attr("last_closed_s") = c.last_closed_s;
  debounce.attr("takeoff_s") = c.takeoff_s;
}

nb::dict contact_state(const ContactCore &c) {
  nb::dict d;
  d["stance"] = c.stance;
  d["touching"] = c.touching;
  d["last_closed_s"] = c.last_closed_s;
  d["takeoff_s"] = c.takeoff_s;
  return d;
}

// --- KalmanCore <-> KalmanHeightEstimator -----------------------------------------------------

const char *const ESTIMATE_FIELDS[] = {"y_m",    "dy_m_s", "var_y", "last_apex_m",
                                       "flight", "var_dy", "rail_friction_n_s_m"};

nb::tuple estimate_tuple(const Estimate &e) {
  return nb::make_tuple(e.y_m, e.dy_m_s, e.var_y, e.last_apex_m, e.flight, e.var_dy,
                        e.rail_friction_n_s_m);
}

void kalman_load(KalmanCore &k, nb::handle estimator) {
  nb::handle kf = estimator.attr("kf");
  read_matrix(kf, "x", k.x, 3, 1);
  read_matrix(kf, "P", &k.P[0][0], 3, 3);
  read_matrix(kf, "F", &k.F[0][0], 3, 3);
  read_matrix(kf, "Q", &k.Q[0][0], 3, 3);
  read_matrix(kf, "x_prior", k.x_prior, 3, 1);
  read_matrix(kf, "P_prior", &k.P_prior[0][0], 3, 3);
  k.dt = num(kf, "dt");
  k.cdot = num(kf, "cdot");
  k.flight = flag(kf, "flight");
  k.ballistic = flag(kf, "ballistic");
  nb::object t = estimator.attr("_t");
  k.has_t = !t.is_none();
  k.t = k.has_t ? nb::cast<double>(t) : 0.0;
  k.peak = num(estimator, "_peak");
  k.c0 = num(estimator, "_c0");
  contact_load(k.contact, estimator.attr("contact"));
  k.est = estimate_from(estimator.attr("estimate"));
}

void kalman_params(KalmanCore &k, nb::handle estimator) {
  k.period_s = num(estimator, "period_s");
  k.g = num(estimator.attr("kf"), "g");
  k.mass_kg = num(estimator, "mass_kg");
  k.beta0 = num(estimator, "beta0");
  // sigma_beta0 ** 2 as Python computes it (pow), once
  k.var_beta0 = nb::cast<double>(estimator.attr("sigma_beta0").attr("__pow__")(2));
  read_matrix(estimator, "R", &k.R[0][0], 2, 2);
  contact_params(k.contact, estimator.attr("contact"));
}

void kalman_store(const KalmanCore &k, nb::handle estimator) {
  nb::handle kf = estimator.attr("kf");
  kf.attr("x") = new_matrix(k.x, 3, 1);
  kf.attr("P") = new_matrix(&k.P[0][0], 3, 3);
  kf.attr("F") = new_matrix(&k.F[0][0], 3, 3);
  kf.attr("Q") = new_matrix(&k.Q[0][0], 3, 3);
  kf.attr("x_prior") = new_matrix(k.x_prior, 3, 1);
  kf.attr("P_prior") = new_matrix(&k.P_prior[0][0], 3, 3);
  kf.attr("dt") = k.dt;
  kf.attr("cdot") = k.cdot;
  kf.attr("flight") = k.flight;
  kf.attr("ballistic") = k.ballistic;
  estimator.attr("_t") = k.has_t ? nb::object(nb::float_(k.t)) : nb::none();
  estimator.attr("_peak") = k.peak;
  estimator.attr("_c0") = k.c0;
  contact_store(k.contact, estimator.attr("contact"));
  estimate_into(k.est, estimator.attr("estimate"));
}

nb::dict kalman_state(const KalmanCore &k) {
  nb::dict d;
  d["x"] = as_list(k.x, 3);
  d["P"] = as_list(&k.P[0][0], 9);
  d["F"] = as_list(&k.F[0][0], 9);
  d["Q"] = as_list(&k.Q[0][0], 9);
  d["x_prior"] = as_list(k.x_prior, 3);
  d["P_prior"] = as_list(&k.P_prior[0][0], 9);
  d["dt"] = k.dt;
  d["cdot"] = k.cdot;
  d["flight"] = k.flight;
  d["ballistic"] = k.ballistic;
  d["t"] = k.has_t ? nb::object(nb::float_(k.t)) : nb::none();
  d["peak"] = k.peak;
  d["c0"] = k.c0;
  d["contact"] = contact_state(k.contact);
  return d;
}

nb::dict kalman_param_dict(const KalmanCore &k) {
  nb::dict d;
  d["period_s"] = k.period_s;
  d["g"] = k.g;
  d["mass_kg"] = k.mass_kg;
  d["beta0"] = k.beta0;
  d["var_beta0"] = k.var_beta0;
  d["R"] = as_list(&k.R[0][0], 4);
  d["raw"] = k.contact.raw;
  d["open_s"] = k.contact.open_s;
  d["blank_s"] = k.contact.blank_s;
  return d;
}

// --- BallisticCore <-> BallisticEstimator ----------------------------------------------------

void ballistic_params(BallisticCore &b, nb::handle estimator) {
  b.g = num(estimator, "g");
  b.ground = num(estimator, "ground");
  contact_params(b.contact, estimator.attr("contact"));
}

void ballistic_load(BallisticCore &b, nb::handle estimator) {
  b.t0 = num(estimator, "_t0");
  b.y0 = num(estimator, "_y0");
  b.v0 = num(estimator, "_v0");
  b.peak = num(estimator, "_peak");
  b.flight = flag(estimator, "_flight");
  contact_load(b.contact, estimator.attr("contact"));
  b.est = estimate_from(estimator.attr("estimate"));
}

void ballistic_store(const BallisticCore &b, nb::handle estimator) {
  estimator.attr("_t0") = b.t0;
  estimator.attr("_y0") = b.y0;
  estimator.attr("_v0") = b.v0;
  estimator.attr("_peak") = b.peak;
  estimator.attr("_flight") = b.flight;
  contact_store(b.contact, estimator.attr("contact"));
  estimate_into(b.est, estimator.attr("estimate"));
}

nb::dict ballistic_state(const BallisticCore &b) {
  nb::dict d;
  d["t0"] = b.t0;
  d["y0"] = b.y0;
  d["v0"] = b.v0;
  d["peak"] = b.peak;
  d["flight"] = b.flight;
  d["contact"] = contact_state(b.contact);
  return d;
}

LegKin leg_kin(nb::handle kin) {
  LegKin k;
  k.height_m = num(kin, "height_m");
  k.vy_m_s = num(kin, "vy_m_s");
  k.foot_x_m = num(kin, "foot_x_m");
  k.foot_vx_m_s = num(kin, "foot_vx_m_s");
  k.com_offset_m = num(kin, "com_offset_m");
  k.com_rate_m_s = num(kin, "com_rate_m_s");
  return k;
}

using Vec = nb::ndarray<const double, nb::ndim<1>, nb::c_contig, nb::device::cpu>;
using Flags = nb::ndarray<const bool, nb::ndim<1>, nb::c_contig, nb::device::cpu>;
using Rows = nb::ndarray<const double, nb::ndim<2>, nb::c_contig, nb::device::cpu>;

// Raise what the Python update raises for k.error (at the stream's row `tick`, if >= 0).
void raise_error(const KalmanCore &k, long long tick = -1) {
  const std::string at = tick >= 0 ? " (row " + std::to_string(tick) + ")" : "";
  if (k.error == KalmanCore::NONFINITE_S)  // where the Python path raises
    throw nb::value_error(("KalmanCore: the innovation covariance is not finite "
                           "(scipy.linalg.inv: array must not contain infs or NaNs)" + at)
                              .c_str());
  if (k.error == KalmanCore::SINGULAR_S) {
    nb::object err = nb::module_::import_("numpy.linalg").attr("LinAlgError");
    PyErr_SetString(err.ptr(), ("KalmanCore: the innovation covariance is singular" + at).c_str());
    throw nb::python_error();
  }
}

// update() over a whole stream in one call: the per-tick C++ cost without the binding's.
nb::object update_many(KalmanCore &k, const Vec &t_s, const Flags &contact, const Rows &kin) {
  const std::size_t n = t_s.shape(0);
  if (contact.shape(0) != n || kin.shape(0) != n || kin.shape(1) != 6)
    throw nb::value_error("KalmanCore.update_many: t_s (n), contact (n) and kin (n, 6: "
                          "LegKinematics' fields in order) must have the same length");
  nb::object out = nb::module_::import_("numpy").attr("empty")(nb::make_tuple(n, 7));
  OutMat o = nb::cast<OutMat>(out);
  double *row = o.data();
  const double *kr = kin.data();
  for (std::size_t i = 0; i < n; ++i, row += 7, kr += 6) {
    const LegKin lk{kr[0], kr[1], kr[2], kr[3], kr[4], kr[5]};
    const Estimate &e = k.update(t_s(i), contact(i), lk);
    if (k.error != KalmanCore::OK) raise_error(k, static_cast<long long>(i));
    row[0] = e.y_m;
    row[1] = e.dy_m_s;
    row[2] = e.var_y;
    row[3] = e.last_apex_m;
    row[4] = e.flight ? 1.0 : 0.0;
    row[5] = e.var_dy;
    row[6] = e.rail_friction_n_s_m;
  }
  return out;
}

}  // namespace

void bind_estimator(nb::module_ &m) {
  m.attr("ESTIMATE_FIELDS") =
      nb::make_tuple(ESTIMATE_FIELDS[0], ESTIMATE_FIELDS[1], ESTIMATE_FIELDS[2],
                     ESTIMATE_FIELDS[3], ESTIMATE_FIELDS[4], ESTIMATE_FIELDS[5],
                     ESTIMATE_FIELDS[6]);

  nb::class_<ContactCore>(m, "ContactCore",
                          "hopper_rt.control.contact.ContactDebounce in C++ (its gains and "
                          "state copied from one).")
      .def(
          "__init__",
          [](ContactCore *self, nb::handle debounce) {
            new (self) ContactCore();
            contact_params(*self, debounce);
            contact_load(*self, debounce);
          },
          nb::arg("debounce"))
      .def("load", &contact_load, nb::arg("debounce"), "State only, Python -> C++.")
      .def("store", &contact_store, nb::arg("debounce"), "State only, C++ -> Python.")
      .def("reset", &ContactCore::reset, nb::arg("contact"), nb::arg("t_s") = 0.0)
      .def("update", &ContactCore::update, nb::arg("t_s"), nb::arg("closed"))
      .def_prop_ro("state", &contact_state);

  nb::class_<EstimatorPart>(m, "EstimatorPart", "What the fused tick asks of an estimator.");

  nb::class_<BallisticCore, EstimatorPart>(
      m, "BallisticCore",
      "hopper_rt.control.estimator.BallisticEstimator in C++ (its parameters and state "
      "copied from one).")
      .def(
          "__init__",
          [](BallisticCore *self, nb::handle estimator) {
            new (self) BallisticCore();
            ballistic_params(*self, estimator);
            ballistic_load(*self, estimator);
          },
          nb::arg("estimator"))
      .def("load", &ballistic_load, nb::arg("estimator"), "State only, Python -> C++.")
      .def("store", &ballistic_store, nb::arg("estimator"), "State only, C++ -> Python.")
      .def("reset", &BallisticCore::reset, nb::arg("y_m"), nb::arg("contact"))
      .def(
          "update",
          [](BallisticCore &b, double t_s, bool contact, nb::handle kin) {
            return estimate_tuple(b.update(t_s, contact, leg_kin(kin)));
          },
          nb::arg("t_s"), nb::arg("contact"), nb::arg("kin"),
          "One tick; the estimate as a tuple in HeightEstimate's field order.")
      .def_prop_ro("estimate", [](const BallisticCore &b) { return estimate_tuple(b.est); })
      .def_prop_ro("state", &ballistic_state);

  nb::class_<KalmanCore, EstimatorPart>(m, "KalmanCore",
                         "hopper_rt.control.kalman.KalmanHeightEstimator in C++ (its "
                         "parameters and state copied from one).")
      .def(
          "__init__",
          [](KalmanCore *self, nb::handle estimator) {
            new (self) KalmanCore();
            kalman_params(*self, estimator);
            kalman_load(*self, estimator);
          },
          nb::arg("estimator"))
      .def("load", &kalman_load, nb::arg("estimator"), "State only, Python -> C++.")
      .def("store", &kalman_store, nb::arg("estimator"), "State only, C++ -> Python.")
      .def("reset", &KalmanCore::reset, nb::arg("y_m"), nb::arg("contact"),
           nb::arg("com_offset_m") = 0.0)
      .def(
          "update",
          [](KalmanCore &k, double t_s, bool contact, nb::handle kin) {
            const Estimate &e = k.update(t_s, contact, leg_kin(kin));
            if (k.error != KalmanCore::OK) raise_error(k);
            return estimate_tuple(e);
          },
          nb::arg("t_s"), nb::arg("contact"), nb::arg("kin"),
          "One tick; the estimate as a tuple in HeightEstimate's field order "
          "(ESTIMATE_FIELDS).")
      .def("update_many", &update_many, nb::arg("t_s"), nb::arg("contact"), nb::arg("kin"),
           "update() on each row (kin: n x 6, LegKinematics' fields in order) in one call; "
           "the estimates, n x 7 (flight as 0/1).")
      .def_prop_ro("estimate", [](const KalmanCore &k) { return estimate_tuple(k.est); })
      .def_prop_ro("state", &kalman_state)
      .def_prop_ro("params", &kalman_param_dict)
      .def_prop_ro("error", [](const KalmanCore &k) { return static_cast<int>(k.error); },
                   "0, or why the last update stopped where the Python one raises: "
                   "1 a non-finite innovation covariance, 2 a singular one.");
}

}  // namespace hopper_tick
