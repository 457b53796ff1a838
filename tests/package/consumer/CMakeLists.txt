# A project outside RedLab that uses its estimators the documented way: find_package(RedLab)
# and RedLab::estimators (cmake/RedlabInstall.cmake). tests/package/check-consumer builds it
# against an installed RedLab.
cmake_minimum_required(VERSION 3.25)
project(redlab_consumer CXX)
find_package(RedLab 0.1 REQUIRED)
add_executable(consumer main.cpp)
target_link_libraries(consumer PRIVATE RedLab::estimators)
