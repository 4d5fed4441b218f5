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

// One value as Python's repr(float) writes it (up to 31 chars of slack past it are used).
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
  // the shortest round-trip digits, written here as "[-]d[.ddd]e[+-]XX[X]"
  char *const end = std::to_chars(p, p + 32, x, std::chars_format::scientific).ptr;
  const bool three = end[-5] == 'e';  // a three-digit exponent (the shortest text has 5 chars)
  const char *ex = three ? end - 5 : end - 4;
  int exp10 = three ? (ex[2] - '0') * 100 + (ex[3] - '0') * 10 + (ex[4] - '0')
                    : (ex[2] - '0') * 10 + (ex[3] - '0');
  if (ex[1] == '-') exp10 = -exp10;
  if (exp10 < -4 || exp10 >= 16) return end;  // repr's exponent form is to_chars's text
  // positional: the n digits without their point, moved into place
  char *const m = p + (*p == '-');
  const int n = ex - m == 1 ? 1 : static_cast<int>(ex - m) - 1;
  char digits[24];
  digits[0] = m[0];
  std::memcpy(digits + 1, m + 2, 16);  // fixed sizes: past the digits is harmless slack
  const int point = exp10 + 1;  // digits before the decimal point
  char *o = m;
  if (point <= 0) {  // 0.000ddd
    *o++ = '0';
    *o++ = '.';
    for (int k = point; k < 0; ++k) *o++ = '0';
    std::memcpy(o, digits, 24);
    return o + n;
  }
  std::memcpy(o, digits, 24);
  if (point >= n) {  // ddd000.0
    o += n;
    for (int k = n; k < point; ++k) *o++ = '0';
    *o++ = '.';
    *o++ = '0';
    return o;
  }
  std::memmove(o + point + 1, o + point, 24 - point);  // dd.ddd
  o[point] = '.';
  return o + n + 1;
}

// The rows of a 2-D float64 array as CSV text ("," between values, "\n" after each row).
nb::str csv_rows(Table data) {
  const std::size_t n = data.shape(0), m = data.shape(1);
  const std::int64_t s0 = data.stride(0), s1 = data.stride(1);  // in elements
  const double *base = data.data();
  constexpr std::size_t WIDEST = 26;  // "-2.2250738585072014e-308" (24), "-1234567890123456.0"
  std::string out;
  out.resize(n * (m * WIDEST + 1) + 64);  // put() uses slack past its text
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
