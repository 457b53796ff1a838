# -- line plots rendered to PNG and read back --
redlab_add_test(test_gui_line_plot
  SOURCES test_line_plot.cpp
  LIBS redlab::gui VTK::IOImage VTK::CommonDataModel)
# -- the private X display for machines without one --
# (X11 for the test's own clients, with and without the private Xvfb's auth cookie.)
redlab_add_test(test_gui_offscreen_display
  SOURCES test_offscreen_display.cpp
  LIBS redlab::gui X11::X11)
# The window's tests (redlab::window) are built with it (REDLAB_WITH_WINDOW).
if(REDLAB_WITH_WINDOW)
  # -- panels --
  redlab_add_test(test_gui_panels
    SOURCES test_panels.cpp
    LIBS redlab::window redlab::gui Qt5::Test)
  # -- wizard --
  # The calibration wizard's pages on an in-process simulated rig: a 6-position plan run to its
  # results, a diff against a previous file, a saved file read back; a refused plan; Cancel.
  redlab_add_test(test_gui_wizard_pages
    SOURCES test_wizard_pages.cpp
    LIBS redlab::window redlab::gui Qt5::Test)
  # -- replay --
  # The replay panel on a synthetic recording: play, pause (the clock stops), seek forward and
  # backward (at the last set before the time), a file that is not a session refused.
  redlab_add_test(test_gui_replay_panel
    SOURCES test_replay_panel.cpp
    LIBS redlab::window redlab::gui Qt5::Test)
endif()
# -- live charts: decimation (pure) and the chart view over a streaming session (screenshots) --
if(REDLAB_WITH_WINDOW)
  redlab_add_test(test_gui_chart_decimator
    SOURCES test_chart_decimator.cpp
    LIBS redlab::window)
  redlab_add_test(test_gui_chart_view
    SOURCES test_chart_view.cpp
    LIBS redlab::window redlab::gui Qt5::Test)
endif()
# -- the window's frame and 3D view: screenshots of the main states, under Xvfb --
if(REDLAB_WITH_WINDOW)
  redlab_add_test(test_gui_window
    SOURCES test_window_screens.cpp
    LIBS redlab::window redlab::gui Qt5::Test)
endif()
