# redlab::gui — drawing: line plots written to PNG offscreen (for study reports). VTK stays
# behind the .cpp files: the public headers use only the standard library. Without
# REDLAB_WITH_GUI it is drawing_not_built.cpp: the same API, refusing to draw, with no VTK or X11.
if(REDLAB_WITH_GUI)
  add_library(redlab_gui
    src/line_plot.cpp
    src/offscreen_display.cpp
  )
  # VTK's and X11's imported targets give SYSTEM include directories, so -Werror stays on our code.
  target_link_libraries(redlab_gui PRIVATE ${VTK_LIBRARIES} X11::X11)
  vtk_module_autoinit(TARGETS redlab_gui MODULES ${VTK_LIBRARIES})
else()
  add_library(redlab_gui src/drawing_not_built.cpp)
endif()
add_library(redlab::gui ALIAS redlab_gui)
target_include_directories(redlab_gui PUBLIC
  $<BUILD_INTERFACE:${CMAKE_CURRENT_SOURCE_DIR}/include>)
redlab_set_warnings(redlab_gui)

# redlab::window — the bench's window (`redlab gui`): Qt 5 Widgets with VTK's
# QVTKOpenGLNativeWidget. Presentation only: it drives the Session (rig/runtime) through its
# commands and reads its snapshots. Headers are private to gui/ ("window/…"); the window's
# users are app/ and tests/gui.
if(REDLAB_WITH_WINDOW)
  add_library(redlab_window
    # -- shared: look, and the controls' route to the Session --
    window/window_style.cpp
    window/command_port.cpp
    # -- the window's frame and its 3D view --
    window/scene_view.cpp
    window/bench_window.cpp
    window/bench_views.cpp
    # -- panels --
    window/panels/panel_support.cpp
    window/panels/connection_panel.cpp
    window/panels/table_panel.cpp
    window/panels/estimators_panel.cpp
    window/panels/fdi_panel.cpp
    window/panels/fault_injection_panel.cpp
    window/panels/recording_panel.cpp
    # -- live charts: decimation and the chart view --
    window/chart_decimator.cpp
    window/chart_view.cpp
    # -- wizard: the calibration wizard as pages --
    window/wizard/calibration_pages.cpp
    # -- replay: open, play, pause, speed and seek a session file --
    window/replay/replay_panel.cpp
    # -- replay in the window: the window follows the replay panel's Session --
    window/replay/replay_bench.cpp
  )
  add_library(redlab::window ALIAS redlab_window)
  set_target_properties(redlab_window PROPERTIES AUTOMOC ON)
  target_include_directories(redlab_window PUBLIC $<BUILD_INTERFACE:${CMAKE_CURRENT_SOURCE_DIR}>)
  target_link_libraries(redlab_window PUBLIC Qt5::Widgets redlab::rig redlab::estimators ${VTK_LIBRARIES}
    PRIVATE redlab::gui fmt::fmt)
  redlab_set_warnings(redlab_window)
  vtk_module_autoinit(TARGETS redlab_window MODULES ${VTK_LIBRARIES})
endif()
