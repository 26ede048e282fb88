// Fused CPU loops for the recurrences of coopnav_advisor/ppo/recurrence.py (see kernels.py), the
// sum of a crossing view's input rows in an update (rows_sum, minigrid_model.sum_selected_rows),
// and the crossing model's acting step (MiniGridActorCritic.step without gradient, at the end).
//
// The Python loops there run about a dozen small tensor operations per time step, and on the
// batches of a PPO minibatch (10-40 rows of 128-256 units) each operation costs more in dispatch
// and memory allocation than in arithmetic. Here each step is one ATen matrix product and one or
// two passes over the rows that compute every elementwise term at once, vectorised with ATen's
// own Vectorized<T> (the same SLEEF exp and tanh that torch.sigmoid and torch.tanh use).
//
// The equations, the tensors saved for the backward pass and their layouts are those of the
// Python loops, which stay the reference: tests/test_recurrence_kernels.py holds the two equal
// to float rounding, and gradcheck runs these loops in double precision.
//
// Layouts (all contiguous): T steps of N rows. For a population of K LSTMs the N = K x B rows are
// draw-major and rows [k B, (k + 1) B) use draw k's weights and start state.

#include <torch/extension.h>

#include <ATen/cpu/vec/vec.h>

#include <algorithm>
#include <cmath>
#include <vector>

