// The compiled tick's estimator: hopper_rt.control.kalman.KalmanHeightEstimator (filterpy's
// ExtendedKalmanFilter with _RailEKF.predict_x) and hopper_rt.control.contact.ContactDebounce,
// in C++ for the fused tick.
//
// The Python classes are the reference (and the fallback): each step here is the Python
// expression it mirrors, in the same order of operations (the build has no fused multiply-add).
// The scalar steps (the debounce, the prediction of the state, the estimate's bookkeeping) are
// therefore bit-equal; the matrix products and the inverse are plain loops here, while numpy
// runs the products through OpenBLAS kernels (fused multiply-adds, another summation order,
// chosen by the CPU at run time) and filterpy inverts with scipy.linalg.inv (Cholesky or LU
// by the matrix's exact symmetry), so the covariance, the gain and everything they feed agree
// to rounding, not bit for bit: one tick from the same state to 1e-12 relative (times the
// innovation covariance's condition number), a whole run to 1e-9 (tests/test_tick_estimator.py).
//
// The per-tick functions (update, reset) allocate nothing, raise nothing and touch no Python
// object; the Python binding (_tick_estimator.cpp) copies the parameters and the state in and
// out (load / store) for the fused tick and the equality tests.
//
// Units: SI (m, m/s, s, 1/s); x = (centre-of-mass height, its vertical velocity, b_rail / m).

#pragma once

#include "_tick.hpp"

#include <cmath>
#include <limits>

namespace hopper_tick {

// hopper_rt.control.contact.ContactDebounce
class ContactCore {
 public:
  static constexpr double Inf = std::numeric_limits<double>::infinity();
  // ContactGains (mode "raw" -> raw)
  bool raw = false;
  double open_s = 0.03;
  double blank_s = 0.05;
  // state
  bool stance = true;
  bool touching = true;
  double last_closed_s = 0.0;
  double takeoff_s = -Inf;

  // ContactDebounce.reset
  void reset(bool contact, double t_s = 0.0) {
    stance = touching = contact;
    last_closed_s = t_s;
    takeoff_s = -Inf;
  }

  // ContactDebounce.update: one sample of the switches at t_s [s]; returns the stance flag.
  bool update(double t_s, bool closed) {
    touching = closed;
    if (raw) {
      if (stance && !closed) takeoff_s = t_s;
      stance = closed;
    } else if (stance) {
      if (!closed && t_s - last_closed_s >= open_s) {
        stance = false;
        takeoff_s = last_closed_s;
      }
    } else if (closed && t_s - takeoff_s >= blank_s) {
      stance = true;
    }
    if (closed) last_closed_s = t_s;
    return stance;
  }
};

// What the fused tick asks of an estimator (KalmanCore, BallisticCore).
class EstimatorPart {
 public:
  virtual ~EstimatorPart() = default;
  virtual const Estimate &update(double t_s, bool closed, const LegKin &kin) = 0;
  // Where the last update stopped because the Python estimator raises there: 0 it did not,
  // 1 ValueError (a non-finite innovation covariance), 2 numpy.linalg.LinAlgError (a
  // singular one); KalmanCore's `error`.
  virtual int failure() const { return 0; }
};

// hopper_rt.control.estimator.BallisticEstimator: kinematics in stance, free fall in flight.
class BallisticCore : public EstimatorPart {
 public:
  static constexpr double Inf = std::numeric_limits<double>::infinity();
  // parameters
  double g = 9.81;
  double ground = 0.0;  // ground_height_m
  // state (the Python estimator's attributes of the same names, without the underscore)
  ContactCore contact;
  double t0 = 0.0, y0 = 0.0, v0 = 0.0;
  double peak = -Inf;
  bool flight = false;
  Estimate est;

  // BallisticEstimator.reset
  void reset(double y_m, bool in_contact) {
    est.y_m = y_m;
    est.dy_m_s = 0.0;
    est.var_y = 0.0;
    est.last_apex_m = NaN;
    est.flight = !in_contact;
    flight = !in_contact;
    contact.reset(in_contact);
    y0 = y_m;
    v0 = 0.0;
    t0 = 0.0;
    peak = y_m;
  }

