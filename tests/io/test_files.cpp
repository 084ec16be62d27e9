// io: files that are not regular files, size limits, write errors, and the safetensors parser
// and writer at 65,536 tensors (O(n log n), no allocation).
#include <algorithm>
#include <chrono>
#include <cstdint>
#include <cstdio>
#include <cstring>
#include <string>
#include <vector>

#include <doctest/doctest.h>
#include <sys/stat.h>
#include <unistd.h>

#include "alloc_counter.hpp"
#include "vdt/io.hpp"

namespace {

using vdt::Errc;
using vdt::io::DType;
using vdt::io::FileBuffer;
using vdt::io::TensorInfo;

bool contains(const vdt::Status& st, const std::string& part) {
  return std::string(st.message()).find(part) != std::string::npos;
}

// A fresh directory under /tmp, removed (with the files the test names) at the end.
struct TempDir {
  std::string path;
  std::vector<std::string> files;
  TempDir() {
    char tmpl[] = "/tmp/vdt_test_files_XXXXXX";
    REQUIRE(::mkdtemp(tmpl) != nullptr);
    path = tmpl;
  }
  std::string file(const std::string& name) {
    files.push_back(path + "/" + name);
    return files.back();
  }
  ~TempDir() {
    for (const auto& f : files) std::remove(f.c_str());
    ::rmdir(path.c_str());
  }
};

void write_bytes(const std::string& path, const std::string& bytes) {
  std::FILE* f = std::fopen(path.c_str(), "wb");
  REQUIRE(f != nullptr);
  REQUIRE(std::fwrite(bytes.data(), 1, bytes.size(), f) == bytes.size());
  REQUIRE(std::fclose(f) == 0);
}

double elapsed_ms(std::chrono::steady_clock::time_point since) {
  return std::chrono::duration<double, std::milli>(std::chrono::steady_clock::now() - since).count();
}

// A valid safetensors file of n one-byte U8 tensors named "t.<i>" whose data byte is i % 251.
// The names are listed in a scrambled order, and data offsets follow a different scramble, so
// neither sort has sorted input. name_of(i) may substitute a stored (possibly escaped) name.
template <class NameOf>
std::vector<unsigned char> many_tensors(std::size_t n, NameOf name_of) {
  std::vector<std::size_t> slot(n);  // tensor i's data lives at byte slot[i]
  for (std::size_t i = 0; i < n; ++i) slot[i] = (i * 40503 + 17) % n;  // odd multiplier: a bijection mod 2^k
  std::string header = "{";
  for (std::size_t k = 0; k < n; ++k) {
    const std::size_t i = (k * 25601 + 3) % n;
    if (k > 0) header += ',';
    header += "\"" + name_of(i) + "\":{\"dtype\":\"U8\",\"shape\":[1],\"data_offsets\":[" +
              std::to_string(slot[i]) + "," + std::to_string(slot[i] + 1) + "]}";
  }
  header += "}";
  std::vector<unsigned char> file(8 + header.size() + n);
  for (int b = 0; b < 8; ++b) file[static_cast<std::size_t>(b)] = static_cast<unsigned char>(header.size() >> (8 * b));
  std::memcpy(file.data() + 8, header.data(), header.size());
  for (std::size_t i = 0; i < n; ++i) file[8 + header.size() + slot[i]] = static_cast<unsigned char>(i % 251);
  return file;
}

std::string plain_name(std::size_t i) { return "t." + std::to_string(i); }

constexpr std::size_t kMany = 65536;

}  // namespace

