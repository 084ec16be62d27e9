// vdt_lift_splat: LSS's lift-splat (get_geometry, depth softmax, voxel pooling through a
// SplatPlan) on one safetensors file of LSS's tensors, or on the synthetic round-trip scene;
// writes the BEV grid (C*Z, X, Y) as .npy and an SVG heatmap.
//
//   vdt_lift_splat case.safetensors --out grid.npy --image heat.svg
//   vdt_lift_splat --final-dim 256 704 --downsample 8 --voxel floor --image scene.svg
#include <algorithm>
#include <chrono>
#include <cmath>
#include <cstdint>
#include <cstdio>
#include <cstring>
#include <string>
#include <string_view>
#include <vector>

#include <vdt/bev.hpp>
#include <vdt/io.hpp>

#include "cli.hpp"

namespace {

namespace bev = vdt::bev;
using Cam = bev::Camera<float>;

constexpr const char* kHelp =
    "usage: vdt_lift_splat [FILE.safetensors] [--xbound L U S] [--ybound L U S] [--zbound L U S]\n"
    "                      [--dbound L U S] [--final-dim H W] [--downsample N] [--voxel trunc|floor]\n"
    "                      [--out GRID.npy] [--image HEAT.svg] [--repeat N]\n"
    "\n"
    "Runs Lift-Splat-Shoot's view transform in float, one thread: get_geometry, the voxel cell of\n"
    "every frustum point, the depth softmax and the splat (a SplatPlan built once per calibration).\n"
    "FILE holds LSS's tensors: rots (N,3,3), trans (N,3), intrins (N,3,3), post_rots (N,3,3),\n"
    "post_trans (N,3), depth_logits (N,D,fH,fW) and features (N,C,fH,fW), any float dtype.\n"
    "Without FILE it renders the synthetic round-trip scene: boxes around the car ray-cast into the\n"
    "nuScenes 6-camera rig (LSS's test-time augmentation for --final-dim), one-hot depth at the\n"
    "true bin and one feature channel per class (0 = ground, 1..8 = the boxes).\n"
    "\n"
    "The grid, LSS's (src/train.py) by default; three numbers may also be given as L,U,S:\n"
    "  --xbound, --ybound   -50 50 0.5 (metres: lower, upper, cell)\n"
    "  --zbound             -10 10 20\n"
    "  --dbound             4 45 1 (depth bins, camera z in metres)\n"
    "  --final-dim H W      128 352 (the augmented network input)\n"
    "  --downsample N       16 (feature stride: fH = H / N, fW = W / N)\n"
    "  --voxel trunc|floor  trunc: LSS's .long() (cell 0 takes (-1, 0) too), the default here, as\n"
    "                       LSS; floor: the geometrically correct grid (the library's default)\n"
    "Outputs:\n"
    "  --out GRID.npy       the BEV grid (C*Z, X, Y) float32, LSS's layout (channel z*C + c)\n"
    "  --image HEAT.svg     the L2 norm over the C*Z channels per cell, ego +x up, +y left\n"
    "  --repeat N           frames timed for the per-frame lift + splat (median; default 10)\n"
    "A tensor of the wrong shape is named with the shape expected and the shape found.\n";

constexpr int kMaxCameras = 64;     // T frames x N cameras
constexpr int kMaxChannels = 4096;  // context channels C

// ---- flags --------------------------------------------------------------------------------------

struct Options {
  std::string input, out, image, voxel = "trunc";
  std::string xbound = "-50,50,0.5", ybound = "-50,50,0.5", zbound = "-10,10,20", dbound = "4,45,1";
  std::string final_dim = "128,352";
  int downsample = 16, repeat = 10;
};

struct MultiFlag {
  const char* name;
  int values;
};
constexpr MultiFlag kMultiFlags[] = {{"--xbound", 3}, {"--ybound", 3}, {"--zbound", 3}, {"--dbound", 3}, {"--final-dim", 2}};
constexpr const char* kValueFlags[] = {"--out", "--image", "--voxel", "--downsample", "--repeat"};

bool is_flag_name(std::string_view s) {
  return s.size() > 2 && s[0] == '-' && s[1] == '-' && std::isalpha(static_cast<unsigned char>(s[2])) != 0;
}

// "--xbound -50 50 0.5" becomes "--xbound -50,50,0.5" (the single-value form the parser takes);
// a value already holding a comma is kept. Fewer numbers than the flag takes are joined too, so
// that the grid check refuses them by name.
std::vector<std::string> join_multi_values(int argc, char** argv) {
  std::vector<std::string> out;
  for (int i = 0; i < argc; ++i) {
    out.emplace_back(argv[i]);
    if (i == 0) continue;
    for (const MultiFlag& m : kMultiFlags) {
      if (std::strcmp(argv[i], m.name) != 0 || i + 1 >= argc) continue;
      if (std::strchr(argv[i + 1], ',') != nullptr) break;
      int n = 0;
      while (n < m.values && i + 1 + n < argc && !is_flag_name(argv[i + 1 + n])) ++n;
      if (n == 0) break;  // no value: the parser says so
      std::string joined = argv[i + 1];  // too few numbers: joined anyway, and refused as such
      for (int k = 1; k < n; ++k) joined += std::string(",") + argv[i + 1 + k];
      out.push_back(joined);
      i += n;
      break;
    }
  }
  return out;
}

// Whether the (joined) arguments hold a positional FILE: an argument that is neither a flag nor
// the value of one.
bool has_positional(const std::vector<std::string>& args) {
  for (std::size_t i = 1; i < args.size(); ++i) {
    const std::string& a = args[i];
    bool takes_value = false;
    for (const MultiFlag& m : kMultiFlags) takes_value = takes_value || a == m.name;
    for (const char* f : kValueFlags) takes_value = takes_value || a == f;
    if (takes_value) {
      ++i;
      continue;
    }
    if (!a.empty() && a[0] == '-') continue;
    return true;
  }
  return false;
}

// Exactly `n` finite comma-separated numbers.
bool parse_numbers(const std::string& text, int n, double* out) {
  std::size_t start = 0;
  for (int k = 0; k < n; ++k) {
    const std::size_t comma = text.find(',', start);
    if ((comma == std::string::npos) != (k == n - 1)) return false;
    const std::string item = text.substr(start, comma == std::string::npos ? std::string::npos : comma - start);
    if (!vdt_examples::parse_real(item.c_str(), out[k]) || !std::isfinite(out[k])) return false;
    start = comma + 1;
  }
  return true;
}

// The grid of the flags; 2 (usage) for a malformed or inconsistent one, kGoOn otherwise.
int grid_from(const Options& o, const vdt_examples::Cli& cli, bev::GridSpec& g) {
  const std::pair<const char*, const std::string*> bounds[] = {
      {"--xbound", &o.xbound}, {"--ybound", &o.ybound}, {"--zbound", &o.zbound}, {"--dbound", &o.dbound}};
  bev::Bound* targets[] = {&g.x, &g.y, &g.z, &g.d};
  for (int b = 0; b < 4; ++b) {
    double v[3];
    if (!parse_numbers(*bounds[b].second, 3, v)) {
      char what[64];
      std::snprintf(what, sizeof what, "%s takes three finite numbers (lower upper step), not", bounds[b].first);
      return cli.fail(what, *bounds[b].second);
    }
    *targets[b] = bev::Bound{v[0], v[1], v[2]};
  }
  double hw[2];
  if (!parse_numbers(o.final_dim, 2, hw) || hw[0] < 1 || hw[1] < 1 || hw[0] > 8192 || hw[1] > 8192 ||
      hw[0] != std::floor(hw[0]) || hw[1] != std::floor(hw[1])) {
    return cli.fail("--final-dim takes two integers H W from 1 to 8192, not", o.final_dim);
  }
  g.final_h = static_cast<int>(hw[0]);
  g.final_w = static_cast<int>(hw[1]);
  g.downsample = o.downsample;
  if (const vdt::Status st = g.check(); !st.is_ok()) {
    std::fprintf(stderr, "vdt_lift_splat: the grid: %s (see --help)\n", st.message());
    return vdt_examples::kUsage;
  }
  return vdt_examples::Cli::kGoOn;
}

// ---- inputs -------------------------------------------------------------------------------------

struct Inputs {
  std::vector<Cam> cams;
  std::vector<float> depth;  // (N, D, fH, fW): logits from a file, a distribution when synthetic
  std::vector<float> features;  // (N, C, fH, fW)
  int channels = 0;
  bool logits = true;
};

std::string shape_text(const std::uint64_t* shape, std::size_t rank) {
  std::string s = "(";
  for (std::size_t d = 0; d < rank; ++d) s += (d ? ", " : "") + std::to_string(shape[d]);
  return s + ")";
}

// The file's grid metadata, as a hint when a shape disagrees with the flags.
std::string metadata_hint(const vdt::io::SafetensorsFile& file) {
  std::string hint;
  for (const char* key : {"dbound", "final_dim", "downsample"}) {
    char value[64];
    if (!file.metadata_value(key, value, sizeof value)) continue;
    hint += std::string(hint.empty() ? " (the file's __metadata__: " : ", ") + key + " " + value;
  }
  return hint.empty() ? hint : hint + ")";
}

// Tensor `name` with shape `want` (-1: any extent >= 1, reported in `got`), converted to float and
// checked finite. The file's grid metadata is named as a hint when one of the extents the grid
// fixes (`grid_dims`, a bit per dimension) disagrees.
vdt::Status read_tensor(const vdt::io::SafetensorsFile& file, const char* name, const long long* want, std::size_t rank,
                        const char* layout, std::vector<float>& out, std::uint64_t* got, unsigned grid_dims = 0) {
  std::string want_text = "(";
  for (std::size_t d = 0; d < rank; ++d) {
    want_text += (d ? ", " : "") + (want[d] < 0 ? std::string("any") : std::to_string(want[d]));
  }
  want_text += ") = " + std::string(layout);
  const vdt::io::TensorInfo* t = file.archive.find(name);
  if (t == nullptr) {
    return vdt::Status(vdt::Errc::invalid_argument, "the file has no tensor '", name, "' (expected shape ", want_text, ")");
  }
  bool ok = t->rank == rank, grid_off = false;
  for (std::size_t d = 0; ok && d < rank; ++d) {
    ok = want[d] < 0 ? t->shape[d] >= 1 : t->shape[d] == static_cast<std::uint64_t>(want[d]);
    grid_off = !ok && (grid_dims >> d & 1U) != 0;
  }
  if (!ok) {
    return vdt::Status(vdt::Errc::shape_mismatch, "tensor '", name, "': expected shape ", want_text, ", got ",
                       shape_text(t->shape, t->rank), grid_off ? metadata_hint(file) : std::string());
  }
  std::uint64_t n = 0;
  VDT_TRY(vdt::checked_numel(t->shape, t->rank, n, name));
  VDT_TRY(vdt_examples::check_buffer(n, name));
  out.resize(static_cast<std::size_t>(n));
  if (const vdt::Status st = t->copy_to(out.data(), n); !st.is_ok()) {
    return vdt::Status(st.code(), "tensor '", name, "': ", st.message());
  }
  for (std::size_t d = 0; d < rank; ++d) got[d] = t->shape[d];
  for (std::size_t i = 0; i < out.size(); ++i) {
    if (std::isfinite(out[i])) continue;
    std::string at = "[";  // the element's index in every dimension
    for (std::size_t d = 0, stride = out.size(); d < rank; ++d) {
      stride /= static_cast<std::size_t>(got[d]);
      at += (d ? ", " : "") + std::to_string(i / stride % got[d]);
    }
    return vdt::Status(vdt::Errc::not_finite, "tensor '", name, "' ", layout, ": element ", at, "] is ", out[i]);
  }
  return {};
}

vdt::Status read_inputs(const std::string& path, const bev::GridSpec& g, Inputs& in) {
  VDT_ASSIGN_OR_RETURN(const vdt::io::FileBuffer buffer, vdt::io::FileBuffer::read(path.c_str()));
  vdt::io::SafetensorsArchive<64> archive;
  VDT_TRY(archive.open(buffer.data(), buffer.size()));
  const vdt::io::SafetensorsFile& file = archive.file();
  std::uint64_t got[4] = {};
  std::vector<float> rots, trans, intrins, post_rots, post_trans;
  const long long any3[] = {-1, 3, 3};
  VDT_TRY(read_tensor(file, "rots", any3, 3, "(N, 3, 3)", rots, got));
  if (got[0] > static_cast<std::uint64_t>(kMaxCameras)) {
    return vdt::Status(vdt::Errc::capacity_exceeded, "tensor 'rots': ", got[0], " cameras, more than ", kMaxCameras);
  }
  const auto N = static_cast<long long>(got[0]);
  const long long n33[] = {N, 3, 3}, n3[] = {N, 3};
  VDT_TRY(read_tensor(file, "trans", n3, 2, "(N, 3)", trans, got));
  VDT_TRY(read_tensor(file, "intrins", n33, 3, "(N, 3, 3)", intrins, got));
  VDT_TRY(read_tensor(file, "post_rots", n33, 3, "(N, 3, 3)", post_rots, got));
  VDT_TRY(read_tensor(file, "post_trans", n3, 2, "(N, 3)", post_trans, got));
  const long long depth_shape[] = {N, g.depth_bins(), g.feature_h(), g.feature_w()};
  VDT_TRY(read_tensor(file, "depth_logits", depth_shape, 4, "(N, D, fH, fW)", in.depth, got, 0xEU));
  const long long feat_shape[] = {N, -1, g.feature_h(), g.feature_w()};
  VDT_TRY(read_tensor(file, "features", feat_shape, 4, "(N, C, fH, fW)", in.features, got, 0xCU));
  if (got[1] > static_cast<std::uint64_t>(kMaxChannels)) {
    return vdt::Status(vdt::Errc::capacity_exceeded, "tensor 'features': ", got[1], " channels, more than ", kMaxChannels);
  }
  in.channels = static_cast<int>(got[1]);
  in.cams.resize(static_cast<std::size_t>(N));
  for (std::size_t n = 0; n < in.cams.size(); ++n) {
    Cam& c = in.cams[n];
    for (int r = 0; r < 3; ++r) {
      for (int k = 0; k < 3; ++k) {  // row-major (3, 3) per camera
        c.rot(r, k) = rots[n * 9 + static_cast<std::size_t>(r * 3 + k)];
        c.intrins(r, k) = intrins[n * 9 + static_cast<std::size_t>(r * 3 + k)];
        c.post_rot(r, k) = post_rots[n * 9 + static_cast<std::size_t>(r * 3 + k)];
      }
      c.trans(r) = trans[n * 3 + static_cast<std::size_t>(r)];
      c.post_tran(r) = post_trans[n * 3 + static_cast<std::size_t>(r)];
    }
    if (const vdt::Status st = bev::check_camera(c, static_cast<int>(n)); !st.is_ok()) {
      return vdt::Status(st.code(), "'", path, "': ", st.message());
    }
  }
  in.logits = true;
  return {};
}

// The round-trip scene of bev/raycast.hpp seen by the nuScenes rig at the grid's input size.
vdt::Status synthetic_inputs(const bev::GridSpec& g, Inputs& in) {
  const auto rig = bev::nuscenes_rig<float>();
  in.cams.assign(rig.begin(), rig.end());
  for (Cam& c : in.cams) bev::lss_test_augmentation(c, 900, 1600, g.final_h, g.final_w);
  const auto boxes = bev::round_trip_scene<float>();
  const std::size_t pixels = static_cast<std::size_t>(g.feature_h()) * static_cast<std::size_t>(g.feature_w());
  const std::size_t n = in.cams.size();
  in.channels = static_cast<int>(boxes.size() + 1);
  VDT_TRY(vdt_examples::check_buffer(n * g.points_per_camera(), "the depth distribution"));
  std::vector<float> depth(n * pixels);
  std::vector<std::int32_t> cls(n * pixels);
  VDT_TRY(bev::raycast<float>(g, in.cams, boxes, depth, cls));
  in.depth.resize(n * g.points_per_camera());
  in.features.resize(n * static_cast<std::size_t>(in.channels) * pixels);
  VDT_TRY(bev::one_hot_depth<float>(g, depth, in.depth));
  VDT_TRY(bev::class_features<float>(cls, pixels, static_cast<std::size_t>(in.channels), in.features));
  in.logits = false;
  return {};
}

// ---- outputs ------------------------------------------------------------------------------------

vdt::Status write_grid(const std::string& path, const std::vector<float>& grid, const bev::SplatShape& s) {
  vdt::io::TensorInfo t;
  t.dtype = vdt::io::DType::f32;
  t.rank = 3;
  t.shape[0] = static_cast<std::uint64_t>(s.channels) * static_cast<std::uint64_t>(s.nz);
  t.shape[1] = static_cast<std::uint64_t>(s.nx);
  t.shape[2] = static_cast<std::uint64_t>(s.ny);
  t.data = grid.data();
  t.nbytes = grid.size() * sizeof(float);
  return vdt::io::write_file(path.c_str(), [&](vdt::io::FileSink sink) { return vdt::io::write_npy(sink, t); });
}

// viridis at t in [0, 1], from five of its control points.
void color(double t, int rgb[3]) {
  static constexpr int stops[5][3] = {{68, 1, 84}, {59, 82, 139}, {33, 145, 140}, {94, 201, 98}, {253, 231, 37}};
  const double x = std::clamp(t, 0.0, 1.0) * 4;
  const int k = std::min(3, static_cast<int>(x));
  for (int c = 0; c < 3; ++c) rgb[c] = static_cast<int>(std::lround(stops[k][c] + (x - k) * (stops[k + 1][c] - stops[k][c])));
}

// The heatmap: one square per occupied cell (the grid's L2 norm over its C*Z channels), ego +x up
// and +y left as seen from above, the ego origin marked. For the synthetic scene (`boxes` given)
// the norm leaves out the ground's channel 0, whose cells are drawn grey, and the boxes are
// outlined, so each box's lifted cells stand out against its footprint.
vdt::Status write_svg(const std::string& path, const std::vector<float>& grid, const bev::SplatShape& s,
                      const bev::GridSpec& g, const bev::Box<float>* boxes, std::size_t box_count) {
  const auto nx = static_cast<std::size_t>(s.nx), ny = static_cast<std::size_t>(s.ny), plane = nx * ny;
  const std::size_t channels = static_cast<std::size_t>(s.channels) * static_cast<std::size_t>(s.nz);
  const bool scene = boxes != nullptr;
  std::vector<double> norm(plane, 0.0);
  std::vector<char> ground(plane, 0);
  for (std::size_t c = 0; c < channels; ++c) {
    for (std::size_t i = 0; i < plane; ++i) {
      const double v = grid[c * plane + i];
      if (scene && c == 0) {
        ground[i] = v != 0;
      } else {
        norm[i] += v * v;
      }
    }
  }
  double top = 0;
  for (double& v : norm) top = std::max(top, v = std::sqrt(v));
  const double px = std::max(1.0, std::floor(600.0 / static_cast<double>(std::max(nx, ny))));
  const double w = px * static_cast<double>(ny), h = px * static_cast<double>(nx), legend = 70;
  vdt_examples::Output out;
  VDT_TRY(out.open(path));
  std::FILE* f = out.get();
  std::fprintf(f, "<svg xmlns=\"http://www.w3.org/2000/svg\" width=\"%g\" height=\"%g\" font-family=\"sans-serif\" "
               "font-size=\"12\">\n", w, h + legend);
  std::fprintf(f, "<rect width=\"%g\" height=\"%g\" fill=\"#111\"/>\n", w, h);
  // Cell (ix, iy): ego x grows upward, y to the left.
  for (std::size_t ix = 0; ix < nx; ++ix) {
    for (std::size_t iy = 0; iy < ny; ++iy) {
      const double v = norm[ix * ny + iy];
      if (!(v > 0) && !ground[ix * ny + iy]) continue;
      int rgb[3] = {85, 85, 85};
      if (v > 0) color(v / top, rgb);
      std::fprintf(f, "<rect x=\"%g\" y=\"%g\" width=\"%g\" height=\"%g\" fill=\"#%02x%02x%02x\"/>\n",
                   px * static_cast<double>(ny - 1 - iy), px * static_cast<double>(nx - 1 - ix), px, px, rgb[0], rgb[1],
                   rgb[2]);
    }
  }
  const auto sx = [&](double y) { return (g.y.lower + static_cast<double>(ny) * g.y.step - y) / g.y.step * px; };
  const auto sy = [&](double x) { return (g.x.lower + static_cast<double>(nx) * g.x.step - x) / g.x.step * px; };
  for (std::size_t b = 0; b < box_count; ++b) {
    const bev::Box<float>& box = boxes[b];
    const double c = std::cos(box.yaw), sn = std::sin(box.yaw), a = box.size.x() / 2.0, d = box.size.y() / 2.0;
    std::fprintf(f, "<polygon fill=\"none\" stroke=\"#fff\" stroke-width=\"1\" points=\"");
    const double corners[4][2] = {{a, d}, {-a, d}, {-a, -d}, {a, -d}};
    for (const auto& k : corners) {
      const double x = box.center.x() + c * k[0] - sn * k[1], y = box.center.y() + sn * k[0] + c * k[1];
      std::fprintf(f, "%.1f,%.1f ", sx(y), sy(x));
    }
    std::fprintf(f, "\"/>\n");
  }
  // The ego car: a triangle pointing forward (+x) at the rear axle.
  std::fprintf(f, "<polygon fill=\"#f33\" points=\"%.1f,%.1f %.1f,%.1f %.1f,%.1f\"/>\n", sx(0), sy(3), sx(1), sy(-1),
               sx(-1), sy(-1));
  // Legend: the colour bar and what the picture shows.
  const double bar = std::min(w - 20, 300.0);
  for (int i = 0; i < 50; ++i) {
    int rgb[3];
    color(i / 49.0, rgb);
    std::fprintf(f, "<rect x=\"%g\" y=\"%g\" width=\"%g\" height=\"12\" fill=\"#%02x%02x%02x\"/>\n", 10 + bar * i / 50,
                 h + 10, bar / 50 + 0.5, rgb[0], rgb[1], rgb[2]);
  }
  std::fprintf(f, "<text x=\"10\" y=\"%g\">0</text><text x=\"%g\" y=\"%g\" text-anchor=\"end\">%.4g</text>\n", h + 36,
               10 + bar, h + 36, top);
  std::fprintf(f, "<text x=\"10\" y=\"%g\">L2 norm over %s%zu channels per %g x %g m cell; up = ego +x (forward), "
               "left = ego +y%s</text>\n</svg>\n", h + 56, scene ? "the box classes' " : "", scene ? channels - 1 : channels,
               g.x.step, g.y.step, scene ? "; grey: ground only; white: the boxes" : "");
  return out.close();
}

// ---- the run ------------------------------------------------------------------------------------

template <class F>
double median_ms(int repeat, F&& f) {
  std::vector<double> t(static_cast<std::size_t>(repeat));
  for (double& e : t) {
    const auto t0 = std::chrono::steady_clock::now();
    f();
    e = std::chrono::duration<double, std::milli>(std::chrono::steady_clock::now() - t0).count();
  }
  std::nth_element(t.begin(), t.begin() + repeat / 2, t.end());
  return t[static_cast<std::size_t>(repeat / 2)];
}

int fail(const vdt::Status& st) {
  std::fprintf(stderr, "vdt_lift_splat: %s\n", st.message());
  return vdt_examples::kFailed;
}

int run(const Options& o, const bev::GridSpec& g) {
  Inputs in;
  vdt::Status st = o.input.empty() ? synthetic_inputs(g, in) : read_inputs(o.input, g, in);
  if (!st.is_ok()) return fail(st);
  const bev::Voxelize mode = o.voxel == "floor" ? bev::Voxelize::floor : bev::Voxelize::trunc;
  const bev::SplatShape shape{static_cast<int>(in.cams.size()), g.depth_bins(), g.feature_h(), g.feature_w(),
                              in.channels, g.nx(), g.ny(), g.nz()};
  if (st = shape.check(); !st.is_ok()) return fail(st);
  for (const auto& [n, what] : {std::pair<std::size_t, const char*>{shape.points() * 3, "the frustum points"},
                                {shape.bev_size(), "the BEV grid"}}) {
    if (st = vdt_examples::check_buffer(n, what); !st.is_ok()) return fail(st);
  }
  std::vector<float> points(shape.points() * 3), depth(shape.points()), nhwc(shape.feature_size()), grid(shape.bev_size());
  std::vector<std::int32_t> cells(shape.points());
  bev::OwnedSplatPlan plan;
  const auto t0 = std::chrono::steady_clock::now();
  st = bev::get_geometry<float>(g, in.cams, points);
  if (st.is_ok()) st = bev::voxel_cells<float>(g, mode, points, cells);
  if (st.is_ok()) st = plan.build(shape, bev::BevLayout::lss, cells);
  const double setup_ms = std::chrono::duration<double, std::milli>(std::chrono::steady_clock::now() - t0).count();
  if (!st.is_ok()) return fail(st);
  // One frame: the depth distribution (softmax of the logits, or the given one) and the splat.
  const auto frame = [&] {
    vdt::Status s = in.logits ? bev::depth_softmax<float>(in.depth, shape, depth) : vdt::Status{};
    if (s.is_ok()) s = plan.plan().splat_nchw<float>(in.logits ? depth : in.depth, in.features, nhwc, grid);
    return s;
  };
  if (st = frame(); !st.is_ok()) return fail(st);
  const double frame_ms = median_ms(o.repeat, [&] { (void)frame(); });

  std::size_t occupied = 0;
  const std::size_t plane = static_cast<std::size_t>(shape.nx) * static_cast<std::size_t>(shape.ny);
  std::vector<char> any(plane * static_cast<std::size_t>(shape.nz), 0);
  for (std::size_t c = 0; c < static_cast<std::size_t>(shape.channels); ++c) {
    for (std::size_t z = 0; z < static_cast<std::size_t>(shape.nz); ++z) {
      const float* p = grid.data() + (z * static_cast<std::size_t>(shape.channels) + c) * plane;
      for (std::size_t i = 0; i < plane; ++i) any[z * plane + i] = static_cast<char>(any[z * plane + i] | (p[i] != 0));
    }
  }
  for (char a : any) occupied += static_cast<std::size_t>(a);
  std::printf("input: %s: %d cameras, D = %d bins, %d x %d features, C = %d%s\n",
              o.input.empty() ? "the synthetic round-trip scene" : o.input.c_str(), shape.cameras, shape.depth_bins,
              shape.feature_h, shape.feature_w, shape.channels, in.logits ? "" : " (one-hot depth, a channel per class)");
  std::printf("grid: %d x %d x %d cells of %g x %g x %g m, voxel %s -> BEV (%d, %d, %d), LSS layout\n", shape.nx,
              shape.ny, shape.nz, g.x.step, g.y.step, g.z.step, o.voxel.c_str(), shape.channels * shape.nz, shape.nx,
              shape.ny);
  std::printf("frustum points: %zu, inside the grid %zu (%.1f %%) in %zu cells; non-zero cells %zu of %zu\n",
              shape.points(), plan.plan().kept_points(),
              100.0 * static_cast<double>(plan.plan().kept_points()) / static_cast<double>(shape.points()),
              plan.plan().intervals(), occupied, shape.cells());
  if (!in.logits) {
    const auto boxes = bev::round_trip_scene<float>();
    for (std::size_t k = 0; k <= boxes.size(); ++k) {
      double mass = 0;
      std::size_t n = 0;
      for (std::size_t i = 0; i < plane; ++i) {
        const float v = grid[k * plane + i];
        mass += v;
        n += v > 0 ? 1 : 0;
      }
      std::printf("  class %zu%s: mass %.0f in %zu cells\n", k, k == 0 ? " (ground)" : "", mass, n);
    }
  }
  std::printf("time: geometry + voxel cells + plan %.2f ms (once per calibration); %s + splat %.3f ms per frame "
              "(median of %d, one thread)\n",
              setup_ms, in.logits ? "depth softmax" : "given depth", frame_ms, o.repeat);
  if (!o.out.empty()) {
    if (st = write_grid(o.out, grid, shape); !st.is_ok()) return fail(st);
    std::printf("wrote %s: (%d, %d, %d) float32\n", o.out.c_str(), shape.channels * shape.nz, shape.nx, shape.ny);
  }
  if (!o.image.empty()) {
    const auto boxes = bev::round_trip_scene<float>();
    st = write_svg(o.image, grid, shape, g, in.logits ? nullptr : boxes.data(), in.logits ? 0 : boxes.size());
    if (!st.is_ok()) return fail(st);
    std::printf("wrote %s\n", o.image.c_str());
  }
  return 0;
}

}  // namespace

