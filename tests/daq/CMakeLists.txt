# -- codec tests --
redlab_add_test(test_daq_codecs
  SOURCES test_crc16.cpp test_cobs.cpp test_serial_codec.cpp test_can_codec.cpp
  LIBS redlab::daq redlab_test_alloc
  NO_UNITY)  # the serial and CAN codec tests each have their own kWidths, mix and same_set
# The DBC consistency test reads daq/redlab-board.dbc from the source tree.
target_compile_definitions(test_daq_codecs PRIVATE REDLAB_SOURCE_DIR="${PROJECT_SOURCE_DIR}")
# -- transport tests --
redlab_add_test(test_serial_port SOURCES test_serial_port.cpp LIBS redlab::daq)
target_link_libraries(test_serial_port PRIVATE util)  # openpty()
# On the host (no AF_CAN) the bus tests report "skipped: …"; can_socket_in_uml runs the same
# binary inside User-mode Linux on vcan0/vcan1. uml-run exits 77 when UML is unusable, which is a
# skip unless REDLAB_REQUIRE_CAN=1 (CI), where it fails.
redlab_add_test(test_can_socket SOURCES test_can_socket.cpp LIBS redlab::daq)
set(redlab_uml_can_test $<TARGET_FILE:test_can_socket>)
if(REDLAB_SANITIZE)
  # AddressSanitizer's shadow memory does not fit the UML guest's 512 GiB address space, so the
  # guest runs a copy built with UBSan only (the host copy above keeps ASan).
  add_executable(test_can_socket_uml ${PROJECT_SOURCE_DIR}/tests/daq/test_can_socket.cpp
    ${PROJECT_SOURCE_DIR}/daq/src/errors.cpp ${PROJECT_SOURCE_DIR}/daq/src/transport.cpp
    ${PROJECT_SOURCE_DIR}/daq/src/can_socket.cpp
    ${PROJECT_SOURCE_DIR}/daq/src/can_codec.cpp)
  target_include_directories(test_can_socket_uml PRIVATE ${PROJECT_SOURCE_DIR}/daq/include
                             ${PROJECT_SOURCE_DIR}/tests/support)
  target_compile_options(test_can_socket_uml PRIVATE -fno-sanitize=address)
  target_link_options(test_can_socket_uml PRIVATE -fno-sanitize=address)
  target_link_libraries(test_can_socket_uml PRIVATE GTest::gtest GTest::gtest_main)
  redlab_set_warnings(test_can_socket_uml)
  set(redlab_uml_can_test $<TARGET_FILE:test_can_socket_uml>)
endif()
add_test(NAME can_socket_in_uml
         COMMAND ${PROJECT_SOURCE_DIR}/scripts/uml-run --timeout 150 ${redlab_uml_can_test})
set_tests_properties(can_socket_in_uml PROPERTIES SKIP_RETURN_CODE 77 TIMEOUT 200 LABELS integration)
# -- modbus tests --
# Against an in-test libmodbus server over loopback TCP and RTU on a pty pair (openpty: libutil).
redlab_add_test(test_modbus_client SOURCES test_modbus_client.cpp LIBS redlab::daq PkgConfig::MODBUS util)
