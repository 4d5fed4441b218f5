// The constrained solve of the simulator's compiled step, measured (not part of the package):
// Pinocchio's forwardDynamics with one constraint (computeAllTerms + dynamic-size KKT, what
// sim.py calls) against CRBA + RNEA + a fixed-size solve (what _simcore.cpp does), ABA on the
// full 3-DOF and on a reduced 2-DOF model, and the kinematics calls, on a rail-hip-knee tree.
// Build and run (the headers of the libpinocchio, cmeel-eigen and cmeel-boost wheels; the same
// flags as setup.py's _simcore):
//   P=<site-packages>/cmeel.prefix/include   (where pip put those wheels' headers)
//   g++ -std=c++17 -O2 -ffp-contract=off -DNDEBUG -DBOOST_MPL_LIMIT_LIST_SIZE=30 \
//     -DBOOST_MPL_LIMIT_VECTOR_SIZE=30 -DBOOST_MPL_CFG_NO_PREPROCESSED_HEADERS \
//     -I$P -I$P/eigen3 tools/sim_solve_probe.cpp -o /tmp/sim_solve_probe && /tmp/sim_solve_probe
#include <pinocchio/multibody.hpp>
#include <pinocchio/algorithm/aba.hpp>
#include <pinocchio/algorithm/contact-dynamics.hpp>
#include <pinocchio/algorithm/crba.hpp>
#include <pinocchio/algorithm/rnea.hpp>
#include <pinocchio/algorithm/frames.hpp>
#include <pinocchio/algorithm/jacobian.hpp>
#include <pinocchio/algorithm/kinematics.hpp>
#include <chrono>
#include <cstdio>
namespace pin = pinocchio;
using Vec3 = Eigen::Vector3d;
template <class F> double timeit(F f, int n = 200000) {
  auto t0 = std::chrono::steady_clock::now();
  for (int i = 0; i < n; ++i) f(i);
  auto t1 = std::chrono::steady_clock::now();
  return std::chrono::duration<double, std::micro>(t1 - t0).count() / n;
}
volatile double sink;
int main() {
  pin::Model model;
  auto I = pin::Inertia(2.0, Vec3(0.1, 0.2, 0), Eigen::Matrix3d::Identity() * 0.1);
  auto j1 = model.addJoint(0, pin::JointModelPY(), pin::SE3::Identity(), "rail");
  model.appendBodyToJoint(j1, I, pin::SE3::Identity());
  auto j2 = model.addJoint(j1, pin::JointModelRZ(), pin::SE3::Identity(), "hip");
  model.appendBodyToJoint(j2, I, pin::SE3::Identity());
  pin::SE3 pl(Eigen::Matrix3d::Identity(), Vec3(0, -0.3, 0));
  auto j3 = model.addJoint(j2, pin::JointModelRZ(), pl, "knee");
  model.appendBodyToJoint(j3, I, pin::SE3::Identity());
  auto foot = model.addFrame(pin::Frame("foot", j3, pl, pin::OP_FRAME));
  model.armature = Vec3(0.0, 0.5, 0.5);
  pin::Data data(model);
  Vec3 q(1.5, 0.4, -0.8), v(0, 0.3, 0.2), f(0, 1, 2);
  Eigen::MatrixXd J1 = Eigen::MatrixXd::Zero(1, 3); J1(0, 0) = 1;
  Eigen::VectorXd g1 = Eigen::VectorXd::Zero(1);
  printf("fwdDyn KKT clamped %.3f us\n", timeit([&](int i) { q[1] = 0.4 + 1e-7 * i; sink = pin::forwardDynamics(model, data, q, v, f, J1, g1, 0.0)[1]; }));
  printf("aba 3dof          %.3f us\n", timeit([&](int i) { q[1] = 0.4 + 1e-7 * i; sink = pin::aba(model, data, q, v, f)[1]; }));
  printf("crba              %.3f us\n", timeit([&](int i) { q[1] = 0.4 + 1e-7 * i; sink = pin::crba(model, data, q)(1,1); }));
  printf("nle               %.3f us\n", timeit([&](int i) { q[1] = 0.4 + 1e-7 * i; sink = pin::nonLinearEffects(model, data, q, v)[1]; }));
  printf("crba+nle+llt3     %.3f us\n", timeit([&](int i) { q[1] = 0.4 + 1e-7 * i;
    pin::crba(model, data, q); data.M.triangularView<Eigen::StrictlyLower>() = data.M.transpose().triangularView<Eigen::StrictlyLower>();
    Eigen::Matrix3d M = data.M; Vec3 b = pin::nonLinearEffects(model, data, q, v);
    Eigen::Matrix2d M2 = M.bottomRightCorner<2,2>(); Eigen::Vector2d r = (f - b).tail<2>();
    sink = M2.llt().solve(r)[0]; }));
  printf("fk                %.3f us\n", timeit([&](int i) { q[1] = 0.4 + 1e-7 * i; pin::framesForwardKinematics(model, data, q); sink = data.oMf[foot].translation()[0]; }));
  pin::Data::Matrix6x J6 = pin::Data::Matrix6x::Zero(6, 3);
  printf("frame jac         %.3f us\n", timeit([&](int i) { q[1] = 0.4 + 1e-7 * i; pin::computeFrameJacobian(model, data, q, foot, pin::LOCAL_WORLD_ALIGNED, J6); sink = J6(0,1); }));
  // reduced model
  pin::Model red;
  auto r2 = red.addJoint(0, pin::JointModelRZ(), pin::SE3(Eigen::Matrix3d::Identity(), Vec3(0,1.5,0)), "hip");
  red.appendBodyToJoint(r2, I, pin::SE3::Identity());
  auto r3 = red.addJoint(r2, pin::JointModelRZ(), pl, "knee");
  red.appendBodyToJoint(r3, I, pin::SE3::Identity());
  red.armature = Eigen::Vector2d(0.5, 0.5);
  pin::Data rd(red);
  Eigen::Vector2d q2(0.4, -0.8), v2(0.3, 0.2), f2(1, 2);
  printf("aba reduced       %.3f us\n", timeit([&](int i) { q2[0] = 0.4 + 1e-7 * i; sink = pin::aba(red, rd, q2, v2, f2)[1]; }));
}
