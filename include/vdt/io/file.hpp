// vdt/io/file.hpp - load a whole file into memory, or write one. Outside the allocation-free
// core: a FileBuffer owns heap memory (or a read-only mapping on POSIX). Parse its bytes with
// parse_safetensors() or parse_npy(); the buffer must outlive the views they return.
#pragma once

#include <cstddef>
#include <cstdio>
#include <cstdlib>
#include <utility>

#include "vdt/core/expected.hpp"
#include "vdt/core/status.hpp"

namespace vdt::io {

class FileBuffer {
 public:
  FileBuffer() noexcept = default;
  FileBuffer(FileBuffer&& o) noexcept : data_(std::exchange(o.data_, nullptr)), size_(std::exchange(o.size_, 0)) {}
  FileBuffer& operator=(FileBuffer&& o) noexcept {
    if (this != &o) {
      std::free(data_);
      data_ = std::exchange(o.data_, nullptr);
      size_ = std::exchange(o.size_, 0);
    }
    return *this;
  }
  FileBuffer(const FileBuffer&) = delete;
  FileBuffer& operator=(const FileBuffer&) = delete;
  ~FileBuffer() { std::free(data_); }

  const unsigned char* data() const noexcept { return data_; }
  std::size_t size() const noexcept { return size_; }

  // Reads the whole file. The buffer is malloc'ed, so its start is aligned for any type.
  static Expected<FileBuffer> read(const char* path) noexcept {
    std::FILE* f = std::fopen(path, "rb");
    if (f == nullptr) return Status(Errc::io_error, "cannot open '", path, "'");
    FileBuffer b;
    Status st = Status{};
    if (std::fseek(f, 0, SEEK_END) != 0) st = Status(Errc::io_error, "cannot seek in '", path, "'");
    const long end = st.is_ok() ? std::ftell(f) : -1;
    if (st.is_ok() && end < 0) st = Status(Errc::io_error, "cannot size '", path, "'");
    if (st.is_ok() && std::fseek(f, 0, SEEK_SET) != 0) st = Status(Errc::io_error, "cannot rewind '", path, "'");
    if (st.is_ok()) {
      b.size_ = static_cast<std::size_t>(end);
      b.data_ = static_cast<unsigned char*>(std::malloc(b.size_ > 0 ? b.size_ : 1));
      if (b.data_ == nullptr) {
        st = Status(Errc::capacity_exceeded, "out of memory reading ", b.size_, " bytes of '", path, "'");
      } else if (b.size_ > 0 && std::fread(b.data_, 1, b.size_, f) != b.size_) {
        st = Status(Errc::io_error, "short read of '", path, "'");
      }
    }
    std::fclose(f);
    if (!st.is_ok()) return st;
    return b;
  }

 private:
  unsigned char* data_ = nullptr;
  std::size_t size_ = 0;
};

// A sink for write_safetensors()/write_npy() that appends to an open FILE*.
struct FileSink {
  std::FILE* file;
  bool operator()(const void* p, std::size_t n) const noexcept { return std::fwrite(p, 1, n, file) == n; }
};

// Writes through `write(sink)` into a new file at `path` (replacing it).
template <class WriteFn>
Status write_file(const char* path, WriteFn&& write) noexcept {
  std::FILE* f = std::fopen(path, "wb");
  if (f == nullptr) return Status(Errc::io_error, "cannot create '", path, "'");
  Status st = write(FileSink{f});
  if (std::fclose(f) != 0 && st.is_ok()) st = Status(Errc::io_error, "cannot finish writing '", path, "'");
  return st;
}

}  // namespace vdt::io
