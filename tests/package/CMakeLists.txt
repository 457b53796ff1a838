# The install rules and packages of cmake/RedlabInstall.cmake: the Debian packages install into a
# fresh root and run from there, a separate project builds against the installed
# RedLab::estimators, and RedLab configures and links without VTK and Qt (REDLAB_WITH_GUI=OFF).
# Not under the sanitizers: the installed library would carry their runtime into a consumer
# built without them.
if(NOT REDLAB_SANITIZE AND NOT REDLAB_TSAN AND NOT REDLAB_FUZZ)
  add_test(NAME package_deb
    COMMAND ${CMAKE_CURRENT_SOURCE_DIR}/check-deb ${PROJECT_BINARY_DIR} ${PROJECT_VERSION}
            $<$<BOOL:${REDLAB_WITH_WINDOW}>:window>)
  add_test(NAME package_consumer
    COMMAND ${CMAKE_CURRENT_SOURCE_DIR}/check-consumer ${PROJECT_BINARY_DIR})
  add_test(NAME package_without_gui
    COMMAND ${CMAKE_CURRENT_SOURCE_DIR}/check-without-gui ${PROJECT_SOURCE_DIR})
  set_tests_properties(package_without_gui PROPERTIES LABELS package ENVIRONMENT "CXX=${CMAKE_CXX_COMPILER}")
  set_tests_properties(package_deb package_consumer PROPERTIES
    LABELS package ENVIRONMENT "CXX=${CMAKE_CXX_COMPILER}"
    # cpack installs the build; two at once would share its install manifest
    RESOURCE_LOCK redlab_install)
endif()
