// The log's CSV rows in C++: the same text as hopper_rt/logs/store.py::_write_csv_rows's Python
// path (each value as Python's repr() writes a float, "," between values, "\n" after each row),
// written ~30x faster.
//
// The log writer process formats every row of log.csv; in Python that was ~35 us a row of 28
// columns, slower than a replay produces them, so a replay waited on its own CSV. repr() writes
// the shortest digits that read back as the same double; std::to_chars (scientific, no
// precision) gives the same digits (both choose the nearest of the shortest, ties to even), and
// put() lays them out as repr does: positional for decimal exponents -4 <= e < 16 with at least
// one digit after the point ("100000.0", "0.0001"), otherwise "1e-05", "1.5e+16"; "nan", "inf",
// "-inf", "-0.0". tests/test_runtime.py compares both paths on values chosen to hit every
// branch and on random doubles of every magnitude.

#include "_tick.hpp"

#include <nanobind/nanobind.h>
#include <nanobind/ndarray.h>
#include <nanobind/stl/string.h>

#include <charconv>
#include <cmath>
#include <cstring>
#include <string>

namespace nb = nanobind;

namespace hopper_tick {

namespace {

using Table = nb::ndarray<const double, nb::ndim<2>, nb::device::cpu>;

// One value as Python's repr(float) writes it.
char *put(char *p, double x) {
  if (std::isnan(x)) {
    std::memcpy(p, "nan", 3);
    return p + 3;
  }
  if (std::isinf(x)) {
    if (x < 0) *p++ = '-';
    std::memcpy(p, "inf", 3);
    return p + 3;
  }
  // whole numbers below 1e15 (phase, flags, codes, sequence numbers, zeros): "-12.0"
  if (std::fabs(x) < 1e15 && x == std::trunc(x)) {
    if (std::signbit(x)) *p++ = '-';
    p = std::to_chars(p, p + 16, static_cast<long long>(std::fabs(x))).ptr;
    *p++ = '.';
    *p++ = '0';
    return p;
  }
  // the shortest round-trip digits, as "[-]d[.ddd]e[+-]XX"
  char sci[32];
  *std::to_chars(sci, sci + sizeof sci - 1, x, std::chars_format::scientific).ptr = '\0';
  const char *c = sci;
  if (*c == '-') {
    *p++ = '-';
    ++c;
  }
  char digits[20];
  int n = 0;
  for (; *c != 'e'; ++c)
    if (*c != '.') digits[n++] = *c;
  ++c;  // the exponent: a sign, then two or three digits (std::atoi took 3/4 of the time)
  const bool negative = *c++ == '-';
  int exp10 = 0;  // x = d.ddd * 10^exp10
  for (; *c; ++c) exp10 = 10 * exp10 + (*c - '0');
  if (negative) exp10 = -exp10;
  if (exp10 < -4 || exp10 >= 16) {  // repr's exponent form: 1e-05, 1.25e+16
    *p++ = digits[0];
    if (n > 1) {
      *p++ = '.';
      std::memcpy(p, digits + 1, n - 1);
      p += n - 1;
    }
    *p++ = 'e';
    *p++ = exp10 < 0 ? '-' : '+';
    const int e = exp10 < 0 ? -exp10 : exp10;
    if (e >= 100) *p++ = static_cast<char>('0' + e / 100);
    *p++ = static_cast<char>('0' + (e / 10) % 10);
    *p++ = static_cast<char>('0' + e % 10);
    return p;
  }
  const int point = exp10 + 1;  // digits before the decimal point
  if (point <= 0) {  // 0.000ddd
    *p++ = '0';
    *p++ = '.';
    std::memset(p, '0', -point);
    p += -point;
    std::memcpy(p, digits, n);
    return p + n;
  }
  if (point >= n) {  // ddd000.0
    std::memcpy(p, digits, n);
    p += n;
    std::memset(p, '0', point - n);
    p += point - n;
    *p++ = '.';
    *p++ = '0';
    return p;
  }
  std::memcpy(p, digits, point);  // dd.ddd
  p += point;
  *p++ = '.';
  std::memcpy(p, digits + point, n - point);
  return p + n - point;
}

// The rows of a 2-D float64 array as CSV text ("," between values, "\n" after each row).
nb::str csv_rows(Table data) {
  const std::size_t n = data.shape(0), m = data.shape(1);
  const std::int64_t s0 = data.stride(0), s1 = data.stride(1);  // in elements
  const double *base = data.data();
  constexpr std::size_t WIDEST = 26;  // "-2.2250738585072014e-308" (24), "-1234567890123456.0"
  std::string out;
  out.resize(n * (m * WIDEST + 1) + 1);
  char *p = out.data();
  for (std::size_t i = 0; i < n; ++i) {
    const double *row = base + static_cast<std::int64_t>(i) * s0;
    for (std::size_t j = 0; j < m; ++j) {
      if (j) *p++ = ',';
      p = put(p, row[static_cast<std::int64_t>(j) * s1]);
    }
    *p++ = '\n';
  }
  return nb::str(out.data(), static_cast<std::size_t>(p - out.data()));
}

}  // namespace

void bind_logformat(nb::module_ &m) {
  m.def("csv_rows", &csv_rows, nb::arg("data"),
        "The rows of a 2-D float64 array as CSV text: each value as repr(float) writes it, "
        "',' between values, a newline after each row.");
}

}  // namespace hopper_tick
