// The Pinocchio terms of one stance tick (pinned-foot M^-1, h, J, Jdot v; leg J and centre
// of mass) from C++: the nanobind + Pinocchio C++ option of issue 17, measured by run.sh.
#include <nanobind/nanobind.h>
#include <nanobind/ndarray.h>
#include <pinocchio/multibody.hpp>
#include <pinocchio/algorithm/frames.hpp>
#include <pinocchio/algorithm/jacobian.hpp>
#include <pinocchio/algorithm/center-of-mass.hpp>
#include <pinocchio/algorithm/rnea.hpp>
#include <pinocchio/algorithm/aba.hpp>
#include <pinocchio/algorithm/kinematics.hpp>
namespace nb = nanobind;
using namespace pinocchio;
struct Proto {
  Model m; Data d; FrameIndex foot;
  Proto(double base_mass, double lu, double ll, double mu, double cu, double iu, double ml, double cl, double il, double arm, double g) {
    auto rail = m.addJoint(0, JointModelPY(), SE3::Identity(), "rail");
    m.appendBodyToJoint(rail, Inertia(base_mass, Eigen::Vector3d::Zero(), Eigen::Matrix3d::Identity()*1e-4), SE3::Identity());
    auto hip = m.addJoint(rail, JointModelRZ(), SE3::Identity(), "hip");
    Eigen::Matrix3d I = Eigen::Vector3d(1e-4+iu,1e-4+iu,iu).asDiagonal();
    m.appendBodyToJoint(hip, Inertia(mu, Eigen::Vector3d(0,-cu,0), I), SE3::Identity());
    auto knee = m.addJoint(hip, JointModelRZ(), SE3(Eigen::Matrix3d::Identity(), Eigen::Vector3d(0,-lu,0)), "knee");
    I = Eigen::Vector3d(1e-4+il,1e-4+il,il).asDiagonal();
    m.appendBodyToJoint(knee, Inertia(ml, Eigen::Vector3d(0,-cl,0), I), SE3::Identity());
    foot = m.addFrame(Frame("foot", knee, SE3(Eigen::Matrix3d::Identity(), Eigen::Vector3d(0,-ll,0)), OP_FRAME));
    m.gravity.linear(Eigen::Vector3d(0,-g,0));
    m.armature = Eigen::Vector3d(0, arm, arm);
    d = Data(m);
  }
  double stance(double h, double a, double b, double vy, double dh, double dk) {
    Eigen::Vector3d q(h, a, b), v(vy, dh, dk);
    computeMinverse(m, d, q);
    nonLinearEffects(m, d, q, v);
    Data::Matrix6x J(6,3); J.setZero();
    computeFrameJacobian(m, d, q, foot, LOCAL_WORLD_ALIGNED, J);
    forwardKinematics(m, d, q, v, Eigen::Vector3d::Zero());
    auto acc = getFrameClassicalAcceleration(m, d, foot, LOCAL_WORLD_ALIGNED);
    return d.Minv(0,1) + d.nle[1] + J(0,1) + acc.linear()[0];
  }
  double leg(double a, double b, double dh, double dk) {
    Eigen::Vector3d q(0, a, b), v(0, dh, dk);
    Data::Matrix6x J(6,3); J.setZero();
    computeFrameJacobian(m, d, q, foot, LOCAL_WORLD_ALIGNED, J);
    centerOfMass(m, d, q, v);
    return J(0,1) + d.oMf[foot].translation()[1] + d.com[0][1] + d.vcom[0][1];
  }
  double aba3(double h, double a, double b) { Eigen::Vector3d q(h,a,b), v=Eigen::Vector3d::Zero(), t=Eigen::Vector3d::Zero(); return aba(m,d,q,v,t)[0]; }
};
NB_MODULE(cpp_probe, mod) {
  nb::class_<Proto>(mod, "Proto").def(nb::init<double,double,double,double,double,double,double,double,double,double,double>())
    .def("stance", &Proto::stance).def("leg", &Proto::leg).def("aba3", &Proto::aba3)
    .def("loop", [](Proto& p, int n) { double s = 0; for (int i = 0; i < n; ++i) { s += p.stance(0.8, 1.0+1e-6*i, -2.0, 0.1, 0.2, 0.3); s += p.leg(1.0, -2.0, 0.2, 0.3);} return s; });
}