TEST_CASE("FileBuffer::read refuses directories, FIFOs and devices by name") {
  TempDir dir;
  auto d = FileBuffer::read(dir.path.c_str());
  REQUIRE_FALSE(d.has_value());
  CHECK(d.status().code() == Errc::invalid_argument);
  CHECK(contains(d.status(), "'" + dir.path + "' is a directory"));

  // A FIFO with no writer: opening it for reading would block; it must be refused at once.
  const std::string fifo = dir.file("fifo");
  REQUIRE(::mkfifo(fifo.c_str(), 0600) == 0);
  const auto start = std::chrono::steady_clock::now();
  auto f = FileBuffer::read(fifo.c_str());
  CHECK(elapsed_ms(start) < 1000.0);
  REQUIRE_FALSE(f.has_value());
  CHECK(f.status().code() == Errc::invalid_argument);
  CHECK(contains(f.status(), "'" + fifo + "' is a FIFO"));

  for (const char* dev : {"/dev/null", "/dev/zero"}) {
    auto r = FileBuffer::read(dev);
    REQUIRE_FALSE(r.has_value());
    CHECK(r.status().code() == Errc::invalid_argument);
    CHECK(contains(r.status(), std::string("'") + dev + "' is a character device"));
  }

  const std::string missing = dir.path + "/no_such_file";
  auto m = FileBuffer::read(missing.c_str());
  REQUIRE_FALSE(m.has_value());
  CHECK(m.status().code() == Errc::io_error);
  CHECK(contains(m.status(), "'" + missing + "'"));
  CHECK(contains(m.status(), std::strerror(ENOENT)));

  auto null_path = FileBuffer::read(nullptr);
  REQUIRE_FALSE(null_path.has_value());
  CHECK(null_path.status().code() == Errc::invalid_argument);
}

TEST_CASE("FileBuffer::read enforces max_file_bytes and reads regular files exactly") {
  TempDir dir;
  const std::string path = dir.file("hundred.bin");
  std::string bytes(100, '\0');
  for (std::size_t i = 0; i < bytes.size(); ++i) bytes[i] = static_cast<char>(i * 7);
  write_bytes(path, bytes);

  vdt::io::ReadOptions tight;
  tight.max_file_bytes = 99;
  auto over = FileBuffer::read(path.c_str(), tight);
  REQUIRE_FALSE(over.has_value());
  CHECK(over.status().code() == Errc::capacity_exceeded);
  CHECK(contains(over.status(), "'" + path + "' has 100 bytes"));
  CHECK(contains(over.status(), "max_file_bytes limit of 99"));

  tight.max_file_bytes = 100;
  auto exact = FileBuffer::read(path.c_str(), tight);
  REQUIRE_MESSAGE(exact.has_value(), exact.status().message());
  REQUIRE(exact->size() == 100);
  CHECK(std::memcmp(exact->data(), bytes.data(), 100) == 0);

#if defined(__linux__)
  // /proc files are regular but report size 0 and then hold more: a file that grows while read.
  auto proc = FileBuffer::read("/proc/self/status");
  REQUIRE_FALSE(proc.has_value());
  CHECK(proc.status().code() == Errc::io_error);
  CHECK(contains(proc.status(), "'/proc/self/status' grew while it was read"));
#endif

  CHECK(vdt::io::ReadOptions{}.max_file_bytes == vdt::io::kDefaultMaxFileBytes);
  const std::string empty = dir.file("empty.bin");
  write_bytes(empty, "");
  auto e = FileBuffer::read(empty.c_str());
  REQUIRE(e.has_value());
  CHECK(e->size() == 0);
  CHECK(e->data() != nullptr);
}

TEST_CASE("FileBuffer maps a regular file read-only, reads it with map = false, and moves either") {
  TempDir dir;
  const std::string path = dir.file("mapped.bin");
  std::string bytes(10000, '\0');
  for (std::size_t i = 0; i < bytes.size(); ++i) bytes[i] = static_cast<char>(i * 13 + 1);
  write_bytes(path, bytes);
  auto m = FileBuffer::read(path.c_str());
  REQUIRE_MESSAGE(m.has_value(), m.status().message());
  CHECK(m->mapped() == (VDT_IO_POSIX != 0));
  REQUIRE(m->size() == bytes.size());
  CHECK(std::memcmp(m->data(), bytes.data(), bytes.size()) == 0);
#if VDT_IO_POSIX
  CHECK(reinterpret_cast<std::uintptr_t>(m->data()) % static_cast<std::uintptr_t>(::sysconf(_SC_PAGESIZE)) == 0);
  // Mapping copies nothing: no allocation at all.
  const auto counts = vdt::testing::count_allocations([&] {
    auto again = FileBuffer::read(path.c_str());
    CHECK(again.has_value());
  });
  CHECK(counts.total() == 0);
#endif
  vdt::io::ReadOptions copy;
  copy.map = false;
  auto r = FileBuffer::read(path.c_str(), copy);
  REQUIRE(r.has_value());
  CHECK_FALSE(r->mapped());
  CHECK(std::memcmp(r->data(), bytes.data(), bytes.size()) == 0);
  // Moves carry the mapping (unmapped once, by the last owner).
  FileBuffer moved = std::move(*m);
  CHECK(m->data() == nullptr);
  CHECK(moved.mapped() == (VDT_IO_POSIX != 0));
  moved = std::move(*r);
  CHECK_FALSE(moved.mapped());
  CHECK(std::memcmp(moved.data(), bytes.data(), bytes.size()) == 0);
}

