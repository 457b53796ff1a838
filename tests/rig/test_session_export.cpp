// The export of session files (rig/session_export.hpp), on files written here with
// rig::SessionFileWriter so that every value is known:
//   - CSV: one file per table with its header and units; every value as stored (counts and ns
//     stamps to the digit, session times exactly from their ns, reals reading back as the same
//     double, text through RFC 4180 quoting), the UTC column from start_utc, rows as counts();
//   - MAT: read back with matio (Mat_Open/Mat_VarRead): one struct per table, the same values
//     exactly, text as UTF-16 char;
//   - refusals: a folder that is not empty (and --force's clean-up), a file-size limit mid-write
//     (no partial file left), a .mat file that exists;
//   - the reader of a file written before the `duplicates` link counter existed (Task: it reads
//     as absent, 0), and one that lacks another counter column (damaged).
#include <gtest/gtest.h>

#include <matio.h>
#include <sqlite3.h>
#include <sys/resource.h>
#include <sys/wait.h>
#include <unistd.h>

#include <cmath>
#include <cstdint>
#include <cstdlib>
#include <filesystem>
#include <fstream>
#include <limits>
#include <map>
#include <sstream>
#include <string>
#include <vector>

#include "redlab/rig/session_export.hpp"
#include "redlab/rig/session_file.hpp"
#include "synthetic_session.hpp"

