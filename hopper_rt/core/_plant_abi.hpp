// The simulated plant's control period as plain C calls, so that the fused tick (the _modelcore
// extension) can drive the simulator's compiled step (the _simcore extension) in one loop of
// ticks: a run on the simulated rig in blocks (hopper_rt/runtime/loop.py, Runtime.run).
//
// SimCore.plant_period(sim) returns a PyCapsule named PLANT_CAPSULE that holds a PlantPeriod*.
// Only doubles, a status code and a C string cross between the two extensions: no C++
// exception, no Python object. Units: SI, angles in rad.

#pragma once

#define HOPPER_PLANT_CAPSULE "hopper_rt.PlantPeriod.v1"

namespace hopper_plant {

// What a call returns.
enum Status {
  OK = 0,            // done by the compiled step
  PYTHON_STEP = 1,   // the Python path took this control period (the block should end here)
  WRITE_FAILED = 2,  // the Python path raised, as a driver's write does: the message in error()
  PYTHON_ERROR = 3,  // a Python error is set (propagate it)
};

struct PlantPeriod {
  void *self;
  // Take the simulator's state in (the start of a block).
  int (*begin)(void *self);
  // Hold the hip and knee torque commands [N m] for one control period.
  int (*step)(void *self, double tau_hip, double tau_knee);
  // Put the state back into the simulator, its events replayed (the end of a block).
  int (*end)(void *self);
  // The message of the last WRITE_FAILED.
  const char *(*error)(void *self);
  // What the last period left, updated in place by each call:
  const double *meas;     // 9: t_s, seq, q_hip, q_knee, dq_hip, dq_knee, tau_hip, tau_knee, contact
  const double *q;        // 3: the true configuration (rail height, hip, knee)
  const double *v;        // 3: the true velocity
  const double *applied;  // 2: the drive torques the step applied (hip, knee)
  const double *grf;      // 2: the ground's force on the foot at the step's end (x, y)
};

}  // namespace hopper_plant
