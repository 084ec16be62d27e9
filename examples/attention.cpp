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
    "when that exceeds 1e-5.\n";

struct Options {
  std::string block = "cross_dit", weights, prefix, x, c, context, expect;
  std::size_t tokens = 8, cond = 128;
  int repeat = 200;
  std::uint64_t seed = 1;
};

vdt::Status read_npy(const std::string& path, std::vector<float>& out, std::size_t& rows) {
  VDT_ASSIGN_OR_RETURN(const vdt::io::FileBuffer file, vdt::io::FileBuffer::read(path.c_str()));
  VDT_ASSIGN_OR_RETURN(const vdt::io::TensorInfo t, vdt::io::parse_npy(file.data(), file.size()));
  out.resize(static_cast<std::size_t>(t.numel()));
  VDT_TRY(t.copy_to(out.data(), t.numel()));
  rows = t.rank >= 2 ? static_cast<std::size_t>(t.shape[0]) : 1;
  return {};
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
  return nn::load_weights(m, st.archive(), o.prefix);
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
  std::size_t tokens = o.tokens, cond = o.cond, rows = 0;
  vdt::Status st;
  if (!o.x.empty()) {
    st = read_npy(o.x, x, tokens);
  } else {
    x.resize(tokens * D);
    random_fill(x, o.seed + 1, 1.0f);
  }
  if (st.is_ok() && !o.c.empty()) st = read_npy(o.c, c, rows);
  if (st.is_ok() && o.c.empty()) random_fill(c, o.seed + 2, 1.0f);
  if (st.is_ok() && !o.context.empty()) st = read_npy(o.context, ctx, cond);
  if (st.is_ok() && o.context.empty()) {
    ctx.resize(cond * D);
    random_fill(ctx, o.seed + 3, 1.0f);
  }
  if (st.is_ok()) st = vdt::check_extents(x.size(), tokens, D, "--x");
  if (st.is_ok()) st = vdt::check_extents(c.size(), 1, D, "--c");
  if (st.is_ok()) st = vdt::check_extents(ctx.size(), cond, D, "--context");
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
  } else if (o.block == "cross_dit") {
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
  } else {
    return vdt_examples::usage_error("vdt_attention", "unknown --block", o.block.c_str());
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
  if (const vdt::Status e = read_npy(o.expect, want, want_rows); !e.is_ok() || want.size() != y.size()) {
    std::fprintf(stderr, "vdt_attention: --expect: %s\n", e.is_ok() ? "the output's size differs" : e.message());
    return 1;
  }
  double err = 0, scale = 0;
  for (std::size_t i = 0; i < y.size(); ++i) {
    err = std::fmax(err, std::fabs(static_cast<double>(y[i]) - want[i]));
    scale = std::fmax(scale, std::fabs(static_cast<double>(want[i])));
  }
  std::printf("max |y - expected| / max |expected| = %.3g (tolerance 1e-5)\n", err / scale);
  return err / scale <= 1e-5 ? 0 : 1;
}

}  // namespace

int main(int argc, char** argv) {
  Options o;
  for (int i = 1; i < argc; i += 2) {
    const std::string_view a = argv[i];
    const char* v = i + 1 < argc ? argv[i + 1] : nullptr;
    if (a == "--help" || a == "-h") {
      std::fputs(kHelp, stdout);
      return 0;
    }
    if (v == nullptr) return vdt_examples::usage_error("vdt_attention", "missing value for", argv[i]);
    std::uint64_t u = 0;
    const bool num = vdt_examples::parse_u64(v, u);
    if (a == "--block") o.block = v;
    else if (a == "--weights") o.weights = v;
    else if (a == "--prefix") o.prefix = v;
    else if (a == "--x") o.x = v;
    else if (a == "--c") o.c = v;
    else if (a == "--context") o.context = v;
    else if (a == "--expect") o.expect = v;
    else if (a == "--tokens" && num && u >= 1 && u <= 4096) o.tokens = static_cast<std::size_t>(u);
    else if (a == "--cond" && num && u >= 1 && u <= 4096) o.cond = static_cast<std::size_t>(u);
    else if (a == "--repeat" && num && u >= 1 && u <= 1000000) o.repeat = static_cast<int>(u);
    else if (a == "--seed" && num) o.seed = u;
    else return vdt_examples::usage_error("vdt_attention", "bad flag or value", argv[i]);
  }
  return run(o);
}
