// The compiled tick's controller: placeholder (filled on its branch).

#include "_tick.hpp"

#include <nanobind/nanobind.h>

namespace hopper_tick {

void bind_controller(nanobind::module_ &) {}

}  // namespace hopper_tick
