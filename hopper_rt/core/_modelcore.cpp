// The compiled terms of hopper_rt.core.model.HopperModel: what each of its methods returns,
// computed by the same Pinocchio algorithms (header-only, compiled in) without the Python
// bindings' per-call glue.
//
// hopper_rt.core.model.HopperModel is the reference: its Python/Pinocchio implementation stays,
// and it calls a ModelCore (when built) for the same numbers. Each method takes the state as
// float64 numpy vectors and writes its result into the core's own output buffer (`out`, a
// numpy view of memory the core owns, allocated once): no allocation per call. Where the
// controller needs several terms in one tick (leg_terms: foot, Jacobian and centre of mass;
// pinned_foot_terms: M^-1, h, J and J_dot v), one call computes them all.
// tests/test_modelcore.py checks that both paths agree to 1e-9 on every method.
//
// Units: SI; angles in rad; q = (rail height, hip, knee).

#include "_pinmodel.hpp"
#include "_tick.hpp"

#include <nanobind/nanobind.h>
#include <nanobind/ndarray.h>

#include <pinocchio/multibody.hpp>
#include <pinocchio/algorithm/aba.hpp>
#include <pinocchio/algorithm/center-of-mass.hpp>
#include <pinocchio/algorithm/crba.hpp>
#include <pinocchio/algorithm/energy.hpp>
#include <pinocchio/algorithm/frames.hpp>
#include <pinocchio/algorithm/jacobian.hpp>
#include <pinocchio/algorithm/kinematics.hpp>
#include <pinocchio/algorithm/rnea-derivatives.hpp>
#include <pinocchio/algorithm/rnea.hpp>

#include <cstddef>
#include <stdexcept>

namespace nb = nanobind;
namespace pin = pinocchio;

namespace {

// The joints of the hopper's tree, alone: Pinocchio's algorithms are templates over the joint
// collection, so a collection of the two joint types the tree has (instead of the default's 25)
// compiles each algorithm for those only: a quarter of the build time. (The mimic joint is
// there because Pinocchio's Model and Data refer to it by type; the tree has none.)
template <typename S, int O>
struct HopperJointsTpl {
  typedef S Scalar;
  static constexpr int Options = O;
  typedef pin::JointModelPrismaticTpl<S, O, 1> JointModelPY;
  typedef pin::JointModelRevoluteTpl<S, O, 2> JointModelRZ;
  typedef pin::JointModelMimicTpl<S, O, HopperJointsTpl> JointModelMimic;
  typedef boost::variant<JointModelPY, JointModelRZ, boost::recursive_wrapper<JointModelMimic>>
      JointModelVariant;
  typedef pin::JointDataPrismaticTpl<S, O, 1> JointDataPY;
  typedef pin::JointDataRevoluteTpl<S, O, 2> JointDataRZ;
  typedef pin::JointDataMimicTpl<S, O, HopperJointsTpl> JointDataMimic;
  typedef boost::variant<JointDataPY, JointDataRZ, boost::recursive_wrapper<JointDataMimic>>
      JointDataVariant;
};
using Model = pin::ModelTpl<double, 0, HopperJointsTpl>;
using Data = pin::DataTpl<double, 0, HopperJointsTpl>;

using Vec3 = Eigen::Vector3d;
using Arr3 = nb::ndarray<const double, nb::numpy, nb::shape<3>, nb::device::cpu>;
using Out = nb::ndarray<nb::numpy, double, nb::ndim<1>, nb::c_contig>;

constexpr std::size_t OUT_SIZE = 32;  // the longest result: inverse_dynamics_terms, 21

// A state vector (3 floats) from a Python object. A float64 vector (any stride) is read through
// the buffer protocol (cheaper than nanobind's general ndarray conversion, which takes the
// rest: other dtypes).
Vec3 vec(nb::handle h) {
  Py_buffer b;
  if (PyObject_GetBuffer(h.ptr(), &b, PyBUF_RECORDS_RO) == 0) {
    const char *f = b.format ? b.format : "";
    if (*f == '<' || *f == '=' || *f == '@') ++f;
    if (b.ndim == 1 && b.shape[0] == 3 && b.itemsize == 8 && f[0] == 'd' && f[1] == '\0') {
      const char *p = static_cast<const char *>(b.buf);
      const Py_ssize_t s = b.strides[0];
      Vec3 r(*reinterpret_cast<const double *>(p), *reinterpret_cast<const double *>(p + s),
             *reinterpret_cast<const double *>(p + 2 * s));
      PyBuffer_Release(&b);
      return r;
    }
    PyBuffer_Release(&b);
  } else {
    PyErr_Clear();
  }
  Arr3 a;
  if (!nb::try_cast<Arr3>(h, a))
    throw nb::type_error("ModelCore: a state is a numpy vector of 3 floats");
  return Vec3(a(0), a(1), a(2));
}

class ModelCore : public hopper_tick::Terms {
 public:
  explicit ModelCore(nb::dict desc) : model_(hopper_rt::build_model<Model>(desc)), data_(model_) {
    if (model_.nq != 3 || model_.nv != 3)
      throw std::invalid_argument("ModelCore: the hopper tree has 3 coordinates");
    nframes_ = static_cast<std::size_t>(model_.nframes);
    J6_.setZero();
  }