TEST_CASE("write_file reports write errors with the path") {
  // /dev/full accepts open() and buffered fwrite(); the failure (ENOSPC) shows at fflush.
  const float small[4] = {1, 2, 3, 4};
  TensorInfo t;
  t.name = "w";
  t.dtype = DType::f32;
  t.rank = 1;
  t.shape[0] = 4;
  t.data = small;
  t.nbytes = sizeof small;
  vdt::Status st = vdt::io::write_file("/dev/full", [&](vdt::io::FileSink sink) {
    return vdt::io::write_safetensors(sink, &t, 1);
  });
  CHECK(st.code() == Errc::io_error);
  CHECK(contains(st, "'/dev/full'"));
  CHECK(contains(st, std::strerror(ENOSPC)));

  // Larger than stdio's buffer: fwrite itself fails, the writer stops, the path is added.
  std::vector<float> big(1 << 16, 0.5f);
  t.shape[0] = big.size();
  t.data = big.data();
  t.nbytes = big.size() * sizeof(float);
  st = vdt::io::write_file("/dev/full", [&](vdt::io::FileSink sink) {
    return vdt::io::write_safetensors(sink, &t, 1);
  });
  CHECK(st.code() == Errc::io_error);
  CHECK(contains(st, "'/dev/full'"));

  // A raw write: the sink's own result is what the callback reports.
  st = vdt::io::write_file("/dev/full", [&](vdt::io::FileSink sink) {
    return sink("abc", 3) ? vdt::Status{} : vdt::Status(Errc::io_error, "sink refused");
  });
  CHECK(st.code() == Errc::io_error);
  CHECK(contains(st, "'/dev/full'"));

  TempDir dir;
  st = vdt::io::write_file(dir.path.c_str(), [&](vdt::io::FileSink) { return vdt::Status{}; });
  CHECK(st.code() == Errc::io_error);
  CHECK(contains(st, "cannot create '" + dir.path + "'"));

  // The writer's own refusal keeps its code and gains the path.
  TensorInfo twins[2] = {t, t};
  const std::string out = dir.file("twins.safetensors");
  st = vdt::io::write_file(out.c_str(), [&](vdt::io::FileSink sink) {
    return vdt::io::write_safetensors(sink, twins, 2);
  });
  CHECK(st.code() == Errc::invalid_argument);
  CHECK(contains(st, "duplicate tensor name 'w'"));
  CHECK(contains(st, out));

  // And a good write still reads back.
  t.shape[0] = 4;
  t.data = small;
  t.nbytes = sizeof small;
  const std::string good = dir.file("good.safetensors");
  REQUIRE(vdt::io::write_file(good.c_str(), [&](vdt::io::FileSink sink) {
            return vdt::io::write_safetensors(sink, &t, 1);
          }).is_ok());
  auto back = FileBuffer::read(good.c_str());
  REQUIRE(back.has_value());
  vdt::io::SafetensorsArchive<2> a;
  REQUIRE(a.open(back->data(), back->size()).is_ok());
  float got[4] = {};
  REQUIRE(a.archive().find("w") != nullptr);
  CHECK(a.archive().find("w")->copy_to(got, 4).is_ok());
  CHECK(std::memcmp(got, small, sizeof got) == 0);
}

