#include "redlab/rig/rig_file.hpp"

#include <algorithm>
#include <cmath>
#include <fstream>
#include <initializer_list>
#include <sstream>

#include <toml++/toml.h>

#include "redlab/daq/can_codec.hpp"
#include "redlab/daq/serial_port.hpp"
#include "redlab/estimators/number_text.hpp"
#include "redlab/rig/block_file.hpp"

namespace redlab::rig {
namespace {

/// Where a value came from, for messages: "file:line".
std::string at(const std::string& source, const toml::source_region& region) {
  return source + ":" + std::to_string(region.begin.line);
}

[[noreturn]] void fail(const std::string& where, const std::string& field, const std::string& what) {
  throw RigFileError(where + ": " + field + ": " + what);
}

std::string fmt_deg(double v) {
  std::ostringstream s;
  s << v;
  return s.str();
}

/// The keys of `table` must all be in `allowed`; `hint` says what the table takes.
void only_keys(const toml::table& table, std::initializer_list<std::string_view> allowed,
               const std::string& source, const std::string& prefix, const std::string& hint) {
  for (const auto& [key, value] : table) {
    const std::string_view k = key.str();
    if (k == "calibration" && !prefix.empty()) {
      fail(at(source, value.source()), prefix + std::string(k),
           "calibration is a top-level key: put it above the first [table] header (a key after a header "
           "belongs to that table; see rig/docs/rig-file.md, \"Calibration\")");
    }
    if (std::find(allowed.begin(), allowed.end(), k) == allowed.end()) {
      fail(at(source, value.source()), prefix + std::string(k), "unknown key; " + hint);
    }
  }
}

double number(const toml::node& node, const std::string& source, const std::string& field) {
  if (const auto v = node.value<double>()) {
    if (!std::isfinite(*v)) {
      fail(at(source, node.source()), field, "must be a finite number");
    }
    return *v;
  }
  fail(at(source, node.source()), field, "expected a number");
}

std::int64_t integer(const toml::node& node, const std::string& source, const std::string& field,
                     std::int64_t lo, std::int64_t hi) {
  const auto v = node.value_exact<std::int64_t>();
  if (!v) {
    fail(at(source, node.source()), field, "expected an integer");
  }
  if (*v < lo || *v > hi) {
    fail(at(source, node.source()), field,
         std::to_string(*v) + " is out of range; give " + std::to_string(lo) + " … " + std::to_string(hi));
  }
  return *v;
}

std::string text(const toml::node& node, const std::string& source, const std::string& field) {
  const auto v = node.value_exact<std::string>();
  if (!v) {
    fail(at(source, node.source()), field, "expected a string");
  }
  if (v->empty()) {
    fail(at(source, node.source()), field, "must not be empty");
  }
  return *v;
}

const toml::table& sub_table(const toml::table& doc, std::string_view key, const std::string& source,
                             const std::string& what) {
  const toml::node* node = doc.get(key);
  if (node == nullptr) {
    fail(source + ":1", std::string(key), "missing; add a [" + std::string(key) + "] table with " + what);
  }
  const toml::table* t = node->as_table();
  if (t == nullptr) {
    fail(at(source, node->source()), std::string(key), "expected a table [" + std::string(key) + "]");
  }
  return *t;
}

std::optional<SensorModel> parse_model(std::string_view name) {
  if (name == "adxl203") {
    return SensorModel::kAdxl203;
  }
  if (name == "kx67") {
    return SensorModel::kKx67;
  }
  return std::nullopt;
}

SensorModel read_model(const toml::node& node, const std::string& source, const std::string& field) {
  const std::string name = text(node, source, field);
  if (const auto m = parse_model(name)) {
    return *m;
  }
  fail(at(source, node.source()), field,
       "'" + name + "' is not a sensor model; use \"adxl203\" (ADXL-203, dual or single axis) or "
       "\"kx67\" (KX67-041, single axis)");
}

estimators::Block read_block(const toml::node& node, const std::string& source, const std::filesystem::path& base_dir,
                 std::string& spec_out) {
  spec_out = text(node, source, "block");
  const std::string where = at(source, node.source());
  try {
    return resolve_block_relative(spec_out, base_dir);
  } catch (const std::exception& e) {
    fail(where, "block",
         std::string("cannot use '") + spec_out + "' (a preset name, or a block file path relative to the "
         "rig file):\n  " + e.what());
  }
}

RigSensorBoard read_board(const toml::table& t, const estimators::Block& block, const std::string& source) {
  const std::string p = "sensor_board.";
  only_keys(t, {"transport", "device", "baud", "interface", "base_id", "model", "models", "rate_hz"}, source, p,
            "[sensor_board] takes transport, device and baud (serial), interface and base_id (can), "
            "model or models, and rate_hz");
  RigSensorBoard board;
  const std::string where = at(source, t.source());
  const toml::node* transport = t.get("transport");
  if (transport == nullptr) {
    fail(where, p + "transport", "missing; give \"serial\" or \"can\"");
  }
  const std::string kind = text(*transport, source, p + "transport");
  const auto forbid = [&](std::string_view key, const char* why) {
    if (const toml::node* n = t.get(key)) {
      fail(at(source, n->source()), p + std::string(key), why);
    }
  };
  if (kind == "serial") {
    board.transport = BoardTransport::kSerial;
    forbid("interface", "is for transport = \"can\"; a serial board takes device and baud");
    forbid("base_id", "is for transport = \"can\"; a serial board takes device and baud");
    const toml::node* device = t.get("device");
    if (device == nullptr) {
      fail(where, p + "device", "missing; give the serial device, e.g. device = \"/dev/ttyUSB0\"");
    }
    board.device = text(*device, source, p + "device");
    if (const toml::node* baud = t.get("baud")) {
      const auto rate = static_cast<std::uint32_t>(integer(*baud, source, p + "baud", 1, 100'000'000));
      const auto rates = daq::supported_baud_rates();
      if (std::find(rates.begin(), rates.end(), rate) == rates.end()) {
        std::string list;
        for (const std::uint32_t r : rates) {
          list += (list.empty() ? "" : ", ") + std::to_string(r);
        }
        fail(at(source, baud->source()), p + "baud",
             std::to_string(rate) + " is not a supported line rate; use one of " + list);
      }
      board.baud = rate;
    }
  } else if (kind == "can") {
    board.transport = BoardTransport::kCan;
    forbid("device", "is for transport = \"serial\"; a CAN board takes interface and base_id");
    forbid("baud", "is for transport = \"serial\"; the CAN bit rate is set on the interface (ip link)");
    const toml::node* iface = t.get("interface");
    if (iface == nullptr) {
      fail(where, p + "interface", "missing; give the SocketCAN interface, e.g. interface = \"can0\"");
    }
    board.interface = text(*iface, source, p + "interface");
    if (board.interface.size() > 15) {
      fail(at(source, iface->source()), p + "interface",
           "'" + board.interface + "' is longer than 15 characters, the limit of a Linux interface name");
    }
    if (const toml::node* base = t.get("base_id")) {
      const auto id = static_cast<std::uint32_t>(integer(*base, source, p + "base_id", 0, 0x7FF));
      if (!daq::can::is_valid_base_id(id)) {
        fail(at(source, base->source()), p + "base_id",
             std::to_string(id) + " is not a usable base identifier; give a multiple of 16 (0x10) up to "
             "0x7F0, e.g. 0x100 for board node 0");
      }
      board.base_id = id;
    }
  } else {
    fail(at(source, transport->source()), p + "transport",
         "'" + kind + "' is not a board transport; use \"serial\" or \"can\"");
  }

  if (const toml::node* rate = t.get("rate_hz")) {
    const double hz = number(*rate, source, p + "rate_hz");
    if (!(hz > 0.0) || !(hz <= kMaxBoardRate_Hz)) {
      fail(at(source, rate->source()), p + "rate_hz",
           estimators::number_text(hz) + " is not a sample rate; give the board's sample sets per second, above 0 "
           "and at most 100000");
    }
    board.rate_Hz = hz;
  }

  const toml::node* model = t.get("model");
  const toml::node* models = t.get("models");
  if ((model == nullptr) == (models == nullptr)) {
    fail(where, p + "models",
         "give exactly one of model = \"adxl203\" (every sensor) or models = [...] (one per sensor, "
         "block order)");
  }
  const auto n = static_cast<std::size_t>(block.sensor_count());
  if (model != nullptr) {
    board.models.assign(n, read_model(*model, source, p + "model"));
  } else {
    const toml::array* arr = models->as_array();
    if (arr == nullptr) {
      fail(at(source, models->source()), p + "models", "expected an array of model names");
    }
    if (arr->size() != n) {
      fail(at(source, models->source()), p + "models",
           std::to_string(arr->size()) + " models given for a block of " + std::to_string(n) +
           " sensors; give one per sensor, in block order");
    }
    for (std::size_t s = 0; s < n; ++s) {
      board.models.push_back(read_model((*arr)[s], source, p + "models[" + std::to_string(s + 1) + "]"));
    }
  }
  for (std::size_t s = 0; s < n; ++s) {
    const estimators::Sensor& sensor = block.sensor(static_cast<int>(s));
    if (board.models[s] == SensorModel::kKx67 && sensor.kind == estimators::SensorKind::kDualAxis) {
      fail(at(source, (model != nullptr ? model : models)->source()),
           p + (model != nullptr ? std::string("model") : "models[" + std::to_string(s + 1) + "]"),
           "sensor " + std::to_string(s + 1) + " ('" + sensor.name +
           "') is dual-axis, but a KX67-041 has one axis; use \"adxl203\" for it");
    }
  }
  return board;
}

AxisLimits read_range(const toml::node& node, const std::string& source, const std::string& field) {
  const toml::array* arr = node.as_array();
  if (arr == nullptr || arr->size() != 2) {
    fail(at(source, node.source()), field, "expected [min, max] in degrees");
  }
  const double lo = number((*arr)[0], source, field + "[1]");
  const double hi = number((*arr)[1], source, field + "[2]");
  if (!(lo < hi)) {
    fail(at(source, node.source()), field,
         "min " + fmt_deg(lo) + " must be below max " + fmt_deg(hi));
  }
  return {lo * kDegToRad, hi * kDegToRad};
}

RigTable read_table(const toml::table& t, const std::string& source) {
  const std::string p = "table.";
  only_keys(t, {"modbus", "host", "port", "device", "baud", "parity", "unit", "limits"}, source, p,
            "[table] takes modbus, host and port (tcp), device, baud and parity (rtu), unit, and [table.limits]");
  RigTable table;
  const std::string where = at(source, t.source());
  const toml::node* modbus = t.get("modbus");
  if (modbus == nullptr) {
    fail(where, p + "modbus", "missing; give \"tcp\" or \"rtu\"");
  }
  const std::string kind = text(*modbus, source, p + "modbus");
  const auto forbid = [&](std::string_view key, const char* why) {
    if (const toml::node* n = t.get(key)) {
      fail(at(source, n->source()), p + std::string(key), why);
    }
  };
  if (kind == "tcp") {
    forbid("device", "is for modbus = \"rtu\"; a TCP table takes host and port");
    forbid("baud", "is for modbus = \"rtu\"; a TCP table takes host and port");
    forbid("parity", "is for modbus = \"rtu\"; a TCP table takes host and port");
    daq::ModbusTcpEndpoint tcp;
    const toml::node* host = t.get("host");
    if (host == nullptr) {
      fail(where, p + "host", "missing; give the table's address, e.g. host = \"192.168.1.20\"");
    }
    tcp.host = text(*host, source, p + "host");
    if (const toml::node* port = t.get("port")) {
      tcp.port = static_cast<std::uint16_t>(integer(*port, source, p + "port", 1, 65535));
    }
    table.link.endpoint = tcp;
    if (const toml::node* unit = t.get("unit")) {
      table.link.unit_id = static_cast<int>(integer(*unit, source, p + "unit", 0, 255));
    }
  } else if (kind == "rtu") {
    forbid("host", "is for modbus = \"tcp\"; an RTU table takes device, baud and parity");
    forbid("port", "is for modbus = \"tcp\"; an RTU table takes device, baud and parity");
    daq::ModbusRtuEndpoint rtu;
    const toml::node* device = t.get("device");
    if (device == nullptr) {
      fail(where, p + "device", "missing; give the serial device, e.g. device = \"/dev/ttyUSB1\"");
    }
    rtu.path = text(*device, source, p + "device");
    if (const toml::node* baud = t.get("baud")) {
      rtu.baud = static_cast<std::uint32_t>(integer(*baud, source, p + "baud", 1200, 921'600));
    }
    if (const toml::node* parity = t.get("parity")) {
      const std::string par = text(*parity, source, p + "parity");
      if (par != "N" && par != "E" && par != "O") {
        fail(at(source, parity->source()), p + "parity", "'" + par + "' is not a parity; use \"N\", \"E\" or \"O\"");
      }
      rtu.parity = par[0];
    }
    table.link.endpoint = rtu;
    if (const toml::node* unit = t.get("unit")) {
      table.link.unit_id = static_cast<int>(integer(*unit, source, p + "unit", 1, 247));
    }
  } else {
    fail(at(source, modbus->source()), p + "modbus", "'" + kind + "' is not a Modbus link; use \"tcp\" or \"rtu\"");
  }

  if (const toml::node* node = t.get("limits")) {
    const toml::table* lt = node->as_table();
    if (lt == nullptr) {
      fail(at(source, node->source()), p + "limits", "expected a table [table.limits]");
    }
    const std::string lp = p + "limits.";
    only_keys(*lt, {"roll_deg", "pitch_deg", "max_speed_deg_s"}, source, lp,
              "[table.limits] takes roll_deg = [min, max], pitch_deg = [min, max] and max_speed_deg_s");
    TableLimits limits;
    const toml::node* roll = lt->get("roll_deg");
    const toml::node* pitch = lt->get("pitch_deg");
    const toml::node* speed = lt->get("max_speed_deg_s");
    const std::string lwhere = at(source, lt->source());
    if (roll == nullptr || pitch == nullptr || speed == nullptr) {
      fail(lwhere, p + "limits",
           "give all of roll_deg = [min, max], pitch_deg = [min, max] and max_speed_deg_s, or leave "
           "[table.limits] out to use the table's own limits only");
    }
    limits.roll = read_range(*roll, source, lp + "roll_deg");
    limits.pitch = read_range(*pitch, source, lp + "pitch_deg");
    const double v = number(*speed, source, lp + "max_speed_deg_s");
    if (!(v > 0.0)) {
      fail(at(source, speed->source()), lp + "max_speed_deg_s", fmt_deg(v) + " must be positive");
    }
    limits.max_speed_rad_s = v * kDegToRad;
    table.limits = limits;
  }
  return table;
}

}  // namespace

const char* to_string(BoardTransport transport) noexcept {
  switch (transport) {
    case BoardTransport::kSerial:
      return "serial";
    case BoardTransport::kCan:
      return "can";
  }
  return "unknown";
}

RigFile parse_rig_toml(std::string_view text_in, const std::string& source_name,
                       const std::filesystem::path& base_dir) {
  toml::table doc;
  try {
    doc = toml::parse(text_in, source_name);
  } catch (const toml::parse_error& e) {
    throw RigFileError(source_name + ":" + std::to_string(e.source().begin.line) + ":" +
                       std::to_string(e.source().begin.column) + ": not valid TOML: " + std::string(e.description()));
  }
  only_keys(doc, {"name", "description", "block", "calibration", "sensor_board", "table", "mount"}, source_name, "",
            "a rig file has name, description, block, calibration, [sensor_board], [table] and [mount]");

  std::string name = std::filesystem::path(source_name).stem().string();
  if (const toml::node* n = doc.get("name")) {
    name = text(*n, source_name, "name");
  }
  std::string description;
  if (const toml::node* d = doc.get("description")) {
    const auto v = d->value_exact<std::string>();
    if (!v) {
      fail(at(source_name, d->source()), "description", "expected a string");
    }
    description = *v;
  }

  const toml::node* block_node = doc.get("block");
  if (block_node == nullptr) {
    fail(source_name + ":1", "block",
         "missing; give a preset (block = \"n4-octa\") or a block file path relative to the rig file");
  }
  std::string block_spec;
  estimators::Block block = read_block(*block_node, source_name, base_dir, block_spec);

  RigSensorBoard board = read_board(
      sub_table(doc, "sensor_board", source_name, "transport, device or interface, and models"), block, source_name);
  RigTable table = read_table(sub_table(doc, "table", source_name, "modbus, host/port or device, unit"), source_name);

  double yaw = 0.0;
  double pitch = 0.0;
  double roll = 0.0;
  if (const toml::node* m = doc.get("mount")) {
    const toml::table* mt = m->as_table();
    if (mt == nullptr) {
      fail(at(source_name, m->source()), "mount", "expected a table [mount]");
    }
    only_keys(*mt, {"yaw_deg", "pitch_deg", "roll_deg"}, source_name, "mount.",
              "[mount] takes yaw_deg, pitch_deg and roll_deg (z-y'-x'' rotation of block to table)");
    if (const toml::node* v = mt->get("yaw_deg")) {
      yaw = number(*v, source_name, "mount.yaw_deg") * kDegToRad;
    }
    if (const toml::node* v = mt->get("pitch_deg")) {
      pitch = number(*v, source_name, "mount.pitch_deg") * kDegToRad;
    }
    if (const toml::node* v = mt->get("roll_deg")) {
      roll = number(*v, source_name, "mount.roll_deg") * kDegToRad;
    }
  }
  const Mat3 R_BtoT = mount_rotation_zyx(yaw, pitch, roll);

  std::filesystem::path calibration;
  std::string calibration_where;
  if (const toml::node* cal = doc.get("calibration")) {
    calibration = text(*cal, source_name, "calibration");
    if (calibration.is_relative()) {
      calibration = base_dir / calibration;
    }
    calibration_where = at(source_name, cal->source());
  }

  return RigFile{std::filesystem::path{}, std::move(name), std::move(description), std::move(block_spec),
                 std::move(block), std::move(board), std::move(table), R_BtoT, yaw, pitch, roll,
                 std::move(calibration), std::move(calibration_where)};
}

RigFile load_rig_file(const std::filesystem::path& path) {
  RigFile rig = parse_rig_toml(
      read_config_file<RigFileError>(path, "rig", "give the path of a TOML rig file (see rig/docs/rig-file.md)"),
      path.string(), path.parent_path());
  rig.path = path;
  return rig;
}

std::string describe(const daq::ModbusConfig& link) {
  if (const auto* tcp = std::get_if<daq::ModbusTcpEndpoint>(&link.endpoint)) {
    return "tcp " + tcp->host + ":" + std::to_string(tcp->port) + " unit " + std::to_string(link.unit_id);
  }
  const auto& rtu = std::get<daq::ModbusRtuEndpoint>(link.endpoint);
  return "rtu " + rtu.path + " " + std::to_string(rtu.baud) + " unit " + std::to_string(link.unit_id);
}

}  // namespace redlab::rig
