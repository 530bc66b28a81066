# biped::core: physics and control. Eigen and the standard library only.
add_library(biped_core
  src/model.cpp
  src/dynamics.cpp
  src/tree.cpp
  src/tree_models.cpp
  src/articulated.cpp
  src/mjcf.cpp
  src/params.cpp
  src/controller.cpp
  src/simulation.cpp
  src/run.cpp
  src/orbit.cpp
  src/push_limit.cpp
  src/scenario.cpp
  src/terrain.cpp)
add_library(biped::core ALIAS biped_core)
target_include_directories(biped_core PUBLIC ${CMAKE_CURRENT_SOURCE_DIR}/include)
target_link_libraries(biped_core PUBLIC Eigen3::Eigen PRIVATE biped_warnings)
target_compile_definitions(biped_core PUBLIC EIGEN_MPL2_ONLY)

# biped::core_io: model files, run summaries and trajectories (JSON and CSV).
add_library(biped_core_io
  io/src/model_json.cpp
  io/src/run_record.cpp
  io/src/sweep.cpp
  io/src/orbit_json.cpp)
add_library(biped::core_io ALIAS biped_core_io)
target_include_directories(biped_core_io PUBLIC ${CMAKE_CURRENT_SOURCE_DIR}/io/include)
find_package(Threads REQUIRED)
target_link_libraries(biped_core_io PUBLIC biped::core nlohmann_json::nlohmann_json
                      PRIVATE Threads::Threads biped_warnings)

add_executable(biped-sim cli/biped_sim.cpp)
target_link_libraries(biped-sim PRIVATE biped::core biped::core_io Threads::Threads biped_warnings)
target_compile_definitions(biped-sim PRIVATE BIPED_VERSION="${PROJECT_VERSION}")
install(TARGETS biped-sim RUNTIME DESTINATION bin)

# the invariants the core asserts are checked in sanitizer builds too (whose RelWithDebInfo
# defines NDEBUG); only the core's own code: Boost's headers under -UNDEBUG give GCC 12 false
# maybe-uninitialized warnings
if(BIPED_SANITIZE)
  target_compile_options(biped_core PRIVATE -UNDEBUG)
  target_compile_options(biped_core_io PRIVATE -UNDEBUG)
endif()