TEST_CASE("a 65,536-tensor safetensors file opens in milliseconds, without allocating") {
  const auto file = many_tensors(kMany, plain_name);
  std::vector<TensorInfo> table(kMany);
  vdt::Expected<vdt::io::SafetensorsFile> parsed = vdt::Status(Errc::invalid_argument, "not run");
  auto start = std::chrono::steady_clock::now();
  const auto counts = vdt::testing::count_allocations(
      [&] { parsed = vdt::io::parse_safetensors(file.data(), file.size(), table.data(), table.size()); });
  const double ms = elapsed_ms(start);
  MESSAGE("parse_safetensors of ", kMany, " tensors (", file.size(), " bytes): ", ms, " ms");
  CHECK(counts.total() == 0);
  REQUIRE_MESSAGE(parsed.has_value(), parsed.status().message());
  CHECK(ms < 2000.0);  // the quadratic check took over a minute
  const vdt::io::Archive& archive = parsed->archive;
  REQUIRE(archive.count == kMany);
  // Sorted by data offset, each view is its own byte.
  std::vector<bool> seen(kMany, false);
  for (std::size_t k = 0; k < archive.count; ++k) {
    const TensorInfo& t = archive.tensors[k];
    REQUIRE(t.offset == k);
    REQUIRE(t.nbytes == 1);
    const std::size_t i = std::stoul(std::string(t.name.substr(2)));
    REQUIRE(i < kMany);
    CHECK_FALSE(seen[i]);
    seen[i] = true;
    CHECK(*t.bytes() == static_cast<unsigned char>(i % 251));
  }
  const TensorInfo* last = archive.find("t.65535");
  REQUIRE(last != nullptr);
  CHECK(*last->bytes() == 65535 % 251);

  // One table slot short: refused by capacity, not by a wrong parse.
  auto short_table = vdt::io::parse_safetensors(file.data(), file.size(), table.data(), kMany - 1);
  REQUIRE_FALSE(short_table.has_value());
  CHECK(short_table.status().code() == Errc::capacity_exceeded);
  CHECK(contains(short_table.status(), "more than 65535 tensors"));
}

TEST_CASE("duplicates among 65,536 tensors are found, escaped or not, and the first repeat is named") {
  std::vector<TensorInfo> table(kMany);
  // Tensor 60000 takes tensor 7's name; tensor 123 spells tensor 40000's name with an escape.
  const auto dup = many_tensors(kMany, [](std::size_t i) { return i == 60000 ? plain_name(7) : plain_name(i); });
  auto start = std::chrono::steady_clock::now();
  auto r = vdt::io::parse_safetensors(dup.data(), dup.size(), table.data(), table.size());
  MESSAGE("duplicate found among ", kMany, " tensors in ", elapsed_ms(start), " ms");
  REQUIRE_FALSE(r.has_value());
  CHECK(r.status().code() == Errc::parse_error);
  CHECK(contains(r.status(), "duplicate tensor name 't.7'"));

  const auto escaped = many_tensors(kMany, [](std::size_t i) { return i == 123 ? std::string("t.\\u00340000") : plain_name(i); });
  r = vdt::io::parse_safetensors(escaped.data(), escaped.size(), table.data(), table.size());
  REQUIRE_FALSE(r.has_value());
  CHECK(r.status().code() == Errc::parse_error);
  // 40000 is listed at position k with (k * 25601 + 3) % n == 40000, 123 likewise: whichever
  // comes second in the text is the one named.
  std::size_t k40000 = 0, k123 = 0;
  for (std::size_t k = 0; k < kMany; ++k) {
    if ((k * 25601 + 3) % kMany == 40000) k40000 = k;
    if ((k * 25601 + 3) % kMany == 123) k123 = k;
  }
  CHECK(contains(r.status(), k123 > k40000 ? "duplicate tensor name 't.\\u00340000'" : "duplicate tensor name 't.40000'"));

  // The unmodified file still opens from the same (reused) table.
  const auto ok = many_tensors(kMany, plain_name);
  CHECK(vdt::io::parse_safetensors(ok.data(), ok.size(), table.data(), table.size()).has_value());
}

