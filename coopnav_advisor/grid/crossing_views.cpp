// The crossing tasks' egocentric views (BatchedCrossing._views in coopnav_advisor/grid/crossing.py),
// compiled: the numpy code stays the reference and the fallback, and tests/test_minigrid_envs.py
// holds the two equal, cell for cell, along random episodes of every crossing task.
//
// Why: the views are computed at every environment step, and in numpy they are a dozen array
// operations whose fixed cost dominates at the 20 envs of a training rollout; at the 200 envs of
// an evaluation they were a fifth of its time. Here a view is 49 copies of three codes and one
// sweep of MiniGrid's occlusion rule.
//
// A view is read from the env's padded encoded grid: the 7 x 7 window whose corner per direction
// Python gives (`corner`, padding included), shown rotated as Python's `rotation` table says
// (view cell v shows window cell rotation[d][v], window cells numbered x * 7 + y). Cells hidden
// by walls read as 0 (MiniGrid's "unseen"), and the agent's own cell as `empty`.

#include <pybind11/numpy.h>
#include <pybind11/pybind11.h>

#include <cstdint>
#include <stdexcept>

namespace py = pybind11;

namespace {

constexpr int kView = 7;
constexpr int kCells = kView * kView;
using Int64Array = py::array_t<int64_t, py::array::c_style | py::array::forcecast>;

// MiniGrid's Grid.process_vis: sweep the rows from the agent's (y = 6) upwards; a visible cell
// that does not block sight makes its sideways neighbour visible, and the cells above both; first
// left to right, then right to left.
void process_vis(const bool opaque[kView][kView], bool visible[kView][kView]) {
  for (int x = 0; x < kView; ++x)
    for (int y = 0; y < kView; ++y) visible[x][y] = false;
  visible[kView / 2][kView - 1] = true;
  for (int y = kView - 1; y >= 0; --y) {
    for (int x = 0; x < kView - 1; ++x) {
      if (!visible[x][y] || opaque[x][y]) continue;
      visible[x + 1][y] = true;
      if (y > 0) visible[x + 1][y - 1] = visible[x][y - 1] = true;
    }
    for (int x = kView - 1; x > 0; --x) {
      if (!visible[x][y] || opaque[x][y]) continue;
      visible[x - 1][y] = true;
      if (y > 0) visible[x - 1][y - 1] = visible[x][y - 1] = true;
    }
  }
}

// grids: (n, W, H, 3) padded encoded layouts; envs, dirs: (k,); pos: (k, 2) agent cells (unpadded);
// corner: (4, 2) the window's corner per direction, padding included; rotation: (4, 49).
Int64Array views(Int64Array grids, Int64Array envs, Int64Array pos, Int64Array dirs, Int64Array corner,
                 Int64Array rotation, int64_t wall, Int64Array empty) {
  if (grids.ndim() != 4 || grids.shape(3) != 3 || envs.ndim() != 1 || pos.ndim() != 2 || pos.shape(1) != 2 ||
      dirs.ndim() != 1 || pos.shape(0) != envs.shape(0) || dirs.shape(0) != envs.shape(0) ||
      corner.ndim() != 2 || corner.shape(0) != 4 || corner.shape(1) != 2 || rotation.ndim() != 2 ||
      rotation.shape(0) != 4 || rotation.shape(1) != kCells || empty.ndim() != 1 || empty.shape(0) != 3)
    throw std::invalid_argument("views: expected grids (n, W, H, 3), envs (k,), pos (k, 2), dirs (k,), "
                                "corner (4, 2), rotation (4, 49), empty (3,)");
  const int64_t n = grids.shape(0), width = grids.shape(1), height = grids.shape(2), k = envs.shape(0);
  auto g = grids.unchecked<4>();
  auto e = envs.unchecked<1>();
  auto p = pos.unchecked<2>();
  auto d = dirs.unchecked<1>();
  auto c = corner.unchecked<2>();
  auto r = rotation.unchecked<2>();
  auto empty_code = empty.unchecked<1>();
  Int64Array out({k, static_cast<int64_t>(kView), static_cast<int64_t>(kView), int64_t{3}});
  auto o = out.mutable_unchecked<4>();
  for (int64_t i = 0; i < k; ++i) {
    const int64_t env = e(i), dir = d(i);
    if (env < 0 || env >= n || dir < 0 || dir > 3) throw std::out_of_range("views: env index or direction out of range");
    const int64_t x0 = p(i, 0) + c(dir, 0), y0 = p(i, 1) + c(dir, 1);
    if (x0 < 0 || y0 < 0 || x0 + kView > width || y0 + kView > height)
      throw std::out_of_range("views: the view window leaves the padded grid");
    bool opaque[kView][kView], visible[kView][kView];
    for (int v = 0; v < kCells; ++v) {
      const int64_t w = r(dir, v);
      if (w < 0 || w >= kCells) throw std::out_of_range("views: a rotation entry is not a window cell");
      const int64_t gx = x0 + w / kView, gy = y0 + w % kView;
      const int vx = v / kView, vy = v % kView;
      for (int ch = 0; ch < 3; ++ch) o(i, vx, vy, ch) = g(env, gx, gy, ch);
      opaque[vx][vy] = g(env, gx, gy, 0) == wall;
    }
    process_vis(opaque, visible);
    for (int vx = 0; vx < kView; ++vx)
      for (int vy = 0; vy < kView; ++vy)
        if (!visible[vx][vy])
          for (int ch = 0; ch < 3; ++ch) o(i, vx, vy, ch) = 0;
    for (int ch = 0; ch < 3; ++ch) o(i, kView / 2, kView - 1, ch) = empty_code(ch);
  }
  return out;
}

}  // namespace

PYBIND11_MODULE(TORCH_EXTENSION_NAME, m) {
  m.def("views", &views, py::arg("grids"), py::arg("envs"), py::arg("pos"), py::arg("dirs"), py::arg("corner"),
        py::arg("rotation"), py::arg("wall"), py::arg("empty"),
        "the (k, 7, 7, 3) egocentric views of envs `envs`, as BatchedCrossing._views computes them");
}
