// vdt_attention: run one attention or DiT block (d = 128, 8 heads) on .npy inputs or random ones,
// print shapes and timing, and check the output against a saved torch output.
//
//   vdt_attention --block cross_dit --weights block.safetensors --prefix m.
//       --x x.npy --c c.npy --context ctx.npy --expect y.npy      (one command line)
//   vdt_attention --block dit --tokens 8 --repeat 1000          (random weights and inputs)
#include <chrono>
#include <cmath>
#include <cstdio>
#include <cstdlib>
#include <memory>
#include <string>
#include <string_view>
#include <utility>
#include <vector>

#include <vdt/core/random.hpp>
#include <vdt/io.hpp>
#include <vdt/nn.hpp>

#include "cli.hpp"

namespace {

namespace nn = vdt::nn;
constexpr int D = 128, Heads = 8;

constexpr const char* kHelp =
    "usage: vdt_attention [--block mha|dit|cross_dit] [--tokens N] [--cond N] [--repeat N] [--seed S]\n"
    "                     [--weights FILE.safetensors] [--prefix P] [--x FILE.npy] [--c FILE.npy]\n"
    "                     [--context FILE.npy] [--expect FILE.npy]\n"
    "\n"
    "Runs one block with d = 128 and 8 heads, float, one thread:\n"
    "  mha        torch.nn.MultiheadAttention, cross-attention of x [tokens x 128] to context\n"
    "  dit        DiT's adaLN-Zero block on x, conditioned on c [128]\n"
    "  cross_dit  self-attention, cross-attention to context (keys/values cached), MLP (default)\n"
    "Weights come from --weights (torch state_dict names under --prefix, e.g. m.) or are random;\n"
    "inputs from .npy (float32 or float64) or random (--tokens, default 8; --cond, default 128).\n"
    "Prints the shapes, the time per forward (median of --repeat runs, default 200) and, with\n"
    "--expect, the largest error relative to the saved output's scale; it exits with status 1\n"
    "when that exceeds 1e-5 or either side holds a NaN or an infinity.\n"
    "Files are [rows x 128] (leading extents of 1 allowed) with at most 4096 rows, finite values.\n"
    "--tokens and --cond are for random inputs only, --prefix needs --weights, dit takes no\n"
    "context, mha no --c.\n";

constexpr std::uint64_t kMaxRows = 4096;  // tokens and condition rows, from flags or files

struct Options {
  std::string block = "cross_dit", weights, prefix, x, c, context, expect;
  std::uint64_t tokens = 8, cond = 128, seed = 1;
  int repeat = 200;
};

// An .npy of finite values shaped [..., rows, 128] (leading extents 1) with 1 <= rows <= max_rows:
// the shape is checked before anything is allocated.
vdt::Status read_npy(const std::string& path, const char* what, std::uint64_t max_rows, std::vector<float>& out,
                     std::size_t& rows) {
  VDT_ASSIGN_OR_RETURN(const vdt::io::FileBuffer file, vdt::io::FileBuffer::read(path.c_str()));
  VDT_ASSIGN_OR_RETURN(const vdt::io::TensorInfo t, vdt::io::parse_npy(file.data(), file.size()));
  std::uint64_t n = 0;
  VDT_TRY(vdt::checked_numel(t.shape, t.rank, n, what));
  const std::uint64_t r = t.rank >= 2 ? t.shape[t.rank - 2] : 1;
  bool leading_ones = true;
  for (std::size_t d = 0; d + 2 < t.rank; ++d) leading_ones = leading_ones && t.shape[d] == 1;
  if (t.rank == 0 || t.shape[t.rank - 1] != D || !leading_ones || r < 1 || r > max_rows) {
    return vdt::Status(vdt::Errc::shape_mismatch, what, " '", path, "': expected [rows x ", D, "] with 1 to ", max_rows,
                       " rows, got rank ", t.rank, " with ", n, " elements");
  }
  out.resize(static_cast<std::size_t>(n));  // at most kMaxRows x D
  if (const vdt::Status st = t.copy_to(out.data(), n); !st.is_ok()) {  // a value with no float, say
    return vdt::Status(st.code(), what, " '", path, "': ", st.message());
  }
  rows = static_cast<std::size_t>(r);
  return vdt::check_finite(vdt::Span<const float>(out), what, D);
}

void random_fill(std::vector<float>& v, std::uint64_t seed, float scale) {
  vdt::PhiloxStream rng(seed);
  for (float& e : v) e = scale * rng.normal<float>();
}

template <class M>
vdt::Status prepare(M& m, const Options& o, vdt::io::FileBuffer& file, vdt::io::SafetensorsArchive<256>& st) {
  if (o.weights.empty()) {
    std::uint64_t k = o.seed * 1000;
    const auto f = [&](std::string_view, float* data, nn::WeightShape shape) {
      vdt::PhiloxStream rng(k++);
      for (std::uint64_t i = 0; i < shape.numel(); ++i) data[i] = 0.05f * rng.normal<float>();
      return vdt::Status{};
    };
    return m.visit_weights(f);
  }
  VDT_ASSIGN_OR_RETURN(file, vdt::io::FileBuffer::read(o.weights.c_str()));
  VDT_TRY(st.open(file.data(), file.size()));
  vdt::io::BindReport<> report;
  return vdt::io::bind(m, st.archive(), o.prefix, report);
}

template <class F>
double median_us(int repeat, F&& f) {
  std::vector<double> t(static_cast<std::size_t>(repeat));
  for (double& e : t) {
    const auto t0 = std::chrono::steady_clock::now();
    f();
    e = std::chrono::duration<double, std::micro>(std::chrono::steady_clock::now() - t0).count();
  }
  std::nth_element(t.begin(), t.begin() + repeat / 2, t.end());
  return t[static_cast<std::size_t>(repeat / 2)];
}

int run(const Options& o) {
  std::vector<float> x, c(D), ctx;
  std::size_t tokens = static_cast<std::size_t>(o.tokens), cond = static_cast<std::size_t>(o.cond), rows = 0;
  vdt::Status st;
  if (!o.x.empty()) {
    st = read_npy(o.x, "--x", kMaxRows, x, tokens);
  } else {
    x.resize(tokens * D);  // tokens <= kMaxRows
    random_fill(x, o.seed + 1, 1.0f);
  }
  if (st.is_ok() && !o.c.empty()) st = read_npy(o.c, "--c", 1, c, rows);
  if (st.is_ok() && o.c.empty()) random_fill(c, o.seed + 2, 1.0f);
  if (st.is_ok() && !o.context.empty()) st = read_npy(o.context, "--context", kMaxRows, ctx, cond);
  if (st.is_ok() && o.context.empty()) {
    ctx.resize(cond * D);
    random_fill(ctx, o.seed + 3, 1.0f);
  }
  if (!st.is_ok()) {
    std::fprintf(stderr, "vdt_attention: %s\n", st.message());
    return 1;
  }
  vdt::io::FileBuffer file;
  vdt::io::SafetensorsArchive<256> archive;
  std::vector<float> y(tokens * D), memory, kv;
  double us = 0;
  if (o.block == "mha") {
    auto m = std::make_unique<nn::MultiheadAttention<float, D, Heads>>();
    st = prepare(*m, o, file, archive);
    memory.resize(m->workspace_size(tokens, cond));
    nn::Workspace<float> ws(memory);
    if (st.is_ok()) st = m->forward(x, tokens, ctx, cond, y, ws);
    if (st.is_ok()) us = median_us(o.repeat, [&] { (void)m->forward(x, tokens, ctx, cond, y, ws); });
  } else if (o.block == "dit") {
    auto m = std::make_unique<nn::DiTBlock<float, D, Heads>>();
    st = prepare(*m, o, file, archive);
    memory.resize(m->workspace_size(tokens));
    nn::Workspace<float> ws(memory);
    y = x;
    if (st.is_ok()) st = m->forward(vdt::Span<float>(y), tokens, c, ws);
    std::vector<float> state(x.size());
    if (st.is_ok()) us = median_us(o.repeat, [&] {
      state = x;
      (void)m->forward(vdt::Span<float>(state), tokens, c, ws);
    });
  } else {  // cross_dit
    auto m = std::make_unique<nn::CrossDiTBlock<float, D, Heads>>();
    st = prepare(*m, o, file, archive);
    memory.resize(m->workspace_size(tokens, cond));
    kv.resize(m->kv_cache_size(cond));
    nn::Workspace<float> ws(memory);
    nn::KvCache<float> cache{vdt::Span<float>(kv), 0};
    if (st.is_ok()) st = m->precompute(ctx, cond, cache, ws);
    y = x;
    if (st.is_ok()) st = m->forward(vdt::Span<float>(y), tokens, c, cache, ws);
    std::vector<float> state(x.size());
    if (st.is_ok()) us = median_us(o.repeat, [&] {
      state = x;
      (void)m->forward(vdt::Span<float>(state), tokens, c, cache, ws);
    });
  }
  if (!st.is_ok()) {
    std::fprintf(stderr, "vdt_attention: %s\n", st.message());
    return 1;
  }
  std::printf("block %s: x [%zu x %d], c [%d], context [%zu x %d] -> y [%zu x %d]\n", o.block.c_str(), tokens, D, D,
              cond, D, tokens, D);
  std::printf("time per forward: %.2f us (median of %d%s)\n", us, o.repeat,
              o.block == "cross_dit" ? ", keys/values of the context cached" : "");
  if (o.expect.empty()) return 0;
  std::vector<float> want;
  std::size_t want_rows = 0;
  // NaN on either side fails the comparison: read_npy refuses non-finite values, and so does this.
  vdt::Status e = read_npy(o.expect, "--expect", kMaxRows, want, want_rows);
  if (e.is_ok() && want.size() != y.size()) e = vdt::check_size(want.size(), y.size(), "--expect", "the output");
  if (e.is_ok()) e = vdt::check_finite(vdt::Span<const float>(y), "the output", D);
  if (!e.is_ok()) {
    std::fprintf(stderr, "vdt_attention: %s\n", e.message());
    return 1;
  }
  double err = 0, scale = 0;
  for (std::size_t i = 0; i < y.size(); ++i) {
    err = std::fmax(err, std::fabs(static_cast<double>(y[i]) - static_cast<double>(want[i])));
    scale = std::fmax(scale, std::fabs(static_cast<double>(want[i])));
  }
  const double rel = scale > 0 ? err / scale : err;  // an all-zero expectation: the absolute error
  std::printf("max |y - expected| / max |expected| = %.3g (tolerance 1e-5)\n", rel);
  if (rel <= 1e-5) return 0;
  std::fprintf(stderr, "vdt_attention: the output differs from --expect by %.3g (tolerance 1e-5)\n", rel);
  return 1;
}

}  // namespace

