// A recording process for the recorder's tests (test_recorder.cpp): the simulated rig in this
// process (a pty board, a Modbus TCP table), a Session, and a Recorder writing --out, exactly as a
// front end drives them. The tests kill it with SIGKILL at random moments, or run it under a
// file-size limit, and compare the file with what it reported on stdout, one line each, written
// with one write(2) so that a line is whole or absent when the process dies:
//   ready                      the session and the recorder have started
//   c SETS LAST_SEQ BATCHES    the recorder committed a batch (from its on_commit, after COMMIT)
//   p SEQ LOST                 the newest sample set the pipeline processed, and the sets the link
//                              lost so far (LinkStats::sets_lost), every 5 ms
//   failed MESSAGE             the recording stopped (RecorderStatus::message)
//   streaming N                sets the session processed in the 0.5 s after the failure
//   end STATE SETS             --seconds elapsed: the session and the recorder stopped
// Usage: recorder_driver --out FILE [--rate HZ] [--seconds S] [--fsize BYTES] [--seed N]
//   --fsize sets RLIMIT_FSIZE before the file is created (the recorder ignores SIGXFSZ).
#include <sys/resource.h>
#include <unistd.h>

#include <chrono>
#include <cstdio>
#include <cstdlib>
#include <cstring>
#include <string>
#include <thread>

#include <fmt/format.h>

#include "redlab/rig/recorder.hpp"
#include "redlab/rig/session.hpp"
#include "redlab/rig/session_setup.hpp"

namespace {

using namespace std::chrono_literals;
using redlab::rig::Recorder;
using redlab::rig::RecorderCounts;
using redlab::rig::RecorderState;

void say(const std::string& line) {
  const std::string l = line + "\n";
  (void)!::write(STDOUT_FILENO, l.data(), l.size());
}

int usage() {
  std::fprintf(stderr, "usage: recorder_driver --out FILE [--rate HZ] [--seconds S] [--fsize BYTES] [--seed N]\n");
  return 2;
}

}  // namespace

int main(int argc, char** argv) {
  std::string out;
  double rate_Hz = 1000.0;
  double seconds = 3600.0;
  long long fsize = 0;
  unsigned long long seed = 3;
  for (int i = 1; i + 1 < argc; i += 2) {
    const std::string k = argv[i];
    const char* v = argv[i + 1];
    if (k == "--out") out = v;
    else if (k == "--rate") rate_Hz = std::atof(v);
    else if (k == "--seconds") seconds = std::atof(v);
    else if (k == "--fsize") fsize = std::atoll(v);
    else if (k == "--seed") seed = std::strtoull(v, nullptr, 10);
    else return usage();
  }
  if (out.empty()) return usage();
  if (fsize > 0) {
    const rlimit limit{static_cast<rlim_t>(fsize), static_cast<rlim_t>(fsize)};
    if (::setrlimit(RLIMIT_FSIZE, &limit) != 0) {
      std::perror("setrlimit");
      return 1;
    }
  }
  try {
    redlab::rig::SimBenchOptions o;
    o.rate_Hz = rate_Hz;
    o.seed = seed;
    redlab::rig::Session session(redlab::rig::simulated_session_config(o));
    redlab::rig::RecorderOptions ro;
    ro.on_commit = [](const RecorderCounts& c) {
      say(fmt::format("c {} {} {}", c.sets, c.last_seq, c.batches));
    };
    redlab::rig::RecordingInfo info;
    info.group = "driver";
    info.seed = seed;
    Recorder recorder(session, out, info, ro);
    if (const redlab::rig::Transition t = session.start(); !t.ok()) {
      std::fprintf(stderr, "session: %s\n", t.message.c_str());
    }
    recorder.start();
    say("ready");
    const auto end = std::chrono::steady_clock::now() + std::chrono::duration<double>(seconds);
    redlab::rig::SessionSnapshot snap;
    bool reported_failure = false;
    while (std::chrono::steady_clock::now() < end) {
      std::this_thread::sleep_for(5ms);
      session.snapshot(snap);
      if (snap.have_sample) say(fmt::format("p {} {}", snap.sample.raw.seq, snap.link.sets_lost()));
      const redlab::rig::RecorderStatus st = recorder.status();
      if (st.state == RecorderState::kFailed && !reported_failure) {
        reported_failure = true;
        say("failed " + st.message);
        const std::uint64_t before = snap.sample.index;
        std::this_thread::sleep_for(500ms);
        session.snapshot(snap);
        say(fmt::format("streaming {}", snap.sample.index - before));
        break;
      }
    }
    session.stop();
    recorder.stop();
    const redlab::rig::RecorderStatus st = recorder.status();
    say(fmt::format("end {} {}", redlab::rig::to_string(st.state), st.counts.sets));
  } catch (const std::exception& e) {
    std::fprintf(stderr, "recorder_driver: %s\n", e.what());
    return 1;
  }
  return 0;
}