namespace {

namespace fs = std::filesystem;
using namespace redlab;
using rig::SessionExportError;

fs::path fresh_dir(const std::string& name) {
  const fs::path d = fs::path(testing::TempDir()) / (name + "_" + std::to_string(::getpid()));
  fs::remove_all(d);
  fs::create_directories(d);
  return d;
}

constexpr std::int64_t kZero_ns = 5'000'000'000'000;  // CLOCK_MONOTONIC of session time 0
constexpr int kSets = 50;

/// What write_known_session() wrote, to compare the export with.
struct KnownSession {
  std::vector<daq::RawSample> sets;
  std::vector<rig::RecordedEvent> events;
  std::vector<rig::RecordedTableState> states;
  std::vector<rig::TablePoll> polls;
  rig::RecordedLinkStats link;
  std::vector<rig::SessionChannel> channels;
};

/// A session of 50 sets of block n4-octa with every kind of row: extreme counts, a set before
/// session time 0, odd nanoseconds, events whose text needs quoting and is not ASCII, an FDI
/// event, a table state with and without a polled status, polls with a gap, one link row.
KnownSession write_known_session(const fs::path& path, bool estimation) {
  const rig::SessionConfig config = test::synthetic_config(500.0);
  KnownSession k;
  k.channels = rig::session_channels(config);
  rig::SessionMetadata m;
  m.lab = "Lab 2: noise";
  m.group = "3, \"blue\"";
  m.operator_name = "Ана";
  m.rig = "synthetic rig";
  m.block = config.pipeline.block.name();
  m.channels = static_cast<int>(k.channels.size());
  m.software = rig::software_version();
  m.seed = 18'446'744'073'709'551'557ULL;  // above 2⁶³: kept to the digit
  m.rate_Hz = 500.0;
  m.source = "test_session_export";
  m.start_utc = "2026-01-05T09:00:00Z";
  m.session_clock_zero_ns = kZero_ns;
  m.recorded_from_start = true;
  if (estimation) m.estimation = rig::session_estimation(config);
  rig::SessionCalibration cal;
  cal.description = "nominal datasheet conversion (no calibration file): nominal conversion";
  rig::SessionFileWriter w(path, m, cal, k.channels);
  for (int i = 0; i < kSets; ++i) {
    daq::RawSample x;
    x.seq = static_cast<std::uint32_t>(4'294'967'290U + static_cast<std::uint32_t>(i));  // wraps at 2³²
    x.host_time_ns = i == 0 ? kZero_ns - 1500 : kZero_ns + 1'000'000'000 + std::int64_t{i} * 2'000'000 + 7;
    x.device_time_us = 9'007'199'254'740'993ULL + static_cast<std::uint64_t>(i);  // above 2⁵³
    x.channel_count = static_cast<std::uint8_t>(m.channels);
    x.status = static_cast<std::uint16_t>(daq::status_bit::kSupplyOk | (i % 2 == 0 ? daq::status_bit::kTemperatureValid : 0));
    x.temperature_cC = static_cast<std::int16_t>(-1234 + i);
    for (int c = 0; c < m.channels; ++c) x.counts[static_cast<std::size_t>(c)] = 8192 + 37 * i - 1000 * c;
    if (i == 3) {
      x.counts[0] = std::numeric_limits<std::int32_t>::min();
      x.counts[7] = std::numeric_limits<std::int32_t>::max();
    }
    k.sets.push_back(x);
  }
  w.add_sets(k.sets);
  rig::RecordedEvent rec;
  rec.t_s = 0.25;
  rec.kind = rig::RecordedEventKind::kRecorder;
  rec.source = "recorder";
  rec.text = "recording to " + path.string();
  rig::RecordedEvent cmd;
  cmd.t_s = 1.0625;
  cmd.kind = rig::RecordedEventKind::kCommand;
  cmd.source = "table";
  cmd.text = "move to \"45°\", refused: beyond the limit";
  cmd.session_seq = 1;
  cmd.command_id = 3;
  cmd.status = rig::CommandStatus::kRefused;
  rig::RecordedEvent note;
  note.t_s = 1.1;
  note.kind = rig::RecordedEventKind::kNote;
  note.source = "operator";
  note.text = "first line\nsecond line: ‖p‖² rose 😀";
  rig::RecordedEvent fdi;
  fdi.t_s = 1.02;
  fdi.kind = rig::RecordedEventKind::kFdi;
  fdi.source = "fdi";
  fdi.text = "isolated S3";
  fdi.session_seq = 2;
  rig::FdiEvent f;
  f.kind = rig::FdiEvent::Kind::kIsolated;
  f.time_ns = k.sets[10].host_time_ns;
  f.sensor = 2;
  f.samples_in_alarm = 7;
  f.statistic = 812.3;
  f.threshold = 16.266236196238129;
  f.glr_best = 0.1 + 0.2;
  f.glr_second = std::numeric_limits<double>::quiet_NaN();
  f.mask = estimators::ChannelMask(0xCFU);
  fdi.fdi = f;
  k.events = {rec, cmd, note, fdi};
  for (const rig::RecordedEvent& e : k.events) w.add_event(e);
  rig::RecordedTableState up;
  up.t_s = 1.05;
  up.polls = 21;
  up.connected = true;
  up.have_status = true;
  up.status.target = {0.1, -0.2};
  up.status.actual = {0.099999, -0.2000001};
  up.status.rate = {1e-7, -3e-9};
  up.status.in_position = true;
  up.status.homed = true;
  up.status.fault = rig::TableFault::kStall;
  up.status.fault_axis = rig::TableAxis::kPitch;
  rig::RecordedTableState down;
  down.t_s = 1.1;
  down.polls = 22;
  k.states = {up, down};
  for (const rig::RecordedTableState& s : k.states) w.add_table_state(s);
  k.polls = {{kZero_ns + 1'000'000'000, false, true, 0.1, -0.2},
             {kZero_ns + 1'050'000'003, true, false, 0.0, 0.0},
             {kZero_ns + 1'100'000'000, false, false, 0.25, 1.0 / 3.0}};
  w.add_table_polls(k.polls);
  k.link.t_s = 1.09375;
  for (std::size_t i = 0; i < rig::kLinkCounterFields.size(); ++i) {
    k.link.link.*rig::kLinkCounterFields[i].member = 1000 + i;
  }
  k.link.tap_dropped = 4;
  k.link.max_queue_depth = 9;
  w.add_link_stats(k.link);
  w.set_metadata("end_utc", "2026-01-05T09:01:00Z");
  w.set_metadata("end_reason", "stopped");
  w.finish();
  return k;
}

// ---- a CSV reader (RFC 4180) of the test's own

using CsvRows = std::vector<std::vector<std::string>>;

CsvRows read_csv(const fs::path& p) {
  std::ifstream in(p, std::ios::binary);
  std::stringstream ss;
  ss << in.rdbuf();
  const std::string t = ss.str();
  CsvRows rows;
  std::vector<std::string> row;
  std::string field;
  bool quoted = false;
  for (std::size_t i = 0; i < t.size(); ++i) {
    const char c = t[i];
    if (quoted) {
      if (c == '"' && i + 1 < t.size() && t[i + 1] == '"') {
        field += '"';
        ++i;
      } else if (c == '"') {
        quoted = false;
      } else {
        field += c;
      }
    } else if (c == '"') {
      quoted = true;
    } else if (c == ',') {
      row.push_back(field);
      field.clear();
    } else if (c == '\n') {
      row.push_back(field);
      field.clear();
      rows.push_back(row);
      row.clear();
    } else {
      field += c;
    }
  }
  EXPECT_TRUE(row.empty() && field.empty()) << p << " does not end with a line break";
  return rows;
}

/// The column of `rows`' header named `name` (fails the test when missing).
std::size_t column(const CsvRows& rows, const std::string& name) {
  for (std::size_t i = 0; i < rows.at(0).size(); ++i) {
    if (rows[0][i] == name) return i;
  }
  ADD_FAILURE() << "no column " << name;
  return 0;
}

/// "12.000000007" → 12000000007 ns, the exact inverse of the export's session-time text.
std::int64_t seconds_text_ns(const std::string& s) {
  const bool negative = !s.empty() && s[0] == '-';
  const std::size_t dot = s.find('.');
  EXPECT_NE(dot, std::string::npos) << s;
  EXPECT_EQ(s.size() - dot - 1, 9U) << s;
  const std::int64_t whole = std::stoll(s.substr(negative ? 1 : 0, dot - (negative ? 1 : 0)));
  const std::int64_t frac = std::stoll(s.substr(dot + 1));
  const std::int64_t v = whole * 1'000'000'000 + frac;
  return negative ? -v : v;
}

double real(const std::string& s) { return std::strtod(s.c_str(), nullptr); }

std::string expected_samples_header(int channels) {
  std::string h = "set,utc,t_s,seq,device_time_us,host_time_ns,status,temperature_cC,temperature_degC";
  for (int c = 0; c < channels; ++c) h += ",c" + std::to_string(c) + "_counts";
  return h;
}

std::string joined(const std::vector<std::string>& v) {
  std::string s;
  for (const std::string& x : v) s += (s.empty() ? "" : ",") + x;
  return s;
}

TEST(SessionExportCsv, EveryTableIsAFileWithUnitsInItsHeaderAndRowsAsTheFileCountsThem) {
  const fs::path dir = fresh_dir("export_csv_tables");
  const fs::path file = dir / "known.sqlite";
  write_known_session(file, true);
  const rig::SessionFileReader r(file);
  const rig::SessionExportSummary s = rig::export_session_csv(r, dir / "csv", {});
  const rig::SessionCounts n = r.counts();
  std::map<std::string, std::uint64_t> expected_rows{
      {"metadata", 0},        {"calibration", 1},  {"channels", 8},     {"channel_noise", 64},
      {"samples", n.sets},    {"samples_mps2", n.sets}, {"events", n.events}, {"table_states", n.table_states},
      {"table_polls", n.table_polls}, {"link_stats", n.link_stats}};
  ASSERT_EQ(s.tables.size(), expected_rows.size());
  std::vector<std::string> files;
  for (const fs::directory_entry& e : fs::directory_iterator(dir / "csv")) files.push_back(e.path().filename());
  std::sort(files.begin(), files.end());
  EXPECT_EQ(joined(files), "calibration.csv,channel_noise.csv,channels.csv,events.csv,link_stats.csv,metadata.csv,"
                           "samples.csv,samples_mps2.csv,table_polls.csv,table_states.csv")
      << "one file per table, no temporary left";
  for (const rig::ExportedTable& t : s.tables) {
    const CsvRows rows = read_csv(t.file);
    ASSERT_FALSE(rows.empty()) << t.table;
    EXPECT_EQ(rows[0].size(), t.columns) << t.table;
    if (t.table != "metadata") {
      EXPECT_EQ(rows.size() - 1, expected_rows.at(t.table)) << t.table << ": one row per row of the session file";
    }
    EXPECT_EQ(rows.size() - 1, t.rows) << t.table;
    for (const auto& row : rows) EXPECT_EQ(row.size(), rows[0].size()) << t.table << ": every row has every column";
  }
  EXPECT_EQ(n.sets, static_cast<std::uint64_t>(kSets));
  EXPECT_EQ(joined(read_csv(dir / "csv" / "samples.csv")[0]), expected_samples_header(8));
  EXPECT_EQ(joined(read_csv(dir / "csv" / "samples_mps2.csv")[0]),
            "set,utc,t_s,c0_mps2,c1_mps2,c2_mps2,c3_mps2,c4_mps2,c5_mps2,c6_mps2,c7_mps2");
  EXPECT_EQ(joined(read_csv(dir / "csv" / "table_states.csv")[0]),
            "row,utc,t_s,polls,connected,have_status,target_roll_rad,target_roll_deg,target_pitch_rad,"
            "target_pitch_deg,actual_roll_rad,actual_roll_deg,actual_pitch_rad,actual_pitch_deg,rate_roll_rad_s,"
            "rate_roll_deg_s,rate_pitch_rad_s,rate_pitch_deg_s,in_position,moving,homing,homed,estop,fault_code,fault,"
            "fault_axis");
  EXPECT_EQ(joined(read_csv(dir / "csv" / "table_polls.csv")[0]),
            "poll,utc,t_s,host_time_ns,polled,at_rest,actual_roll_rad,actual_roll_deg,actual_pitch_rad,"
            "actual_pitch_deg");
  EXPECT_EQ(joined(read_csv(dir / "csv" / "channel_noise.csv")[0]), "row,col,r_m2ps4");
  EXPECT_EQ(joined(read_csv(dir / "csv" / "channels.csv")[0]),
            "channel,label,sensor,sensor_name,axis_x,axis_y,axis_z,offset_counts,scale_mps2_per_count,"
            "quadratic_per_mps2");
  std::string link_header = "row,utc,t_s";
  for (std::size_t i = 0; i < rig::kLinkCounterFields.size(); ++i) link_header += "," + rig::link_stats_column(i);
  EXPECT_EQ(joined(read_csv(dir / "csv" / "link_stats.csv")[0]), link_header + ",tap_dropped,max_queue_depth");
  EXPECT_TRUE(s.notes.empty()) << s.notes.front();
}

TEST(SessionExportCsv, SampleSetsRoundTripExactly) {
  const fs::path dir = fresh_dir("export_csv_samples");
  const fs::path file = dir / "known.sqlite";
  const KnownSession k = write_known_session(file, false);
  const rig::SessionFileReader r(file);
  rig::export_session_csv(r, dir / "csv", {});
  const CsvRows rows = read_csv(dir / "csv" / "samples.csv");
  const CsvRows mps2 = read_csv(dir / "csv" / "samples_mps2.csv");
  ASSERT_EQ(rows.size(), k.sets.size() + 1);
  ASSERT_EQ(mps2.size(), k.sets.size() + 1);
  const std::size_t t = column(rows, "t_s");
  for (std::size_t i = 0; i < k.sets.size(); ++i) {
    const daq::RawSample& x = k.sets[i];
    const std::vector<std::string>& row = rows[i + 1];
    EXPECT_EQ(row[column(rows, "set")], std::to_string(i + 1));
    EXPECT_EQ(seconds_text_ns(row[t]), x.host_time_ns - kZero_ns) << row[t];
    EXPECT_EQ(row[column(rows, "seq")], std::to_string(x.seq));
    EXPECT_EQ(row[column(rows, "device_time_us")], std::to_string(x.device_time_us));
    EXPECT_EQ(row[column(rows, "host_time_ns")], std::to_string(x.host_time_ns));
    EXPECT_EQ(row[column(rows, "status")], std::to_string(x.status));
    EXPECT_EQ(row[column(rows, "temperature_cC")], std::to_string(x.temperature_cC));
    if ((x.status & daq::status_bit::kTemperatureValid) != 0) {
      EXPECT_EQ(real(row[column(rows, "temperature_degC")]), x.temperature_cC / 100.0);
    } else {
      EXPECT_EQ(row[column(rows, "temperature_degC")], "") << "no reading: an empty field";
    }
    for (int c = 0; c < 8; ++c) {
      const std::int32_t counts = x.counts[static_cast<std::size_t>(c)];
      EXPECT_EQ(row[column(rows, "c" + std::to_string(c) + "_counts")], std::to_string(counts)) << i << " c" << c;
      // The same double as the conversion gives, to the bit: the shortest text that reads back as it.
      const double y = k.channels[static_cast<std::size_t>(c)].conversion.to_mps2(counts);
      EXPECT_EQ(real(mps2[i + 1][column(mps2, "c" + std::to_string(c) + "_mps2")]), y) << i << " c" << c;
    }
    EXPECT_EQ(mps2[i + 1][column(mps2, "t_s")], row[t]);
  }
  EXPECT_EQ(rows[1][t], "-0.000001500") << "a set before session time 0";
  EXPECT_EQ(rows[2][t], "1.002000007");
  // start_utc 09:00:00 was taken at the recorder event's t_s = 0.25: session time 1.002000007 is
  // 0.752000007 s after it.
  EXPECT_EQ(rows[2][column(rows, "utc")], "2026-01-05T09:00:00.752000Z");
  EXPECT_EQ(rows[1][column(rows, "utc")], "2026-01-05T08:59:59.749998Z");
}

TEST(SessionExportCsv, EventsStatesPollsAndLinkRowsHoldEveryValue) {
  const fs::path dir = fresh_dir("export_csv_events");
  const fs::path file = dir / "known.sqlite";
  const KnownSession k = write_known_session(file, true);
  const rig::SessionFileReader r(file);
  rig::export_session_csv(r, dir / "csv", {});
  const CsvRows ev = read_csv(dir / "csv" / "events.csv");
  ASSERT_EQ(ev.size(), k.events.size() + 1);
  for (std::size_t i = 0; i < k.events.size(); ++i) {
    EXPECT_EQ(ev[i + 1][column(ev, "text")], k.events[i].text) << "quoted text reads back as written";
    EXPECT_EQ(real(ev[i + 1][column(ev, "t_s")]), k.events[i].t_s);
    EXPECT_EQ(ev[i + 1][column(ev, "kind")], rig::to_string(k.events[i].kind));
  }
  const std::vector<std::string>& cmd = ev[2];
  EXPECT_EQ(cmd[column(ev, "session_seq")], "1");
  EXPECT_EQ(cmd[column(ev, "command_id")], "3");
  EXPECT_EQ(cmd[column(ev, "status")], "refused");
  EXPECT_EQ(cmd[column(ev, "fdi_kind")], "");
  EXPECT_EQ(ev[3][column(ev, "session_seq")], "") << "a note is not in the session's log: NULL, an empty field";
  const std::vector<std::string>& fdi = ev[4];
  const rig::FdiEvent& f = *k.events[3].fdi;
  EXPECT_EQ(fdi[column(ev, "fdi_kind")], "isolated");
  EXPECT_EQ(fdi[column(ev, "fdi_host_time_ns")], std::to_string(f.time_ns));
  EXPECT_EQ(seconds_text_ns(fdi[column(ev, "fdi_t_s")]), f.time_ns - kZero_ns);
  EXPECT_EQ(fdi[column(ev, "fdi_sensor")], "2");
  EXPECT_EQ(fdi[column(ev, "fdi_samples_in_alarm")], "7");
  EXPECT_EQ(real(fdi[column(ev, "fdi_statistic")]), f.statistic);
  EXPECT_EQ(real(fdi[column(ev, "fdi_threshold")]), f.threshold);
  EXPECT_EQ(real(fdi[column(ev, "fdi_glr_best")]), f.glr_best);
  EXPECT_EQ(fdi[column(ev, "fdi_glr_second")], "") << "NaN (NULL in the file): an empty field";
  EXPECT_EQ(fdi[column(ev, "fdi_mask")], std::to_string(0xCF));
  EXPECT_EQ(ev[1][column(ev, "utc")], "2026-01-05T09:00:00.000000Z") << "the recorder's event is start_utc";

  const CsvRows ts = read_csv(dir / "csv" / "table_states.csv");
  ASSERT_EQ(ts.size(), 3U);
  const rig::TableStatus& st = k.states[0].status;
  EXPECT_EQ(real(ts[1][column(ts, "actual_roll_rad")]), st.actual.roll_rad);
  EXPECT_EQ(real(ts[1][column(ts, "actual_roll_deg")]), st.actual.roll_rad * 57.29577951308232);
  EXPECT_EQ(real(ts[1][column(ts, "target_pitch_rad")]), st.target.pitch_rad);
  EXPECT_EQ(real(ts[1][column(ts, "rate_pitch_rad_s")]), st.rate.pitch_rad_s);
  EXPECT_EQ(ts[1][column(ts, "polls")], "21");
  EXPECT_EQ(ts[1][column(ts, "in_position")], "1");
  EXPECT_EQ(ts[1][column(ts, "moving")], "0");
  EXPECT_EQ(ts[1][column(ts, "fault_code")], "2");
  EXPECT_EQ(ts[1][column(ts, "fault")], rig::to_string(rig::TableFault::kStall));
  EXPECT_EQ(ts[1][column(ts, "fault_axis")], "pitch");
  EXPECT_EQ(ts[2][column(ts, "connected")], "0");
  EXPECT_EQ(ts[2][column(ts, "actual_roll_rad")], "") << "no polled status: NULL";

  const CsvRows tp = read_csv(dir / "csv" / "table_polls.csv");
  ASSERT_EQ(tp.size(), k.polls.size() + 1);
  for (std::size_t i = 0; i < k.polls.size(); ++i) {
    EXPECT_EQ(tp[i + 1][column(tp, "host_time_ns")], std::to_string(k.polls[i].time_ns));
    EXPECT_EQ(seconds_text_ns(tp[i + 1][column(tp, "t_s")]), k.polls[i].time_ns - kZero_ns);
    EXPECT_EQ(tp[i + 1][column(tp, "polled")], k.polls[i].gap ? "0" : "1");
    EXPECT_EQ(real(tp[i + 1][column(tp, "actual_pitch_rad")]), k.polls[i].pitch_rad);
  }

  const CsvRows ls = read_csv(dir / "csv" / "link_stats.csv");
  ASSERT_EQ(ls.size(), 2U);
  for (std::size_t i = 0; i < rig::kLinkCounterFields.size(); ++i) {
    EXPECT_EQ(ls[1][column(ls, rig::link_stats_column(i))], std::to_string(1000 + i));
  }
  EXPECT_EQ(ls[1][column(ls, "tap_dropped")], "4");
  EXPECT_EQ(ls[1][column(ls, "max_queue_depth")], "9");

  const CsvRows md = read_csv(dir / "csv" / "metadata.csv");
  std::map<std::string, std::string> meta;
  for (std::size_t i = 1; i < md.size(); ++i) meta[md[i][0]] = md[i][1];
  EXPECT_EQ(meta["group"], "3, \"blue\"");
  EXPECT_EQ(meta["operator"], "Ана");
  EXPECT_EQ(meta["seed"], "18446744073709551557");
  EXPECT_EQ(meta["session_clock_zero_ns"], std::to_string(kZero_ns));
  EXPECT_EQ(meta["channels"], "8");
  EXPECT_EQ(meta["end_utc"], "2026-01-05T09:01:00Z");
  EXPECT_EQ(meta["t0_utc"], "2026-01-05T08:59:59.750000Z");
  EXPECT_EQ(real(meta["fdi_p_fa"]), r.metadata().estimation->fdi.p_fa);

  const CsvRows noise = read_csv(dir / "csv" / "channel_noise.csv");
  const MatNN& R = r.metadata().estimation->noise_R_m2ps4;
  for (std::size_t i = 1; i < noise.size(); ++i) {
    EXPECT_EQ(real(noise[i][2]), R(std::stoi(noise[i][0]), std::stoi(noise[i][1])));
  }
}

TEST(SessionExportCsv, AFolderThatIsNotEmptyIsRefusedUnlessForceWhichReplacesAnEarlierExport) {
  const fs::path dir = fresh_dir("export_csv_force");
  const fs::path file = dir / "known.sqlite";
  write_known_session(file, false);  // no pipeline settings: no channel_noise table
  const rig::SessionFileReader r(file);
  const fs::path out = dir / "csv";
  fs::create_directories(out);
  std::ofstream(out / "notes.txt") << "mine\n";
  std::ofstream(out / "channel_noise.csv") << "row,col,r_m2ps4\n0,0,1\n";  // an earlier export's
  try {
    rig::export_session_csv(r, out, {});
    ADD_FAILURE() << "a folder that is not empty was written into";
  } catch (const SessionExportError& e) {
    EXPECT_EQ(e.problem(), SessionExportError::Problem::kExists);
    EXPECT_NE(std::string(e.what()).find(out.string() + " is not empty"), std::string::npos) << e.what();
    EXPECT_NE(std::string(e.what()).find("--force"), std::string::npos) << e.what();
  }
  EXPECT_FALSE(fs::exists(out / "samples.csv"));
  rig::SessionExportOptions force;
  force.force = true;
  const rig::SessionExportSummary s = rig::export_session_csv(r, out, force);
  EXPECT_TRUE(fs::exists(out / "samples.csv"));
  EXPECT_TRUE(fs::exists(out / "notes.txt")) << "files that are not an export's stay";
  EXPECT_FALSE(fs::exists(out / "channel_noise.csv")) << "an earlier export's table this session lacks is removed";
  EXPECT_EQ(s.tables.size(), 9U);
}

TEST(SessionExportCsv, AFileSizeLimitFailsTheExportAndLeavesNoPartialFile) {
  const fs::path dir = fresh_dir("export_csv_full");
  const fs::path file = dir / "big.sqlite";
  test::SyntheticSession spec;
  spec.seconds = 10.0;
  spec.rate_Hz = 500.0;
  test::write_synthetic_session(file, spec);  // 5000 sets: samples.csv ~ 600 kB, the .mat's samples > 64 KiB
  const fs::path out = dir / "csv";
  const fs::path mat = dir / "big.mat";
  const pid_t child = ::fork();
  ASSERT_GE(child, 0);
  if (child == 0) {
    rlimit limit{64 * 1024, 64 * 1024};
    if (::setrlimit(RLIMIT_FSIZE, &limit) != 0) ::_exit(10);
    const rig::SessionFileReader r(file);
    int code = 0;
    try {
      rig::export_session_csv(r, out, {});
      code = 11;
    } catch (const SessionExportError& e) {
      const std::string w = e.what();
      if (e.problem() != SessionExportError::Problem::kDiskFull) code = 12;
      else if (w.find("samples") == std::string::npos || w.find("file-size limit") == std::string::npos) code = 13;
    }
    if (fs::exists(out)) code = code == 0 ? 14 : code;  // the folder it created is removed with its files
    try {
      rig::export_session_mat(r, mat, {});
      code = code == 0 ? 15 : code;
    } catch (const SessionExportError& e) {
      if (e.problem() != SessionExportError::Problem::kDiskFull && code == 0) code = 16;
    }
    for (const fs::directory_entry& e : fs::directory_iterator(dir)) {
      const std::string name = e.path().filename();
      if (name.find("exporting") != std::string::npos || name == "big.mat") code = code == 0 ? 17 : code;
    }
    ::_exit(code);
  }
  int status = 0;
  ASSERT_EQ(::waitpid(child, &status, 0), child);
  ASSERT_TRUE(WIFEXITED(status)) << "the child died (SIGXFSZ not ignored?): " << status;
  EXPECT_EQ(WEXITSTATUS(status), 0) << "10 setrlimit, 11 no error, 12 not disk full, 13 message, 14 folder left, 15 "
                                       "mat written, 16 mat not disk full, 17 partial file left";
}

// ---- MAT

std::string utf8_of(const matvar_t* v) {
  EXPECT_EQ(v->class_type, MAT_C_CHAR);
  const std::size_t n = v->rank == 2 ? v->dims[0] * v->dims[1] : 0;
  std::string out;
  const auto* u = static_cast<const std::uint16_t*>(v->data);
  for (std::size_t i = 0; i < n; ++i) {
    std::uint32_t cp = u[i];
    if (cp >= 0xD800 && cp < 0xDC00 && i + 1 < n) cp = 0x10000 + ((cp - 0xD800) << 10) + (u[++i] - 0xDC00U);
    if (cp < 0x80) {
      out += static_cast<char>(cp);
    } else if (cp < 0x800) {
      out += static_cast<char>(0xC0 | (cp >> 6));
      out += static_cast<char>(0x80 | (cp & 0x3F));
    } else if (cp < 0x10000) {
      out += static_cast<char>(0xE0 | (cp >> 12));
      out += static_cast<char>(0x80 | ((cp >> 6) & 0x3F));
      out += static_cast<char>(0x80 | (cp & 0x3F));
    } else {
      out += static_cast<char>(0xF0 | (cp >> 18));
      out += static_cast<char>(0x80 | ((cp >> 12) & 0x3F));
      out += static_cast<char>(0x80 | ((cp >> 6) & 0x3F));
      out += static_cast<char>(0x80 | (cp & 0x3F));
    }
  }
  return out;
}

/// A field of a 1×1 struct as a column of doubles.
std::vector<double> doubles(matvar_t* s, const char* field) {
  matvar_t* f = Mat_VarGetStructFieldByName(s, field, 0);
  EXPECT_NE(f, nullptr) << field;
  if (f == nullptr) return {};
  EXPECT_EQ(f->class_type, MAT_C_DOUBLE) << field;
  EXPECT_EQ(f->dims[1], 1U) << field << " is a column";
  const auto* d = static_cast<const double*>(f->data);
  return std::vector<double>(d, d + f->dims[0]);
}

std::vector<std::int64_t> int64s(matvar_t* s, const char* field) {
  matvar_t* f = Mat_VarGetStructFieldByName(s, field, 0);
  EXPECT_NE(f, nullptr) << field;
  if (f == nullptr) return {};
  EXPECT_EQ(f->class_type, MAT_C_INT64) << field;
  const auto* d = static_cast<const std::int64_t*>(f->data);
  return std::vector<std::int64_t>(d, d + f->dims[0]);
}

std::vector<std::string> texts(matvar_t* s, const char* field) {
  matvar_t* f = Mat_VarGetStructFieldByName(s, field, 0);
  EXPECT_NE(f, nullptr) << field;
  if (f == nullptr) return {};
  EXPECT_EQ(f->class_type, MAT_C_CELL) << field;
  std::vector<std::string> out;
  for (std::size_t i = 0; i < f->dims[0]; ++i) out.push_back(utf8_of(Mat_VarGetCell(f, static_cast<int>(i))));
  return out;
}

struct MatFile {
  mat_t* mat{nullptr};
  explicit MatFile(const fs::path& p) : mat(Mat_Open(p.c_str(), MAT_ACC_RDONLY)) {}
  ~MatFile() {
    if (mat != nullptr) Mat_Close(mat);
  }
  MatFile(const MatFile&) = delete;
  MatFile& operator=(const MatFile&) = delete;
};

struct MatVar {
  matvar_t* v;
  MatVar(mat_t* m, const char* name) : v(Mat_VarRead(m, name)) {}
  ~MatVar() {
    if (v != nullptr) Mat_VarFree(v);
  }
  MatVar(const MatVar&) = delete;
  MatVar& operator=(const MatVar&) = delete;
};

TEST(SessionExportMat, OneStructPerTableHoldsTheSameValuesExactly) {
  const fs::path dir = fresh_dir("export_mat");
  const fs::path file = dir / "known.sqlite";
  const KnownSession k = write_known_session(file, true);
  const rig::SessionFileReader r(file);
  const fs::path out = dir / "known.mat";
  const rig::SessionExportSummary s = rig::export_session_mat(r, out, {});
  EXPECT_GT(s.bytes, 0U);
  MatFile m(out);
  ASSERT_NE(m.mat, nullptr);
  EXPECT_EQ(Mat_GetVersion(m.mat), MAT_FT_MAT5);
  std::vector<std::string> names;
  while (matvar_t* v = Mat_VarReadNextInfo(m.mat)) {
    names.emplace_back(v->name);
    Mat_VarFree(v);
  }
  EXPECT_EQ(joined(names), "calibration,channels,channel_noise,samples,samples_mps2,events,table_states,table_polls,"
                           "link_stats,metadata");

  const MatVar samples(m.mat, "samples");
  ASSERT_NE(samples.v, nullptr);
  EXPECT_EQ(samples.v->class_type, MAT_C_STRUCT);
  EXPECT_EQ(Mat_VarGetStructFieldByName(samples.v, "utc", 0), nullptr) << "UTC text is for the CSV only";
  const std::vector<double> t_s = doubles(samples.v, "t_s");
  const std::vector<std::int64_t> host = int64s(samples.v, "host_time_ns");
  const std::vector<std::int64_t> device = int64s(samples.v, "device_time_us");
  const std::vector<double> seq = doubles(samples.v, "seq");
  ASSERT_EQ(t_s.size(), k.sets.size());
  ASSERT_EQ(host.size(), k.sets.size());
  for (std::size_t i = 0; i < k.sets.size(); ++i) {
    const daq::RawSample& x = k.sets[i];
    EXPECT_EQ(host[i], x.host_time_ns);
    EXPECT_EQ(static_cast<std::uint64_t>(device[i]), x.device_time_us);
    EXPECT_EQ(seq[i], static_cast<double>(x.seq));
    EXPECT_EQ(t_s[i], static_cast<double>(x.host_time_ns - kZero_ns) / 1e9);
  }
  // The same double as the CSV's exact text reads back as.
  EXPECT_EQ(t_s[0], std::strtod("-0.000001500", nullptr));
  EXPECT_EQ(t_s[1], std::strtod("1.002000007", nullptr));
  for (int c = 0; c < 8; ++c) {
    const std::string f = "c" + std::to_string(c) + "_counts";
    const std::vector<double> counts = doubles(samples.v, f.c_str());
    ASSERT_EQ(counts.size(), k.sets.size());
    for (std::size_t i = 0; i < k.sets.size(); ++i) {
      EXPECT_EQ(counts[i], static_cast<double>(k.sets[i].counts[static_cast<std::size_t>(c)])) << f << " " << i;
    }
  }
  const std::vector<double> temp = doubles(samples.v, "temperature_degC");
  EXPECT_EQ(temp[0], -12.34);
  EXPECT_TRUE(std::isnan(temp[1])) << "no reading: NaN";

  const MatVar mps2(m.mat, "samples_mps2");
  ASSERT_NE(mps2.v, nullptr);
  const std::vector<double> c3 = doubles(mps2.v, "c3_mps2");
  ASSERT_EQ(c3.size(), k.sets.size());
  for (std::size_t i = 0; i < k.sets.size(); ++i) EXPECT_EQ(c3[i], k.channels[3].conversion.to_mps2(k.sets[i].counts[3]));

  const MatVar events(m.mat, "events");
  ASSERT_NE(events.v, nullptr);
  const std::vector<std::string> text = texts(events.v, "text");
  ASSERT_EQ(text.size(), k.events.size());
  for (std::size_t i = 0; i < k.events.size(); ++i) EXPECT_EQ(text[i], k.events[i].text) << "UTF-16 and back";
  const std::vector<double> session_seq = doubles(events.v, "session_seq");
  EXPECT_TRUE(std::isnan(session_seq[0])) << "NULL: NaN";
  EXPECT_EQ(session_seq[1], 1.0);
  EXPECT_EQ(int64s(events.v, "fdi_host_time_ns")[3], k.events[3].fdi->time_ns);
  EXPECT_EQ(doubles(events.v, "fdi_statistic")[3], 812.3);
  EXPECT_EQ(texts(events.v, "status")[0], "") << "an empty text: an empty char";

  const MatVar link(m.mat, "link_stats");
  ASSERT_NE(link.v, nullptr);
  EXPECT_EQ(doubles(link.v, "duplicates").at(0), static_cast<double>(k.link.link.duplicates));
  EXPECT_EQ(doubles(link.v, "max_queue_depth").at(0), 9.0);

  const MatVar meta(m.mat, "metadata");
  ASSERT_NE(meta.v, nullptr);
  EXPECT_EQ(utf8_of(Mat_VarGetStructFieldByName(meta.v, "operator", 0)), "Ана");
  EXPECT_EQ(utf8_of(Mat_VarGetStructFieldByName(meta.v, "t0_utc", 0)), "2026-01-05T08:59:59.750000Z");
  const matvar_t* zero = Mat_VarGetStructFieldByName(meta.v, "session_clock_zero_ns", 0);
  ASSERT_NE(zero, nullptr);
  ASSERT_EQ(zero->class_type, MAT_C_INT64);
  EXPECT_EQ(*static_cast<const std::int64_t*>(zero->data), kZero_ns);
  const matvar_t* seed = Mat_VarGetStructFieldByName(meta.v, "seed", 0);
  ASSERT_NE(seed, nullptr);
  EXPECT_EQ(static_cast<std::uint64_t>(*static_cast<const std::int64_t*>(seed->data)), 18'446'744'073'709'551'557ULL);
  const matvar_t* channels = Mat_VarGetStructFieldByName(meta.v, "channels", 0);
  ASSERT_NE(channels, nullptr);
  EXPECT_EQ(*static_cast<const double*>(channels->data), 8.0);
}

TEST(SessionExportMat, AnExistingFileIsRefusedUnlessForce) {
  const fs::path dir = fresh_dir("export_mat_exists");
  const fs::path file = dir / "known.sqlite";
  write_known_session(file, false);
  const rig::SessionFileReader r(file);
  const fs::path out = dir / "known.mat";
  std::ofstream(out) << "not mine to lose\n";
  try {
    rig::export_session_mat(r, out, {});
    ADD_FAILURE() << "an existing file was overwritten";
  } catch (const SessionExportError& e) {
    EXPECT_EQ(e.problem(), SessionExportError::Problem::kExists);
    EXPECT_NE(std::string(e.what()).find(out.string() + " already exists"), std::string::npos) << e.what();
  }
  EXPECT_EQ(fs::file_size(out), 17U);
  rig::SessionExportOptions force;
  force.force = true;
  rig::export_session_mat(r, out, force);
  MatFile m(out);
  EXPECT_NE(m.mat, nullptr);
}

// ---- the reader of files written before a link counter existed

/// Drops `column` from link_stats with SQLite itself, as a file of an older build lacks it.
void drop_link_column(const fs::path& file, const std::string& column) {
  sqlite3* db = nullptr;
  ASSERT_EQ(sqlite3_open(file.c_str(), &db), SQLITE_OK);
  char* err = nullptr;
  const std::string sql = "ALTER TABLE link_stats DROP COLUMN " + column;
  EXPECT_EQ(sqlite3_exec(db, sql.c_str(), nullptr, nullptr, &err), SQLITE_OK) << (err != nullptr ? err : "");
  sqlite3_free(err);
  sqlite3_close(db);
}

TEST(SessionFileReaderOlderFiles, AFileWrittenBeforeTheDuplicatesCounterReadsItAsAbsent) {
  const fs::path dir = fresh_dir("export_old_file");
  const fs::path file = dir / "old.sqlite";
  const KnownSession k = write_known_session(file, false);
  drop_link_column(file, "duplicates");
  const rig::SessionFileReader r(file);  // not refused as damaged
  ASSERT_EQ(r.missing_link_counters(), std::vector<std::string>{"duplicates"});
  const std::vector<rig::RecordedLinkStats> l = r.link_stats();
  ASSERT_EQ(l.size(), 1U);
  EXPECT_EQ(l[0].link.duplicates, 0U) << "absent: 0";
  EXPECT_EQ(l[0].link.frames, k.link.link.frames);
  EXPECT_EQ(l[0].link.sets_processed, k.link.link.sets_processed) << "the columns after it keep their values";
  EXPECT_EQ(l[0].link.can_frames_received, k.link.link.can_frames_received);
  EXPECT_EQ(l[0].max_queue_depth, 9U);
  for (std::size_t i = 0; i < rig::kLinkCounterFields.size(); ++i) {
    EXPECT_EQ(r.has_link_counter(i), rig::link_stats_column(i) != "duplicates") << rig::link_stats_column(i);
  }
  const rig::SessionExportSummary s = rig::export_session_csv(r, dir / "csv", {});
  const CsvRows ls = read_csv(dir / "csv" / "link_stats.csv");
  EXPECT_EQ(ls[1][column(ls, "duplicates")], "") << "absent, not 0, in the export";
  EXPECT_EQ(ls[1][column(ls, "processed")], std::to_string(k.link.link.sets_processed));
  ASSERT_EQ(s.notes.size(), 1U);
  EXPECT_NE(s.notes[0].find("before the link counter 'duplicates' existed"), std::string::npos) << s.notes[0];
}

TEST(SessionFileReaderOlderFiles, AFileLackingAnotherLinkCounterColumnIsRefusedAsDamaged) {
  const fs::path dir = fresh_dir("export_damaged_link");
  const fs::path file = dir / "damaged.sqlite";
  write_known_session(file, false);
  drop_link_column(file, "frames");
  try {
    const rig::SessionFileReader r(file);
    ADD_FAILURE() << "a file without link_stats.frames was read";
  } catch (const rig::SessionFileError& e) {
    EXPECT_EQ(e.problem(), rig::SessionFileError::Problem::kDamaged);
    EXPECT_NE(std::string(e.what()).find("its table link_stats lacks the column 'frames'"), std::string::npos)
        << e.what();
  }
}

}  // namespace
