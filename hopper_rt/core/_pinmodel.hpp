// The Pinocchio tree of hopper_rt.core.model.HopperModel, rebuilt in C++ from its pin.Model's
// numbers: shared by the compiled cores (_simcore.cpp, _modelcore.cpp), so both build the tree
// the one way.
//
// The description is HopperModel.tree_description(): a dict with
//   "joints":   list of {"kind": "PY"|"RZ", "name", "placement" (4x4), "mass" [kg],
//               "lever" (3,) [m], "inertia" (3x3, about the centre of mass) [kg m^2]}, each the
//               child of the one before (the first of the universe);
//   "frames":   list of {"name", "parent" (joint index, 0 = universe), "placement" (4x4)}, added
//               in that order (so frame ids are those of the Python model);
//   "gravity":  (3,) [m/s^2];  "armature": (nv,) [kg m^2].
// Units: SI.

#ifndef HOPPER_RT_CORE_PINMODEL_HPP
#define HOPPER_RT_CORE_PINMODEL_HPP

#include <nanobind/nanobind.h>
#include <nanobind/ndarray.h>
#include <nanobind/stl/string.h>

#include <pinocchio/multibody.hpp>

#include <stdexcept>
#include <string>

namespace hopper_rt {

namespace nb = nanobind;
namespace pin = pinocchio;

// A 4x4 homogeneous matrix (numpy) as an SE3.
inline pin::SE3 placement_from(nb::handle h) {
  auto m = nb::cast<nb::ndarray<const double, nb::shape<4, 4>, nb::c_contig>>(h);
  Eigen::Matrix3d R;
  Eigen::Vector3d t;
  for (int i = 0; i < 3; ++i) {
    for (int j = 0; j < 3; ++j) R(i, j) = m(i, j);
    t[i] = m(i, 3);
  }
  return pin::SE3(R, t);
}

// A numpy vector of n doubles as an Eigen vector.
inline Eigen::VectorXd vector_from(nb::handle h, size_t n, const char *what) {
  auto a = nb::cast<nb::ndarray<const double, nb::ndim<1>, nb::c_contig>>(h);
  if (a.shape(0) != n)
    throw std::invalid_argument(std::string("hopper_rt tree: ") + what + " must have " +
                                std::to_string(n) + " entries");
  Eigen::VectorXd v(n);
  for (size_t i = 0; i < n; ++i) v[i] = a(i);
  return v;
}

// The model of a tree description (see the top of this file): a pin::Model, or a ModelTpl of a
// smaller joint collection that holds the prismatic-y and revolute-z joints.
template <typename ModelT = pin::Model>
ModelT build_model(const nb::dict &desc) {
  ModelT model;
  nb::list joints = nb::cast<nb::list>(desc["joints"]);
  pin::JointIndex parent = 0;
  for (size_t i = 0; i < joints.size(); ++i) {
    nb::dict j = nb::cast<nb::dict>(joints[i]);
    std::string kind = nb::cast<std::string>(j["kind"]);
    std::string name = nb::cast<std::string>(j["name"]);
    pin::SE3 place = placement_from(j["placement"]);
    pin::JointIndex id = 0;
    if (kind == "PY") id = model.addJoint(parent, pin::JointModelPY(), place, name);
    else if (kind == "RZ") id = model.addJoint(parent, pin::JointModelRZ(), place, name);
    else throw std::invalid_argument("hopper_rt tree: joint kind " + kind);
    auto inertia = nb::cast<nb::ndarray<const double, nb::shape<3, 3>, nb::c_contig>>(j["inertia"]);
    Eigen::Matrix3d I;
    for (int r = 0; r < 3; ++r)
      for (int c = 0; c < 3; ++c) I(r, c) = inertia(r, c);
    Eigen::Vector3d lever = vector_from(j["lever"], 3, "lever");
    model.appendBodyToJoint(id, pin::Inertia(nb::cast<double>(j["mass"]), lever, I),
                            pin::SE3::Identity());
    parent = id;
  }
  nb::list frames = nb::cast<nb::list>(desc["frames"]);
  for (size_t i = 0; i < frames.size(); ++i) {
    nb::dict f = nb::cast<nb::dict>(frames[i]);
    auto joint = nb::cast<pin::JointIndex>(f["parent"]);
    if (joint >= static_cast<pin::JointIndex>(model.njoints))
      throw std::invalid_argument("hopper_rt tree: frame parent joint out of range");
    model.addFrame(pin::Frame(nb::cast<std::string>(f["name"]), joint,
                              placement_from(f["placement"]), pin::OP_FRAME));
  }
  model.gravity.linear(vector_from(desc["gravity"], 3, "gravity"));
  model.armature = vector_from(desc["armature"], static_cast<size_t>(model.nv), "armature");
  return model;
}

}  // namespace hopper_rt

#endif  // HOPPER_RT_CORE_PINMODEL_HPP
