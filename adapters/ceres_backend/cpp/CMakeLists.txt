# rbench's Ceres helper (adapters/ceres_backend): `make ceres` configures and builds it into
# build/ceres/rbench_ceres.  Needs Debian's libceres-dev (Ceres 2.1, with SuiteSparse) and
# nlohmann-json3-dev.
cmake_minimum_required(VERSION 3.16)
project(rbench_ceres LANGUAGES CXX)

if(NOT CMAKE_BUILD_TYPE)
  set(CMAKE_BUILD_TYPE Release CACHE STRING "Build type" FORCE)
endif()
set(CMAKE_CXX_FLAGS_RELEASE "-O2 -DNDEBUG")
set(CMAKE_CXX_STANDARD 17)
set(CMAKE_CXX_STANDARD_REQUIRED ON)
set(CMAKE_CXX_EXTENSIONS OFF)

find_package(Ceres 2.1 REQUIRED)
find_package(nlohmann_json 3 REQUIRED)

add_executable(rbench_ceres rbench_ceres.cc losses.h pose_graph.h)
target_compile_options(rbench_ceres PRIVATE -Wall -Wextra)
target_link_libraries(rbench_ceres PRIVATE Ceres::ceres nlohmann_json::nlohmann_json)