TEST_CASE("__metadata__ keys: duplicates found after sorting, at most 256 keys") {
  auto file_with_metadata = [](std::size_t keys, std::size_t dup_of) {
    std::string h = "{\"__metadata__\":{";
    for (std::size_t i = 0; i < keys; ++i) {
      if (i > 0) h += ',';
      const std::size_t k = (i == keys - 1 && dup_of < keys) ? dup_of : i;
      h += "\"k" + std::to_string(k) + "\":\"v\"";
    }
    h += "}}";
    std::vector<unsigned char> f(8 + h.size());
    f[0] = static_cast<unsigned char>(h.size());
    f[1] = static_cast<unsigned char>(h.size() >> 8);
    std::memcpy(f.data() + 8, h.data(), h.size());
    return f;
  };
  TensorInfo table[1];
  auto full = file_with_metadata(256, 256);
  auto r = vdt::io::parse_safetensors(full.data(), full.size(), table, 1);
  REQUIRE_MESSAGE(r.has_value(), r.status().message());
  char v[4];
  CHECK(r->metadata_value("k255", v, sizeof v));

  auto dup = file_with_metadata(256, 3);
  r = vdt::io::parse_safetensors(dup.data(), dup.size(), table, 1);
  REQUIRE_FALSE(r.has_value());
  CHECK(r.status().code() == Errc::parse_error);
  CHECK(contains(r.status(), "duplicate __metadata__ key 'k3'"));

  auto over = file_with_metadata(257, 257);
  r = vdt::io::parse_safetensors(over.data(), over.size(), table, 1);
  REQUIRE_FALSE(r.has_value());
  CHECK(r.status().code() == Errc::capacity_exceeded);
}

TEST_CASE("a zero extent does not excuse a huge one in a safetensors shape") {
  const std::string h = "{\"x\":{\"dtype\":\"F32\",\"shape\":[2305843009213693952,0],\"data_offsets\":[0,0]}}";
  std::vector<unsigned char> f(8 + h.size());
  f[0] = static_cast<unsigned char>(h.size());
  std::memcpy(f.data() + 8, h.data(), h.size());
  TensorInfo table[1];
  auto r = vdt::io::parse_safetensors(f.data(), f.size(), table, 1);
  REQUIRE_FALSE(r.has_value());
  CHECK(r.status().code() == Errc::capacity_exceeded);
  CHECK(contains(r.status(), "tensor 'x'"));
  CHECK(contains(r.status(), "2305843009213693952"));

  // The writer refuses the same shape.
  TensorInfo t;
  t.name = "x";
  t.rank = 2;
  t.shape[0] = std::uint64_t{1} << 61;
  t.shape[1] = 0;
  unsigned char out[256];
  std::size_t n = 0;
  const vdt::Status st = vdt::io::write_safetensors(out, sizeof out, &n, &t, 1);
  CHECK(st.code() == Errc::capacity_exceeded);
  CHECK(contains(st, "tensor 'x'"));
}