namespace {

using at::Tensor;

template <typename T>
using Vec = at::vec::Vectorized<T>;

template <typename T>
inline Vec<T> sigmoid(const Vec<T>& x) {
  const Vec<T> one(T(1));
  return one / (one + x.neg().exp());
}

// f(j, count) over the H units of a row in vector-sized chunks; the last may be partial.
template <typename T, typename F>
inline void for_chunks(int64_t H, const F& f) {
  constexpr int64_t width = Vec<T>::size();
  for (int64_t j = 0; j < H; j += width) f(j, static_cast<int>(std::min(width, H - j)));
}

// out (N, G) += a (N, H) @ weight^T, weight (G, H) or, batched, (K, G, H) with a and out
// (K, B, .); weight_t is weight transposed (contiguous when batched).
void add_product(Tensor& out, const Tensor& a, const Tensor& weight_t) {
  if (weight_t.dim() == 3) {
    at::baddbmm_out(out, out, a, weight_t);
  } else {
    at::addmm_out(out, out, a, weight_t);
  }
}

// out = a @ weight, weight (G, H) or (K, G, H): the gradient reaching the state from the gates.
void product(Tensor& out, const Tensor& a, const Tensor& weight) {
  if (weight.dim() == 3) {
    at::bmm_out(out, a, weight);
  } else {
    at::mm_out(out, a, weight);
  }
}

// The entry points trust the Python wrappers in recurrence.py for the shapes' meaning, but never
// read a tensor whose size, layout or dtype does not fit the pointer arithmetic below.
void check_layout(const char* fn, const std::vector<Tensor>& tensors) {
  for (const Tensor& t : tensors) {
    TORCH_CHECK(t.defined() && t.device().is_cpu() && t.is_contiguous() && t.scalar_type() == tensors[0].scalar_type(),
                fn, ": every tensor must be a contiguous CPU tensor of one floating dtype");
  }
}

void check_numel(const char* fn, const char* what, const Tensor& t, int64_t expected) {
  TORCH_CHECK(t.numel() == expected, fn, ": ", what, " has ", t.numel(), " elements, expected ", expected);
}

// Views of step t of a (T, ...) tensor, reshaped for the step's product: (N, X) or (K, B, X).
Tensor step_view(const Tensor& x, int64_t t, int64_t K, int64_t B) {
  Tensor s = x.select(0, t);
  return K > 0 ? s.view({K, B, -1}) : s.view({B, -1});
}

// ---- LSTM ----------------------------------------------------------------------------------
// Gates in nn.LSTM's order i, f, g, o. Forward saves, per step: the entering state (after the
// reset) h_prev and c_prev, the activated gates, tanh(c); and returns the outputs h and the last c.

template <typename T>
struct Gates {
  Vec<T> i, f, g, o;
};

// The activated gates (sigmoid i, sigmoid f, tanh g, sigmoid o) of units [j, j + count) of a row of
// pre-activations in nn.LSTM's order.
template <typename T>
inline Gates<T> lstm_gates(const T* row, int64_t H, int64_t j, int count) {
  return {sigmoid(Vec<T>::loadu(row + j, count)), sigmoid(Vec<T>::loadu(row + H + j, count)),
          Vec<T>::loadu(row + 2 * H + j, count).tanh(), sigmoid(Vec<T>::loadu(row + 3 * H + j, count))};
}

template <typename T>
void lstm_forward_impl(const Tensor& xw, const Tensor& h0, const Tensor& c0, const Tensor& keep,
                       const Tensor& weight_hh, const c10::optional<Tensor>& start, Tensor& out,
                       Tensor& c_last, Tensor& h_prev, Tensor& c_prev, Tensor& gates, Tensor& tanh_c) {
  const int64_t steps = xw.size(0), H = weight_hh.size(-1);
  const int64_t N = h0.numel() / H;
  const bool batched = weight_hh.dim() == 3;
  const int64_t K = batched ? weight_hh.size(0) : 0, B = batched ? N / K : N;
  const Tensor weight_t = batched ? weight_hh.transpose(1, 2).contiguous() : weight_hh.t();
  const T* start_p = start.has_value() ? start->data_ptr<T>() : nullptr;
  const T* keep_p = keep.data_ptr<T>();
  T* h_prev_p = h_prev.data_ptr<T>();
  T* c_prev_p = c_prev.data_ptr<T>();
  T* gates_p = gates.data_ptr<T>();
  T* tanh_c_p = tanh_c.data_ptr<T>();
  T* out_p = out.data_ptr<T>();
  T* c_p = c_last.data_ptr<T>();  // the running cell state; after the last step, the last c
  const T* h_src = h0.data_ptr<T>();
  std::copy(c0.data_ptr<T>(), c0.data_ptr<T>() + N * H, c_p);
  gates.copy_(xw);  // each step's product then accumulates in place: no copy per step
  for (int64_t t = 0; t < steps; ++t) {
    T* hp = h_prev_p + t * N * H;
    T* cp = c_prev_p + t * N * H;
    // the reset: entering = start x (1 - keep) + state x keep
    for (int64_t n = 0; n < N; ++n) {
      const Vec<T> k(keep_p[t * N + n]), away(T(1) - keep_p[t * N + n]);
      const T* s = start_p ? start_p + (n / B) * H : nullptr;
      for_chunks<T>(H, [&](int64_t j, int count) {
        Vec<T> h = Vec<T>::loadu(h_src + n * H + j, count) * k;
        Vec<T> c = Vec<T>::loadu(c_p + n * H + j, count) * k;
        if (s) {
          const Vec<T> part = Vec<T>::loadu(s + j, count) * away;
          h = h + part;
          c = c + part;
        }
        h.store(hp + n * H + j, count);
        c.store(cp + n * H + j, count);
      });
    }
    Tensor g = step_view(gates, t, K, B);
    add_product(g, step_view(h_prev, t, K, B), weight_t);
    T* gp = gates_p + t * N * 4 * H;
    T* tc = tanh_c_p + t * N * H;
    T* op = out_p + t * N * H;
    for (int64_t n = 0; n < N; ++n) {
      T* row = gp + n * 4 * H;
      for_chunks<T>(H, [&](int64_t j, int count) {
        const auto [i, f, gg, o] = lstm_gates(row, H, j, count);
        i.store(row + j, count);
        f.store(row + H + j, count);
        gg.store(row + 2 * H + j, count);
        o.store(row + 3 * H + j, count);
        const Vec<T> c = f * Vec<T>::loadu(cp + n * H + j, count) + i * gg;
        const Vec<T> tanh_of_c = c.tanh();
        c.store(c_p + n * H + j, count);
        tanh_of_c.store(tc + n * H + j, count);
        (o * tanh_of_c).store(op + n * H + j, count);
      });
    }
    h_src = op;
  }
}

std::vector<Tensor> lstm_forward(const Tensor& xw, const Tensor& h0, const Tensor& c0, const Tensor& keep,
                                 const Tensor& weight_hh, const c10::optional<Tensor>& start) {
  check_layout("lstm_forward", start.has_value() ? std::vector<Tensor>{xw, h0, c0, keep, weight_hh, *start}
                                                 : std::vector<Tensor>{xw, h0, c0, keep, weight_hh});
  TORCH_CHECK(weight_hh.dim() == 2 || weight_hh.dim() == 3, "lstm_forward: weight_hh must be (4H, H) or (K, 4H, H)");
  const int64_t H = weight_hh.size(-1), steps = xw.size(0);
  const int64_t K = weight_hh.dim() == 3 ? weight_hh.size(0) : 1;
  TORCH_CHECK(xw.numel() > 0 && H > 0 && K > 0 && weight_hh.size(-2) == 4 * H && xw.size(-1) == 4 * H &&
              h0.numel() % (K * H) == 0, "lstm_forward: empty or inconsistent shapes");
  check_numel("lstm_forward", "xw", xw, steps * h0.numel() * 4);
  check_numel("lstm_forward", "c0", c0, h0.numel());
  check_numel("lstm_forward", "keep", keep, steps * h0.numel() / H);
  if (start.has_value()) check_numel("lstm_forward", "start", *start, K * H);
  std::vector<int64_t> state_shape = xw.sizes().vec();
  state_shape.back() = H;
  Tensor out = at::empty(state_shape, xw.options()), h_prev = at::empty(state_shape, xw.options());
  Tensor c_prev = at::empty(state_shape, xw.options()), tanh_c = at::empty(state_shape, xw.options());
  Tensor gates = at::empty_like(xw), c_last = at::empty_like(c0);
  AT_DISPATCH_FLOATING_TYPES(xw.scalar_type(), "lstm_forward", [&] {
    lstm_forward_impl<scalar_t>(xw, h0, c0, keep, weight_hh, start, out, c_last, h_prev, c_prev, gates, tanh_c);
  });
  return {out, c_last, h_prev, c_prev, gates, tanh_c};
}

// Backward through the steps, last to first. Returns the gradients of the gates' pre-activations
// (T, N, 4H), of h0 and c0 (N, H), and, if with_entering, of every step's entering state
// (h and c summed, (T, N, H): what the learned start state collects where an episode starts).
template <typename T>
void lstm_backward_impl(const Tensor& grad_out, const Tensor& c_prev, const Tensor& gates, const Tensor& tanh_c,
                        const Tensor& keep, const Tensor& weight_hh, Tensor& grad_gates, Tensor& dh_next,
                        Tensor& dc_next, Tensor* grad_entering) {
  const int64_t steps = gates.size(0), H = weight_hh.size(-1);
  const int64_t N = dh_next.numel() / H;
  const bool batched = weight_hh.dim() == 3;
  const int64_t K = batched ? weight_hh.size(0) : 0, B = batched ? N / K : N;
  Tensor dh_entering = at::empty_like(dh_next), dc_entering = at::empty_like(dc_next);
  Tensor dh_entering_view = batched ? dh_entering.view({K, B, H}) : dh_entering;
  const T* go_p = grad_out.data_ptr<T>();
  const T* cp_p = c_prev.data_ptr<T>();
  const T* g_p = gates.data_ptr<T>();
  const T* tc_p = tanh_c.data_ptr<T>();
  const T* keep_p = keep.data_ptr<T>();
  T* gg_p = grad_gates.data_ptr<T>();
  T* dhn = dh_next.data_ptr<T>();
  T* dcn = dc_next.data_ptr<T>();
  T* dhe = dh_entering.data_ptr<T>();
  T* dce = dc_entering.data_ptr<T>();
  T* ge_p = grad_entering ? grad_entering->data_ptr<T>() : nullptr;
  const Vec<T> one(T(1));
  for (int64_t t = steps - 1; t >= 0; --t) {
    for (int64_t n = 0; n < N; ++n) {
      const T* row = g_p + (t * N + n) * 4 * H;
      T* grow = gg_p + (t * N + n) * 4 * H;
      const int64_t offset = (t * N + n) * H;
      for_chunks<T>(H, [&](int64_t j, int count) {
        const Vec<T> i = Vec<T>::loadu(row + j, count), f = Vec<T>::loadu(row + H + j, count);
        const Vec<T> gg = Vec<T>::loadu(row + 2 * H + j, count), o = Vec<T>::loadu(row + 3 * H + j, count);
        const Vec<T> tc = Vec<T>::loadu(tc_p + offset + j, count);
        const Vec<T> dh = Vec<T>::loadu(go_p + offset + j, count) + Vec<T>::loadu(dhn + n * H + j, count);
        const Vec<T> dc = Vec<T>::loadu(dcn + n * H + j, count) + dh * (o * (one - tc * tc));
        (dc * (gg * i * (one - i))).store(grow + j, count);
        (dc * (Vec<T>::loadu(cp_p + offset + j, count) * f * (one - f))).store(grow + H + j, count);
        (dc * (i * (one - gg * gg))).store(grow + 2 * H + j, count);
        (dh * (tc * o * (one - o))).store(grow + 3 * H + j, count);
        (dc * f).store(dce + n * H + j, count);
      });
    }
    product(dh_entering_view, step_view(grad_gates, t, K, B), weight_hh);
    for (int64_t n = 0; n < N; ++n) {
      const Vec<T> k(keep_p[t * N + n]);  // a reset at step t cuts the gradient to step t - 1
      for_chunks<T>(H, [&](int64_t j, int count) {
        const Vec<T> dh = Vec<T>::loadu(dhe + n * H + j, count), dc = Vec<T>::loadu(dce + n * H + j, count);
        if (ge_p) (dh + dc).store(ge_p + (t * N + n) * H + j, count);
        (dh * k).store(dhn + n * H + j, count);
        (dc * k).store(dcn + n * H + j, count);
      });
    }
  }
}

std::vector<Tensor> lstm_backward(const Tensor& grad_out, const Tensor& c_prev, const Tensor& gates,
                                  const Tensor& tanh_c, const Tensor& keep, const Tensor& weight_hh,
                                  bool with_entering) {
  check_layout("lstm_backward", {grad_out, c_prev, gates, tanh_c, keep, weight_hh});
  const int64_t H = weight_hh.size(-1);
  const int64_t K = weight_hh.dim() == 3 ? weight_hh.size(0) : 1;
  TORCH_CHECK(c_prev.numel() > 0 && H > 0 && K > 0 && (c_prev.numel() / c_prev.size(0)) % (K * H) == 0 &&
              gates.numel() == 4 * c_prev.numel() && grad_out.numel() == c_prev.numel() &&
              tanh_c.numel() == c_prev.numel() && keep.numel() * H == c_prev.numel(),
              "lstm_backward: empty or inconsistent shapes");
  Tensor grad_gates = at::empty_like(gates);
  Tensor dh_next = at::zeros(c_prev.sizes().slice(1), c_prev.options()), dc_next = at::zeros_like(dh_next);
  Tensor grad_entering = with_entering ? at::empty_like(c_prev) : Tensor();
  AT_DISPATCH_FLOATING_TYPES(gates.scalar_type(), "lstm_backward", [&] {
    lstm_backward_impl<scalar_t>(grad_out, c_prev, gates, tanh_c, keep, weight_hh, grad_gates, dh_next, dc_next,
                                 with_entering ? &grad_entering : nullptr);
  });
  return {grad_gates, dh_next, dc_next, grad_entering};
}

// ---- GRU -----------------------------------------------------------------------------------
// nn.GRUCell's equations, gates r, z, n; the state multiplied by keep before each step. Forward
// saves the entering state, the activated gates and W_hn h + b_hn (what r multiplies).

template <typename T>
void gru_forward_impl(const Tensor& gi, const Tensor& h0, const Tensor& keep, const Tensor& weight_hh,
                      const Tensor& bias_hh, Tensor& out, Tensor& entering, Tensor& gates, Tensor& hidden_n) {
  const int64_t steps = gi.size(0), N = gi.size(1), H = weight_hh.size(1);
  const Tensor weight_t = weight_hh.t();
  Tensor gh = at::empty({N, 3 * H}, gi.options());
  const T* bias = bias_hh.data_ptr<T>();
  const T* gi_p = gi.data_ptr<T>();
  const T* keep_p = keep.data_ptr<T>();
  T* e_p = entering.data_ptr<T>();
  T* g_p = gates.data_ptr<T>();
  T* hn_p = hidden_n.data_ptr<T>();
  T* out_p = out.data_ptr<T>();
  T* gh_p = gh.data_ptr<T>();
  const T* h_src = h0.data_ptr<T>();
  for (int64_t t = 0; t < steps; ++t) {
    T* ep = e_p + t * N * H;
    for (int64_t n = 0; n < N; ++n) {
      const Vec<T> k(keep_p[t * N + n]);
      for_chunks<T>(H, [&](int64_t j, int count) {
        (Vec<T>::loadu(h_src + n * H + j, count) * k).store(ep + n * H + j, count);
      });
    }
    at::mm_out(gh, entering.select(0, t), weight_t);  // W_h h; b_h is added below
    T* op = out_p + t * N * H;
    for (int64_t n = 0; n < N; ++n) {
      const T* x = gi_p + (t * N + n) * 3 * H;
      const T* hrow = gh_p + n * 3 * H;
      T* grow = g_p + (t * N + n) * 3 * H;
      for_chunks<T>(H, [&](int64_t j, int count) {
        const Vec<T> hr = Vec<T>::loadu(hrow + j, count) + Vec<T>::loadu(bias + j, count);
        const Vec<T> hz = Vec<T>::loadu(hrow + H + j, count) + Vec<T>::loadu(bias + H + j, count);
        const Vec<T> hn = Vec<T>::loadu(hrow + 2 * H + j, count) + Vec<T>::loadu(bias + 2 * H + j, count);
        const Vec<T> r = sigmoid(Vec<T>::loadu(x + j, count) + hr);
        const Vec<T> z = sigmoid(Vec<T>::loadu(x + H + j, count) + hz);
        const Vec<T> nn = (Vec<T>::loadu(x + 2 * H + j, count) + r * hn).tanh();
        const Vec<T> h = Vec<T>::loadu(ep + n * H + j, count);
        r.store(grow + j, count);
        z.store(grow + H + j, count);
        nn.store(grow + 2 * H + j, count);
        hn.store(hn_p + (t * N + n) * H + j, count);
        (nn + z * (h - nn)).store(op + n * H + j, count);  // (1 - z) n + z h
      });
    }
    h_src = op;
  }
}

std::vector<Tensor> gru_forward(const Tensor& gi, const Tensor& h0, const Tensor& keep, const Tensor& weight_hh,
                                const Tensor& bias_hh) {
  check_layout("gru_forward", {gi, h0, keep, weight_hh, bias_hh});
  TORCH_CHECK(gi.dim() == 3 && weight_hh.dim() == 2, "gru_forward: gi must be (T, B, 3H) and weight_hh (3H, H)");
  const int64_t steps = gi.size(0), N = gi.size(1), H = weight_hh.size(1);
  TORCH_CHECK(gi.numel() > 0 && H > 0 && gi.size(2) == 3 * H && weight_hh.size(0) == 3 * H,
              "gru_forward: empty or inconsistent shapes");
  check_numel("gru_forward", "h0", h0, N * H);
  check_numel("gru_forward", "keep", keep, steps * N);
  check_numel("gru_forward", "bias_hh", bias_hh, 3 * H);
  Tensor out = at::empty({steps, N, H}, gi.options()), entering = at::empty({steps, N, H}, gi.options());
  Tensor gates = at::empty_like(gi), hidden_n = at::empty({steps, N, H}, gi.options());
  AT_DISPATCH_FLOATING_TYPES(gi.scalar_type(), "gru_forward", [&] {
    gru_forward_impl<scalar_t>(gi, h0, keep, weight_hh, bias_hh, out, entering, gates, hidden_n);
  });
  return {out, entering, gates, hidden_n};
}

// Returns the gradients of the input projection gi and of the hidden projection gh (both
// (T, N, 3H), pre-activation) and of h0.
template <typename T>
void gru_backward_impl(const Tensor& grad_out, const Tensor& entering, const Tensor& gates, const Tensor& hidden_n,
                       const Tensor& keep, const Tensor& weight_hh, Tensor& grad_gi, Tensor& grad_gh,
                       Tensor& dh_next) {
  const int64_t steps = gates.size(0), N = gates.size(1), H = weight_hh.size(1);
  Tensor dh_entering = at::empty({N, H}, gates.options());
  const T* go_p = grad_out.data_ptr<T>();
  const T* e_p = entering.data_ptr<T>();
  const T* g_p = gates.data_ptr<T>();
  const T* hn_p = hidden_n.data_ptr<T>();
  const T* keep_p = keep.data_ptr<T>();
  T* ggi = grad_gi.data_ptr<T>();
  T* ggh = grad_gh.data_ptr<T>();
  T* dhn = dh_next.data_ptr<T>();
  T* dhe = dh_entering.data_ptr<T>();
  const Vec<T> one(T(1));
  for (int64_t t = steps - 1; t >= 0; --t) {
    for (int64_t n = 0; n < N; ++n) {
      const int64_t row = (t * N + n) * 3 * H, offset = (t * N + n) * H;
      for_chunks<T>(H, [&](int64_t j, int count) {
        const Vec<T> r = Vec<T>::loadu(g_p + row + j, count), z = Vec<T>::loadu(g_p + row + H + j, count);
        const Vec<T> nn = Vec<T>::loadu(g_p + row + 2 * H + j, count);
        const Vec<T> dh = Vec<T>::loadu(go_p + offset + j, count) + Vec<T>::loadu(dhn + n * H + j, count);
        const Vec<T> dn_pre = dh * ((one - z) * (one - nn * nn));
        const Vec<T> dr_pre = dn_pre * (Vec<T>::loadu(hn_p + offset + j, count) * r * (one - r));
        const Vec<T> dz_pre = dh * ((Vec<T>::loadu(e_p + offset + j, count) - nn) * z * (one - z));
        dr_pre.store(ggi + row + j, count);
        dz_pre.store(ggi + row + H + j, count);
        dn_pre.store(ggi + row + 2 * H + j, count);
        dr_pre.store(ggh + row + j, count);
        dz_pre.store(ggh + row + H + j, count);
        (dn_pre * r).store(ggh + row + 2 * H + j, count);
        (dh * z).store(dhe + n * H + j, count);  // the direct path; the product adds the gates' share
      });
    }
    at::addmm_out(dh_entering, dh_entering, grad_gh.select(0, t), weight_hh);
    for (int64_t n = 0; n < N; ++n) {
      const Vec<T> k(keep_p[t * N + n]);  // a reset cuts the gradient to the previous step
      for_chunks<T>(H, [&](int64_t j, int count) {
        (Vec<T>::loadu(dhe + n * H + j, count) * k).store(dhn + n * H + j, count);
      });
    }
  }
}

std::vector<Tensor> gru_backward(const Tensor& grad_out, const Tensor& entering, const Tensor& gates,
                                 const Tensor& hidden_n, const Tensor& keep, const Tensor& weight_hh) {
  check_layout("gru_backward", {grad_out, entering, gates, hidden_n, keep, weight_hh});
  TORCH_CHECK(gates.numel() > 0 && gates.dim() == 3 && weight_hh.dim() == 2 && gates.size(2) == 3 * weight_hh.size(1) &&
              entering.numel() * 3 == gates.numel() && hidden_n.numel() == entering.numel() &&
              grad_out.numel() == entering.numel() && keep.numel() * weight_hh.size(1) == entering.numel(),
              "gru_backward: empty or inconsistent shapes");
  Tensor grad_gi = at::empty_like(gates), grad_gh = at::empty_like(gates);
  Tensor dh_next = at::zeros({gates.size(1), weight_hh.size(1)}, gates.options());
  AT_DISPATCH_FLOATING_TYPES(gates.scalar_type(), "gru_backward", [&] {
    gru_backward_impl<scalar_t>(grad_out, entering, gates, hidden_n, keep, weight_hh, grad_gi, grad_gh, dh_next);
  });
  return {grad_gi, grad_gh, dh_next};
}

// ---- acting step ---------------------------------------------------------------------------
// One step of the crossing model without gradient (rollouts, evaluation), the equations of
// MiniGridActorCritic.step in one call: its dozen tensor operations on 20 rows cost more in
// dispatch than in arithmetic. Each cell's content (type, colour, state) becomes one code, the
// code a slot of the content table (the contents seen so far; slot -1: not seen yet, and the call
// returns nothing so that Python can add it); the gate inputs are the sum of the table rows the
// cells select, in order, plus b_ih + b_hh (embedding_bag's sum, then the bias). The state (N, 2H:
// h, c) is reset to the start state (or zeros) where an episode starts; then the LSTM cell and the
// three heads. Returns logits, auxiliary logits, value and the new state.

// rows (N, cells): cell c of observation n selects table row c * U + slot, where slot is slot_of
// of the cell's content code (type, colour, state with vocabularies vocab[0..2]); false if a slot is
// -1 (a content not seen yet).
bool content_row_indices(const Tensor& obs, const Tensor& slot_of, int64_t U, const std::vector<int64_t>& vocab,
                         Tensor& rows) {
  const int64_t N = rows.size(0), cells = rows.size(1);
  const int64_t* obs_p = obs.data_ptr<int64_t>();
  const int64_t* slot_p = slot_of.data_ptr<int64_t>();
  int64_t* rows_p = rows.data_ptr<int64_t>();
  for (int64_t i = 0; i < N * cells; ++i) {
    const int64_t* o = obs_p + 3 * i;
    for (int k = 0; k < 3; ++k) {
      TORCH_CHECK(o[k] >= 0 && o[k] < vocab[k], "lstm_act: a cell's channel ", k, " is ", o[k],
                  ", outside its vocabulary of ", vocab[k]);
    }
    const int64_t slot = slot_p[(o[0] * vocab[1] + o[1]) * vocab[2] + o[2]];
    TORCH_CHECK(slot < U, "lstm_act: a content slot is outside the table");
    if (slot < 0) return false;
    rows_p[i] = (i % cells) * U + slot;
  }
  return true;
}

// Blocks for rows_sum and its backward. The whole table (600 KB on a crossing) does not fit a
// 512 KB L2 cache, so a pass row by row fetches it from L3 for every output row. Instead, for a
// chunk of kRowChunk output rows (their indices about 100 KB), each block of kBlock vectors of
// columns runs over the chunk: that block's slice of the table (about 300 rows of 256 bytes) stays
// in cache, and the block of the output row being summed stays in registers.
constexpr int kBlock = 8;
constexpr int64_t kRowChunk = 256;

// f(n0, n1, j0, width) over chunks [n0, n1) of N rows and, within each, blocks [j0, j0 + width) of
// kBlock vectors of G columns; the last chunk and block may be smaller.
template <typename T, typename F>
inline void for_blocks(int64_t N, int64_t G, const F& f) {
  constexpr int64_t width = kBlock * Vec<T>::size();
  for (int64_t n0 = 0; n0 < N; n0 += kRowChunk) {
    for (int64_t j0 = 0; j0 < G; j0 += width) f(n0, std::min(N, n0 + kRowChunk), j0, std::min(width, G - j0));
  }
}

// out (N, G): row n is the G-vector start(n) plus the table rows rows[k] for k in span(n) =
// [k0, k1). The plain sum and the sum over the cells that differ from their dominant rows (below)
// are both this loop.
template <typename T, typename Start, typename Span>
void add_rows(int64_t N, int64_t G, const T* table_p, const int64_t* rows_p, const Start& start, const Span& span,
              T* out_p) {
  constexpr int64_t V = Vec<T>::size();
  for_blocks<T>(N, G, [&](int64_t n0, int64_t n1, int64_t j0, int64_t width) {
    for (int64_t n = n0; n < n1; ++n) {
      const T* first = start(n) + j0;
      const auto [k0, k1] = span(n);
      if (width == kBlock * V) {  // a full block: the running sum in registers
        Vec<T> acc[kBlock];
        for (int b = 0; b < kBlock; ++b) acc[b] = Vec<T>::loadu(first + b * V);
        for (int64_t k = k0; k < k1; ++k) {
          const T* src = table_p + rows_p[k] * G + j0;
          for (int b = 0; b < kBlock; ++b) acc[b] = acc[b] + Vec<T>::loadu(src + b * V);
        }
        for (int b = 0; b < kBlock; ++b) acc[b].store(out_p + n * G + j0 + b * V);
        continue;
      }
      T* dst = out_p + n * G + j0;
      std::copy(first, first + width, dst);
      for (int64_t k = k0; k < k1; ++k) {
        const T* src = table_p + rows_p[k] * G + j0;
        for_chunks<T>(width, [&](int64_t j, int count) {
          (Vec<T>::loadu(dst + j, count) + Vec<T>::loadu(src + j, count)).store(dst + j, count);
        });
      }
    }
  });
}

// The gradient of add_rows' sums: grad_table[rows[k]] += grad[n] for k in span(n) (a row selected
// twice receives it twice).
template <typename T, typename Span>
void scatter_rows(int64_t N, int64_t G, const T* grad_p, const int64_t* rows_p, const Span& span,
                  T* grad_table_p) {
  constexpr int64_t V = Vec<T>::size();
  for_blocks<T>(N, G, [&](int64_t n0, int64_t n1, int64_t j0, int64_t width) {
    for (int64_t n = n0; n < n1; ++n) {
      const T* g = grad_p + n * G + j0;
      const auto [k0, k1] = span(n);
      if (width == kBlock * V) {  // a full block: the gradient row in registers
        Vec<T> gv[kBlock];
        for (int b = 0; b < kBlock; ++b) gv[b] = Vec<T>::loadu(g + b * V);
        for (int64_t k = k0; k < k1; ++k) {
          T* dst = grad_table_p + rows_p[k] * G + j0;
          for (int b = 0; b < kBlock; ++b) (Vec<T>::loadu(dst + b * V) + gv[b]).store(dst + b * V);
        }
        continue;
      }
      for (int64_t k = k0; k < k1; ++k) {
        T* dst = grad_table_p + rows_p[k] * G + j0;
        for_chunks<T>(width, [&](int64_t j, int count) {
          (Vec<T>::loadu(dst + j, count) + Vec<T>::loadu(g + j, count)).store(dst + j, count);
        });
      }
    }
  });
}

// out (N, G): row n the sum of the table rows that rows (N, R) selects, in order (R >= 1).
template <typename T>
void sum_selected_rows(const Tensor& rows, const Tensor& table, Tensor& out) {
  const int64_t R = rows.size(1);
  const int64_t* rows_p = rows.data_ptr<int64_t>();
  const T* table_p = table.data_ptr<T>();
  const int64_t G = table.size(1);
  add_rows<T>(rows.size(0), G, table_p, rows_p, [&](int64_t n) { return table_p + rows_p[n * R] * G; },
              [&](int64_t n) { return std::pair<int64_t, int64_t>(n * R + 1, n * R + R); }, out.data_ptr<T>());
}

// Its backward: grad_table += each output row's gradient at every table row that row summed.
template <typename T>
void scatter_selected_rows(const Tensor& rows, const Tensor& grad, Tensor& grad_table) {
  const int64_t R = rows.size(1);
  scatter_rows<T>(rows.size(0), grad.size(1), grad.data_ptr<T>(), rows.data_ptr<int64_t>(),
                  [&](int64_t n) { return std::pair<int64_t, int64_t>(n * R, n * R + R); }, grad_table.data_ptr<T>());
}

// Most cells of a crossing's views hold the same content from one view to the next (the walls
// ahead, the floor beside the agent): in an update's minibatch some two thirds of the cells select
// the row their column selects most often, its dominant row d_c. Where no table row is selected
// from two columns (the crossing's table: row c * U + u belongs to cell c alone), out[n] =
// base + sum over the cells that differ from their dominant row of (table[rows[n, c]] - table[d_c]),
// base = the sum of the dominant rows, and the gradient follows the same few cells. DominantRows
// holds each column's d_c and, for each output row, the table rows of its differing cells;
// no_shared_rows is false where a row is selected from two columns, and the plain loops run.
// rows_sum_backward finds them again from rows rather than take them from the forward pass: two
// passes over the integer rows, small beside the G-wide sums, and the two entry points keep the
// arguments of the plain sum.
struct DominantRows {
  bool no_shared_rows = true;
  std::vector<int64_t> column_of;  // (table rows) the column that selects a row, -1 if none
  std::vector<int64_t> dominant;   // (R) each column's dominant row
  std::vector<int64_t> offsets;    // (N + 1): output row n's differing cells are [offsets[n], offsets[n + 1])
  std::vector<int64_t> differing;  // their table rows

