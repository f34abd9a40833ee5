cmake_minimum_required(VERSION 3.8)
project(bilinear_aod_interfaces)

find_package(ament_cmake REQUIRED)
find_package(rosidl_default_generators REQUIRED)
find_package(std_msgs REQUIRED)

# The .msg files here are the only declaration of these types: the ROS-free graph, the bag
# recorder and msgs_docs/ all read them.
rosidl_generate_interfaces(${PROJECT_NAME}
  "msg/OrientedBox.msg"
  "msg/ViewRequest.msg"
  "msg/NextView.msg"
  "msg/Viewpoint.msg"
  "msg/Detection.msg"
  "msg/EpisodeEvent.msg"
  DEPENDENCIES std_msgs
)

ament_export_dependencies(rosidl_default_runtime)

if(BUILD_TESTING)
  find_package(ament_lint_auto REQUIRED)
  ament_lint_auto_find_test_dependencies()
endif()

ament_package()
