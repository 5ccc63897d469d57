cmake_minimum_required(VERSION 3.10)
project(bagger_msgs)

find_package(ament_cmake REQUIRED)
find_package(rosidl_default_generators REQUIRED)
find_package(std_msgs REQUIRED)

rosidl_generate_interfaces(${PROJECT_NAME}
  "msg/Observation.msg"
  "msg/Command.msg"
  "msg/Decision.msg"
  "msg/EpisodeEvent.msg"
  "msg/ArbiterStatus.msg"
  "msg/PolicyUpdate.msg"
  "msg/QueriedSample.msg"
  "msg/ExpertRequest.msg"
  "msg/Handover.msg"
  "msg/FleetQuery.msg"
  "msg/FleetProgress.msg"
  "msg/FleetAck.msg"
  "msg/FleetModel.msg"
  "msg/ExpertDeferral.msg"
  DEPENDENCIES std_msgs
)

# The PyPI wheels export *__rosidl_generator_py targets whose include directories name the
# machine the wheels were built on (/opt/python/...). CMake's generate step fails on a path
# that does not exist, so drop those entries (see shared/ros2-from-pypi.md).
get_property(_bagger_imported DIRECTORY PROPERTY IMPORTED_TARGETS)
foreach(_t IN LISTS _bagger_imported)
  get_target_property(_dirs ${_t} INTERFACE_INCLUDE_DIRECTORIES)
  if(_dirs)
    list(FILTER _dirs EXCLUDE REGEX "^/opt/python/")
    set_target_properties(${_t} PROPERTIES INTERFACE_INCLUDE_DIRECTORIES "${_dirs}")
  endif()
endforeach()

ament_export_dependencies(rosidl_default_runtime)
ament_package()
