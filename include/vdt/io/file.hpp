// vdt/io/file.hpp - load a whole file into memory, or write one. Outside the allocation-free
// core: a FileBuffer owns the file's bytes, either a read-only mapping of the file or one
// malloc'ed copy. Parse its bytes with parse_safetensors() or parse_npy(); the buffer must outlive
// the views they return (and any Borrowed module bound to them, nn/params.hpp).
//
// On POSIX (VDT_IO_POSIX=1) a non-empty regular file is mapped with mmap(PROT_READ, MAP_PRIVATE)
// unless ReadOptions::map is false: nothing is copied, pages are read on first touch and shared
// with the page cache, so a Borrowed module bound to the mapping costs no weight memory of its
// own. The mapping shows the file as it is on disk: do not modify or truncate a file while it is
// mapped (on Linux a truncated mapping raises SIGBUS when touched). When mmap fails, when the
// file is empty (a /proc file reports size 0) or with map = false, the file is read into a
// malloc'ed buffer, and a file that shrinks or grows while it is read is an error naming the path.
// The portable stdio path (VDT_IO_POSIX=0) always reads.
//
// FileBuffer::read accepts regular files only: a directory, FIFO, socket or device is refused
// by name before anything is read from it (on POSIX the path is stat'ed first, then opened
// non-blocking and fstat'ed again, so a FIFO can never block the call). A file larger than
// ReadOptions::max_file_bytes is refused with the limit in the message, and a file that shrinks
// or grows while it is read is an error naming the path. VDT_IO_POSIX selects the POSIX path (1,
// the default on Unix-like systems) or the portable stdio one (0), which refuses what cannot be
// sized but cannot tell a device from a file.
#pragma once

#include "vdt/config.hpp"
#if VDT_FREESTANDING
#error "vdt/io/file.hpp reads files with fopen and malloc: not in a VDT_FREESTANDING build (bind compiled-in weights, vdt_embed_weights)"
#endif

#include <cerrno>
#include <cstddef>
#include <cstdint>
#include <cstdio>
#include <cstdlib>
#include <cstring>
#include <utility>

#include "vdt/core/expected.hpp"
#include "vdt/core/status.hpp"

#ifndef VDT_IO_POSIX
#if defined(__unix__) || defined(__unix) || defined(__APPLE__)
#define VDT_IO_POSIX 1
#else
#define VDT_IO_POSIX 0
#endif
#endif

#if VDT_IO_POSIX
#include <fcntl.h>
#include <sys/mman.h>
#include <sys/stat.h>
#include <unistd.h>
#endif

namespace vdt::io {

// The default size limit of FileBuffer::read: 4 GiB, well above any planner checkpoint, and
// low enough that a wrong path (a disk image, a core dump) fails fast instead of exhausting memory.
inline constexpr std::uint64_t kDefaultMaxFileBytes = std::uint64_t{1} << 32;

struct ReadOptions {
  std::uint64_t max_file_bytes = kDefaultMaxFileBytes;  // larger files are refused (capacity_exceeded)
  bool map = true;  // POSIX: map the file read-only when possible; false: always read a copy
};

class FileBuffer {
 public:
  FileBuffer() noexcept = default;
  FileBuffer(FileBuffer&& o) noexcept
      : data_(std::exchange(o.data_, nullptr)), size_(std::exchange(o.size_, 0)), mapped_(std::exchange(o.mapped_, false)) {}
  FileBuffer& operator=(FileBuffer&& o) noexcept {
    if (this != &o) {
      release();
      data_ = std::exchange(o.data_, nullptr);
      size_ = std::exchange(o.size_, 0);
      mapped_ = std::exchange(o.mapped_, false);
    }
    return *this;
  }
  FileBuffer(const FileBuffer&) = delete;
  FileBuffer& operator=(const FileBuffer&) = delete;
  ~FileBuffer() { release(); }

  const unsigned char* data() const noexcept { return data_; }
  std::size_t size() const noexcept { return size_; }
  // True when data() is a read-only mapping of the file, false for a malloc'ed copy.
  bool mapped() const noexcept { return mapped_; }

