#include "redlab/rig/toml_writing.hpp"

#include <fcntl.h>
#include <unistd.h>

#include <atomic>
#include <cerrno>
#include <cstdio>
#include <cstring>

#include "redlab/estimators/number_text.hpp"

namespace redlab::rig {

std::string toml_float(double x) {
  std::string s = estimators::number_text(x);
  if (s.find_first_of(".e") == std::string::npos) s += ".0";
  return s;
}

std::string toml_string(std::string_view s) {
  std::string out = "\"";
  for (const char ch : s) {
    const auto u = static_cast<unsigned char>(ch);
    if (ch == '"' || ch == '\\') {
      out += '\\';
      out += ch;
    } else if (u < 0x20 || u == 0x7F) {
      char buf[8];
      std::snprintf(buf, sizeof buf, "\\u%04X", unsigned{u});
      out += buf;
    } else {
      out += ch;
    }
  }
  return out + "\"";
}

void write_file_atomically(const std::filesystem::path& path, std::string_view text) {
  if (path.empty() || !path.has_filename()) throw FileWriteError("no file name given");
  static std::atomic<unsigned> counter{0};
  const std::filesystem::path dir = path.parent_path().empty() ? std::filesystem::path(".") : path.parent_path();
  std::filesystem::path tmp;
  int fd = -1;
  for (int attempt = 0; attempt < 100 && fd < 0; ++attempt) {
    tmp = dir / ("." + path.filename().string() + ".tmp-" + std::to_string(::getpid()) + "-" +
                 std::to_string(counter++));
    fd = ::open(tmp.c_str(), O_WRONLY | O_CREAT | O_EXCL | O_CLOEXEC, 0666);
    if (fd < 0 && errno != EEXIST) break;
  }
  if (fd < 0) {
    throw FileWriteError("cannot create a file in " + dir.string() + " (" + std::strerror(errno) +
                         "); choose a folder you can write to");
  }
  const auto give_up = [&](const std::string& what) {
    const int err = errno;
    if (fd >= 0) ::close(fd);
    ::unlink(tmp.c_str());
    throw FileWriteError(what + " (" + std::strerror(err) + "); check the disk space and the path; nothing was written");
  };
  std::size_t done = 0;
  while (done < text.size()) {
    const ssize_t n = ::write(fd, text.data() + done, text.size() - done);
    if (n < 0 && errno == EINTR) continue;
    if (n <= 0) give_up("cannot write " + tmp.string());
    done += static_cast<std::size_t>(n);
  }
  if (::fsync(fd) != 0) give_up("cannot flush " + tmp.string());
  const int closing = fd;
  fd = -1;
  if (::close(closing) != 0) give_up("cannot close " + tmp.string());
  if (::rename(tmp.c_str(), path.c_str()) != 0) give_up("cannot replace it with the new file");
}

}  // namespace redlab::rig