  // The output buffer as a numpy vector (a view of the core's memory, kept alive by it).
  Out out(nb::handle self) { return Out(out_, {OUT_SIZE}, self); }

  // --- dynamics -------------------------------------------------------------------------------
  // M(q), row-major 3x3, both triangles.
  void mass_matrix(nb::handle q) {
    pin::crba(model_, data_, vec(q));
    put_symmetric(data_.M, 0);
  }
  // M(q)^-1, row-major 3x3, both triangles.
  void mass_matrix_inverse(nb::handle q) {
    pin::computeMinverse(model_, data_, vec(q));
    put_symmetric(data_.Minv, 0);
  }
  void bias(nb::handle q, nb::handle v) {
    put3(pin::nonLinearEffects(model_, data_, vec(q), vec(v)), 0);
  }
  void gravity_force(nb::handle q) {
    put3(pin::computeGeneralizedGravity(model_, data_, vec(q)), 0);
  }
  void inverse_dynamics(nb::handle q, nb::handle v, nb::handle a) {
    put3(pin::rnea(model_, data_, vec(q), vec(v), vec(a)), 0);
  }
  // (M a + h) [0:3], M [3:12] (both triangles), d(M a + h)/dq [12:21]: one pass.
  void inverse_dynamics_terms(nb::handle q, nb::handle v, nb::handle a) {
    pin::computeRNEADerivatives(model_, data_, vec(q), vec(v), vec(a));
    put3(data_.tau, 0);
    put_symmetric(data_.M, 3);
    for (int r = 0; r < 3; ++r)
      for (int c = 0; c < 3; ++c) out_[12 + 3 * r + c] = data_.dtau_dq(r, c);
  }
  void forward_dynamics(nb::handle q, nb::handle v, nb::handle tau) {
    put3(pin::aba(model_, data_, vec(q), vec(v), vec(tau)), 0);
  }
  // Centre of mass (x, y, z) [0:3] and its velocity [3:6], world frame.
  void center_of_mass(nb::handle q, nb::handle v) {
    pin::centerOfMass(model_, data_, vec(q), vec(v));
    put3(data_.com[0], 0);
    put3(data_.vcom[0], 3);
  }
  // Kinetic energy (rotors included) [0] and potential energy [1] [J].
  void energy(nb::handle q, nb::handle v) {
    Vec3 qe = vec(q), ve = vec(v);
    double kin = pin::computeKineticEnergy(model_, data_, qe, ve);
    kin += 0.5 * (model_.armature.array() * ve.array()).matrix().dot(ve);
    out_[0] = kin;
    out_[1] = pin::computePotentialEnergy(model_, data_, qe);
  }

