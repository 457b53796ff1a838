// libFuzzer target for the rig-file loader (redlab::rig::parse_rig_toml). Any input must either
// give a RigFile or throw one of the documented failures: RigFileError for the file itself, and
// BlockFileError / BlockError for the block it names. Any other exception, a crash or a sanitizer
// report is a bug. A block given as a path is resolved against a folder that does not exist, so
// the fuzzer never reads files of the machine.

#include <cstddef>
#include <cstdint>
#include <string>
#include <string_view>

#include "redlab/rig/block_file.hpp"
#include "redlab/rig/rig_file.hpp"

extern "C" int LLVMFuzzerTestOneInput(const std::uint8_t* data, std::size_t size) {
  const std::string_view text(reinterpret_cast<const char*>(data), size);
  try {
    const redlab::rig::RigFile rig =
        redlab::rig::parse_rig_toml(text, "fuzz-rig.toml", "/nonexistent/redlab-fuzz");
    (void)rig.block.channel_count();
  } catch (const redlab::rig::RigFileError&) {
  } catch (const redlab::rig::BlockFileError&) {
  } catch (const redlab::estimators::BlockError&) {
  }
  return 0;
}