  // BallisticEstimator.update
  const Estimate &update(double t_s, bool closed, const LegKin &kin) override {
    const bool stance = contact.update(t_s, closed);
    if (stance) {
      if (flight) {  // touchdown: close the flight
        const double t_apex = v0 / g;
        if (0.0 < t_apex && t_apex < t_s - t0)  // the flight passed its apex
          est.last_apex_m = y0 + std::pow(v0, 2.0) / (2.0 * g);
        else
          est.last_apex_m = peak;
      }
      flight = false;
    } else if (!flight) {  // lift-off (from the last closed sample)
      flight = true;
      peak = -Inf;
    }
    if (stance && closed) {
      est.y_m = ground + kin.height_m;
      est.dy_m_s = kin.vy_m_s;
      y0 = est.y_m;
      v0 = est.dy_m_s;
      t0 = t_s;
    } else {
      const double dt = t_s - t0;
      est.y_m = y0 + v0 * dt - 0.5 * g * dt * dt;
      est.dy_m_s = v0 - g * dt;
      if (flight && est.y_m > peak) peak = est.y_m;
    }
    est.flight = flight;
    return est;
  }
};

// hopper_rt.control.kalman.KalmanHeightEstimator (its filter: _RailEKF)
class KalmanCore : public EstimatorPart {
 public:
  static constexpr double Inf = std::numeric_limits<double>::infinity();
  // --- parameters (KalmanHeightEstimator's, copied once) ----------------------------------------
  double period_s = 1e-3;
  double g = 9.81;           // _RailEKF.g [m/s^2]
  double mass_kg = 1.0;
  double beta0 = 0.0;        // initial b_rail / m [1/s]
  double var_beta0 = 0.0;    // its variance, sigma_beta0 ** 2 (as Python computes it) [1/s^2]
  double R[2][2] = {{0.0, 0.0}, {0.0, 0.0}};  // measurement noise (height, velocity)

  // --- state ------------------------------------------------------------------------------------
  // the filter (filterpy's attributes of the same names)
  double x[3] = {0.0, 0.0, 0.0};
  double P[3][3] = {};
  double F[3][3] = {{1, 0, 0}, {0, 1, 0}, {0, 0, 1}};
  double Q[3][3] = {{1, 0, 0}, {0, 1, 0}, {0, 0, 1}};
  double x_prior[3] = {0.0, 0.0, 0.0};  // after the last prediction
  double P_prior[3][3] = {};
  double dt = 1e-3;
  double cdot = 0.0;
  bool flight = false;
  bool ballistic = false;
  // the estimator's
  bool has_t = false;  // KalmanHeightEstimator._t is not None
  double t = 0.0;      // ._t [s]
  double peak = 0.0;   // ._peak [m]
  double c0 = 0.0;     // ._c0 [m]
  ContactCore contact;
  Estimate est;
  // Where the Python tick raises, from filterpy's update (scipy.linalg.inv of the innovation
  // covariance S): this tick stopped at the same point (the prediction made, no update, the
  // estimate not refreshed) and says why; cleared by the next update. The fused tick must
  // then do what the Python path does with the exception.
  enum Error : int {
    OK = 0,
    NONFINITE_S = 1,  // S has a NaN or an infinity: scipy's check_finite raises ValueError
    SINGULAR_S = 2,   // S is exactly singular: scipy raises numpy.linalg.LinAlgError
  };
  Error error = OK;
  int failure() const override { return static_cast<int>(error); }

  // KalmanHeightEstimator.reset: at rest with the hip at y_m, the centre of mass
  // com_offset_m above it.
  void reset(double y_m, bool in_contact, double com_offset_m = 0.0) {
    c0 = com_offset_m;
    x[0] = y_m + c0;
    x[1] = 0.0;
    x[2] = beta0;
    for (auto &row : P)
      for (double &p : row) p = 0.0;
    P[0][0] = 1e-4;
    P[1][1] = 1e-2;
    P[2][2] = var_beta0;
    contact.reset(in_contact);
    has_t = false;
    peak = y_m;
    flight = !in_contact;
    est.y_m = y_m;
    est.dy_m_s = 0.0;
    est.var_y = 1e-4;
    est.last_apex_m = NaN;
    est.flight = !in_contact;
    est.var_dy = 1e-2;
    est.rail_friction_n_s_m = beta0 * mass_kg;
  }