int main(int argc, char** argv) {
  std::vector<std::string> args = join_multi_values(argc, argv);
  std::vector<char*> argp;
  for (std::string& a : args) argp.push_back(a.data());
  Options o;
  vdt_examples::Cli cli("vdt_lift_splat", kHelp);
  if (has_positional(args)) cli.positional("FILE", o.input);
  cli.text("--xbound", o.xbound);
  cli.text("--ybound", o.ybound);
  cli.text("--zbound", o.zbound);
  cli.text("--dbound", o.dbound);
  cli.text("--final-dim", o.final_dim);
  cli.integer("--downsample", o.downsample, 1, 8192);
  cli.choice("--voxel", o.voxel, "trunc|floor");
  cli.text("--out", o.out);
  cli.text("--image", o.image);
  cli.integer("--repeat", o.repeat, 1, 100000);
  if (const int rc = cli.parse(static_cast<int>(argp.size()), argp.data()); rc != vdt_examples::Cli::kGoOn) return rc;
  for (const char* flag : {"--out", "--image"}) {
    const std::string& path = std::strcmp(flag, "--out") == 0 ? o.out : o.image;
    if (cli.given(flag) && path.empty()) return cli.fail("needs a path:", flag);
  }
  if (!o.image.empty() && (o.image.size() < 4 || o.image.compare(o.image.size() - 4, 4, ".svg") != 0)) {
    return cli.fail("--image writes SVG: give a path ending in .svg, not", o.image);
  }
  bev::GridSpec g;
  if (const int rc = grid_from(o, cli, g); rc != vdt_examples::Cli::kGoOn) return rc;
  return vdt_examples::finish("vdt_lift_splat", run(o, g));
}