  // --- kinematics -----------------------------------------------------------------------------
  // (x, y) of frame `frame` in the world.
  void placement(nb::handle q, std::size_t frame) {
    check_frame(frame);
    pin::framesForwardKinematics(model_, data_, vec(q));
    put2(data_.oMf[frame].translation(), 0);
  }
  // (x, y) of the frame [0:2] and its world-aligned (x, y) Jacobian rows [2:8] (one pass).
  void placement_and_jacobian(nb::handle q, std::size_t frame) {
    jacobian(vec(q), frame);
    put2(data_.oMf[frame].translation(), 0);
    put_jacobian(2);
  }
  // J_dot v of the frame's origin (world (x, y)) at zero joint acceleration.
  void drift(nb::handle q, nb::handle v, std::size_t frame) {
    check_frame(frame);
    put2(drift_of(vec(q), vec(v), frame), 0);
  }

  // --- per tick -------------------------------------------------------------------------------
  // HopperModel.leg_terms: foot (x, y - q_rail) [0:2], Jx [2:5], Jy [5:8],
  // com_y - q_rail [8], vcom_y [9].
  void leg_terms(nb::handle q, nb::handle v, std::size_t foot) { leg(vec(q), vec(v), foot); }
  // The same for the compiled tick (hopper_tick::Terms): a pointer to the output buffer.
  const double *leg_terms(const double *q, const double *v, std::size_t foot) override {
    leg(Vec3(q[0], q[1], q[2]), Vec3(v[0], v[1], v[2]), foot);
    return out_;
  }
  void leg(const Vec3 &qe, const Vec3 &ve, std::size_t foot) {
    jacobian(qe, foot);
    const auto &p = data_.oMf[foot].translation();
    out_[0] = p[0];
    out_[1] = p[1] - qe[0];
    put_jacobian(2);
    pin::centerOfMass(model_, data_, qe, ve);
    out_[8] = data_.com[0][1] - qe[0];
    out_[9] = data_.vcom[0][1];
  }
  // HopperModel.pinned_foot_terms: M^-1 [0:9] (row-major, both triangles), h [9:12],
  // Jx [12:15], Jy [15:18], J_dot v (x, y) [18:20].
  void pinned_foot_terms(nb::handle q, nb::handle v, std::size_t foot) {
    pinned(vec(q), vec(v), foot);
  }
  const double *pinned_foot_terms(const double *q, const double *v, std::size_t foot) override {
    pinned(Vec3(q[0], q[1], q[2]), Vec3(v[0], v[1], v[2]), foot);
    return out_;
  }
  void pinned(const Vec3 &qe, const Vec3 &ve, std::size_t foot) {
    pin::computeMinverse(model_, data_, qe);
    put_symmetric(data_.Minv, 0);
    put3(pin::nonLinearEffects(model_, data_, qe, ve), 9);
    jacobian(qe, foot);
    put_jacobian(12);
    put2(drift_of(qe, ve, foot), 18);
  }

