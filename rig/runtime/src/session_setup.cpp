#include "redlab/rig/session_setup.hpp"

#include <cmath>
#include <optional>

#include <fmt/format.h>

#include "redlab/estimators/number_text.hpp"
#include "redlab/rig/block_file.hpp"
#include "redlab/rig/calibration_apply.hpp"
#include "redlab/rig/sim_calibration.hpp"

namespace redlab::rig {

namespace {
/// Table status polling period: fast enough that the truth follows a move within one dashboard
/// frame (100 ms), slow enough to be a few requests a second on a shared RS-485 line.
constexpr std::chrono::milliseconds kTablePollPeriod{50};

/// A calibration file loaded and applied to `block`; every error becomes a SessionSetupError
/// starting with `where` ("--cal" or the rig file's "file:line: calibration").
struct LoadedCalibration {
  CalibrationFile file;
  AppliedCalibration applied;
};
LoadedCalibration load_calibration(const std::filesystem::path& path, const estimators::Block& block,
                                   const std::string& where) {
  try {
    CalibrationFile file = load_calibration_file(path);
    AppliedCalibration applied = apply_calibration(file, block);
    return LoadedCalibration{std::move(file), std::move(applied)};
  } catch (const CalibrationFileError& e) {
    throw SessionSetupError(fmt::format("{}: {}", where, e.what()));
  }
}

/// "calibration file cal.toml (table calibration of block 'n4-octa' on simulated rig,
/// 2025-03-01T14:05:09Z, plan 24): fitted axes (up to 0.84° from nominal), biases, scales and R".
std::string calibration_line(const LoadedCalibration& cal) {
  const CalibrationFile& f = cal.file;
  return fmt::format("calibration file {} ({} calibration of block '{}' on {}, {}, plan {}): fitted axes (up to "
                     "{:.2f}° from nominal), biases, scales and R",
                     f.path.string(), to_string(f.mode), f.provenance.block, f.provenance.rig, f.provenance.date_utc,
                     f.provenance.plan, cal.applied.largest_axis_change_rad * kRadToDeg) +
         (f.table_offsets ? fmt::format("; the truth takes the table's offsets (roll {:.4f}°, pitch {:.4f}°)",
                                        f.table_offsets->roll_rad * kRadToDeg, f.table_offsets->pitch_rad * kRadToDeg)
                          : std::string());
}

/// The table's offsets a calibration file gives the truth (zero without).
estimators::TableOffsets offsets_of(const CalibrationFile& f) {
  return f.table_offsets ? estimators::TableOffsets{f.table_offsets->roll_rad, f.table_offsets->pitch_rad}
                         : estimators::TableOffsets{};
}
}  // namespace

SessionConfig simulated_session_config(const SimBenchOptions& o) {
  estimators::Block block = [&] {
    try {
      return resolve_block(o.block);
    } catch (const std::exception& e) {
      throw SessionSetupError(fmt::format("--block: {}", e.what()));
    }
  }();
  if (!(o.rate_Hz >= kSimMinRate_Hz && o.rate_Hz <= kSimMaxRate_Hz)) {
    throw SessionSetupError(fmt::format("--rate {} is out of range; give {} … {} Hz", estimators::number_text(o.rate_Hz),
                                        estimators::number_text(kSimMinRate_Hz), estimators::number_text(kSimMaxRate_Hz)));
  }
  // `redlab sim` puts an ADXL-203 on every sensor and mounts the block square on the table.
  const std::vector<SensorModel> models(static_cast<std::size_t>(block.sensor_count()), SensorModel::kAdxl203);
  std::string calibration_text;
  std::optional<LivePipeline::Config> pc;
  estimators::TableOffsets truth_offsets{};
  // The output filters correlate successive samples' noise; the detector's window sums need it.
  double noise_correlation = nominal_noise_correlation(block, models, o.rate_Hz);
  if (!o.calibration.empty()) {
    if (o.nominal) {
      throw SessionSetupError(
          "--cal and --nominal exclude each other: --cal converts with the calibration file, --nominal with the "
          "datasheet figures; give one of them");
    }
    const LoadedCalibration cal = load_calibration(o.calibration, block, "--cal");
    calibration_text = calibration_line(cal);
    // c, the noise's integrated autocorrelation, holds at the rate it was measured at; R does not
    // depend on the rate (the output filter sets it). At another rate use the filter's ρ.
    const double cal_rate_Hz = cal.file.provenance.sample_rate_Hz;
    if (std::abs(cal_rate_Hz - o.rate_Hz) <= 1e-9 * o.rate_Hz) {
      noise_correlation = cal.applied.noise_correlation;
    } else {
      calibration_text += fmt::format("; its noise correlation was measured at {} Hz, so the detector uses the "
                                      "output filter's at {} Hz",
                                      estimators::number_text(cal_rate_Hz), estimators::number_text(o.rate_Hz));
    }
    pc.emplace(cal.applied.block, cal.applied.conversion, cal.applied.noise);
    truth_offsets = offsets_of(cal.file);
  } else if (o.unit_spread && !o.nominal) {
    const SimTruthCalibration cal = [&] {
      try {
        return sim_truth_calibration(block, models, o.seed, SimRigConfig{}.temperature_degC);
      } catch (const std::exception& e) {
        throw SessionSetupError(
            fmt::format("cannot read the simulator's units for the calibration: {}; try --nominal", e.what()));
      }
    }();
    calibration_text = fmt::format(
        "units with spread, converted with the simulator's own unit parameters (seed {}): true axes (up to {:.2f}° "
        "from nominal), 0 g levels, sensitivities and noise; --nominal uses the datasheet conversion",
        o.seed, cal.largest_axis_change_rad * kRadToDeg);
    pc.emplace(cal.block, cal.conversion, cal.noise);
  } else {
    calibration_text = o.unit_spread
                           ? "nominal conversion of units with spread (datasheet; --nominal)"
                           : "nominal conversion; the simulated units are datasheet-typical (no unit spread), so it "
                             "is exact";
    pc.emplace(block, nominal_conversions(block, models), nominal_channel_noise(block, models));
  }
  pc->nominal_sample_period_s = 1.0 / o.rate_Hz;
  pc->bank.fdi.noise_correlation = noise_correlation;

  SessionConfig c(std::move(*pc));
  if (o.exe.empty()) {
    SimRigConfig sim;
    sim.block = block;
    sim.models = models;
    sim.unit_spread = o.unit_spread;
    sim.seed = o.seed;
    sim.rate_Hz = o.rate_Hz;
    sim.modbus_port = 0;
    sim.table_offsets = o.table_tilt;
    c.sim = std::move(sim);
  } else {
    SimProcessSpec p;
    p.exe = o.exe;
    p.args = {"--block", o.block, "--rate", estimators::number_text(o.rate_Hz), "--seed", std::to_string(o.seed),
              "--modbus-port", "0"};
    if (o.unit_spread) p.args.push_back("--unit-spread");
    if (o.table_tilt.roll_rad != 0.0 || o.table_tilt.pitch_rad != 0.0) {
      p.args.push_back("--table-tilt");
      p.args.push_back(estimators::number_text(o.table_tilt.roll_rad * kRadToDeg) + "," +
                       estimators::number_text(o.table_tilt.pitch_rad * kRadToDeg));
    }
    c.sim = std::move(p);
  }
  c.table.home_on_start = true;
  c.table.poll_period = kTablePollPeriod;
  c.table.rig_name = "simulated rig";
  c.table.offsets = truth_offsets;
  c.calibration_text = std::move(calibration_text);
  c.source_text = "simulated rig";
  c.rate_Hz = o.rate_Hz;
  return c;
}

SessionConfig rig_session_config(const RigFile& rig, const std::string& calibration) {
  const RigSensorBoard& board = rig.sensor_board;
  std::optional<LoadedCalibration> cal;
  if (!calibration.empty()) {
    cal = load_calibration(calibration, rig.block, "--cal");
  } else if (!rig.calibration.empty()) {
    cal = load_calibration(rig.calibration, rig.block,
                           fmt::format("{}: calibration", rig.calibration_where.empty() ? rig.path.string()
                                                                                         : rig.calibration_where));
  }
  SessionConfig c = cal ? SessionConfig(LivePipeline::Config(cal->applied.block, cal->applied.conversion,
                                                             cal->applied.noise))
                        : SessionConfig(LivePipeline::Config(rig.block, nominal_conversions(rig.block, board.models),
                                                             nominal_channel_noise(rig.block, board.models)));
  // The board's rate (the rig file's rate_hz) sets the nominal sample period and the detector's
  // correction for the sensors' correlated noise. A calibration's c holds at the rate it was
  // measured at: it is used when the rates agree (or the file gives none, then the board is taken
  // to run at the calibration's rate); at another rate the sensor models' filter ρ is.
  std::string rate_text;
  if (board.rate_Hz) {
    c.rate_Hz = *board.rate_Hz;
    c.pipeline.nominal_sample_period_s = 1.0 / *board.rate_Hz;
  }
  if (cal) {
    const double cal_rate_Hz = cal->file.provenance.sample_rate_Hz;
    if (!board.rate_Hz || std::abs(cal_rate_Hz - *board.rate_Hz) <= 1e-9 * cal_rate_Hz) {
      c.pipeline.bank.fdi.noise_correlation = cal->applied.noise_correlation;
      if (!board.rate_Hz) {
        c.rate_Hz = cal_rate_Hz;
        c.pipeline.nominal_sample_period_s = 1.0 / cal_rate_Hz;
        rate_text = fmt::format("; the detector assumes the board runs at the calibration's {} Hz (the rig file gives "
                                "no rate_hz)",
                                estimators::number_text(cal_rate_Hz));
      }
    } else {
      c.pipeline.bank.fdi.noise_correlation = nominal_noise_correlation(rig.block, board.models, *board.rate_Hz);
      rate_text = fmt::format("; its noise correlation was measured at {} Hz, so the detector uses the sensors' filter "
                              "figure at the board's {} Hz",
                              estimators::number_text(cal_rate_Hz), estimators::number_text(*board.rate_Hz));
    }
  } else if (board.rate_Hz) {
    c.pipeline.bank.fdi.noise_correlation = nominal_noise_correlation(rig.block, board.models, *board.rate_Hz);
  }
  if (board.transport == BoardTransport::kSerial) {
    daq::SerialConfig serial;
    serial.path = board.device;
    serial.baud = board.baud;
    c.board = serial;
  } else {
    CanSourceConfig can;
    can.socket.interface = board.interface;
    can.base_id = board.base_id;
    c.board = can;
  }
  // Software faults on the board's readings: sizes in m/s² through the session's conversion, the
  // 0 V and rail codes from each sensor model (faulted_source.hpp).
  c.reading_channels = reading_channels(c.pipeline.block, board.models, c.pipeline.conversion, c.pipeline.noise);
  c.table.controller = table_controller_config(rig.table);
  c.table.R_BtoT = rig.R_BtoT;
  if (cal) c.table.offsets = offsets_of(cal->file);
  c.table.rig_table = rig.table;
  c.table.rig_name = rig.name;
  c.table.poll_period = kTablePollPeriod;
  c.source_text = fmt::format("rig {} ({})", rig.name, rig.path.string());
  c.calibration_text = cal ? calibration_line(*cal) + rate_text
                          : std::string("nominal conversion of each sensor model (datasheet; no calibration file given)");
  return c;
}

}  // namespace redlab::rig
