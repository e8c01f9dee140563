cmake_minimum_required(VERSION 3.8)
project(dcur_interfaces)

find_package(ament_cmake REQUIRED)
find_package(rosidl_default_generators REQUIRED)

rosidl_generate_interfaces(${PROJECT_NAME}
  "msg/Transition.msg"
  "msg/TransitionBatch.msg"
  "msg/EpisodeResult.msg"
  "msg/EvaluationResult.msg"
  "msg/StudentProgress.msg"
  "msg/CurriculumWindow.msg"
  "msg/PlayerInfo.msg"
  "srv/ResetEnv.srv"
  "srv/StepEnv.srv"
  "srv/DescribeEnv.srv"
  "srv/ActEnv.srv"
  "srv/Record.srv"
  "srv/FetchBatch.srv"
  "srv/FetchRecorded.srv"
)

ament_export_dependencies(rosidl_default_runtime)
ament_package()
