# Installing RedLab, its Debian package, and the estimators library for other CMake projects.
#
#   cmake --install build --prefix DIR     the binary, the docs, the lab manuals, the example
#                                          rigs, blocks and studies, the man page, and the
#                                          estimators library with its headers and CMake package
#   scripts/package                        two Debian packages: redlab_VERSION_amd64.deb (the
#                                          program, docs, manuals and examples) and
#                                          redlab-estimators-dev_VERSION_amd64.deb (the library)
#
# Another project uses the estimators with
#   find_package(RedLab 0.1 REQUIRED)  and  target_link_libraries(app PRIVATE RedLab::estimators)
# (tests/package/consumer is such a project; tests/package checks the .deb and the consumer).
include(GNUInstallDirs)
# Installing (and cpack, which installs) copies what the build made and does not build `all`
# first: tests/package runs cpack from the test suite, after the build.
set(CMAKE_SKIP_INSTALL_ALL_DEPENDENCY ON)
include(CMakePackageConfigHelpers)

set(redlab_doc_dir ${CMAKE_INSTALL_DOCDIR})
set(redlab_cmake_dir ${CMAKE_INSTALL_LIBDIR}/cmake/RedLab)

# -- the program --
install(TARGETS redlab RUNTIME DESTINATION ${CMAKE_INSTALL_BINDIR} COMPONENT redlab)
install(FILES app/docs/redlab.1 DESTINATION ${CMAKE_INSTALL_MANDIR}/man1 COMPONENT redlab)

# -- what a user reads and copies: the docs keep the paths `redlab --help` names (app/docs/run.md) --
install(FILES README.md DESTINATION ${redlab_doc_dir} COMPONENT redlab)
foreach(docs app/docs daq/docs rig/docs lab_manuals docs)
  install(DIRECTORY ${docs}/ DESTINATION ${redlab_doc_dir}/${docs} COMPONENT redlab)
endforeach()
foreach(examples rig/blocks rig/rigs rig/studies)
  install(DIRECTORY ${examples}/ DESTINATION ${redlab_doc_dir}/examples/${examples} COMPONENT redlab)
endforeach()

# -- the estimators library: pure math (Eigen only), for other projects --
set_target_properties(redlab_estimators PROPERTIES EXPORT_NAME estimators)
target_include_directories(redlab_estimators PUBLIC $<INSTALL_INTERFACE:${CMAKE_INSTALL_INCLUDEDIR}>)
install(TARGETS redlab_estimators EXPORT RedLabTargets
  ARCHIVE DESTINATION ${CMAKE_INSTALL_LIBDIR} COMPONENT estimators)
install(DIRECTORY estimators/include/redlab DESTINATION ${CMAKE_INSTALL_INCLUDEDIR} COMPONENT estimators)
install(EXPORT RedLabTargets NAMESPACE RedLab:: DESTINATION ${redlab_cmake_dir} COMPONENT estimators)
configure_package_config_file(cmake/RedLabConfig.cmake.in ${CMAKE_CURRENT_BINARY_DIR}/RedLabConfig.cmake
  INSTALL_DESTINATION ${redlab_cmake_dir})
write_basic_package_version_file(${CMAKE_CURRENT_BINARY_DIR}/RedLabConfigVersion.cmake
  COMPATIBILITY SameMinorVersion)
install(FILES ${CMAKE_CURRENT_BINARY_DIR}/RedLabConfig.cmake ${CMAKE_CURRENT_BINARY_DIR}/RedLabConfigVersion.cmake
  DESTINATION ${redlab_cmake_dir} COMPONENT estimators)

# -- the Debian packages: one per component, with the runtime dependencies from dpkg-shlibdeps --
set(CPACK_GENERATOR DEB)
set(CPACK_DEB_COMPONENT_INSTALL ON)
set(CPACK_COMPONENTS_ALL redlab estimators)
set(CPACK_DEBIAN_REDLAB_PACKAGE_NAME redlab)
set(CPACK_DEBIAN_ESTIMATORS_PACKAGE_NAME redlab-estimators-dev)
set(CPACK_DEBIAN_ESTIMATORS_PACKAGE_SECTION libdevel)
set(CPACK_DEBIAN_ESTIMATORS_PACKAGE_DEPENDS "libeigen3-dev (>= 3.4)")
set(CPACK_COMPONENT_ESTIMATORS_DESCRIPTION
  "RedLab's estimators: block geometry, the six estimators, parity-space fault detection and\n calibration fitting, as a static C++20 library with a CMake package (find_package(RedLab)).")
set(CPACK_PACKAGE_NAME redlab)
set(CPACK_PACKAGE_VENDOR "RedLab")
set(CPACK_PACKAGE_CONTACT "RedLab maintainers <redlab@localhost>")
set(CPACK_PACKAGE_DESCRIPTION_SUMMARY "Lab bench for redundant blocks of inertial sensors")
set(CPACK_DEBIAN_PACKAGE_DESCRIPTION
  "RedLab drives a tilt table with a block of skewed accelerometers, calibrates it, runs six\n estimators and a parity-space fault detector live, and records and replays sessions. A\n simulated rig stands in when no hardware is attached. Includes the lab manuals.")
set(CPACK_DEBIAN_FILE_NAME DEB-DEFAULT)  # redlab_VERSION_amd64.deb
set(CPACK_DEBIAN_PACKAGE_SECTION science)
set(CPACK_DEBIAN_PACKAGE_SHLIBDEPS ON)
# Not found by dpkg-shlibdeps: what redlab runs or loads by name (Xvfb for plots and the window
# without a display, and Mesa's software OpenGL that renders there).
if(REDLAB_WITH_GUI)
  set(CPACK_DEBIAN_REDLAB_PACKAGE_DEPENDS "xvfb, libgl1-mesa-dri")
endif()
set(CPACK_STRIP_FILES ON)
set(CPACK_PACKAGING_INSTALL_PREFIX /usr)
include(CPack)