TEST_CASE("the writer sorts 65,536 tensors in place, refuses duplicates, and round-trips") {
  std::vector<std::string> names(kMany);
  std::vector<unsigned char> bytes(kMany);
  std::vector<TensorInfo> tensors(kMany);
  for (std::size_t k = 0; k < kMany; ++k) {
    const std::size_t i = (k * 25601 + 3) % kMany;  // scrambled input order
    names[k] = plain_name(i);
    bytes[k] = static_cast<unsigned char>(i % 251);
    TensorInfo& t = tensors[k];
    t.name = names[k];
    t.dtype = i % 3 == 0 ? DType::u8 : DType::i8;  // two dtype groups
    t.rank = 1;
    t.shape[0] = 1;
    t.data = &bytes[k];
    t.nbytes = 1;
  }
  auto start = std::chrono::steady_clock::now();
  const std::uint64_t size = vdt::io::safetensors_size(tensors.data(), tensors.size());
  std::vector<unsigned char> out(static_cast<std::size_t>(size));
  std::size_t written = 0;
  const auto counts = vdt::testing::count_allocations([&] {
    REQUIRE(vdt::io::write_safetensors(out.data(), out.size(), &written, tensors.data(), tensors.size()).is_ok());
  });
  MESSAGE("safetensors_size + write_safetensors of ", kMany, " tensors: ", elapsed_ms(start), " ms");
  CHECK(counts.total() == 0);
  REQUIRE(written == size);
  // The table is now in the file's order: I8 (higher alignment rank) before U8, names ascending.
  for (std::size_t k = 1; k < kMany; ++k) {
    const TensorInfo& a = tensors[k - 1];
    const TensorInfo& b = tensors[k];
    REQUIRE((a.dtype > b.dtype || (a.dtype == b.dtype && a.name < b.name)));
  }
  std::vector<TensorInfo> table(kMany);
  auto back = vdt::io::parse_safetensors(out.data(), out.size(), table.data(), table.size());
  REQUIRE_MESSAGE(back.has_value(), back.status().message());
  REQUIRE(back->archive.count == kMany);
  for (std::size_t k = 0; k < kMany; ++k) {
    const TensorInfo& t = back->archive.tensors[k];
    REQUIRE(t.name == tensors[k].name);  // data written in the same order as the header
    const std::size_t i = std::stoul(std::string(t.name.substr(2)));
    CHECK(*t.bytes() == static_cast<unsigned char>(i % 251));
  }

  // Duplicates with the same dtype and with different dtypes (not neighbours in file order).
  const std::string twin(tensors[50000].name);
  tensors[100].name = tensors[50000].name;
  tensors[100].dtype = tensors[50000].dtype == DType::u8 ? DType::i8 : DType::u8;
  std::size_t unused = 0;
  vdt::Status st = vdt::io::write_safetensors(out.data(), out.size(), &unused, tensors.data(), tensors.size());
  CHECK(st.code() == Errc::invalid_argument);
  CHECK(contains(st, "duplicate tensor name '" + twin + "'"));
  for (std::size_t k = 1; k < kMany; ++k) {  // refused after sorting by name: the twins are neighbours
    if (tensors[k].name == tensors[k - 1].name) tensors[k].name = "unique";
  }
  const std::string twin2(tensors[1].name);
  tensors[0].name = tensors[1].name;  // same dtype: neighbours in file order
  tensors[0].dtype = tensors[1].dtype;
  st = vdt::io::write_safetensors(out.data(), out.size(), &unused, tensors.data(), tensors.size());
  CHECK(st.code() == Errc::invalid_argument);
  CHECK(contains(st, "duplicate tensor name '" + twin2 + "'"));

  const vdt::io::MetadataEntry meta[] = {{"b", "1"}, {"a", "2"}, {"b", "3"}};
  TensorInfo one = tensors[0];
  st = vdt::io::write_safetensors(out.data(), out.size(), &unused, &one, 1, meta, 3);
  CHECK(st.code() == Errc::invalid_argument);
  CHECK(contains(st, "duplicate metadata key 'b'"));

  std::vector<std::string> keys(257);
  std::vector<vdt::io::MetadataEntry> many_meta(257);
  for (std::size_t i = 0; i < keys.size(); ++i) {
    keys[i] = "k" + std::to_string(i);
    many_meta[i] = {keys[i], "v"};
  }
  st = vdt::io::write_safetensors(out.data(), out.size(), &unused, &one, 1, many_meta.data(), 257);
  CHECK(st.code() == Errc::capacity_exceeded);
  // 256 keys are written sorted, and read back.
  st = vdt::io::write_safetensors(out.data(), out.size(), &unused, &one, 1, many_meta.data(), 256);
  REQUIRE_MESSAGE(st.is_ok(), st.message());
  TensorInfo one_back[1];
  auto m = vdt::io::parse_safetensors(out.data(), unused, one_back, 1);
  REQUIRE_MESSAGE(m.has_value(), m.status().message());
  const std::string text(m->metadata);
  CHECK(text.find("\"k0\"") < text.find("\"k1\""));
  CHECK(text.find("\"k1\"") < text.find("\"k10\""));
  CHECK(text.find("\"k255\"") < text.find("\"k99\""));  // bytewise: "k255" < "k99"
}