  // KalmanHeightEstimator.update: one tick (the raw switches, the leg's kinematics).
  const Estimate &update(double t_s, bool closed, const LegKin &kin) override {
    error = OK;
    // not finite: no measurement, the filter holds (the supervisor trips on it)
    if (!std::isfinite(kin.height_m + kin.vy_m_s + kin.com_offset_m + kin.com_rate_m_s))
      return est;
    double step = period_s;
    if (has_t) {  // max(t_s - self._t, 1e-6), Python's max
      const double d = t_s - t;
      step = 1e-6 > d ? 1e-6 : d;
    }
    t = t_s;
    has_t = true;
    const bool was_flight = flight;
    const bool c = contact.update(t_s, closed);
    flight = !c;
    ballistic = flight || !closed;
    dt = step;
    // Jacobian of the prediction and process noise
    const double beta = x[2], v = x[1];
    cdot = kin.com_rate_m_s;
    const double vr = v - kin.com_rate_m_s;
    for (int i = 0; i < 3; ++i)
      for (int j = 0; j < 3; ++j) Q[i][j] = F[i][j] = 0.0;
    F[0][0] = F[1][1] = F[2][2] = 1.0;
    F[0][1] = dt;
    if (ballistic) {
      F[0][2] = -0.5 * vr * dt * dt;
      F[1][1] = 1.0 - beta * dt;
      F[1][2] = -vr * dt;
      Q[0][0] = 1e-10;
      Q[1][1] = 1e-6 * dt;
      Q[2][2] = 1e-8 * dt;
    } else {
      Q[0][0] = 1e-8;
      Q[1][1] = 400.0 * dt;
      Q[2][2] = 1e-9 * dt;
    }
    predict();
    if (!flight && was_flight) {
      est.last_apex_m = peak;
      // Touchdown: learn from the height alone, then forget the velocity.
      const double z[1] = {kin.height_m + kin.com_offset_m};
      const double H[1][3] = {{1.0, 0.0, 0.0}};
      const double R1[1][1] = {{R[0][0]}};
      if (!kalman_update<1>(z, H, R1)) return est;
      for (int j = 0; j < 3; ++j) P[1][j] = 0.0;
      for (int i = 0; i < 3; ++i) P[i][1] = 0.0;
      P[1][1] = 10.0;
    } else if (!flight && closed) {  // the kinematics measure the height on the ground
      const double z[2] = {kin.height_m + kin.com_offset_m, kin.vy_m_s + kin.com_rate_m_s};
      const double H[2][3] = {{1.0, 0.0, 0.0}, {0.0, 1.0, 0.0}};
      if (!kalman_update<2>(z, H, R)) return est;
      x[2] = 0.0 > x[2] ? 0.0 : x[2];  // max(kf.x[2, 0], 0.0): friction cannot push
    }
    const double y_hip = x[0] - kin.com_offset_m;
    if (flight) {
      if (!was_flight) peak = -Inf;
      if (y_hip > peak) peak = y_hip;
    }
    est.y_m = y_hip;
    est.dy_m_s = x[1] - kin.com_rate_m_s;
    est.var_y = P[0][0];
    est.var_dy = P[1][1];
    est.rail_friction_n_s_m = x[2] * mass_kg;
    est.flight = flight;
    return est;
  }

 private:
  // C = A B (numpy.dot's result; the sum in index order).
  template <int N, int K, int M>
  static void matmul(const double (&A)[N][K], const double (&B)[K][M], double (&C)[N][M]) {
    for (int i = 0; i < N; ++i)
      for (int j = 0; j < M; ++j) {
        double s = A[i][0] * B[0][j];
        for (int k = 1; k < K; ++k) s += A[i][k] * B[k][j];
        C[i][j] = s;
      }
  }
  // C = A B^T
  template <int N, int K, int M>
  static void matmul_t(const double (&A)[N][K], const double (&B)[M][K], double (&C)[N][M]) {
    for (int i = 0; i < N; ++i)
      for (int j = 0; j < M; ++j) {
        double s = A[i][0] * B[j][0];
        for (int k = 1; k < K; ++k) s += A[i][k] * B[j][k];
        C[i][j] = s;
      }
  }

