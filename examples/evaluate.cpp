// vdt_evaluate: open-loop planning metrics (L2 and collision rate at 1, 2 and 3 s) of the
// predictions in one safetensors or .npz file, under the UniAD, ST-P3, VAD and BEV-Planner
// conventions, each table printed with its convention in full (docs/eval.md).
//
//   vdt_evaluate eval.safetensors                       all four conventions, markdown
//   vdt_evaluate eval.npz --convention vad --json       one, as JSON
//   vdt_evaluate eval.safetensors --svg l2.svg --markdown table.md
#include <algorithm>
#include <cmath>
#include <cstdint>
#include <cstdio>
#include <cstring>
#include <string>
#include <string_view>
#include <vector>

#include <vdt/eval/frames.hpp>
#include <vdt/eval/metrics.hpp>
#include <vdt/eval/occupancy.hpp>
#include <vdt/eval/report.hpp>
#include <vdt/io/file.hpp>
#include <vdt/io/npz.hpp>
#include <vdt/io/safetensors.hpp>

#include "cli.hpp"

namespace {

namespace ev = vdt::eval;
namespace io = vdt::io;

constexpr const char* kHelp =
    "usage: vdt_evaluate FILE [--convention uniad|stp3|vad|bev_planner|all] [--method raster|exact]\n"
    "                    [--frame ego|lidar] [--raster-rule reference|cell_centre] [--label TEXT]\n"
    "                    [--json] [--markdown OUT.md] [--svg OUT.svg]\n"
    "\n"
    "Open-loop planning metrics of S predicted paths: L2 (m) and the collision rate (%) at 1, 2 and\n"
    "3 s and their average, the standard nuScenes table, under each reference's convention. Every\n"
    "table is printed with its convention in full (every field, the upstream source, what each mode\n"
    "means), so the number can be reproduced. docs/eval.md describes the conventions.\n"
    "\n"
    "FILE is one safetensors file or one .npz (np.savez, not compressed) holding the tensors:\n"
    "  pred       (S, T, 2) float32/float64  predicted waypoints x, y (m) at steps 1..T (0.5 s apart)\n"
    "  gt         (S, T, 2) float32/float64  ground-truth waypoints, same frame\n"
    "  valid      (S, T)    uint8/bool       optional; nonzero = the step's ground truth is valid\n"
    "                                        (absent: all valid)\n"
    "  occupancy  (S, T, H, W) uint8/bool    optional; nonzero = occupied, the canonical layout:\n"
    "                                        cell [i][j] covers x = min + (i + 0.5) res forward,\n"
    "                                        y = min + (j + 0.5) res left (ST-P3's rows and columns);\n"
    "                                        H = W = the convention's grid (200 at 0.5 m for uniad,\n"
    "                                        stp3 and vad, 1000 at 0.1 m for bev_planner), always in\n"
    "                                        the ego frame whatever --frame says\n"
    "  boxes      (K, 8) float32/float64     optional; ground-truth agents, one row each:\n"
    "                                        sample, step (0-based), class (0 vehicle, 1 pedestrian,\n"
    "                                        2 other), x, y, yaw (rad), length, width (m)\n"
    "Waypoints are positions of the point each reference's trajectories track: for uniad, stp3\n"
    "and vad the LIDAR_TOP sensor (their ego box is centred 0.5 m ahead of it); for bev_planner\n"
    "the rear axle (IMU), its box 0.5 + 0.985793 m ahead (the LiDAR-to-IMU lever arm). A file\n"
    "of LiDAR positions evaluated under bev_planner (or of rear-axle positions under the others)\n"
    "puts the ego box about 0.99 m from where that reference puts it.\n"
    "ST-P3 also evaluates only samples with 2 past keyframes (about 4,800 of nuScenes val's\n"
    "6,019): for its number, set valid = 0 on the samples it drops (docs/eval.md).\n"
    "T is at least the convention's steps (6); further steps are ignored. The raster method needs\n"
    "occupancy of the convention's grid, or boxes, which are rasterised per convention (its grid\n"
    "and its classes) when occupancy is absent or of another grid. The exact method needs boxes.\n"
    "Every value must be finite (NaN anywhere is an error naming its index; give invalid steps\n"
    "any finite value and valid = 0).\n"
    "\n"
    "  --convention NAME  uniad, stp3, vad, bev_planner or all (the default: one table each)\n"
    "  --method M         raster (default): the references' occupancy-grid checks, point (obj_col)\n"
    "                     and box (obj_box_col); exact: oriented ego box against the GT boxes (SAT)\n"
    "  --frame F          ego (default): x forward, y left, metres; lidar: the nuScenes LiDAR frame\n"
    "                     (x right, y forward), converted exactly: x_ego = y_lidar,\n"
    "                     y_ego = -x_lidar, yaw_ego = yaw_lidar - pi/2 (pred, gt and boxes)\n"
    "  --raster-rule R    how boxes become occupancy: reference (default): each convention's own\n"
    "                     reference dataset builder (ST-P3, UniAD, VAD or BEV-Planner: corners to\n"
    "                     cells in that reference's raster layout and float types, cv2.fillPoly,\n"
    "                     then permuted to the canonical layout), or cell_centre (cells whose\n"
    "                     centre the box covers). The report's provenance names the rule used.\n"
    "  --label TEXT       the row's name in the tables (default: the file's name)\n"
    "  --json             JSON on standard output instead of markdown ({\"tables\": [...]})\n"
    "  --markdown OUT.md  also write the markdown tables to OUT.md\n"
    "  --svg OUT.svg      also write the plot of per-step L2 versus horizon, one line per convention\n"
    "With --convention all, a convention whose grid the file cannot serve (an occupancy of\n"
    "another grid and no boxes) is skipped and named on standard error; the run fails only when\n"
    "none can be computed. Each table (markdown and JSON) carries its provenance: the method,\n"
    "what the collision checks read ('occupancy' or the rasterised 'boxes' and the raster rule)\n"
    "and the input frame, so the JSON alone reproduces a number.\n"
    "Progress goes to standard error for large files. A bad input (a missing tensor, a wrong dtype\n"
    "or shape, mismatched S or T, a NaN, an occupancy grid that fits no convention) is named with\n"
    "the tensor and the index.\n";

// ---- inputs ---------------------------------------------------------------------------------

std::string shape_text(const io::TensorInfo& t) {
  std::string s = "(";
  for (std::size_t d = 0; d < t.rank; ++d) s += (d ? ", " : "") + std::to_string(t.shape[d]);
  return s + ")";
}

struct Inputs {
  std::size_t samples = 0, steps = 0;          // S, T
  std::vector<double> pred, gt;                // S * T * 2, ego frame after --frame
  std::vector<std::uint8_t> valid;             // S * T, or empty (all valid)
  const std::uint8_t* occupancy = nullptr;     // S * T * H * W, C order: the file's bytes, or occupancy_c
  std::vector<std::uint8_t> occupancy_c;       // a C-order copy when the file's array is Fortran-ordered
  std::size_t occupancy_size = 0;              // H = W
  std::vector<ev::AgentBox<double>> boxes;     // sorted by sample
  std::vector<std::size_t> box_begin;          // S + 1 offsets into boxes
  bool have_boxes = false;
};

// A tensor's element index [a, b, c] for messages.
std::string index_text(std::uint64_t flat, const io::TensorInfo& t) {
  std::string at = "[";
  std::uint64_t stride = 1;
  for (std::size_t d = 0; d < t.rank; ++d) stride *= t.shape[d];
  for (std::size_t d = 0; d < t.rank; ++d) {
    stride /= t.shape[d];
    at += (d ? ", " : "") + std::to_string(flat / stride % t.shape[d]);
  }
  return at + "]";
}

bool is_float(io::DType d) { return d == io::DType::f32 || d == io::DType::f64; }
bool is_byte(io::DType d) { return d == io::DType::u8 || d == io::DType::bool_; }

vdt::Status check_dtype(const io::TensorInfo& t, const char* name, bool floating) {
  if (floating ? is_float(t.dtype) : is_byte(t.dtype)) return {};
  return vdt::Status(vdt::Errc::invalid_argument, "tensor '", name, "': dtype ", io::dtype_name(t.dtype), ", expected ",
                     floating ? "float32 or float64 (F32/F64)" : "uint8 or bool (U8/BOOL)");
}

// A float tensor of rank `rank` copied to double and checked finite.
vdt::Status read_floats(const io::TensorInfo& t, const char* name, const char* layout, std::vector<double>& out) {
  VDT_TRY(check_dtype(t, name, true));
  std::uint64_t n = 0;
  VDT_TRY(vdt::checked_numel(t.shape, t.rank, n, name));
  VDT_TRY(vdt_examples::check_buffer(n, name));
  out.resize(static_cast<std::size_t>(n));
  if (const vdt::Status st = t.copy_to(out.data(), n); !st.is_ok()) {
    return vdt::Status(st.code(), "tensor '", name, "': ", st.message());
  }
  for (std::size_t i = 0; i < out.size(); ++i) {
    if (!std::isfinite(out[i])) {
      return vdt::Status(vdt::Errc::not_finite, "tensor '", name, "' ", layout, ": element ", index_text(i, t), " is ",
                         out[i]);
    }
  }
  return {};
}

vdt::Status need_shape(const io::TensorInfo& t, const char* name, const char* layout, std::size_t rank,
                       const std::uint64_t* want, const char* want_text) {
  bool ok = t.rank == rank;
  for (std::size_t d = 0; ok && d < rank; ++d) ok = want[d] == 0 ? t.shape[d] >= 1 : t.shape[d] == want[d];
  if (ok) return {};
  return vdt::Status(vdt::Errc::shape_mismatch, "tensor '", name, "': expected shape ", layout, " = ", want_text,
                     ", got ", shape_text(t));
}

vdt::Status read_boxes(const io::TensorInfo& t, Inputs& in) {
  const std::uint64_t want[] = {0, 8};
  if (t.rank == 2 && t.shape[0] == 0 && t.shape[1] == 8) {  // no agents at all is fine
    in.box_begin.assign(in.samples + 1, 0);
    in.have_boxes = true;
    return check_dtype(t, "boxes", true);
  }
  VDT_TRY(need_shape(t, "boxes", "(K, 8)", 2, want, "(any, 8)"));
  std::vector<double> raw;
  VDT_TRY(read_floats(t, "boxes", "(K, 8)", raw));
  const std::size_t k_count = static_cast<std::size_t>(t.shape[0]);
  std::vector<std::size_t> sample_of(k_count);
  in.boxes.resize(k_count);
  for (std::size_t k = 0; k < k_count; ++k) {
    const double* r = &raw[k * 8];
    auto whole = [](double v, double hi) { return v >= 0 && v < hi && v == std::floor(v); };
    if (!whole(r[0], static_cast<double>(in.samples))) {
      return vdt::Status(vdt::Errc::out_of_range, "tensor 'boxes' row ", k, ": sample ", r[0],
                         " is not an index 0 .. S-1 = ", in.samples - 1);
    }
    if (!whole(r[1], static_cast<double>(in.steps))) {
      return vdt::Status(vdt::Errc::out_of_range, "tensor 'boxes' row ", k, ": step ", r[1],
                         " is not a 0-based step index 0 .. T-1 = ", in.steps - 1);
    }
    if (!whole(r[2], 3.0)) {
      return vdt::Status(vdt::Errc::invalid_argument, "tensor 'boxes' row ", k, ": class ", r[2],
                         " is not 0 (vehicle), 1 (pedestrian) or 2 (other)");
    }
    if (!(r[6] > 0) || !(r[7] > 0)) {
      return vdt::Status(vdt::Errc::invalid_argument, "tensor 'boxes' row ", k, ": length ", r[6], " and width ", r[7],
                         " must be > 0");
    }
    sample_of[k] = static_cast<std::size_t>(r[0]);
    ev::AgentBox<double>& b = in.boxes[k];
    b.step = static_cast<std::int32_t>(r[1]);
    b.cls = static_cast<ev::BoxClass>(static_cast<int>(r[2]));
    b.box = ev::OrientedBox<double>{r[3], r[4], r[5], r[6], r[7]};
  }
  // Group by sample (stable: the file's order within a sample).
  std::vector<std::size_t> order(k_count);
  for (std::size_t k = 0; k < k_count; ++k) order[k] = k;
  std::stable_sort(order.begin(), order.end(), [&](std::size_t a, std::size_t b) { return sample_of[a] < sample_of[b]; });
  std::vector<ev::AgentBox<double>> sorted(k_count);
  in.box_begin.assign(in.samples + 1, 0);
  for (std::size_t k = 0; k < k_count; ++k) {
    sorted[k] = in.boxes[order[k]];
    ++in.box_begin[sample_of[order[k]] + 1];
  }
  for (std::size_t s = 0; s < in.samples; ++s) in.box_begin[s + 1] += in.box_begin[s];
  in.boxes.swap(sorted);
  in.have_boxes = true;
  return {};
}

vdt::Status read_inputs(const io::Archive& archive, bool lidar, Inputs& in) {
  const io::TensorInfo* pred = archive.find("pred");
  const io::TensorInfo* gt = archive.find("gt");
  if (pred == nullptr) return vdt::Status(vdt::Errc::invalid_argument, "the file has no tensor 'pred' (S, T, 2)");
  if (gt == nullptr) return vdt::Status(vdt::Errc::invalid_argument, "the file has no tensor 'gt' (S, T, 2)");
  if (pred->rank == 3 && pred->shape[2] == 2 && (pred->shape[0] == 0 || pred->shape[1] == 0)) {
    return vdt::Status(vdt::Errc::invalid_argument, "tensor 'pred' ", shape_text(*pred), " holds no ",
                       pred->shape[0] == 0 ? "samples (S = 0)" : "steps (T = 0)");
  }
  const std::uint64_t any_t2[] = {0, 0, 2};
  VDT_TRY(need_shape(*pred, "pred", "(S, T, 2)", 3, any_t2, "(any, any, 2)"));
  in.samples = static_cast<std::size_t>(pred->shape[0]);
  in.steps = static_cast<std::size_t>(pred->shape[1]);
  if (in.steps > ev::kMaxSteps) {
    return vdt::Status(vdt::Errc::capacity_exceeded, "tensor 'pred': T = ", in.steps, " steps, at most ", ev::kMaxSteps);
  }
  char st_text[96];
  std::snprintf(st_text, sizeof st_text, "(%zu, %zu, 2) (S and T of 'pred')", in.samples, in.steps);
  const std::uint64_t st2[] = {in.samples, in.steps, 2};
  VDT_TRY(need_shape(*gt, "gt", "(S, T, 2)", 3, st2, st_text));
  VDT_TRY(read_floats(*pred, "pred", "(S, T, 2)", in.pred));
  VDT_TRY(read_floats(*gt, "gt", "(S, T, 2)", in.gt));
  if (const io::TensorInfo* v = archive.find("valid"); v != nullptr) {
    std::snprintf(st_text, sizeof st_text, "(%zu, %zu) (S and T of 'pred')", in.samples, in.steps);
    VDT_TRY(need_shape(*v, "valid", "(S, T)", 2, st2, st_text));
    VDT_TRY(check_dtype(*v, "valid", false));
    // copy_to honours the array's memory order (np.asfortranarray saves fortran_order: True)
    // and reads any nonzero BOOL byte as 1.
    in.valid.resize(in.samples * in.steps);
    if (const vdt::Status st = v->copy_to(in.valid.data(), in.valid.size()); !st.is_ok()) {
      return vdt::Status(st.code(), "tensor 'valid': ", st.message());
    }
  }
  if (const io::TensorInfo* o = archive.find("occupancy"); o != nullptr) {
    std::snprintf(st_text, sizeof st_text, "(%zu, %zu, H, H) (S and T of 'pred', H = W)", in.samples, in.steps);
    const std::uint64_t want[] = {in.samples, in.steps, 0, o->rank == 4 ? o->shape[2] : 0};
    VDT_TRY(need_shape(*o, "occupancy", "(S, T, H, W)", 4, want, st_text));
    VDT_TRY(check_dtype(*o, "occupancy", false));
    if (o->shape[2] > 4096) {
      return vdt::Status(vdt::Errc::capacity_exceeded, "tensor 'occupancy': H = W = ", o->shape[2],
                         ", a grid has at most 4096 cells a side");
    }
    in.occupancy_size = static_cast<std::size_t>(o->shape[2]);
    if (o->memory_order == io::MemoryOrder::fortran) {
      // Read in place only in C order; a Fortran-ordered array is copied (copy_to reorders).
      const std::uint64_t n = o->numel();
      VDT_TRY(vdt_examples::check_buffer(n, "the C-order copy of tensor 'occupancy'"));
      in.occupancy_c.resize(static_cast<std::size_t>(n));
      if (const vdt::Status st = o->copy_to(in.occupancy_c.data(), n); !st.is_ok()) {
        return vdt::Status(st.code(), "tensor 'occupancy': ", st.message());
      }
      in.occupancy = in.occupancy_c.data();
    } else {
      in.occupancy = o->bytes();
    }
  }
  if (const io::TensorInfo* b = archive.find("boxes"); b != nullptr) VDT_TRY(read_boxes(*b, in));
  if (lidar) {
    ev::lidar_to_ego_path(vdt::Span<double>(in.pred.data(), in.pred.size()));
    ev::lidar_to_ego_path(vdt::Span<double>(in.gt.data(), in.gt.size()));
    for (ev::AgentBox<double>& a : in.boxes) {
      double x = 0, y = 0;
      ev::lidar_to_ego(a.box.x, a.box.y, x, y);
      a.box.x = x, a.box.y = y;
      a.box.yaw = ev::lidar_yaw_to_ego(a.box.yaw);
    }
  }
  return {};
}

// ---- evaluation -----------------------------------------------------------------------------

std::string describe_grid(const ev::GridSpec& g) {
  char buf[96];
  std::snprintf(buf, sizeof buf, "%d x %d cells of %g m", static_cast<int>(g.size), static_cast<int>(g.size),
                g.resolution);
  return buf;
}

// What a convention's collision checks read from this file. shape_mismatch when the file cannot
// serve its grid (occupancy of another grid and no boxes): `--convention all` skips such a
// convention, a named one fails with it.
struct Plan {
  bool exact = false, use_occupancy = false;
  ev::RasterRule rule = ev::RasterRule::cell_centre;  // when rasterising boxes
};

vdt::Status plan(const Inputs& in, const ev::MetricConvention& c, bool exact, bool reference_rule, Plan& p) {
  const auto steps = static_cast<std::size_t>(c.steps);
  if (in.steps < steps) {
    return vdt::Status(vdt::Errc::out_of_range, "tensor 'pred': T = ", in.steps, " steps, convention '", c.name,
                       "' needs ", steps);
  }
  p.exact = exact;
  p.use_occupancy = !exact && in.occupancy != nullptr && in.occupancy_size == static_cast<std::size_t>(c.grid.size);
  p.rule = reference_rule ? ev::reference_raster_rule(c) : ev::RasterRule::cell_centre;
  if (exact && !in.have_boxes) {
    return vdt::Status(vdt::Errc::invalid_argument, "--method exact needs the tensor 'boxes' (K, 8); the file has none");
  }
  if (!exact && !p.use_occupancy && !in.have_boxes) {
    if (in.occupancy == nullptr) {
      return vdt::Status(vdt::Errc::invalid_argument, "the raster method needs the tensor 'occupancy' (S, T, H, W) or "
                         "'boxes' (K, 8); the file has neither");
    }
    return vdt::Status(vdt::Errc::shape_mismatch, "tensor 'occupancy': H = W = ", in.occupancy_size,
                       ", but convention '", c.name, "' uses a grid of ", describe_grid(c.grid),
                       "; give 'boxes' (K, 8) to rasterise it, or choose another --convention");
  }
  return {};
}

// The row's provenance texts (ReportRow keeps views of them).
struct Source {
  std::string collisions, raster_rule;
};

vdt::Status evaluate(const Inputs& in, ev::MetricConvention c, const Plan& p, bool progress, ev::MetricTable& table,
                     Source& source) {
  const bool exact = p.exact, use_occupancy = p.use_occupancy;
  const ev::RasterRule rule = p.rule;
  c.method = exact ? ev::CollisionMethod::exact : ev::CollisionMethod::raster;
  const auto steps = static_cast<std::size_t>(c.steps);
  source.collisions = exact ? "oriented boxes of tensor 'boxes'"
                            : use_occupancy ? "tensor 'occupancy'" : "tensor 'boxes', rasterised";
  source.raster_rule = exact || use_occupancy ? "" : std::string(ev::to_string(rule));
  VDT_ASSIGN_OR_RETURN(ev::MetricAccumulator acc, ev::MetricAccumulator::create(c));
  const std::size_t n = static_cast<std::size_t>(c.grid.size);
  std::vector<std::uint8_t> raster;
  std::vector<ev::AgentBox<double>> exact_boxes;
  if (!exact && !use_occupancy) {
    VDT_TRY(vdt_examples::check_buffer(static_cast<std::uint64_t>(in.steps) * n * n, "the occupancy raster"));
    raster.resize(in.steps * n * n);
  }
  const std::size_t tick = in.samples / 10 == 0 ? 1 : in.samples / 10;
  for (std::size_t s = 0; s < in.samples; ++s) {
    if (progress && s > 0 && s % tick == 0) {
      std::fprintf(stderr, "vdt_evaluate: %.*s: %zu / %zu samples\n", static_cast<int>(c.name.size()), c.name.data(), s,
                   in.samples);
    }
    ev::SampleView<double> view;
    view.pred = vdt::Span<const double>(in.pred.data() + s * in.steps * 2, steps * 2);
    view.gt = vdt::Span<const double>(in.gt.data() + s * in.steps * 2, steps * 2);
    if (!in.valid.empty()) view.valid = vdt::Span<const std::uint8_t>(in.valid.data() + s * in.steps, steps);
    vdt::Span<const ev::AgentBox<double>> boxes;
    if (in.have_boxes) {
      boxes = vdt::Span<const ev::AgentBox<double>>(in.boxes.data() + in.box_begin[s], in.box_begin[s + 1] - in.box_begin[s]);
    }
    if (exact) {
      // Only the convention's steps: the exact check, like the raster path, ignores boxes of
      // further steps of a T > steps file (check_agent_boxes refuses them otherwise).
      exact_boxes.clear();
      for (const ev::AgentBox<double>& b : boxes) {
        if (b.step < c.steps) exact_boxes.push_back(b);
      }
      view.boxes = vdt::Span<const ev::AgentBox<double>>(exact_boxes.data(), exact_boxes.size());
    } else if (use_occupancy) {
      view.occupancy = ev::OccupancyView{in.occupancy + s * in.steps * n * n, static_cast<std::int32_t>(in.steps),
                                         static_cast<std::int32_t>(n)};
    } else {
      const ev::OccupancyMap map{raster.data(), static_cast<std::int32_t>(in.steps), static_cast<std::int32_t>(n)};
      if (const vdt::Status st = ev::rasterize(boxes, c.classes, c.grid, rule, map); !st.is_ok()) {
        return vdt::Status(st.code(), "sample ", s, ": rasterising 'boxes': ", st.message());
      }
      view.occupancy = map.view();
    }
    if (const vdt::Status st = acc.add(view); !st.is_ok()) {
      return vdt::Status(st.code(), "convention '", c.name, "': ", st.message());  // the message names the sample
    }
  }
  table = acc.table();
  return {};
}

// ---- outputs --------------------------------------------------------------------------------

struct FileSink {
  std::FILE* f;
  void operator()(std::string_view s) const { std::fwrite(s.data(), 1, s.size(), f); }
};

std::string base_name(const std::string& path) {
  const std::size_t slash = path.find_last_of('/');
  return slash == std::string::npos ? path : path.substr(slash + 1);
}

vdt::Status write_markdown(std::FILE* f, const std::string& file, const Inputs& in, const std::vector<ev::ReportRow>& rows,
                           const std::string& frame) {
  std::fprintf(f, "# Open-loop planning metrics of '%s'\n\n%zu samples of %zu steps, frame %s.\n",
               vdt_examples::printable(file, 200).c_str(), in.samples, in.steps, frame.c_str());
  for (std::size_t r = 0; r < rows.size(); ++r) {
    std::fprintf(f, "\n## %.*s\n\n", static_cast<int>(rows[r].table.convention.name.size()),
                 rows[r].table.convention.name.data());
    VDT_TRY(ev::write_markdown(rows[r], FileSink{f}));
  }
  return {};
}

struct Options {
  std::string file, convention = "all", method = "raster", frame = "ego", rule_name = "reference", label;
  std::string markdown_out, svg_out;
  bool json = false;
};

// kGoOn, or the status to exit with (0 after --help, which has closed standard output; 2).
int parse(int argc, char** argv, Options& o) {
  std::string& file = o.file;
  std::string& label = o.label;
  vdt_examples::Cli cli("vdt_evaluate", kHelp);
  cli.positional("FILE", file);
  cli.choice("--convention", o.convention, "uniad|stp3|vad|bev_planner|all");
  cli.choice("--method", o.method, "raster|exact");
  cli.choice("--frame", o.frame, "ego|lidar");
  cli.choice("--raster-rule", o.rule_name, "reference|cell_centre");
  cli.text("--label", label);
  cli.flag("--json", o.json);
  cli.text("--markdown", o.markdown_out);
  cli.text("--svg", o.svg_out);
  if (const int rc = cli.parse(argc, argv); rc != vdt_examples::Cli::kGoOn) return rc;
  if (const int rc = cli.only_with("--raster-rule", o.method == "raster", "with --method raster");
      rc != vdt_examples::Cli::kGoOn) {
    return rc;
  }
  if (cli.given("--markdown") && o.markdown_out.empty()) return cli.fail("--markdown needs a path, not", "");
  if (cli.given("--svg") && o.svg_out.empty()) return cli.fail("--svg needs a path, not", "");
  if (!cli.given("--label")) label = base_name(file);
  return vdt_examples::Cli::kGoOn;
}

int run(const Options& o) {
  const std::string& file = o.file;
  const std::string& label = o.label;
  const std::string &convention = o.convention, &method = o.method, &frame = o.frame, &rule_name = o.rule_name;
  const std::string &markdown_out = o.markdown_out, &svg_out = o.svg_out;
  const bool json = o.json;
  const bool reference_rule = rule_name == "reference";

  auto fail = [](const vdt::Status& st) {
    std::fprintf(stderr, "vdt_evaluate: %s\n", st.message());
    return vdt_examples::kFailed;
  };
  // The file: .npz (a ZIP archive) or safetensors, told apart by the ZIP magic.
  vdt::Expected<io::FileBuffer> buffer = io::FileBuffer::read(file.c_str());
  if (!buffer.has_value()) return fail(buffer.status());
  const bool zip = buffer->size() >= 4 && std::memcmp(buffer->data(), "PK\x03\x04", 4) == 0;
  io::SafetensorsArchive<64> st_archive;
  io::NpzArchive<64> npz_archive;
  const io::Archive* archive = nullptr;
  if (zip) {
    if (const vdt::Status st = npz_archive.open(buffer->data(), buffer->size()); !st.is_ok()) {
      return fail(vdt::Status(st.code(), "'", file, "' (.npz): ", st.message()));
    }
    archive = &npz_archive.archive();
  } else {
    if (const vdt::Status st = st_archive.open(buffer->data(), buffer->size()); !st.is_ok()) {
      return fail(vdt::Status(st.code(), "'", file, "' (safetensors): ", st.message()));
    }
    archive = &st_archive.archive();
  }
  Inputs in;
  if (const vdt::Status st = read_inputs(*archive, frame == "lidar", in); !st.is_ok()) return fail(st);

  std::vector<ev::MetricConvention> conventions;
  if (convention == "all") {
    conventions = {ev::uniad(), ev::stp3(), ev::vad(), ev::bev_planner()};
  } else {
    vdt::Expected<ev::MetricConvention> c = ev::convention_by_name(convention);
    if (!c.has_value()) return fail(c.status());
    conventions.push_back(*c);
  }
  // --convention all skips a convention whose grid the file cannot serve (named on standard
  // error) and fails only when none is left; a named convention fails.
  std::vector<ev::MetricConvention> served;
  std::vector<Plan> plans;
  for (const ev::MetricConvention& c : conventions) {
    Plan p;
    const vdt::Status st = plan(in, c, method == "exact", reference_rule, p);
    if (st.is_ok()) {
      served.push_back(c);
      plans.push_back(p);
    } else if (convention == "all" && st.code() == vdt::Errc::shape_mismatch) {
      std::fprintf(stderr, "vdt_evaluate: skipping convention '%.*s': %s\n", static_cast<int>(c.name.size()),
                   c.name.data(), st.message());
    } else {
      return fail(st);
    }
  }
  if (served.empty()) {
    return fail(vdt::Status(vdt::Errc::shape_mismatch, "no convention can be computed from '", file,
                            "' (each skipped above)"));
  }
  const bool progress = in.samples * served.size() >= 2000;
  std::vector<ev::ReportRow> rows;
  std::vector<Source> sources(served.size());  // sized once: the rows' views into it stay valid
  for (std::size_t k = 0; k < served.size(); ++k) {
    ev::ReportRow row{label, {}};
    if (const vdt::Status st = evaluate(in, served[k], plans[k], progress, row.table, sources[k]); !st.is_ok()) {
      return fail(st);
    }
    row.provenance = {sources[k].collisions, sources[k].raster_rule, frame};
    rows.push_back(row);
  }
  if (progress) std::fprintf(stderr, "vdt_evaluate: done, %zu samples x %zu conventions\n", in.samples, rows.size());

  const vdt::Span<const ev::ReportRow> all(rows.data(), rows.size());
  if (json) {
    if (const vdt::Status st = ev::write_json(all, FileSink{stdout}); !st.is_ok()) return fail(st);
  } else if (const vdt::Status st = write_markdown(stdout, file, in, rows, frame); !st.is_ok()) {
    return fail(st);
  }
  if (!markdown_out.empty()) {
    vdt_examples::Output out;
    vdt::Status st = out.open(markdown_out);
    if (st.is_ok()) st = write_markdown(out.get(), file, in, rows, frame);
    if (const vdt::Status closed = out.close(); st.is_ok()) st = closed;
    if (!st.is_ok()) return fail(st);
  }
  if (!svg_out.empty()) {
    vdt_examples::Output out;
    vdt::Status st = out.open(svg_out);
    if (st.is_ok()) {
      ev::SvgOptions opt;
      const std::string title = "L2 versus horizon: " + label;
      opt.title = title;
      st = ev::write_svg(all, FileSink{out.get()}, opt);
    }
    if (const vdt::Status closed = out.close(); st.is_ok()) st = closed;
    if (!st.is_ok()) return fail(st);
  }
  return 0;
}

}  // namespace

int main(int argc, char** argv) {
  Options o;
  if (const int rc = parse(argc, argv, o); rc != vdt_examples::Cli::kGoOn) return rc;
  return vdt_examples::finish("vdt_evaluate", run(o));
}
