// What the compiled tick's bindings share at the Python boundary (not on the per-tick path):
// reading two floats from a Python object, and a HeightEstimate in and out.

#pragma once

#include "_tick.hpp"

#include <nanobind/nanobind.h>

namespace hopper_tick {

// Two floats from a Python object: a float64 numpy vector through the buffer protocol, anything
// else indexable by its items' float().
inline void read2(nanobind::handle h, double out[2]) {
  namespace nb = nanobind;
  Py_buffer b;
  if (PyObject_GetBuffer(h.ptr(), &b, PyBUF_RECORDS_RO) == 0) {
    const char *f = b.format ? b.format : "";
    if (*f == '<' || *f == '=' || *f == '@') ++f;
    if (b.ndim == 1 && b.shape[0] >= 2 && b.itemsize == 8 && f[0] == 'd' && f[1] == '\0') {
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
  out[0] = nb::cast<double>(nb::float_(h[0]));
  out[1] = nb::cast<double>(nb::float_(h[1]));
}

// hopper_rt.control.estimator.HeightEstimate -> Estimate
inline Estimate estimate_from(nanobind::handle e) {
  namespace nb = nanobind;
  Estimate r;
  r.y_m = nb::cast<double>(e.attr("y_m"));
  r.dy_m_s = nb::cast<double>(e.attr("dy_m_s"));
  r.var_y = nb::cast<double>(e.attr("var_y"));
  r.last_apex_m = nb::cast<double>(e.attr("last_apex_m"));
  r.flight = nb::cast<bool>(e.attr("flight"));
  r.var_dy = nb::cast<double>(e.attr("var_dy"));
  r.rail_friction_n_s_m = nb::cast<double>(e.attr("rail_friction_n_s_m"));
  return r;
}

// Estimate -> the fields of a hopper_rt.control.estimator.HeightEstimate
inline void estimate_into(const Estimate &est, nanobind::handle e) {
  e.attr("y_m") = est.y_m;
  e.attr("dy_m_s") = est.dy_m_s;
  e.attr("var_y") = est.var_y;
  e.attr("last_apex_m") = est.last_apex_m;
  e.attr("flight") = est.flight;
  e.attr("var_dy") = est.var_dy;
  e.attr("rail_friction_n_s_m") = est.rail_friction_n_s_m;
}

}  // namespace hopper_tick
