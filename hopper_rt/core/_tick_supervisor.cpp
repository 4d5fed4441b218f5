// The compiled tick's supervisor: placeholder (filled on its branch).

#include "_tick.hpp"

#include <nanobind/nanobind.h>

namespace hopper_tick {

void bind_supervisor(nanobind::module_ &) {}

}  // namespace hopper_tick
