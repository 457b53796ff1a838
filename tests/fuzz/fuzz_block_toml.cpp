// libFuzzer target for the block-file loader (redlab::rig::parse_block_toml). Any input must
// either give a Block or throw BlockFileError / BlockError (the documented failures); any other
// exception, crash or sanitizer report is a bug.

#include <cstddef>
#include <cstdint>
#include <string>
#include <string_view>

#include "redlab/rig/block_file.hpp"

extern "C" int LLVMFuzzerTestOneInput(const std::uint8_t* data, std::size_t size) {
  const std::string_view text(reinterpret_cast<const char*>(data), size);
  try {
    const redlab::estimators::Block block = redlab::rig::parse_block_toml(text, "fuzz.toml");
    (void)block.channel_count();
  } catch (const redlab::rig::BlockFileError&) {
  } catch (const redlab::estimators::BlockError&) {
  }
  return 0;
}