int main(int argc, char** argv) {
  Options o;
  vdt_examples::Cli cli("vdt_attention", kHelp);
  cli.choice("--block", o.block, "mha|dit|cross_dit");
  cli.text("--weights", o.weights);
  cli.text("--prefix", o.prefix);
  cli.text("--x", o.x);
  cli.text("--c", o.c);
  cli.text("--context", o.context);
  cli.text("--expect", o.expect);
  cli.integer("--tokens", o.tokens, 1, kMaxRows);
  cli.integer("--cond", o.cond, 1, kMaxRows);
  cli.integer("--repeat", o.repeat, 1, 1000000);
  cli.integer("--seed", o.seed, 0, UINT64_MAX);
  if (const int rc = cli.parse(argc, argv); rc != vdt_examples::Cli::kGoOn) return rc;
  for (const int rc : {cli.only_with("--tokens", !cli.given("--x"), "for random inputs (without --x)"),
                       cli.only_with("--cond", !cli.given("--context"), "for random inputs (without --context)"),
                       cli.only_with("--cond|--context", o.block != "dit", "with --block mha or cross_dit"),
                       cli.only_with("--c", o.block != "mha", "with --block dit or cross_dit"),
                       cli.only_with("--prefix", cli.given("--weights"), "with --weights")}) {
    if (rc != vdt_examples::Cli::kGoOn) return rc;
  }
  const std::pair<const char*, const std::string*> files[] = {
      {"--weights", &o.weights}, {"--x", &o.x}, {"--c", &o.c}, {"--context", &o.context}, {"--expect", &o.expect}};
  for (const auto& [flag, path] : files) {
    if (cli.given(flag) && path->empty()) return cli.fail("needs a path:", flag);
  }
  return vdt_examples::finish("vdt_attention", run(o));
}
