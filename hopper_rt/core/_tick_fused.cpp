// The compiled tick's tick: placeholder (filled on its branch).

#include "_tick.hpp"

#include <nanobind/nanobind.h>

namespace hopper_tick {

void bind_tick(nanobind::module_ &) {}

}  // namespace hopper_tick