  // _RailEKF.predict_x, then ExtendedKalmanFilter.predict: P = F P F^T + Q.
  void predict() {
    const double y = x[0], v = x[1], beta = x[2];
    if (ballistic) {
      const double a = -g - beta * (v - cdot);
      x[0] = y + v * dt + 0.5 * a * dt * dt;
      x[1] = v + a * dt;
    } else {
      x[0] = y + v * dt;
    }
    double FP[3][3], FPFt[3][3];
    matmul(F, P, FP);
    matmul_t(FP, F, FPFt);
    for (int i = 0; i < 3; ++i)
      for (int j = 0; j < 3; ++j) P[i][j] = FPFt[i][j] + Q[i][j];
    for (int i = 0; i < 3; ++i) {
      x_prior[i] = x[i];
      for (int j = 0; j < 3; ++j) P_prior[i][j] = P[i][j];
    }
  }

  // scipy.linalg.inv: 1 x 1, 1 / s (its triangular path); 2 x 2, by LU with partial pivoting,
  // the pivots' reciprocals multiplied (scipy picks LU or Cholesky by the matrix's exact
  // symmetry, and its BLAS kernels use fused multiply-adds: the result agrees to rounding, the
  // tests' tolerance scales with the condition number). False when a pivot is exactly zero.
  static bool inverse(const double (&S)[1][1], double (&SI)[1][1]) {
    if (S[0][0] == 0.0) return false;
    SI[0][0] = 1.0 / S[0][0];
    return true;
  }
  static bool inverse(const double (&S)[2][2], double (&SI)[2][2]) {
    const bool swap = std::fabs(S[1][0]) > std::fabs(S[0][0]);  // idamax: the first maximum
    const int r0 = swap ? 1 : 0, r1 = swap ? 0 : 1;
    const double u00 = S[r0][0], u01 = S[r0][1];
    if (u00 == 0.0) return false;
    const double l10 = S[r1][0] * (1.0 / u00);
    const double u11 = S[r1][1] - l10 * u01;
    if (u11 == 0.0) return false;
    for (int col = 0; col < 2; ++col) {
      const double b0 = r0 == col ? 1.0 : 0.0, b1 = r1 == col ? 1.0 : 0.0;  // P e_col
      const double y1 = b1 - l10 * b0;
      const double x1 = y1 * (1.0 / u11);
      SI[0][col] = (b0 - u01 * x1) * (1.0 / u00);
      SI[1][col] = x1;
    }
    return true;
  }

  // ExtendedKalmanFilter.update(z, H, H x, R) with the Joseph form:
  // S = H P H^T + R, K = P H^T S^-1, x += K (z - H x), P = (I - K H) P (I - K H)^T + K R K^T.
  template <int M>
  bool kalman_update(const double (&z)[M], const double (&H)[M][3], const double (&Rm)[M][M]) {
    double PHT[3][M], HPHT[M][M], S[M][M], SI[M][M], K[3][M];
    matmul_t(P, H, PHT);
    matmul(H, PHT, HPHT);
    for (int i = 0; i < M; ++i)
      for (int j = 0; j < M; ++j) {
        S[i][j] = HPHT[i][j] + Rm[i][j];
        if (!std::isfinite(S[i][j])) error = NONFINITE_S;
      }
    if (error != OK) return false;
    if (!inverse(S, SI)) {
      error = SINGULAR_S;
      return false;
    }
    matmul(PHT, SI, K);
    double y[M];
    for (int i = 0; i < M; ++i) {
      double hx = H[i][0] * x[0];
      for (int k = 1; k < 3; ++k) hx += H[i][k] * x[k];
      y[i] = z[i] - hx;
    }
    for (int i = 0; i < 3; ++i) {
      double ky = K[i][0] * y[0];
      for (int k = 1; k < M; ++k) ky += K[i][k] * y[k];
      x[i] = x[i] + ky;
    }
    double KH[3][3], IKH[3][3], IKHP[3][3], A[3][3], KR[3][M], B[3][3];
    matmul(K, H, KH);
    for (int i = 0; i < 3; ++i)
      for (int j = 0; j < 3; ++j) IKH[i][j] = (i == j ? 1.0 : 0.0) - KH[i][j];
    matmul(IKH, P, IKHP);
    matmul_t(IKHP, IKH, A);
    matmul(K, Rm, KR);
    matmul_t(KR, K, B);
    for (int i = 0; i < 3; ++i)
      for (int j = 0; j < 3; ++j) P[i][j] = A[i][j] + B[i][j];
    return true;
  }
};

}  // namespace hopper_tick
