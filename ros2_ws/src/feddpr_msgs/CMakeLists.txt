cmake_minimum_required(VERSION 3.8)
project(feddpr_msgs)

find_package(ament_cmake REQUIRED)
find_package(rosidl_default_generators REQUIRED)
find_package(std_msgs REQUIRED)
find_package(geometry_msgs REQUIRED)

rosidl_generate_interfaces(${PROJECT_NAME}
  "msg/UavState.msg"
  "msg/FleetState.msg"
  "msg/AoiReport.msg"
  "msg/UavAction.msg"
  "msg/TaskArea.msg"
  "msg/FleetObservation.msg"
  "msg/FleetAction.msg"
  "msg/ModelParameters.msg"
  "msg/RoundStatus.msg"
  "msg/EvaluationMetrics.msg"
  "msg/EpisodeMetrics.msg"
  "msg/BridgeStatus.msg"
  "srv/GetGlobalModel.srv"
  "srv/UploadUpdate.srv"
  "srv/ResetEpisode.srv"
  DEPENDENCIES std_msgs geometry_msgs
)

ament_export_dependencies(rosidl_default_runtime)
ament_package()