  // Maps or reads (see the header comment) the whole regular file at `path`. Either way the start
  // is aligned for any type (a page, or malloc's alignment). Errors: invalid_argument (not a
  // regular file), capacity_exceeded (over options.max_file_bytes, or out of memory), io_error
  // (cannot open or read, or the file changed size while it was read).
  static Expected<FileBuffer> read(const char* path, const ReadOptions& options = {}) noexcept {
    if (path == nullptr) return Status(Errc::invalid_argument, "FileBuffer::read: null path");
#if VDT_IO_POSIX
    return read_posix(path, options);
#else
    return read_stdio(path, options);
#endif
  }

 private:
  // The size check shared by both paths: within the caller's limit and addressable here.
  static Status check_size(const char* path, std::uint64_t size, const ReadOptions& options) noexcept {
    if (size > options.max_file_bytes) {
      return Status(Errc::capacity_exceeded, "'", path, "' has ", size, " bytes, over the max_file_bytes limit of ",
                    options.max_file_bytes);
    }
    if (size > static_cast<std::uint64_t>(SIZE_MAX) - 1) {
      return Status(Errc::capacity_exceeded, "'", path, "' has ", size, " bytes, more than this machine can address");
    }
    return Status{};
  }

  Status allocate(const char* path, std::size_t size) noexcept {
    data_ = static_cast<unsigned char*>(std::malloc(size > 0 ? size : 1));
    if (data_ == nullptr) return Status(Errc::capacity_exceeded, "out of memory reading ", size, " bytes of '", path, "'");
    size_ = size;
    return Status{};
  }

#if VDT_IO_POSIX
  static const char* kind_of(mode_t mode) noexcept {
    if (S_ISDIR(mode)) return "a directory";
    if (S_ISFIFO(mode)) return "a FIFO";
    if (S_ISCHR(mode)) return "a character device";
    if (S_ISBLK(mode)) return "a block device";
#ifdef S_ISSOCK
    if (S_ISSOCK(mode)) return "a socket";
#endif
    return "a special file";
  }

  static Expected<FileBuffer> read_posix(const char* path, const ReadOptions& options) noexcept {
    // stat first: a device or FIFO is refused without being opened (opening one can block or
    // have side effects).
    struct stat before;
    if (::stat(path, &before) != 0) return Status(Errc::io_error, "cannot open '", path, "': ", std::strerror(errno));
    if (!S_ISREG(before.st_mode)) {
      return Status(Errc::invalid_argument, "'", path, "' is ", kind_of(before.st_mode), ", not a regular file");
    }
    int flags = O_RDONLY | O_NONBLOCK | O_NOCTTY;  // non-blocking: a FIFO swapped in after stat cannot hang open()
#ifdef O_CLOEXEC
    flags |= O_CLOEXEC;
#endif
    int fd = -1;
    do {
      fd = ::open(path, flags);
    } while (fd < 0 && errno == EINTR);
    if (fd < 0) return Status(Errc::io_error, "cannot open '", path, "': ", std::strerror(errno));
    FileBuffer b;
    Status st = b.read_fd(fd, path, options);
    ::close(fd);  // read-only: nothing to lose on close
    if (!st.is_ok()) return st;
    return b;
  }

