#pragma once
// The tilt-table connection options `redlab table` and `redlab run` share (app/docs/table.md).

#include <optional>
#include <string>

#include <CLI/CLI.hpp>

#include "redlab/rig/rig_file.hpp"
#include "redlab/rig/table_controller.hpp"
#include "redlab/rig/table_model.hpp"
#include "redlab/rig/table_text.hpp"

namespace redlab::app {

/// The table connection options: --host/--port/--unit, --rtu DEVICE [--baud], or --rig FILE.
struct TableLinkOptions {
  std::string host{"127.0.0.1"};
  int port{1502};
  int unit{1};
  std::string rtu;
  int baud{115200};
  std::string rig;
  CLI::Option* host_opt{nullptr};
  CLI::Option* port_opt{nullptr};
  CLI::Option* unit_opt{nullptr};
  CLI::Option* rtu_opt{nullptr};
  CLI::Option* baud_opt{nullptr};
  CLI::Option* rig_opt{nullptr};

  /// Registers the options on `cmd` with their exclusions.
  void add_to(CLI::App& cmd);
  /// The controller configuration; loads the rig file when --rig is given (its table section,
  /// limits and name are returned through `rig_out`). Throws rig::RigFileError or
  /// std::invalid_argument with a message naming the option.
  rig::TableControllerConfig resolve(std::optional<rig::RigFile>& rig_out) const;
};

}  // namespace redlab::app
