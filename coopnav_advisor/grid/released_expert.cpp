// The released crossing expert's graph and search (coopnav_advisor/grid/released_expert.py),
// compiled: the Python class stays the reference and the fallback, and
// tests/test_crossing_released_expert.py holds the two equal on every state of many layouts.
//
// Why: on a crossing task the expert is asked for its action at every training step. In Python,
// building the graph of a 25x25 layout takes 7-50 ms (a new layout every episode) and a search
// 0.1-0.5 ms (one per newly visited state); together they were most of a WallCrossing run's
// environment time. Here a build takes about a millisecond and a search a few microseconds.
//
// The graph is the released builder's: nodes (x, y, r) numbered (x * H + y) * 4 + r, added in
// that order; a node of a walkable cell, when added, is joined both ways (where one action
// connects them) to its already added walkable neighbours at the offsets (-1, 0, 0), (0, -1, 0),
// (0, 0, -1), (1, 0, 0), (0, 1, 0), (0, 0, 1), in that order; every goal state points to one
// joined goal node. Adjacency lists keep insertion order, which decides the search's ties.

#include <pybind11/numpy.h>
#include <pybind11/pybind11.h>

#include <cstdint>
#include <stdexcept>
#include <vector>

namespace py = pybind11;

namespace {

constexpr int kOffsets[6][3] = {{-1, 0, 0}, {0, -1, 0}, {0, 0, -1}, {1, 0, 0}, {0, 1, 0}, {0, 0, 1}};
constexpr int8_t kUnknown = -2, kNone = -1;

class ExpertGraph {
 public:
  // walkable, goal: (W, H) uint8 masks; dirs: (4, 2) int64 direction vectors; the action codes.
  ExpertGraph(py::array_t<uint8_t, py::array::c_style> walkable, py::array_t<uint8_t, py::array::c_style> goal,
              py::array_t<int64_t, py::array::c_style> dirs, int forward, int left, int right)
      : forward_(forward), left_(left), right_(right) {
    if (walkable.ndim() != 2 || goal.ndim() != 2 || walkable.shape(0) != goal.shape(0) ||
        walkable.shape(1) != goal.shape(1) || dirs.ndim() != 2 || dirs.shape(0) != 4 || dirs.shape(1) != 2)
      throw std::invalid_argument("ExpertGraph: walkable and goal must be (W, H) and dirs (4, 2)");
    W_ = static_cast<int>(walkable.shape(0));
    H_ = static_cast<int>(walkable.shape(1));
    goal_node_ = W_ * H_ * 4;
    for (int r = 0; r < 4; ++r) dirs_[r][0] = dirs.at(r, 0), dirs_[r][1] = dirs.at(r, 1);
    succ_.resize(goal_node_ + 1);
    pred_.resize(goal_node_ + 1);
    succ_action_.resize(goal_node_ + 1);
    cache_.assign(goal_node_, kUnknown);
    pred_of_.assign(goal_node_ + 1, -1);
    succ_of_.assign(goal_node_ + 1, -1);
    pred_stamp_.assign(goal_node_ + 1, 0);
    succ_stamp_.assign(goal_node_ + 1, 0);
    auto walk = walkable.unchecked<2>();
    auto is_goal = goal.unchecked<2>();
    for (int x = 0; x < W_; ++x)
      for (int y = 0; y < H_; ++y)
        for (int r = 0; r < 4; ++r) {
          const int s = id(x, y, r);
          if (walk(x, y)) {
            for (const auto& o : kOffsets) {
              const int tx = x + o[0], ty = y + o[1], tr = ((r + o[2]) % 4 + 4) % 4;
              if (tx < 0 || ty < 0 || ty >= H_ || id(tx, ty, tr) >= s) continue;  // not added yet
              if (!walk(tx, ty)) continue;
              add_edge(x, y, r, tx, ty, tr);
              add_edge(tx, ty, tr, x, y, r);
            }
          }
          if (is_goal(x, y)) link(s, goal_node_, kNone);
        }
  }

  // The released expert's action in state (x, y, d), or -1 where it has none (no path, at the goal).
  int action(int x, int y, int d) {
    if (x < 0 || x >= W_ || y < 0 || y >= H_ || d < 0 || d >= 4)
      throw std::out_of_range("ExpertGraph.action: state outside the layout");
    const int source = id(x, y, d);
    if (cache_[source] == kUnknown) cache_[source] = search(source);
    return cache_[source];
  }

