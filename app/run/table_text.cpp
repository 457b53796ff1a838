#include "run/table_text.hpp"

#include <stdexcept>

#include <fmt/format.h>

namespace redlab::app {

void TableLinkOptions::add_to(CLI::App& cmd) {
  host_opt = cmd.add_option("--host", host, "Modbus TCP address of the table (numeric)")->capture_default_str();
  port_opt = cmd.add_option("--port", port, "Modbus TCP port")->capture_default_str()->check(CLI::Range(1, 65535));
  unit_opt = cmd.add_option("--unit", unit, "unit id (TCP 0-255, RTU slave address 1-247)")->capture_default_str();
  rtu_opt = cmd.add_option("--rtu", rtu, "Modbus RTU serial device instead of TCP");
  baud_opt = cmd.add_option("--baud", baud, "RTU line rate (bit/s)")->capture_default_str();
  rig_opt = cmd.add_option("--rig", rig, "rig file (rig/docs/rig-file.md): its [table] section");
  rtu_opt->excludes(host_opt)->excludes(port_opt);
  baud_opt->needs(rtu_opt);
  rig_opt->excludes(host_opt)->excludes(port_opt)->excludes(unit_opt)->excludes(rtu_opt)->excludes(baud_opt);
}

rig::TableControllerConfig TableLinkOptions::resolve(std::optional<rig::RigFile>& rig_out) const {
  if (rig_opt->count() > 0) {
    rig_out = rig::load_rig_file(rig);
    return rig::table_controller_config(rig_out->table);
  }
  rig::TableControllerConfig config;
  if (rtu_opt->count() > 0) {
    if (unit < 1 || unit > 247) {
      throw std::invalid_argument(fmt::format("--unit {} is not an RTU slave address; give 1 … 247", unit));
    }
    daq::ModbusRtuEndpoint e;
    e.path = rtu;
    e.baud = static_cast<std::uint32_t>(baud);
    config.link.endpoint = e;
  } else {
    if (unit < 0 || unit > 255) {
      throw std::invalid_argument(fmt::format("--unit {} is not a Modbus TCP unit id; give 0 … 255", unit));
    }
    config.link.endpoint = daq::ModbusTcpEndpoint{host, static_cast<std::uint16_t>(port)};
  }
  config.link.unit_id = unit;
  return config;
}

}  // namespace redlab::app