  DominantRows(const int64_t* rows, int64_t N, int64_t R, int64_t table_rows)
      : column_of(table_rows, -1), dominant(R, -1), offsets(N + 1, 0) {
    if (N == 0) {  // no dominant rows to find
      no_shared_rows = false;
      return;
    }
    std::vector<int64_t> uses(table_rows, 0);
    for (int64_t n = 0; n < N; ++n) {
      for (int64_t c = 0; c < R; ++c) {
        const int64_t r = rows[n * R + c];
        if (column_of[r] != -1 && column_of[r] != c) {
          no_shared_rows = false;
          return;
        }
        column_of[r] = c;
        ++uses[r];
      }
    }
    for (int64_t r = 0; r < table_rows; ++r) {  // the first of equally frequent rows
      const int64_t c = column_of[r];
      if (c >= 0 && (dominant[c] < 0 || uses[r] > uses[dominant[c]])) dominant[c] = r;
    }
    differing.reserve(N * R);
    for (int64_t n = 0; n < N; ++n) {
      for (int64_t c = 0; c < R; ++c) {
        if (rows[n * R + c] != dominant[c]) differing.push_back(rows[n * R + c]);
      }
      offsets[n + 1] = static_cast<int64_t>(differing.size());
    }
  }

  std::pair<int64_t, int64_t> span(int64_t n) const { return {offsets[n], offsets[n + 1]}; }
};

template <typename T>
bool all_finite(const std::vector<T>& values) {
  return std::all_of(values.begin(), values.end(), [](T x) { return std::isfinite(x); });
}

// sum_selected_rows by the dominant rows: base plus the rows of the differences table[r] - table[d_c]
// the differing cells select. False, with out untouched, where base or a difference is not finite
// (an inf in a dominant row would make inf - inf = NaN of outputs the plain sum keeps finite).
template <typename T>
bool sum_by_dominant_rows(const DominantRows& d, const Tensor& table, Tensor& out) {
  const int64_t G = table.size(1), N = out.size(0);
  const T* table_p = table.data_ptr<T>();
  std::vector<T> base(G, T(0)), differences(table.numel(), T(0));
  for (const int64_t r : d.dominant) {
    for (int64_t j = 0; j < G; ++j) base[j] += table_p[r * G + j];
  }
  for (int64_t r = 0; r < table.size(0); ++r) {
    if (d.column_of[r] < 0) continue;
    const T* dominant_row = table_p + d.dominant[d.column_of[r]] * G;
    for (int64_t j = 0; j < G; ++j) differences[r * G + j] = table_p[r * G + j] - dominant_row[j];
  }
  if (!all_finite(base) || !all_finite(differences)) return false;
  add_rows<T>(N, G, differences.data(), d.differing.data(), [&](int64_t) { return base.data(); },
              [&](int64_t n) { return d.span(n); }, out.data_ptr<T>());
  return true;
}

// Its gradient: each differing cell's row receives its output row's gradient; each dominant row
// the gradient of every output row, less what its column's other rows received. False, with
// grad_table untouched, where the sum of every output row's gradient is not finite (as above).
template <typename T>
bool scatter_by_dominant_rows(const DominantRows& d, const Tensor& grad, Tensor& grad_table) {
  const int64_t N = grad.size(0), G = grad.size(1);
  const T* grad_p = grad.data_ptr<T>();
  std::vector<T> total(G, T(0));
  for (int64_t n = 0; n < N; ++n) {
    for (int64_t j = 0; j < G; ++j) total[j] += grad_p[n * G + j];
  }
  if (!all_finite(total)) return false;
  T* grad_table_p = grad_table.data_ptr<T>();
  scatter_rows<T>(N, G, grad_p, d.differing.data(), [&](int64_t n) { return d.span(n); }, grad_table_p);
  for (const int64_t r : d.dominant) std::copy(total.begin(), total.end(), grad_table_p + r * G);
  for (int64_t r = 0; r < grad_table.size(0); ++r) {
    const int64_t c = d.column_of[r];
    if (c < 0 || d.dominant[c] == r) continue;
    T* dominant_row = grad_table_p + d.dominant[c] * G;
    for (int64_t j = 0; j < G; ++j) dominant_row[j] -= grad_table_p[r * G + j];
  }
  return true;
}

void check_rows(const char* fn, const Tensor& rows, int64_t table_rows) {
  TORCH_CHECK(rows.device().is_cpu() && rows.is_contiguous() && rows.scalar_type() == at::kLong && rows.dim() == 2,
              fn, ": rows must be a contiguous (N, R) int64 CPU tensor");
  if (rows.numel() == 0) return;
  const int64_t low = rows.min().item<int64_t>(), high = rows.max().item<int64_t>();
  TORCH_CHECK(low >= 0 && high < table_rows, fn, ": rows selects table rows ", low, " to ", high,
              ", outside the table's ", table_rows);
}

// The update's input layer by cell contents (minigrid_model.cell_gate_inputs): out (N, G), row n
// the sum of the table rows that rows (N, R) selects (the acting step's gate inputs use the same sum).
Tensor rows_sum(const Tensor& rows, const Tensor& table) {
  check_layout("rows_sum", {table});
  TORCH_CHECK(table.dim() == 2, "rows_sum: the table must be (rows, G)");
  check_rows("rows_sum", rows, table.size(0));
  TORCH_CHECK(rows.size(1) > 0, "rows_sum: every output row must select at least one table row");
  Tensor out = at::empty({rows.size(0), table.size(1)}, table.options());
  const DominantRows layout(rows.data_ptr<int64_t>(), rows.size(0), rows.size(1), table.size(0));
  AT_DISPATCH_FLOATING_TYPES(table.scalar_type(), "rows_sum", [&] {
    if (!layout.no_shared_rows || !sum_by_dominant_rows<scalar_t>(layout, table, out)) {
      sum_selected_rows<scalar_t>(rows, table, out);
    }
  });
  return out;
}

// Its backward: the table's gradient (table_rows, G) from the output's gradient grad (N, G).
Tensor rows_sum_backward(const Tensor& rows, const Tensor& grad, int64_t table_rows) {
  check_layout("rows_sum_backward", {grad});
  TORCH_CHECK(grad.dim() == 2 && grad.size(0) == rows.size(0), "rows_sum_backward: grad must be (N, G)");
  check_rows("rows_sum_backward", rows, table_rows);
  Tensor grad_table = at::zeros({table_rows, grad.size(1)}, grad.options());
  const DominantRows layout(rows.data_ptr<int64_t>(), rows.size(0), rows.size(1), table_rows);
  AT_DISPATCH_FLOATING_TYPES(grad.scalar_type(), "rows_sum_backward", [&] {
    if (!layout.no_shared_rows || !scatter_by_dominant_rows<scalar_t>(layout, grad, grad_table)) {
      scatter_selected_rows<scalar_t>(rows, grad, grad_table);
    }
  });
  return grad_table;
}

template <typename T>
void lstm_act_impl(const Tensor& rows, const Tensor& table, const Tensor& bias, const Tensor& state,
                   const Tensor& starts, const c10::optional<Tensor>& start, const Tensor& weight_hh,
                   Tensor& gates, Tensor& entering, Tensor& new_state) {
  const int64_t N = state.size(0), H = weight_hh.size(1);
  sum_selected_rows<T>(rows, table, gates);  // then the bias, as embedding_bag's sum is followed by it
  const T* bias_p = bias.data_ptr<T>();
  T* gates_p = gates.data_ptr<T>();
  for (int64_t n = 0; n < N; ++n) {
    T* out = gates_p + n * 4 * H;
    for_chunks<T>(4 * H, [&](int64_t j, int count) {
      (Vec<T>::loadu(out + j, count) + Vec<T>::loadu(bias_p + j, count)).store(out + j, count);
    });
  }
  const T* state_p = state.data_ptr<T>();
  const bool* starts_p = starts.data_ptr<bool>();
  const T* start_p = start.has_value() ? start->data_ptr<T>() : nullptr;
  T* entering_p = entering.data_ptr<T>();  // (N, 2H): h, c after the reset
  for (int64_t n = 0; n < N; ++n) {
    T* e = entering_p + n * 2 * H;
    if (!starts_p[n]) {
      std::copy(state_p + n * 2 * H, state_p + (n + 1) * 2 * H, e);
    } else if (start_p) {
      std::copy(start_p, start_p + H, e);
      std::copy(start_p, start_p + H, e + H);
    } else {
      std::fill(e, e + 2 * H, T(0));
    }
  }
  at::addmm_out(gates, gates, entering.narrow(1, 0, H), weight_hh.t());  // in place: gates_p stays valid
  T* new_p = new_state.data_ptr<T>();
  for (int64_t n = 0; n < N; ++n) {
    const T* row = gates_p + n * 4 * H;
    const T* c_in = entering_p + n * 2 * H + H;
    T* h_out = new_p + n * 2 * H;
    for_chunks<T>(H, [&](int64_t j, int count) {
      const auto [i, f, gg, o] = lstm_gates(row, H, j, count);
      const Vec<T> c = f * Vec<T>::loadu(c_in + j, count) + i * gg;
      c.store(h_out + H + j, count);
      (o * c.tanh()).store(h_out + j, count);
    });
  }
}

// out (N, O) = h @ weight^T + bias, h the first H numbers of each row of state (N, 2H).
template <typename T>
void head_rows(const Tensor& state, int64_t H, const Tensor& weight, const Tensor& bias, Tensor& out) {
  const int64_t N = state.size(0), O = weight.size(0);
  const T* h_p = state.data_ptr<T>();
  const T* w_p = weight.data_ptr<T>();
  const T* b_p = bias.data_ptr<T>();
  T* out_p = out.data_ptr<T>();
  for (int64_t n = 0; n < N; ++n) {
    const T* h = h_p + n * 2 * H;
    for (int64_t o = 0; o < O; ++o) {
      const T* w = w_p + o * H;
      Vec<T> acc(T(0));
      for_chunks<T>(H, [&](int64_t j, int count) {
        acc = at::vec::fmadd(Vec<T>::loadu(h + j, count), Vec<T>::loadu(w + j, count), acc);
      });
      T lanes[Vec<T>::size()];
      acc.store(lanes);
      T sum = b_p[o];
      for (int64_t k = 0; k < Vec<T>::size(); ++k) sum += lanes[k];
      out_p[n * O + o] = sum;
    }
  }
}

std::vector<Tensor> lstm_act(const Tensor& obs, const Tensor& slot_of, int64_t U, std::vector<int64_t> vocab,
                             const Tensor& table, const Tensor& bias_ih, const Tensor& bias_hh, const Tensor& state,
                             const Tensor& starts, const c10::optional<Tensor>& start, const Tensor& weight_hh,
                             const Tensor& actor_weight, const Tensor& actor_bias, const Tensor& aux_weight,
                             const Tensor& aux_bias, const Tensor& critic_weight, const Tensor& critic_bias) {
  std::vector<Tensor> floats{table, bias_ih, bias_hh, state, weight_hh, actor_weight, actor_bias, aux_weight,
                             aux_bias, critic_weight, critic_bias};
  if (start.has_value()) floats.push_back(*start);
  check_layout("lstm_act", floats);
  for (const Tensor* t : {&obs, &slot_of}) {
    TORCH_CHECK(t->device().is_cpu() && t->is_contiguous() && t->scalar_type() == at::kLong,
                "lstm_act: obs and slot_of must be contiguous int64 CPU tensors");
  }
  TORCH_CHECK(starts.device().is_cpu() && starts.is_contiguous() && starts.scalar_type() == at::kBool,
              "lstm_act: starts must be a contiguous bool CPU tensor");
  TORCH_CHECK(vocab.size() == 3 && vocab[0] > 0 && vocab[1] > 0 && vocab[2] > 0 &&
              slot_of.numel() == vocab[0] * vocab[1] * vocab[2], "lstm_act: vocab must hold the 3 channels' "
              "sizes, and slot_of one entry per content code");
  TORCH_CHECK(weight_hh.dim() == 2 && weight_hh.size(0) == 4 * weight_hh.size(1) && weight_hh.size(1) > 0,
              "lstm_act: weight_hh must be (4H, H)");
  const int64_t H = weight_hh.size(1), N = obs.size(0);
  TORCH_CHECK(obs.dim() >= 2 && obs.size(-1) == 3 && N > 0, "lstm_act: obs must be (N, ..., 3) with N > 0");
  const int64_t cells = obs.numel() / (3 * N);
  TORCH_CHECK(U > 0 && table.dim() == 2 && table.size(0) == cells * U && table.size(1) == 4 * H,
              "lstm_act: the table must be (cells x U, 4H)");
  TORCH_CHECK(state.dim() == 2 && state.size(0) == N && state.size(1) == 2 * H && starts.numel() == N,
              "lstm_act: state must be (N, 2H) and starts (N,)");
  check_numel("lstm_act", "bias_ih", bias_ih, 4 * H);
  check_numel("lstm_act", "bias_hh", bias_hh, 4 * H);
  if (start.has_value()) check_numel("lstm_act", "start", *start, H);
  Tensor rows = at::empty({N, cells}, obs.options());
  if (!content_row_indices(obs, slot_of, U, vocab, rows)) return {};
  Tensor bias = bias_ih + bias_hh;  // as the Python step: the two biases summed, then added to the rows' sum
  Tensor gates = at::empty({N, 4 * H}, table.options()), entering = at::empty({N, 2 * H}, table.options());
  Tensor new_state = at::empty({N, 2 * H}, table.options());
  AT_DISPATCH_FLOATING_TYPES(table.scalar_type(), "lstm_act", [&] {
    lstm_act_impl<scalar_t>(rows, table, bias, state, starts, start, weight_hh, gates, entering, new_state);
  });
  // the heads: a few outputs per row, dot products here rather than three matrix-product calls
  std::vector<Tensor> outputs;
  for (const auto& head : {std::make_pair(actor_weight, actor_bias), std::make_pair(aux_weight, aux_bias),
                           std::make_pair(critic_weight, critic_bias)}) {
    TORCH_CHECK(head.first.dim() == 2 && head.first.size(1) == H && head.second.numel() == head.first.size(0),
                "lstm_act: a head must be (outputs, H) with a bias of its outputs");
    Tensor out = at::empty({N, head.first.size(0)}, table.options());
    AT_DISPATCH_FLOATING_TYPES(table.scalar_type(), "lstm_act_head", [&] {
      head_rows<scalar_t>(new_state, H, head.first, head.second, out);
    });
    outputs.push_back(out);
  }
  return {outputs[0], outputs[1], outputs[2].squeeze(-1), new_state};
}

}  // namespace

PYBIND11_MODULE(TORCH_EXTENSION_NAME, m) {
  m.def("lstm_forward", &lstm_forward, "masked LSTM over T steps: out, c_last, h_prev, c_prev, gates, tanh_c");
  m.def("lstm_backward", &lstm_backward, "its backward: grad_gates, dh0, dc0, grad_entering");
  m.def("gru_forward", &gru_forward, "masked GRU over T steps: out, entering, gates, hidden_n");
  m.def("gru_backward", &gru_backward, "its backward: grad_gi, grad_gh, dh0");
  m.def("rows_sum", &rows_sum, "each output row the sum of the table rows it selects");
  m.def("rows_sum_backward", &rows_sum_backward, "its backward: the table's gradient");
  m.def("lstm_act", &lstm_act, "the crossing model's acting step: logits, aux logits, value, new state");
}