  Status read_fd(int fd, const char* path, const ReadOptions& options) noexcept {
    struct stat info;
    if (::fstat(fd, &info) != 0) return Status(Errc::io_error, "cannot stat '", path, "': ", std::strerror(errno));
    if (!S_ISREG(info.st_mode)) {
      return Status(Errc::invalid_argument, "'", path, "' is ", kind_of(info.st_mode), ", not a regular file");
    }
    if (info.st_size < 0) return Status(Errc::io_error, "'", path, "' reports a negative size");
    const auto size64 = static_cast<std::uint64_t>(info.st_size);
    VDT_TRY(check_size(path, size64, options));
    const auto size = static_cast<std::size_t>(size64);
    if (options.map && size > 0) {
      void* p = ::mmap(nullptr, size, PROT_READ, MAP_PRIVATE, fd, 0);
      if (p != MAP_FAILED) {
        data_ = static_cast<unsigned char*>(p);
        size_ = size;
        mapped_ = true;
        return Status{};
      }
      // Not mappable (a file system without mmap): read it instead.
    }
    VDT_TRY(allocate(path, size));
    std::size_t got = 0;
    while (got < size) {
      const std::size_t chunk = size - got < (std::size_t{1} << 30) ? size - got : (std::size_t{1} << 30);
      const ssize_t r = ::read(fd, data_ + got, chunk);
      if (r < 0 && errno == EINTR) continue;
      if (r < 0) return Status(Errc::io_error, "cannot read '", path, "' at byte ", got, ": ", std::strerror(errno));
      if (r == 0) break;
      got += static_cast<std::size_t>(r);
    }
    if (got != size) {
      return Status(Errc::io_error, "'", path, "' shrank while it was read: ", size, " bytes expected, ", got, " read");
    }
    unsigned char extra = 0;
    ssize_t r = 0;
    do {
      r = ::read(fd, &extra, 1);
    } while (r < 0 && errno == EINTR);
    if (r > 0) return Status(Errc::io_error, "'", path, "' grew while it was read: more than ", size, " bytes");
    if (r < 0) return Status(Errc::io_error, "cannot read '", path, "' at byte ", size, ": ", std::strerror(errno));
    return Status{};
  }
#else
  static Expected<FileBuffer> read_stdio(const char* path, const ReadOptions& options) noexcept {
    std::FILE* f = std::fopen(path, "rb");
    if (f == nullptr) return Status(Errc::io_error, "cannot open '", path, "': ", std::strerror(errno));
    FileBuffer b;
    Status st = b.read_file(f, path, options);
    std::fclose(f);
    if (!st.is_ok()) return st;
    return b;
  }

  Status read_file(std::FILE* f, const char* path, const ReadOptions& options) noexcept {
    if (std::fseek(f, 0, SEEK_END) != 0) return Status(Errc::io_error, "cannot seek in '", path, "'");
    const long end = std::ftell(f);
    if (end < 0) return Status(Errc::io_error, "cannot size '", path, "'");
    if (std::fseek(f, 0, SEEK_SET) != 0) return Status(Errc::io_error, "cannot rewind '", path, "'");
    VDT_TRY(check_size(path, static_cast<std::uint64_t>(end), options));
    const auto size = static_cast<std::size_t>(end);
    VDT_TRY(allocate(path, size));
    const std::size_t got = size > 0 ? std::fread(data_, 1, size, f) : 0;
    if (got != size) {
      return Status(Errc::io_error, "'", path, "' shrank while it was read: ", size, " bytes expected, ", got, " read");
    }
    if (std::fgetc(f) != EOF) return Status(Errc::io_error, "'", path, "' grew while it was read: more than ", size, " bytes");
    if (std::ferror(f) != 0) return Status(Errc::io_error, "cannot read '", path, "'");
    return Status{};
  }
#endif

  void release() noexcept {
#if VDT_IO_POSIX
    if (mapped_) {
      ::munmap(data_, size_);
      return;
    }
#endif
    std::free(data_);
  }

  unsigned char* data_ = nullptr;
  std::size_t size_ = 0;
  bool mapped_ = false;
};

// A sink for write_safetensors()/write_npy() that appends to an open FILE*.
struct FileSink {
  std::FILE* file;
  bool operator()(const void* p, std::size_t n) const noexcept { return std::fwrite(p, 1, n, file) == n; }
};

// Writes through `write(sink)` into a new file at `path` (replacing it). Every failure is
// reported with the path: the writer's own, a refused fwrite, and the flush and close where a
// full disk (or /dev/full) shows up for buffered data. On failure the file may hold part of the
// output; it is not removed (the path may be a device or a pipe).
template <class WriteFn>
Status write_file(const char* path, WriteFn&& write) noexcept {
  if (path == nullptr) return Status(Errc::invalid_argument, "write_file: null path");
  std::FILE* f = std::fopen(path, "wb");
  if (f == nullptr) return Status(Errc::io_error, "cannot create '", path, "': ", std::strerror(errno));
  Status st = write(FileSink{f});
  int err = std::ferror(f) != 0 ? errno : 0;
  if (st.is_ok() && std::fflush(f) != 0) err = errno != 0 ? errno : EIO;
  if (std::fclose(f) != 0 && err == 0) err = errno != 0 ? errno : EIO;
  if (err == 0) return st.is_ok() ? st : st.append(" (writing '", path, "')");
  if (st.is_ok()) return Status(Errc::io_error, "cannot write '", path, "': ", std::strerror(err));
  return st.append(" (writing '", path, "': ", std::strerror(err), ")");
}

}  // namespace vdt::io
