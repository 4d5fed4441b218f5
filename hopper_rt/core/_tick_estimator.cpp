// The compiled tick's estimator: placeholder (filled on its branch).

#include "_tick.hpp"

#include <nanobind/nanobind.h>

namespace hopper_tick {

void bind_estimator(nanobind::module_ &) {}

}  // namespace hopper_tick