 private:
  void check_frame(std::size_t frame) const {
    if (frame == 0 || frame >= nframes_) throw std::out_of_range("ModelCore: no such frame");
  }
  void jacobian(const Vec3 &q, std::size_t frame) {
    check_frame(frame);
    J6_.setZero();  // Pinocchio fills the columns of the frame's supporting joints only
    pin::computeFrameJacobian(model_, data_, q, frame, pin::LOCAL_WORLD_ALIGNED, J6_);
  }
  Eigen::Vector2d drift_of(const Vec3 &q, const Vec3 &v, std::size_t frame) {
    pin::forwardKinematics(model_, data_, q, v, Vec3::Zero());
    return pin::getFrameClassicalAcceleration(model_, data_, frame, pin::LOCAL_WORLD_ALIGNED)
        .linear()
        .head<2>();
  }
  template <typename V> void put2(const V &x, std::size_t at) {
    out_[at] = x[0];
    out_[at + 1] = x[1];
  }
  template <typename V> void put3(const V &x, std::size_t at) {
    out_[at] = x[0];
    out_[at + 1] = x[1];
    out_[at + 2] = x[2];
  }
  // Pinocchio fills the upper triangle only: mirror it.
  template <typename M> void put_symmetric(const M &A, std::size_t at) {
    for (int r = 0; r < 3; ++r)
      for (int c = 0; c < 3; ++c) out_[at + 3 * r + c] = r <= c ? A(r, c) : A(c, r);
  }
  // Rows x and y of the last frame Jacobian (3 each).
  void put_jacobian(std::size_t at) {
    for (int r = 0; r < 2; ++r)
      for (int c = 0; c < 3; ++c) out_[at + 3 * r + c] = J6_(r, c);
  }

  Model model_;
  Data data_;
  std::size_t nframes_ = 0;
  Eigen::Matrix<double, 6, 3> J6_;
  double out_[OUT_SIZE] = {};
};

}  // namespace

NB_MODULE(_modelcore, m) {
  m.doc() = "The compiled terms of hopper_rt.core.model.HopperModel (C++, Pinocchio, nanobind).";
  m.attr("OUT_SIZE") = OUT_SIZE;
  // the base of the compiled tick's view of the model (the controller core takes a ModelCore)
  nb::class_<hopper_tick::Terms>(m, "Terms");
  nb::class_<ModelCore, hopper_tick::Terms>(m, "ModelCore")
      .def(nb::init<nb::dict>(), nb::arg("tree"))
      .def_prop_ro("out", [](nb::handle self) { return nb::cast<ModelCore &>(self).out(self); },
                   nb::rv_policy::reference_internal)
      .def("mass_matrix", &ModelCore::mass_matrix, nb::arg("q"))
      .def("mass_matrix_inverse", &ModelCore::mass_matrix_inverse, nb::arg("q"))
      .def("bias", &ModelCore::bias, nb::arg("q"), nb::arg("v"))
      .def("gravity_force", &ModelCore::gravity_force, nb::arg("q"))
      .def("inverse_dynamics", &ModelCore::inverse_dynamics, nb::arg("q"), nb::arg("v"),
           nb::arg("a"))
      .def("inverse_dynamics_terms", &ModelCore::inverse_dynamics_terms, nb::arg("q"),
           nb::arg("v"), nb::arg("a"))
      .def("forward_dynamics", &ModelCore::forward_dynamics, nb::arg("q"), nb::arg("v"),
           nb::arg("tau"))
      .def("center_of_mass", &ModelCore::center_of_mass, nb::arg("q"), nb::arg("v"))
      .def("energy", &ModelCore::energy, nb::arg("q"), nb::arg("v"))
      .def("placement", &ModelCore::placement, nb::arg("q"), nb::arg("frame"))
      .def("placement_and_jacobian", &ModelCore::placement_and_jacobian, nb::arg("q"),
           nb::arg("frame"))
      .def("drift", &ModelCore::drift, nb::arg("q"), nb::arg("v"), nb::arg("frame"))
      .def("leg_terms",
           nb::overload_cast<nb::handle, nb::handle, std::size_t>(&ModelCore::leg_terms),
           nb::arg("q"), nb::arg("v"), nb::arg("foot"))
      .def("pinned_foot_terms",
           nb::overload_cast<nb::handle, nb::handle, std::size_t>(&ModelCore::pinned_foot_terms),
           nb::arg("q"), nb::arg("v"), nb::arg("foot"));
  // the compiled tick's parts
  hopper_tick::bind_estimator(m);
  hopper_tick::bind_controller(m);
  hopper_tick::bind_supervisor(m);
  hopper_tick::bind_tick(m);
  // the log writer's CSV rows
  hopper_tick::bind_logformat(m);
}
