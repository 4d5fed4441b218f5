// The compiled tick's phase controller (see _tick_controller.hpp): the laws of
// hopper_rt/control/controller.py, expression by expression, and the Python binding
// (class ControllerCore of hopper_rt.core._modelcore).

#include "_tick_controller.hpp"
#include "_tick_py.hpp"

#include <nanobind/nanobind.h>
#include <nanobind/ndarray.h>

#include <cmath>
#include <string>

namespace nb = nanobind;

namespace hopper_tick {

namespace {

// Python's max(a, b) / min(a, b) on floats: the first argument unless the second compares
// greater / smaller (so a NaN first argument is kept, unlike std::max / std::min).
inline double py_max(double a, double b) { return b > a ? b : a; }
inline double py_min(double a, double b) { return b < a ? b : a; }

// Python's x ** 2 on a float: libm's pow(x, 2.0), which is not always x * x (glibc's pow is
// within 1 ulp, not correctly rounded: about 1 square in 1000 differs). The compiler turns
// std::pow(x, 2.0) into x * x; an exponent read from a volatile keeps the libm call.
inline double py_square(double x) {
  volatile double two = 2.0;
  return std::pow(x, two);
}

// controller.py's _dot3: left to right.
inline double dot3(const double *a, const double *b) {
  return a[0] * b[0] + a[1] * b[1] + a[2] * b[2];
}

// controller.py's _within_budget.
inline bool within_budget(double f, double tau0, double tau1, double acc0, double acc1,
                          double i_act, double limit) {
  return std::fabs(tau0 + f * tau1) + i_act * std::fabs(acc0 + f * acc1) <= limit;
}

}  // namespace

// --- per tick (no allocation, no exception, no Python) ---------------------------------------

const LegKin &ControllerCore::kinematics(const double q[2], const double dq[2]) {
  const double h = q[0], kn = q[1], dh = dq[0], dk = dq[1];
  double *q3 = s_.q3, *v3 = s_.v3;
  // hip at the origin: the centre of mass comes out relative to the hip
  q3[0] = 0.0;
  q3[1] = h;
  q3[2] = kn;
  v3[0] = 0.0;
  v3[1] = dh;
  v3[2] = dk;
  const double *o = terms_->leg_terms(q3, v3, p_.foot_frame);
  const double foot_x = o[0], foot_y = o[1], com_y = o[8], vcom_y = o[9];
  for (int i = 0; i < 3; ++i) {
    s_.Jx[i] = o[2 + i];
    s_.Jy[i] = o[5 + i];
  }
  const double *Jx = s_.Jx, *Jy = s_.Jy;
  LegKin &k = kin_;
  k.height_m = -foot_y;
  k.vy_m_s = -(Jy[1] * dh + Jy[2] * dk);
  k.foot_x_m = foot_x;
  k.foot_vx_m_s = Jx[1] * dh + Jx[2] * dk;
  k.com_offset_m = com_y;
  k.com_rate_m_s = vcom_y;
  return k;
}

void ControllerCore::reset(int phase, double t_s) {
  enter(phase, t_s);
  s_.airborne = phase == FLIGHT;
  s_.tau_nm[0] = 0.0;
  s_.tau_nm[1] = 0.0;
}

void ControllerCore::enter(int phase, double t_s) {
  State &s = s_;
  if (phase == FLIGHT) s.airborne = false;
  if (phase == LIFTOFF) s.pushed = false;
  s.phase = phase;
  s.phase_start_s = t_s;
  s.min_vy_m_s = 0.0;
}

const double *ControllerCore::update(double t_s, const double q[2], const double dq[2],
                                     bool contact, const Estimate &est,
                                     const LegKin &kin_in) {
  State &s = s_;
  const Params &c = p_;
  const LegKin &kin = &kin_in == &kin_ ? kin_ : kinematics(q, dq);
  const double q0 = q[0], q1 = q[1], dq0 = dq[0], dq1 = dq[1];
  bool left = false;  // lift-off: the switches stayed open long enough for a take-off
  if (c.debounced) {
    if (contact) {
      s.open_since_s = NaN;
    } else if (!std::isfinite(s.open_since_s)) {
      s.open_since_s = t_s;
    }
    left = (s.phase == LIFTOFF && !contact &&
            t_s - s.open_since_s >= c.liftoff_open_s - 1e-9);
    contact = !est.flight;  // the estimator's debounced decision on the switches
  }
  int ph = s.phase;
  // --- transitions ---
  if (ph == FLIGHT && !contact) s.airborne = true;
  if (ph == FLIGHT && contact && (s.airborne || t_s - s.phase_start_s >= c.flight_grounded_s)) {
    on_touchdown(t_s, est);
    ph = TOUCHDOWN;
  } else if ((ph == TOUCHDOWN || ph == LIFTOFF) && (!contact || left) &&
             t_s - s.stance_start_s >= c.td_min_stance_s) {
    s.takeoff_angle_rad = q0;
    enter(FLIGHT, t_s);
    ph = FLIGHT;
  } else if (ph == TOUCHDOWN) {
    const bool compressed =
        q0 > c.td_start_angle_rad - c.start_angle_margin_rad || kin.vy_m_s >= 0.0;
    const bool settled = t_s - s.phase_start_s >= c.min_touchdown_s;
    if (settled && kin.vy_m_s > -c.td_velocity_threshold_m_s && compressed) {
      enter(LIFTOFF, t_s);
      ph = LIFTOFF;
    }
  }
  // --- torque laws ---
  double *tau = s.tau_nm;
  if (ph == IDLE || ph == SAFE) {
    tau[0] = 0.0;
    tau[1] = 0.0;
  } else if (ph == FLIGHT) {
    double th = c.flight_angle_rad;
    const double blend = c.flight_blend_s;
    const double since = t_s - s.phase_start_s;
    if (blend > 0.0 && since < blend && std::isfinite(s.takeoff_angle_rad)) {
      const double w = since / blend;
      th = (1.0 - w) * s.takeoff_angle_rad + w * th;
    }
    tau[0] = c.flight_kp_nm_rad * (th - q0) - c.flight_kd_nm_s_rad * dq0;
    tau[1] = c.flight_kp_nm_rad * (-2.0 * th - q1) - c.flight_kd_nm_s_rad * dq1;
  } else if (ph == STANDING) {
    const double th = s.stand_angle_rad;
    const double k = s.stand_k, d = s.stand_d;
    tau[0] = k * (th - q0) - d * dq0;
    tau[1] = k * (-2.0 * th - q1) - d * dq1;
    add_foot(kin);
  } else if (ph == TOUCHDOWN) {
    const double th = c.td_start_angle_rad;
    tau[0] = c.k_leg * (th - q0) - c.d_leg * dq0;
    tau[1] = c.k_leg * (-2.0 * th - q1) - c.d_leg * dq1;
    add_foot(kin);
    if (c.contact_mode) null_horizontal_force(dq0, dq1, kin);
  } else if (ph == LIFTOFF) {
    const double f = energy_shaping_force(kin, est);
    s.f_step_n = f;
    if (f <= 0.0 && s.pushed && c.contact_mode) {
      // the energy is there: retract into flight (the tick re-enters as a flight tick)
      s.takeoff_angle_rad = q0;
      enter(FLIGHT, t_s);
      return update(t_s, q, dq, contact, est, kin_);
    }
    s.pushed = s.pushed || f > 0.0;
    if (c.contact_mode) {
      contact_consistent(dq0, dq1, kin, f);
    } else {
      const double *Jy = s.Jy;
      tau[0] = -Jy[1] * f;
      tau[1] = -Jy[2] * f;
      add_foot(kin);
    }
  }
  if (c.contact_mode && ph == FLIGHT) {
    // the flight PD stays within the clutch budget, counted
    const double limit = c.torque_budget * c.tau_limit_nm;
    for (int j = 0; j < 2; ++j) {
      if (std::fabs(tau[j]) > limit) {
        tau[j] = std::copysign(limit, tau[j]);
        s.budget_clips += 1;
      }
    }
  }
  return s.tau_nm;
}

void ControllerCore::stance_maps(double dh, double dk, const LegKin &kin, bool lam_x_free,
                                 double *x0, double *x1, double *x2) {
  double *q3 = s_.q3, *v3 = s_.v3;
  q3[0] = kin.height_m;  // the hip at the leg height over the pinned foot (q3[1:] is q)
  const double vy = kin.vy_m_s;
  v3[0] = vy;
  v3[1] = dh;
  v3[2] = dk;
  const double *o = terms_->pinned_foot_terms(q3, v3, p_.foot_frame);
  double M[3][3], Jx[3], Jy[3];
  for (int i = 0; i < 3; ++i) {
    for (int j = 0; j < 3; ++j) M[i][j] = o[3 * i + j];
    Jx[i] = o[12 + i];
    Jy[i] = o[15 + i];
  }
  const double g0 = o[18], g1 = o[19];
  const double *b = p_.viscous;
  const double hh[3] = {o[9] + b[0] * vy, o[10] + b[1] * dh, o[11] + b[2] * dk};
  const double Mih[3] = {dot3(M[0], hh), dot3(M[1], hh), dot3(M[2], hh)};
  // J Mi (2x3) and Mi J^T (3x2, its transpose: Mi is symmetric)
  const double JMx[3] = {dot3(Jx, M[0]), dot3(Jx, M[1]), dot3(Jx, M[2])};
  const double JMy[3] = {dot3(Jy, M[0]), dot3(Jy, M[1]), dot3(Jy, M[2])};
  const double rx = -g0 + dot3(Jx, Mih);
  const double ry = -g1 + dot3(Jy, Mih);
  if (!lam_x_free) {
    // B tau = (rx, ry) - (J Mi J_y^T) F,  B = J Mi S^T
    const double b00 = JMx[1], b01 = JMx[2], b10 = JMy[1], b11 = JMy[2];
    const double det = b00 * b11 - b01 * b10;
    const double cx = dot3(JMx, Jy);
    const double cy = dot3(JMy, Jy);
    const double t0h = (b11 * rx - b01 * ry) / det;
    const double t0k = (-b10 * rx + b00 * ry) / det;
    const double t1h = -(b11 * cx - b01 * cy) / det;
    const double t1k = -(-b10 * cx + b00 * cy) / det;
    for (int i = 0; i < 3; ++i) {
      x0[i] = M[i][1] * t0h + M[i][2] * t0k - Mih[i];
      x1[i] = M[i][1] * t1h + M[i][2] * t1k + JMy[i];
    }
    x0[3] = t0h;
    x0[4] = t0k;
    x0[5] = 0.0;
    x1[3] = t1h;
    x1[4] = t1k;
    x1[5] = 0.0;
    return;
  }
  // lam = A^-1 ((rx, ry) - J Mi S^T tau),  A = J Mi J^T
  const double a00 = dot3(JMx, Jx);
  const double a01 = dot3(JMx, Jy);
  const double a11 = dot3(JMy, Jy);
  const double det = a00 * a11 - a01 * a01;
  const double i00 = a11 / det, i01 = -a01 / det, i11 = a00 / det;
  const double lx0 = i00 * rx + i01 * ry;
  const double ly0 = i01 * rx + i11 * ry;
  // G_lam = -A^-1 (J Mi S^T)
  const double gxh = -(i00 * JMx[1] + i01 * JMy[1]);
  const double gxk = -(i00 * JMx[2] + i01 * JMy[2]);
  const double gyh = -(i01 * JMx[1] + i11 * JMy[1]);
  const double gyk = -(i01 * JMx[2] + i11 * JMy[2]);
  for (int i = 0; i < 3; ++i) {
    x0[i] = JMx[i] * lx0 + JMy[i] * ly0 - Mih[i];
    x1[i] = M[i][1] + JMx[i] * gxh + JMy[i] * gyh;
    x2[i] = M[i][2] + JMx[i] * gxk + JMy[i] * gyk;
  }
  x0[3] = lx0;
  x0[4] = ly0;
  x1[3] = gxh;
  x1[4] = gyh;
  x2[3] = gxk;
  x2[4] = gyk;
}

void ControllerCore::null_horizontal_force(double dh, double dk, const LegKin &kin) {
  double x0[6], gh[6], gk[6];
  stance_maps(dh, dk, kin, true, x0, gh, gk);  // lam_x free
  double *tau = s_.tau_nm;
  const double limit = p_.torque_budget * p_.tau_limit_nm;
  const double i_act = p_.i_act;
  const double lam_y = x0[4] + gh[4] * tau[0] + gk[4] * tau[1];
  const double f_min = touchdown_min_force_n(kin);
  if (lam_y < f_min) {
    // keep the foot loaded (the torques whose ground reaction is (0, f_min))
    contact_consistent(dh, dk, kin, f_min);
    return;
  }
  for (int it = 0; it < 3; ++it) {
    // hip torque that nulls lam_x for the current knee torque
    if (std::fabs(gh[3]) > 1e-9) tau[0] = -(x0[3] + gk[3] * tau[1]) / gh[3];
    // knee budget: |tau_k - I a_k(tau)| <= limit  (a_k affine in tau)
    const double ak = x0[2] + gh[2] * tau[0] + gk[2] * tau[1];
    const double out = tau[1] - i_act * ak;
    if (std::fabs(out) <= limit) break;
    tau[1] -= (std::fabs(out) - limit) * std::copysign(1.0, out) /
              py_max(1.0 - i_act * gk[2], 1e-3);
  }
}

double ControllerCore::touchdown_min_force_n(const LegKin &kin) const {
  const Params &c = p_;
  const double mg = c.m_tot * c.g;
  double f = c.min_stance_force_fraction * mg;
  if (c.td_brake && kin.vy_m_s < 0.0 && !c.tramp_enabled) {
    const double d = py_max(kin.height_m - c.y_start_m, c.min_stroke_m);
    f = py_max(f, mg + c.m_tot * py_square(kin.vy_m_s) / (2.0 * d));
  }
  return f;
}

void ControllerCore::contact_consistent(double dh, double dk, const LegKin &kin, double f_up) {
  double x0[6], x1[6];
  stance_maps(dh, dk, kin, false, x0, x1, nullptr);  // lam = (0, F)
  const double limit = p_.torque_budget * p_.tau_limit_nm;
  const double i_act = p_.i_act;
  const double t0h = x0[3], t1h = x1[3], t0k = x0[4], t1k = x1[4];
  const double a0h = x0[1], a1h = x1[1], a0k = x0[2], a1k = x1[2];
  double f = f_up;
  if (!(within_budget(f, t0h, t1h, a0h, a1h, i_act, limit) &&
        within_budget(f, t0k, t1k, a0k, a1k, i_act, limit))) {
    double lo = 0.0, hi = f;
    for (int it = 0; it < 14; ++it) {  // 0.006 % of f_up
      const double mid = 0.5 * (lo + hi);
      if (within_budget(mid, t0h, t1h, a0h, a1h, i_act, limit) &&
          within_budget(mid, t0k, t1k, a0k, a1k, i_act, limit)) {
        lo = mid;
      } else {
        hi = mid;
      }
    }
    f = lo;
  }
  s_.f_step_n = f;
  s_.tau_nm[0] = x0[3] + f * x1[3];
  s_.tau_nm[1] = x0[4] + f * x1[4];
}

void ControllerCore::add_foot(const LegKin &kin) {
  const double fx = p_.k_foot * (p_.foot_offset_m - kin.foot_x_m) - p_.d_foot * kin.foot_vx_m_s;
  s_.tau_nm[0] += s_.Jx[1] * fx;
  s_.tau_nm[1] += s_.Jx[2] * fx;
}

double ControllerCore::current_height_m(const LegKin &kin, const Estimate &est) const {
  const Params &c = p_;
  if (!c.tramp_enabled) return est.y_m;
  const double peak = std::isfinite(s_.last_apex_m) ? s_.last_apex_m : s_.target_m;
  const double mg = c.m_tot * c.g;
  const double k = c.tramp_stiffness_n_m;
  const double disc = 1.0 - 2.0 * k * (c.tramp_height_m + kin.height_m - peak) / mg;
  const double x = mg / k * (1.0 + std::sqrt(py_max(disc, 0.0)));
  return c.tramp_height_m + kin.height_m - x;
}

double ControllerCore::energy_shaping_force(const LegKin &kin, const Estimate &est) {
  State &s = s_;
  const Params &c = p_;
  const double mg = c.m_tot * c.g;
  const double y = current_height_m(kin, est);
  const double e_cur = s.e_mult * (mg * y + 0.5 * c.m_tot * py_square(est.dy_m_s));
  const double e_des = mg * s.target_m;
  const double e_prev = std::isfinite(s.last_apex_m) ? mg * s.last_apex_m : e_des;
  s.k_rel = py_min(py_max(e_des / e_prev, c.lo_k_rel_min), c.lo_k_rel_max);
  const double dy = c.y_liftoff_m - kin.height_m;
  if (dy <= 0.0) return 0.0;  // the leg reached its lift-off length: let it fly
  const double f = s.k_rel * (e_des - e_cur) / py_max(dy, c.min_stroke_m);
  return py_min(py_max(f, 0.0), c.lo_max_force_n);
}

void ControllerCore::on_touchdown(double t_s, const Estimate &est) {
  State &s = s_;
  const Params &c = p_;
  if (s.airborne && std::isfinite(est.last_apex_m) && t_s - s.phase_start_s >= c.min_flight_s) {
    if (c.lo_adapt_e_mult && std::isfinite(s.last_apex_m)) {
      // integral correction of E_mult on the apex error
      const double err = (s.target_m - est.last_apex_m) / s.target_m;
      s.e_mult = py_min(py_max(s.e_mult * (1.0 - c.lo_adapt_gain * err), 0.2), 3.0);
    }
    s.last_apex_m = est.last_apex_m;
    s.apex_count += 1;
  }
  s.stance_start_s = t_s;
  enter(TOUCHDOWN, t_s);
}

// --- the Python side: parameters, state round-trip, binding ---------------------------------

namespace {

double f64(nb::handle obj, const char *name) { return nb::cast<double>(obj.attr(name)); }

// Python's truth value of `h` (what `not h` / `if h` read: a numpy bool too).
bool truth(nb::handle h) {
  const int r = PyObject_IsTrue(h.ptr());
  if (r < 0) throw nb::python_error();
  return r != 0;
}
bool flag(nb::handle obj, const char *name) { return truth(obj.attr(name)); }

// n floats from a numpy vector or a sequence (`what` names it in the error).
void read_doubles(nb::handle h, double *out, std::size_t n, const char *what) {
  if (nb::len(h) != n)
    throw nb::value_error((std::string("ControllerCore: ") + what + " must have " +
                           std::to_string(n) + " elements")
                              .c_str());
  for (std::size_t i = 0; i < n; ++i) out[i] = nb::cast<double>(h[i]);
}

// The same into a writable float64 numpy vector, in place (views of it stay valid).
void write_doubles(nb::handle h, const double *x, std::size_t n, const char *what) {
  nb::ndarray<double, nb::ndim<1>, nb::device::cpu> a;
  if (!nb::try_cast(h, a) || a.shape(0) != n)
    throw nb::type_error((std::string("ControllerCore: ") + what +
                          " must be a writable float64 vector of " + std::to_string(n))
                             .c_str());
  auto v = a.view();
  for (std::size_t i = 0; i < n; ++i) v(i) = x[i];
}

nb::list list3(const double *x) {
  nb::list l;
  for (int i = 0; i < 3; ++i) l.append(x[i]);
  return l;
}

// q or dq (2 floats) from a numpy vector: the buffer protocol's fast path, else a sequence.
void read2(nb::handle h, double out[2], const char *what) {
  Py_buffer b;
  if (PyObject_GetBuffer(h.ptr(), &b, PyBUF_RECORDS_RO) == 0) {
    const char *f = b.format ? b.format : "";
    if (*f == '<' || *f == '=' || *f == '@') ++f;
    const bool ok = b.ndim == 1 && b.shape[0] == 2 && b.itemsize == 8 && f[0] == 'd' &&
                    f[1] == '\0';
    if (ok) {
      const char *p = static_cast<const char *>(b.buf);
      out[0] = *reinterpret_cast<const double *>(p);
      out[1] = *reinterpret_cast<const double *>(p + b.strides[0]);
    }
    PyBuffer_Release(&b);
    if (ok) return;
  } else {
    PyErr_Clear();
  }
  read_doubles(h, out, 2, what);
}

nb::tuple kin_tuple(const LegKin &k) {
  return nb::make_tuple(k.height_m, k.vy_m_s, k.foot_x_m, k.foot_vx_m_s, k.com_offset_m,
                        k.com_rate_m_s);
}

int checked_phase(int phase) {
  if (phase < ControllerCore::IDLE || phase > ControllerCore::SAFE)
    throw nb::value_error(
        ("ControllerCore: phase " + std::to_string(phase) + " is not a Phase (0..5)").c_str());
  return phase;
}

const char *const KIN_FIELDS[6] = {"height_m",    "vy_m_s",       "foot_x_m",
                                   "foot_vx_m_s", "com_offset_m", "com_rate_m_s"};

double *kin_field(LegKin &k, int i) {
  double *f[6] = {&k.height_m,    &k.vy_m_s,       &k.foot_x_m,
                  &k.foot_vx_m_s, &k.com_offset_m, &k.com_rate_m_s};
  return f[i];
}

using Tau = nb::ndarray<nb::numpy, double, nb::shape<2>, nb::c_contig>;
using Col = nb::ndarray<const double, nb::ndim<1>, nb::c_contig, nb::device::cpu>;
using Rows2 = nb::ndarray<const double, nb::shape<-1, 2>, nb::c_contig, nb::device::cpu>;
using Rows4 = nb::ndarray<const double, nb::shape<-1, 4>, nb::c_contig, nb::device::cpu>;
using Torques = nb::ndarray<nb::numpy, double, nb::shape<-1, 2>, nb::c_contig>;

// ControllerCore.run: a whole stream of ticks in C++ (kinematics, then update with them, as the
// runtime calls them), for benchmarks and fast replays; returns the torques (n x 2).
Torques run_stream(ControllerCore &c, const Col &t, const Rows2 &q, const Rows2 &dq,
                   const Col &contact, const Rows4 &est) {
  const std::size_t n = t.shape(0);
  if (q.shape(0) != n || dq.shape(0) != n || contact.shape(0) != n || est.shape(0) != n)
    throw nb::value_error("ControllerCore.run: t_s, q, dq, contact and est need one row a tick");
  double *tau = new double[2 * n];
  nb::capsule owner(tau, [](void *p) noexcept { delete[] static_cast<double *>(p); });
  const double *T = t.data(), *Q = q.data(), *V = dq.data(), *C = contact.data();
  const double *E = est.data();
  Estimate e;
  for (std::size_t i = 0; i < n; ++i) {
    const double *row = E + 4 * i;
    e.y_m = row[0];
    e.dy_m_s = row[1];
    e.last_apex_m = row[2];
    e.flight = row[3] != 0.0;
    const LegKin &kin = c.kinematics(Q + 2 * i, V + 2 * i);
    const double *out = c.update(T[i], Q + 2 * i, V + 2 * i, C[i] != 0.0, e, kin);
    tau[2 * i] = out[0];
    tau[2 * i + 1] = out[1];
  }
  return Torques(tau, {n, 2}, owner);
}

}  // namespace

ControllerCore::Params controller_params(nb::handle ctl) {
  ControllerCore::Params p;
  nb::object c = ctl.attr("config");
  nb::object fl = c.attr("flight"), td = c.attr("touchdown"), lo = c.attr("liftoff");
  nb::object tr = c.attr("trampoline");
  p.flight_kp_nm_rad = f64(fl, "kp_nm_rad");
  p.flight_kd_nm_s_rad = f64(fl, "kd_nm_s_rad");
  p.flight_angle_rad = f64(fl, "angle_rad");
  p.flight_blend_s = f64(fl, "blend_s");
  p.td_start_angle_rad = f64(td, "start_angle_rad");
  p.td_velocity_threshold_m_s = f64(td, "velocity_threshold_m_s");
  p.td_min_stance_s = f64(td, "min_stance_s");
  p.td_brake = flag(td, "brake");
  p.foot_offset_m = f64(c.attr("foot"), "offset_m");
  p.lo_k_rel_min = f64(lo, "k_rel_min");
  p.lo_k_rel_max = f64(lo, "k_rel_max");
  p.lo_max_force_n = f64(lo, "max_force_n");
  p.lo_adapt_gain = f64(lo, "adapt_gain");
  p.lo_adapt_e_mult = flag(lo, "adapt_e_mult");
  p.tramp_enabled = flag(tr, "enabled");
  p.tramp_stiffness_n_m = f64(tr, "stiffness_n_m");
  p.tramp_height_m = f64(tr, "height_m");
  // as the Python compares them: anything but "contact" runs the thesis's laws, anything but
  // "debounced" the raw switches (the config's own validation allows only the two values)
  p.contact_mode = nb::cast<std::string>(c.attr("stance_force_mode")) == "contact";
  p.debounced = nb::cast<std::string>(c.attr("contact").attr("mode")) == "debounced";
  p.m_tot = f64(ctl, "m_tot");
  p.g = f64(ctl, "g");
  p.k_leg = f64(ctl, "k_leg");
  p.d_leg = f64(ctl, "d_leg");
  p.k_foot = f64(ctl, "k_foot");
  p.d_foot = f64(ctl, "d_foot");
  p.y_liftoff_m = f64(ctl, "y_liftoff_m");
  p.y_start_m = f64(ctl, "y_start_m");
  p.tau_limit_nm = f64(ctl, "tau_limit_nm");
  p.i_act = f64(ctl, "i_act");
  read_doubles(ctl.attr("viscous"), p.viscous, 3, "controller.viscous");
  p.foot_frame = nb::cast<std::size_t>(ctl.attr("model").attr("foot_frame"));
  // the module's constants, from the module the controller's class comes from
  nb::object mod =
      nb::module_::import_("sys").attr("modules")[ctl.attr("__class__").attr("__module__")];
  p.start_angle_margin_rad = f64(mod, "START_ANGLE_MARGIN_RAD");
  p.min_stance_force_fraction = f64(mod, "MIN_STANCE_FORCE_FRACTION");
  p.min_touchdown_s = f64(mod, "MIN_TOUCHDOWN_S");
  p.min_flight_s = f64(mod, "MIN_FLIGHT_S");
  p.flight_grounded_s = f64(mod, "FLIGHT_GROUNDED_S");
  p.torque_budget = f64(mod, "TORQUE_BUDGET");
  p.liftoff_open_s = f64(mod, "LIFTOFF_OPEN_S");
  p.min_stroke_m = f64(mod, "MIN_STROKE_M");
  return p;
}

void load_controller(ControllerCore &core, nb::handle ctl) {
  ControllerCore::State &s = core.state();
  nb::object st = ctl.attr("state");
  s.phase = checked_phase(nb::cast<int>(st.attr("phase")));
  s.phase_start_s = f64(st, "phase_start_s");
  s.stance_start_s = f64(st, "stance_start_s");
  s.takeoff_angle_rad = f64(st, "takeoff_angle_rad");
  s.airborne = flag(st, "airborne");
  s.stand_angle_rad = f64(st, "stand_angle_rad");
  s.stand_k = f64(st, "stand_k");
  s.stand_d = f64(st, "stand_d");
  s.pushed = flag(st, "pushed");
  s.min_vy_m_s = f64(st, "min_vy_m_s");
  s.k_rel = f64(st, "k_rel");
  s.e_mult = f64(st, "e_mult");
  s.target_m = f64(st, "target_m");
  s.last_apex_m = f64(st, "last_apex_m");
  s.apex_count = nb::cast<std::int64_t>(st.attr("apex_count"));
  s.f_step_n = f64(st, "f_step_n");
  s.budget_clips = nb::cast<std::int64_t>(st.attr("budget_clips"));
  s.open_since_s = f64(st, "open_since_s");
  read_doubles(st.attr("tau_nm"), s.tau_nm, 2, "state.tau_nm");
  read_doubles(ctl.attr("_q3"), s.q3, 3, "controller._q3");
  read_doubles(ctl.attr("_v3"), s.v3, 3, "controller._v3");
  read_doubles(ctl.attr("_Jx"), s.Jx, 3, "controller._Jx");
  read_doubles(ctl.attr("_Jy"), s.Jy, 3, "controller._Jy");
  nb::object kin = ctl.attr("kin");
  for (int i = 0; i < 6; ++i) *kin_field(core.kin(), i) = f64(kin, KIN_FIELDS[i]);
}

void store_controller(const ControllerCore &core, nb::handle ctl) {
  const ControllerCore::State &s = core.state();
  nb::object st = ctl.attr("state");
  // the phase as the state holds it (controller.py's Phase): the class of its current value
  nb::object phase = st.attr("phase");
  nb::handle phase_cls(reinterpret_cast<PyObject *>(Py_TYPE(phase.ptr())));
  st.attr("phase") = phase_cls(s.phase);
  st.attr("phase_start_s") = s.phase_start_s;
  st.attr("stance_start_s") = s.stance_start_s;
  st.attr("takeoff_angle_rad") = s.takeoff_angle_rad;
  st.attr("airborne") = s.airborne;
  st.attr("stand_angle_rad") = s.stand_angle_rad;
  st.attr("stand_k") = s.stand_k;
  st.attr("stand_d") = s.stand_d;
  st.attr("pushed") = s.pushed;
  st.attr("min_vy_m_s") = s.min_vy_m_s;
  st.attr("k_rel") = s.k_rel;
  st.attr("e_mult") = s.e_mult;
  st.attr("target_m") = s.target_m;
  st.attr("last_apex_m") = s.last_apex_m;
  st.attr("apex_count") = s.apex_count;
  st.attr("f_step_n") = s.f_step_n;
  st.attr("budget_clips") = s.budget_clips;
  st.attr("open_since_s") = s.open_since_s;
  write_doubles(st.attr("tau_nm"), s.tau_nm, 2, "state.tau_nm");  // the controller's view
  write_doubles(ctl.attr("_q3"), s.q3, 3, "controller._q3");
  write_doubles(ctl.attr("_v3"), s.v3, 3, "controller._v3");
  ctl.attr("_Jx") = list3(s.Jx);
  ctl.attr("_Jy") = list3(s.Jy);
  nb::object kin = ctl.attr("kin");
  LegKin k = core.kin();
  for (int i = 0; i < 6; ++i) kin.attr(KIN_FIELDS[i]) = *kin_field(k, i);
}

void bind_controller(nb::module_ &m) {
  nb::class_<ControllerCore>(
      m, "ControllerCore",
      "hopper_rt.control.controller.Controller in C++ (the compiled tick's controller).\n\n"
      "ControllerCore(controller, terms): the controller's parameters and state; `terms` is\n"
      "its model's compiled terms (controller.model._core). load/store move the state\n"
      "(ControllerState, _q3, _v3, _Jx, _Jy, kin) between the two.")
      .def(
          "__init__",
          [](ControllerCore *self, nb::handle ctl, nb::handle terms) {
            if (terms.is_none() || !nb::isinstance<Terms>(terms))
              throw nb::type_error("ControllerCore: terms must be the model's compiled terms "
                                   "(a ModelCore: controller.model._core), not None");
            if (!ctl.attr("model").attr("_core").is(terms))
              throw nb::value_error("ControllerCore: terms are not the controller's model's "
                                    "(controller.model._core)");
            new (self) ControllerCore(controller_params(ctl), nb::cast<Terms &>(terms));
            load_controller(*self, ctl);
          },
          nb::arg("controller"), nb::arg("terms").none(), nb::keep_alive<1, 3>())
      .def("load", [](ControllerCore &c, nb::handle ctl) { load_controller(c, ctl); },
           nb::arg("controller"), "The controller's state into the core (Python -> C++).")
      .def("store", [](const ControllerCore &c, nb::handle ctl) { store_controller(c, ctl); },
           nb::arg("controller"), "The core's state into the controller (C++ -> Python).")
      .def(
          "kinematics",
          [](ControllerCore &c, nb::handle q, nb::handle dq) {
            double qq[2], vv[2];
            read2(q, qq, "q");
            read2(dq, vv, "dq");
            return kin_tuple(c.kinematics(qq, vv));
          },
          nb::arg("q"), nb::arg("dq"),
          "Controller.kinematics: (height_m, vy_m_s, foot_x_m, foot_vx_m_s, com_offset_m, "
          "com_rate_m_s).")
      .def_prop_ro(
          "kin", [](const ControllerCore &c) { return kin_tuple(c.kin()); },
          "The last kinematics, as kinematics() returns them.")
      .def(
          "update",
          [](nb::handle self, double t_s, nb::handle q, nb::handle dq, nb::handle contact,
             nb::handle est, bool own_kin) {
            ControllerCore &c = nb::cast<ControllerCore &>(self);
            double qq[2], vv[2];
            read2(q, qq, "q");
            read2(dq, vv, "dq");
            const Estimate e = estimate_from(est);
            LegKin other;  // not the core's: update recomputes the kinematics
            c.update(t_s, qq, vv, truth(contact), e, own_kin ? c.kin() : other);
            return Tau(c.state().tau_nm, {2}, self);
          },
          nb::arg("t_s"), nb::arg("q"), nb::arg("dq"), nb::arg("contact"), nb::arg("est"),
          nb::arg("own_kin") = false,
          "Controller.update with a HeightEstimate; own_kin: use this tick's kinematics()\n"
          "(the runtime's call, Python's kin=self.kin), else compute them (kin=None).\n"
          "Returns the torque [N m] (a view of the core's state).")
      .def("run", &run_stream, nb::arg("t_s"), nb::arg("q"), nb::arg("dq"), nb::arg("contact"),
           nb::arg("est"),
           "A stream of ticks in C++ (each: kinematics, then update with them): t_s (n),\n"
           "q, dq (n x 2), contact (n; nonzero: closed), est (n x 4: y_m, dy_m_s,\n"
           "last_apex_m, flight). Returns the torques (n x 2) [N m].")
      .def("force_safe", &ControllerCore::force_safe, nb::arg("t_s"))
      .def(
          "reset",
          [](ControllerCore &c, int phase, double t_s) { c.reset(checked_phase(phase), t_s); },
          nb::arg("phase"), nb::arg("t_s") = 0.0)
      .def_prop_ro("phase", &ControllerCore::phase)
      .def_prop_rw("target_m", &ControllerCore::target_m, &ControllerCore::set_target_m)
      .def_prop_ro(
          "tau",
          [](nb::handle self) {
            return Tau(nb::cast<ControllerCore &>(self).state().tau_nm, {2}, self);
          },
          nb::rv_policy::reference_internal);
}

}  // namespace hopper_tick
