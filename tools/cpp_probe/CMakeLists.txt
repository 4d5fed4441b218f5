# The C++ option of issue 17, measured (not part of the package): nanobind against the
# Pinocchio C++ library of the pin wheel (its cmeel prefix) and Eigen from cmeel-eigen.
# LINK_PIN=ON: Pinocchio's explicit template instantiations (libpinocchio_default.so);
# OFF: header-only. run.sh configures, builds and times it.
cmake_minimum_required(VERSION 3.18)
project(cpp_probe LANGUAGES CXX)
find_package(Python 3.11 COMPONENTS Interpreter Development.Module REQUIRED)
execute_process(COMMAND "${Python_EXECUTABLE}" -m nanobind --cmake_dir
                OUTPUT_STRIP_TRAILING_WHITESPACE OUTPUT_VARIABLE nanobind_ROOT)
find_package(nanobind CONFIG REQUIRED)
option(LINK_PIN "link libpinocchio_default (explicit instantiations)" ON)
nanobind_add_module(cpp_probe NB_STATIC NOMINSIZE probe.cpp)
target_include_directories(cpp_probe PRIVATE ${PIN_PREFIX}/include ${EIGEN_PREFIX}/include/eigen3)
target_compile_definitions(cpp_probe PRIVATE BOOST_MPL_LIMIT_LIST_SIZE=30
  BOOST_MPL_LIMIT_VECTOR_SIZE=30 BOOST_MPL_CFG_NO_PREPROCESSED_HEADERS
  BOOST_FUSION_INVOKE_MAX_ARITY=12)
if(LINK_PIN)
  target_compile_definitions(cpp_probe PRIVATE PINOCCHIO_ENABLE_TEMPLATE_INSTANTIATION)
  target_link_libraries(cpp_probe PRIVATE ${PIN_PREFIX}/lib/libpinocchio_default.so)
endif()
