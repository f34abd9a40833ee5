# Fast DDS interop programs of bilinear_aod.
#
# The types are generated at build time, never committed: bilinear_aod.graph.idl writes the
# IDL of the graph's messages from the typestore (the .msg files plus the Jazzy standard
# types), then fastddsgen turns it into Fast DDS type support. Configure with
#   cmake -S interop -B .ci/build/interop -DAOD_PYTHON=$PWD/.venv/bin/python
# (.ci/interop_setup.sh does this).

cmake_minimum_required(VERSION 3.16)
project(bilinear_aod_interop CXX)

set(CMAKE_CXX_STANDARD 17)
set(CMAKE_CXX_STANDARD_REQUIRED ON)
if(NOT CMAKE_BUILD_TYPE)
  set(CMAKE_BUILD_TYPE Release)
endif()

find_package(fastcdr REQUIRED)
find_package(fastrtps REQUIRED)
find_program(FASTDDSGEN fastddsgen REQUIRED)
set(AOD_PYTHON "python3" CACHE FILEPATH "Python with bilinear_aod and its dependencies")

get_filename_component(AOD_REPO "${CMAKE_CURRENT_SOURCE_DIR}/.." ABSOLUTE)
set(GEN "${CMAKE_CURRENT_BINARY_DIR}/gen")
file(GLOB AOD_MSG_FILES "${AOD_REPO}/ros2_ws/src/bilinear_aod_interfaces/msg/*.msg")
set(AOD_IDL_SOURCES
  "${AOD_REPO}/bilinear_aod/graph/idl.py"
  "${AOD_REPO}/bilinear_aod/graph/types.py"
  "${AOD_REPO}/bilinear_aod/interfaces/__init__.py")

add_custom_command(
  OUTPUT "${GEN}/aod_types.idl"
  COMMAND ${CMAKE_COMMAND} -E make_directory "${GEN}"
  COMMAND ${CMAKE_COMMAND} -E env "PYTHONPATH=${AOD_REPO}"
    "${AOD_PYTHON}" -m bilinear_aod.graph.idl "${GEN}/aod_types.idl"
  DEPENDS ${AOD_MSG_FILES} ${AOD_IDL_SOURCES}
  COMMENT "IDL of the graph types from the typestore"
  VERBATIM)

set(AOD_GENERATED
  "${GEN}/aod_types.cxx"
  "${GEN}/aod_types.h"
  "${GEN}/aod_typesPubSubTypes.cxx"
  "${GEN}/aod_typesPubSubTypes.h")
add_custom_command(
  OUTPUT ${AOD_GENERATED}
  COMMAND "${FASTDDSGEN}" -replace -d "${GEN}" "${GEN}/aod_types.idl"
  DEPENDS "${GEN}/aod_types.idl"
  COMMENT "Fast DDS type support from the IDL (fastddsgen)"
  VERBATIM)

add_executable(aod_fastdds aod_fastdds.cpp "${GEN}/aod_types.cxx" "${GEN}/aod_typesPubSubTypes.cxx")
target_include_directories(aod_fastdds PRIVATE "${GEN}")
target_link_libraries(aod_fastdds PRIVATE fastrtps fastcdr)