 private:
  int id(int x, int y, int r) const { return (x * H_ + y) * 4 + r; }

  // The one action taking (x, y, r) to (tx, ty, tr), as released_expert._edge_action.
  int edge_action(int x, int y, int r, int tx, int ty, int tr) const {
    const int dx = tx - x, dy = ty - y, turn = ((tr - r) % 4 + 4) % 4;
    if ((dx != 0) + (dy != 0) + (turn != 0) != 1 || turn == 2) return kNone;
    if (turn == 1) return right_;
    if (turn == 3) return left_;
    return (dirs_[r][0] == dx && dirs_[r][1] == dy) ? forward_ : kNone;
  }

  void add_edge(int x, int y, int r, int tx, int ty, int tr) {
    const int action = edge_action(x, y, r, tx, ty, tr);
    if (action != kNone) link(id(x, y, r), id(tx, ty, tr), static_cast<int8_t>(action));
  }

  void link(int u, int v, int8_t action) {
    for (int w : succ_[u])
      if (w == v) return;  // an edge keeps its first position
    succ_[u].push_back(v);
    succ_action_[u].push_back(action);
    pred_[v].push_back(u);
  }

  // networkx.bidirectional_shortest_path(source, goal): its first action, or -1 for a path of
  // at most two nodes or none.
  int8_t search(int source) {
    ++stamp_;
    auto seen_forward = [&](int v) { return pred_stamp_[v] == stamp_; };
    auto seen_reverse = [&](int v) { return succ_stamp_[v] == stamp_; };
    pred_stamp_[source] = stamp_, pred_of_[source] = -1;
    succ_stamp_[goal_node_] = stamp_, succ_of_[goal_node_] = -1;
    std::vector<int> forward{source}, reverse{goal_node_}, level;
    int meet = -1;
    while (!forward.empty() && !reverse.empty() && meet < 0) {
      if (forward.size() <= reverse.size()) {
        level.swap(forward);
        forward.clear();
        for (int v : level) {
          for (int w : succ_[v]) {
            if (!seen_forward(w)) forward.push_back(w), pred_stamp_[w] = stamp_, pred_of_[w] = v;
            if (seen_reverse(w)) { meet = w; break; }
          }
          if (meet >= 0) break;
        }
      } else {
        level.swap(reverse);
        reverse.clear();
        for (int v : level) {
          for (int w : pred_[v]) {
            if (!seen_reverse(w)) succ_stamp_[w] = stamp_, succ_of_[w] = v, reverse.push_back(w);
            if (seen_forward(w)) { meet = w; break; }
          }
          if (meet >= 0) break;
        }
      }
    }
    if (meet < 0) return kNone;
    // the path: source ... meet (pred links), then meet ... goal (succ links)
    int length = 1, second = -1;
    for (int w = meet; pred_of_[w] >= 0; w = pred_of_[w]) ++length, second = w;
    for (int w = succ_of_[meet]; w >= 0; w = succ_of_[w]) {
      ++length;
      if (second < 0) second = w;  // meet is the source: the next node is its reverse link
    }
    if (length <= 2) return kNone;
    const auto& next = succ_[source];
    for (size_t k = 0; k < next.size(); ++k)
      if (next[k] == second) return succ_action_[source][k];
    return kNone;
  }

  int W_ = 0, H_ = 0, goal_node_ = 0, forward_, left_, right_;
  int dirs_[4][2];
  std::vector<std::vector<int>> succ_, pred_;
  std::vector<std::vector<int8_t>> succ_action_;
  std::vector<int8_t> cache_;
  std::vector<int> pred_of_, succ_of_;
  std::vector<uint32_t> pred_stamp_, succ_stamp_;
  uint32_t stamp_ = 0;
};

}  // namespace

PYBIND11_MODULE(TORCH_EXTENSION_NAME, m) {
  py::class_<ExpertGraph>(m, "ExpertGraph")
      .def(py::init<py::array_t<uint8_t, py::array::c_style>, py::array_t<uint8_t, py::array::c_style>,
                    py::array_t<int64_t, py::array::c_style>, int, int, int>(),
           py::arg("walkable"), py::arg("goal"), py::arg("dirs"), py::arg("forward"), py::arg("left"),
           py::arg("right"))
      .def("action", &ExpertGraph::action, "the released expert's action in state (x, y, d); -1 for none");
}
