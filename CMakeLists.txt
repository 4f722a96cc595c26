cmake_minimum_required(VERSION 3.0.2)
project(ndt2d_mapping)

find_package(catkin REQUIRED)

# The Python package lives in src/ndt2d_mapping (see setup.py).
catkin_python_setup()

catkin_package()

# Thin executables: each imports ndt2d_mapping and calls main().
file(GLOB NODE_SCRIPTS RELATIVE ${PROJECT_SOURCE_DIR} scripts/*)
catkin_install_python(PROGRAMS ${NODE_SCRIPTS}
  DESTINATION ${CATKIN_PACKAGE_BIN_DESTINATION}
)

install(DIRECTORY launch urdf worlds config
  DESTINATION ${CATKIN_PACKAGE_SHARE_DESTINATION}
)

if(CATKIN_ENABLE_TESTING)
  find_package(rostest REQUIRED)
  file(GLOB ROSTESTS RELATIVE ${PROJECT_SOURCE_DIR} tests/*.test)
  foreach(T ${ROSTESTS})
    add_rostest(${T})
  endforeach()
endif()
