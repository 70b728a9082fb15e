# Builds the native bridge (native/bridge.cpp) during `pip install .`.
# Headers and libraries come from the PyPI wheels of libpinocchio, cmeel-eigen and casadi,
# installed into pip's isolated build environment (pyproject.toml, build-system.requires).
# Recipe and measurements: ../shared/spec/native-bridge-findings.md.
cmake_minimum_required(VERSION 3.18)
project(armocp_bridge LANGUAGES NONE)

# A missing compiler is the most likely failure on a fresh machine: say which one and how.
include(CheckLanguage)
check_language(CXX)
if(NOT CMAKE_CXX_COMPILER)
  message(FATAL_ERROR "armocp: no C++17 compiler found. The native bridge needs g++ (>= 9): "
                      "on Debian/Ubuntu `apt-get install g++`, then run the install command again.")
endif()
enable_language(CXX)

find_package(Python COMPONENTS Interpreter REQUIRED)

# Ask the build Python where the wheels put their files.
execute_process(
  COMMAND "${Python_EXECUTABLE}" -c
    "import importlib.util, os, sys; c=importlib.util.find_spec('casadi'); p=[os.path.join(d,'cmeel.prefix') for d in sys.path if os.path.isdir(os.path.join(d,'cmeel.prefix'))]; print(os.path.dirname(c.origin) if c else ''); print(p[0] if p else '')"
  OUTPUT_VARIABLE _prefixes OUTPUT_STRIP_TRAILING_WHITESPACE RESULT_VARIABLE _rc)
string(REPLACE "\n" ";" _prefixes "${_prefixes}")
list(GET _prefixes 0 CASADI_DIR)
list(GET _prefixes 1 CMEEL_PREFIX)
if(NOT _rc EQUAL 0 OR CASADI_DIR STREQUAL "" OR CMEEL_PREFIX STREQUAL "")
  message(FATAL_ERROR "armocp: casadi (${CASADI_DIR}) or the cmeel prefix of libpinocchio (${CMEEL_PREFIX}) "
                      "was not found in the build environment of ${Python_EXECUTABLE}")
endif()
if(NOT EXISTS "${CMEEL_PREFIX}/include/pinocchio/autodiff/casadi.hpp")
  message(FATAL_ERROR "armocp: Pinocchio's CasADi headers are missing under ${CMEEL_PREFIX}")
endif()
message(STATUS "armocp: casadi at ${CASADI_DIR}; pinocchio at ${CMEEL_PREFIX}")

add_library(armocp_bridge SHARED native/bridge.cpp)
set_target_properties(armocp_bridge PROPERTIES
  CXX_STANDARD 17 CXX_STANDARD_REQUIRED ON
  CXX_VISIBILITY_PRESET hidden
  # -O1: as fast to build as -O0, 14x smaller objects; -O2 costs more for nothing here
  # (building the symbolic graph takes well under 0.1 s at any level).
  COMPILE_OPTIONS "-O1;-ffile-prefix-map=${CMAKE_SOURCE_DIR}=."
  # installed into site-packages/armocp/, next to the wheels' own libraries
  BUILD_WITH_INSTALL_RPATH ON
  INSTALL_RPATH "$ORIGIN/../cmeel.prefix/lib:$ORIGIN/../casadi")
target_compile_definitions(armocp_bridge PRIVATE
  NDEBUG
  BOOST_MPL_LIMIT_LIST_SIZE=30 BOOST_MPL_LIMIT_VECTOR_SIZE=30
  BOOST_MPL_CFG_NO_PREPROCESSED_HEADERS BOOST_FUSION_INVOKE_MAX_ARITY=12
  PINOCCHIO_ENABLE_TEMPLATE_INSTANTIATION
  # must match how libcasadi was built (refcounts are std::atomic with CASADI_WITH_THREAD)
  CASADI_SNPRINTF=snprintf CASADI_WITH_THREADSAFE_SYMBOLICS CASADI_WITH_THREAD)
# cmeel dirs first: casadi ships its own Eigen, which must not win over cmeel-eigen
target_include_directories(armocp_bridge PRIVATE
  "${CMEEL_PREFIX}/include" "${CMEEL_PREFIX}/include/eigen3" "${CASADI_DIR}/include")
target_link_libraries(armocp_bridge PRIVATE
  "${CMEEL_PREFIX}/lib/libpinocchio_default.so" "${CASADI_DIR}/libcasadi.so")
target_link_options(armocp_bridge PRIVATE "LINKER:--as-needed" "LINKER:--no-undefined")

install(TARGETS armocp_bridge LIBRARY DESTINATION armocp)
