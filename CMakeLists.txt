cmake_minimum_required(VERSION 3.0.2)
project(ndt2d_mapping)

# message_generation: the node's services (srv/); their types use built-in fields only,
# so no message package is a build dependency.
find_package(catkin REQUIRED COMPONENTS message_generation)

# The Python package lives in src/ndt2d_mapping (see setup.py); the generated service
# modules join it as ndt2d_mapping.srv (catkin's devel space extends the package).
catkin_python_setup()

add_service_files(
  DIRECTORY srv
  FILES SaveMap.srv SerializeMap.srv DeserializeMap.srv
)
generate_messages()

catkin_package(CATKIN_DEPENDS message_runtime)

# Thin executables: each imports ndt2d_mapping and calls main().
file(GLOB NODE_SCRIPTS RELATIVE ${PROJECT_SOURCE_DIR} scripts/*)
catkin_install_python(PROGRAMS ${NODE_SCRIPTS}
  DESTINATION ${CATKIN_PACKAGE_BIN_DESTINATION}
)

install(DIRECTORY launch urdf worlds config srv
  DESTINATION ${CATKIN_PACKAGE_SHARE_DESTINATION}
)

if(CATKIN_ENABLE_TESTING)
  find_package(rostest REQUIRED)
  file(GLOB ROSTESTS RELATIVE ${PROJECT_SOURCE_DIR} tests/*.test)
  foreach(T ${ROSTESTS})
    add_rostest(${T})
  endforeach()
endif()
