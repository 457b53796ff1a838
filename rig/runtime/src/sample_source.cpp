#include "redlab/rig/sample_source.hpp"

#include <time.h>

#include <stdexcept>
#include <string>
#include <utility>

namespace redlab::rig {

const char* to_string(SourceStatus status) noexcept {
  switch (status) {
    case SourceStatus::kOk: return "ok";
    case SourceStatus::kTimeout: return "timeout";
    case SourceStatus::kDisconnected: return "disconnected";
    case SourceStatus::kError: return "error";
  }
  return "unknown";
}

std::int64_t monotonic_now_ns() noexcept {
  timespec ts{};
  ::clock_gettime(CLOCK_MONOTONIC, &ts);
  return static_cast<std::int64_t>(ts.tv_sec) * 1'000'000'000 + static_cast<std::int64_t>(ts.tv_nsec);
}

void detail::SequenceBridge::delivered(std::uint32_t seq) noexcept {
  if (bridging && have_last) {
    const std::uint32_t ahead = seq - last_seq;  // modulo 2³², as the codecs count
    if (ahead == 0U || ahead >= 0x8000'0000U) {
      ++restarts;
    } else if (ahead > 1U) {
      ++gaps;
      missed += ahead - 1U;
    }
  }
  bridging = false;
  have_last = true;
  last_seq = seq;
}

namespace {

/// Maps a transport status to a source status; kWouldBlock (timeout 0) reads as kTimeout.
SourceStatus from_io(daq::IoStatus s) noexcept {
  switch (s) {
    case daq::IoStatus::kOk: return SourceStatus::kOk;
    case daq::IoStatus::kTimeout:
    case daq::IoStatus::kWouldBlock: return SourceStatus::kTimeout;
    case daq::IoStatus::kDisconnected: return SourceStatus::kDisconnected;
    case daq::IoStatus::kError: break;
  }
  return SourceStatus::kError;
}

}  // namespace

// ---------------------------------------------------------------------------------------------
// Serial

SerialSampleSource::SerialSampleSource(daq::SerialConfig config) : port_(std::move(config)) {}

daq::Error SerialSampleSource::open() { return port_.open(); }

daq::Error SerialSampleSource::start() {
  daq::Error e = port_.start();
  if (e.ok()) {
    decoder_.reset();
    was_connected_ = true;
  }
  return e;
}

void SerialSampleSource::stop() noexcept { port_.stop(); }
void SerialSampleSource::close() noexcept { port_.close(); }

SourceStatus SerialSampleSource::read(std::chrono::milliseconds timeout, daq::SampleSink sink,
                                      std::size_t* delivered) noexcept {
  if (delivered != nullptr) *delivered = 0;
  const daq::IoResult r = port_.read(buffer_, timeout);
  switch (r.status) {
    case daq::IoStatus::kOk: {
      // Bytes after a reopen: the decoder was reset when the loss was reported.
      was_connected_ = true;
      auto bridged = [this, &sink](const daq::RawSample& set) {
        bridge_.delivered(set.seq);
        sink(set);
      };
      const std::size_t n =
          decoder_.feed(std::span<const std::uint8_t>(buffer_.data(), r.size), monotonic_now_ns(), bridged);
      if (delivered != nullptr) *delivered = n;
      return SourceStatus::kOk;
    }
    case daq::IoStatus::kDisconnected:
      if (was_connected_) {
        decoder_.reset();  // a partial frame of the lost connection is garbage
        bridge_.bridging = true;
        was_connected_ = false;
      }
      return SourceStatus::kDisconnected;
    default:
      return from_io(r.status);
  }
}

SourceCounters SerialSampleSource::counters() const noexcept {
  const daq::serial::DecoderCounters& d = decoder_.counters();
  const daq::SerialCounters& p = port_.counters();
  SourceCounters c;
  c.frames = d.frames_ok;
  c.crc_errors = d.crc_errors;
  c.malformed = d.malformed;
  c.oversize = d.oversize;
  c.resyncs = d.resyncs;
  c.sequence_gaps = d.sequence_gaps + bridge_.gaps;
  c.sets_missed = d.missing_sets + bridge_.missed;
  c.sequence_restarts = d.sequence_restarts + bridge_.restarts;
  c.duplicates = d.duplicate_frames;
  c.disconnects = p.disconnects;
  c.reopen_attempts = p.reopen_attempts;
  c.reopens = p.reconnects;
  c.bytes_read = p.bytes_read;
  return c;
}

// ---------------------------------------------------------------------------------------------
// CAN

namespace {

CanSourceConfig checked(CanSourceConfig config) {
  if (!daq::can::is_valid_base_id(config.base_id)) {
    throw std::invalid_argument("CAN sample source on '" + config.socket.interface +
                                "': base ID " + std::to_string(config.base_id) +
                                " is not a multiple of 16 with all 16 identifiers ≤ 0x7FF; use "
                                "0x100 + 0x10·node");
  }
  if (config.max_frames_per_read < 1) {
    throw std::invalid_argument("CAN sample source on '" + config.socket.interface +
                                "': max_frames_per_read = " +
                                std::to_string(config.max_frames_per_read) + "; needs ≥ 1");
  }
  return config;
}

}  // namespace

CanSampleSource::CanSampleSource(CanSourceConfig config)
    : config_(checked(std::move(config))), socket_(config_.socket), reassembler_(config_.base_id) {}

daq::Error CanSampleSource::open() { return socket_.open(); }

daq::Error CanSampleSource::start() {
  daq::Error e = socket_.start();
  if (e.ok()) {
    reassembler_.reset();
    was_connected_ = true;
  }
  return e;
}

void CanSampleSource::stop() noexcept {
  reassembler_.flush();
  socket_.stop();
}

void CanSampleSource::close() noexcept {
  reassembler_.flush();
  socket_.close();
}

SourceStatus CanSampleSource::read(std::chrono::milliseconds timeout, daq::SampleSink sink,
                                   std::size_t* delivered) noexcept {
  std::size_t sets = 0;
  SourceStatus result = SourceStatus::kOk;
  daq::CanReceived rx;
  daq::RawSample set;
  for (int k = 0; k < config_.max_frames_per_read; ++k) {
    // Only the first frame waits; later ones are taken if already queued.
    const daq::IoStatus s = socket_.receive(rx, k == 0 ? timeout : std::chrono::milliseconds{0});
    if (s == daq::IoStatus::kOk) {
      was_connected_ = true;
      if (rx.frame.error) continue;  // counted by the socket (error_frames, bus_off, …)
      if (reassembler_.push(rx.frame, monotonic_now_ns(), set) == daq::can::PushResult::kSetComplete) {
        bridge_.delivered(set.seq);
        sink(set);
        ++sets;
      }
      continue;
    }
    if (k > 0 && (s == daq::IoStatus::kWouldBlock || s == daq::IoStatus::kTimeout)) {
      break;  // drained what was queued
    }
    if (s == daq::IoStatus::kDisconnected) {
      if (was_connected_) {
        reassembler_.flush();  // the open set lost its remaining frames
        reassembler_.reset();
        bridge_.bridging = true;
        was_connected_ = false;
      }
      result = SourceStatus::kDisconnected;
      break;
    }
    if (s == daq::IoStatus::kTimeout || s == daq::IoStatus::kWouldBlock) {
      reassembler_.flush();  // silent for a whole timeout: an open set will not complete
      result = SourceStatus::kTimeout;
      break;
    }
    result = SourceStatus::kError;
    break;
  }
  if (delivered != nullptr) *delivered = sets;
  return result;
}

SourceCounters CanSampleSource::counters() const noexcept {
  const daq::can::ReassemblerCounters& r = reassembler_.counters();
  const daq::CanCounters& s = socket_.counters();
  SourceCounters c;
  c.frames = r.sets_ok;
  c.malformed = r.malformed_frames;
  c.incomplete_sets = r.incomplete_sets;
  c.sequence_gaps = r.sequence_gaps + bridge_.gaps;
  c.sets_missed = r.missing_sets + bridge_.missed;
  c.sequence_restarts = r.sequence_restarts + bridge_.restarts;
  c.duplicates = r.duplicate_frames;
  c.can_socket_drops = s.queue_drops;
  c.disconnects = s.disconnects;
  c.reopen_attempts = s.reopen_attempts;
  c.reopens = s.reconnects;
  c.can_frames_received = s.frames_received;
  return c;
}

}  // namespace redlab::rig
