// The CoopNav networks' forward and backward passes: the actor MLP (coopnav_advisor/actors.py) and
// the PIC critic with max pooling (coopnav_advisor/critics/__init__.py, PICCritic, through
// coopnav_advisor/critics/compiled.py).
//
// Why: on a CPU a MADDPG update spends about half its time outside its matrix products, in
// elementwise passes over the (batch x agents, hidden) activations and in per-operation overhead.
// Here the matrix products are the same ATen products, and everything between two of them is one
// pass that does all of that layer's elementwise work at once:
//
//   actor     h = relu(x W^T + b) per hidden layer in one pass after its product; backward, the
//             ReLU mask and the bias gradient (a sum over rows) in one pass.
//   critic    forward: h1 = relu(x W1s^T + mean_agents(x) W1p^T + b1), and mean_agents(h1), in one
//             pass; z2 = h1 W2s^T + mean_agents(h1) W2p^T + b2 and its max over agents in one pass;
//             q = relu(max) Wv^T + bv. Backward: the max's gradient scattered to the maximal agents
//             in one pass (split evenly among ties, as torch.amax's gradient); the first layer's
//             ReLU mask, the mean's broadcast gradient and the sum over agents, in one pass.
//
// Every loop is written with ATen's Vectorized<float> (AVX2), branch-free: a ReLU mask or the
// agents at the max select lanes, they do not branch. The Python forms stay the reference and the
// fallback: tests/test_compiled_networks.py holds the two equal to float rounding, values and
// gradients.

#include <torch/extension.h>

#include <ATen/Parallel.h>
#include <ATen/cpu/vec/vec.h>

#include <algorithm>
#include <cstdint>
#include <vector>

namespace {

using at::Tensor;
using Vec = at::vec::Vectorized<float>;

constexpr int64_t kGrain = 64;  // samples per parallel task

void check_inputs(const char* fn, const std::vector<Tensor>& tensors) {
  for (const Tensor& t : tensors) {
    TORCH_CHECK(t.defined() && t.device().is_cpu() && t.is_contiguous() && t.scalar_type() == at::kFloat,
                fn, ": every tensor must be a contiguous float32 CPU tensor");
  }
}

// f(j, count) over the H units of a row in vector-sized chunks; the last may be partial. The full
// chunks pass count as a constant, so that their loads and stores compile to plain vector moves.
template <typename F>
inline void for_chunks(int64_t H, const F& f) {
  constexpr int width = Vec::size();
  int64_t j = 0;
  for (; j + width <= H; j += width) f(j, width);
  if (j < H) f(j, static_cast<int>(H - j));
}

// Over the samples m of an (M*N, H) tensor of N agents per sample, in parallel.
template <typename F>
inline void for_samples(int64_t M, const F& f) {
  at::parallel_for(0, M, kGrain, [&](int64_t begin, int64_t end) {
    for (int64_t m = begin; m < end; ++m) f(m);
  });
}

// mean (M, D) of rows (M*N, D) over the N agents of each sample (ATen's mean over a middle dim of
// 3 is a strided reduction, several times slower).
Tensor mean_over_agents(const Tensor& rows, int64_t M, int64_t N) {
  const int64_t D = rows.size(1);
  Tensor mean = at::empty({M, D}, rows.options());
  const float* x = rows.data_ptr<float>();
  float* out = mean.data_ptr<float>();
  const Vec inv_n(1.0f / static_cast<float>(N));
  for_samples(M, [&](int64_t m) {
    for_chunks(D, [&](int64_t j, int count) {
      Vec sum = Vec::loadu(x + m * N * D + j, count);
      for (int64_t i = 1; i < N; ++i) sum = sum + Vec::loadu(x + (m * N + i) * D + j, count);
      (sum * inv_n).store(out + m * D + j, count);
    });
  });
  return mean;
}

// grad_pooled (M, H): q = relu(pooled) Wv^T + bv back to pooled, grad_q[m] * Wv where pooled > 0.
Tensor value_backward(const Tensor& grad_q, const Tensor& wv, const Tensor& pooled) {
  const int64_t M = pooled.size(0), H = pooled.size(1);
  Tensor grad_pooled = at::empty({M, H}, pooled.options());
  const float *g = grad_q.data_ptr<float>(), *w = wv.data_ptr<float>(), *p = pooled.data_ptr<float>();
  float* out = grad_pooled.data_ptr<float>();
  const Vec zero(0.0f);
  for_samples(M, [&](int64_t m) {
    const Vec gm(g[m]);
    for_chunks(H, [&](int64_t j, int count) {
      const Vec active = Vec::loadu(p + m * H + j, count) > zero;
      Vec::blendv(zero, gm * Vec::loadu(w + j, count), active).store(out + m * H + j, count);
    });
  });
  return grad_pooled;
}

// h1 (M*N, H) holds x W1s^T on entry; on exit relu(h1 + p1 per sample); mean (M, H) its mean
// over the N agents of each sample.
void add_relu_and_mean(Tensor& h1, const Tensor& p1, Tensor& mean, int64_t N) {
  const int64_t M = p1.size(0), H = p1.size(1);
  float* h = h1.data_ptr<float>();
  const float* p = p1.data_ptr<float>();
  float* avg = mean.data_ptr<float>();
  const Vec zero(0.0f), inv_n(1.0f / static_cast<float>(N));
  for_samples(M, [&](int64_t m) {
    for_chunks(H, [&](int64_t j, int count) {
      const Vec pm = Vec::loadu(p + m * H + j, count);
      Vec sum = zero;
      for (int64_t i = 0; i < N; ++i) {
        float* row = h + (m * N + i) * H + j;
        const Vec v = at::vec::maximum(Vec::loadu(row, count) + pm, zero);
        v.store(row, count);
        sum = sum + v;
      }
      (sum * inv_n).store(avg + m * H + j, count);
    });
  });
}

// pooled (M, H) = max over agents of z2 + p2.
void max_over_agents(const Tensor& z2, const Tensor& p2, Tensor& pooled, int64_t N) {
  const int64_t M = p2.size(0), H = p2.size(1);
  const float* z = z2.data_ptr<float>();
  const float* p = p2.data_ptr<float>();
  float* out = pooled.data_ptr<float>();
  for_samples(M, [&](int64_t m) {
    for_chunks(H, [&](int64_t j, int count) {
      const Vec pm = Vec::loadu(p + m * H + j, count);
      Vec best = Vec::loadu(z + m * N * H + j, count) + pm;
      for (int64_t i = 1; i < N; ++i) best = at::vec::maximum(best, Vec::loadu(z + (m * N + i) * H + j, count) + pm);
      best.store(out + m * H + j, count);
    });
  });
}

// grad_z2 (M*N, H): grad_pooled to the agents where z2 + p2 reaches the pooled max, split evenly
// among ties (what torch.amax's gradient does).
Tensor scatter_to_maximal(const Tensor& grad_pooled, const Tensor& z2, const Tensor& p2, const Tensor& pooled,
                          int64_t N) {
  const int64_t M = grad_pooled.size(0), H = grad_pooled.size(1);
  Tensor grad_z2 = at::empty({M * N, H}, grad_pooled.options());
  const float *g = grad_pooled.data_ptr<float>(), *z = z2.data_ptr<float>(), *p = p2.data_ptr<float>(),
              *best = pooled.data_ptr<float>();
  float* out = grad_z2.data_ptr<float>();
  const Vec zero(0.0f), one(1.0f);
  for_samples(M, [&](int64_t m) {
    for_chunks(H, [&](int64_t j, int count) {
      const Vec pm = Vec::loadu(p + m * H + j, count), top = Vec::loadu(best + m * H + j, count);
      Vec maximal = zero;
      for (int64_t i = 0; i < N; ++i) {
        maximal = maximal + Vec::blendv(zero, one, (Vec::loadu(z + (m * N + i) * H + j, count) + pm) == top);
      }
      const Vec share = Vec::loadu(g + m * H + j, count) / maximal;  // maximal >= 1: the max is attained
      for (int64_t i = 0; i < N; ++i) {
        const Vec at_max = (Vec::loadu(z + (m * N + i) * H + j, count) + pm) == top;
        Vec::blendv(zero, share, at_max).store(out + (m * N + i) * H + j, count);
      }
    });
  });
  return grad_z2;
}

// g (M*N, H) holds grad_h1 from the agents' own term on entry; on exit the gradient at the first
// layer's pre-activation: (g + grad_mean / N per sample) where h1 > 0, else 0; grad_p1 (M, H)
// its sum over agents (the gradient of the first layer's per-sample term).
void relu_backward_and_sum(Tensor& g, const Tensor& grad_mean, const Tensor& h1, Tensor& grad_p1, int64_t N) {
  const int64_t M = grad_mean.size(0), H = grad_mean.size(1);
  float* gr = g.data_ptr<float>();
  const float *gm = grad_mean.data_ptr<float>(), *h = h1.data_ptr<float>();
  float* sum = grad_p1.data_ptr<float>();
  const Vec zero(0.0f), inv_n(1.0f / static_cast<float>(N));
  for_samples(M, [&](int64_t m) {
    for_chunks(H, [&](int64_t j, int count) {
      const Vec through_mean = Vec::loadu(gm + m * H + j, count) * inv_n;
      Vec total = zero;
      for (int64_t i = 0; i < N; ++i) {
        float* row = gr + (m * N + i) * H + j;
        const Vec active = Vec::loadu(h + (m * N + i) * H + j, count) > zero;
        const Vec v = Vec::blendv(zero, Vec::loadu(row, count) + through_mean, active);
        v.store(row, count);
        total = total + v;
      }
      total.store(sum + m * H + j, count);
    });
  });
}

// h (R, H) holds x W^T on entry; on exit relu(h + b).
void add_bias_relu(Tensor& h, const Tensor& bias) {
  const int64_t R = h.size(0), H = h.size(1);
  float* out = h.data_ptr<float>();
  const float* b = bias.data_ptr<float>();
  const Vec zero(0.0f);
  at::parallel_for(0, R, 4 * kGrain, [&](int64_t begin, int64_t end) {
    for (int64_t r = begin; r < end; ++r) {
      for_chunks(H, [&](int64_t j, int count) {
        float* row = out + r * H + j;
        at::vec::maximum(Vec::loadu(row, count) + Vec::loadu(b + j, count), zero).store(row, count);
      });
    }
  });
}

constexpr int64_t kRowBlock = 256;  // rows per partial bias sum: the same sums whatever the threads

// g (R, H) holds a hidden layer's output gradient on entry; on exit its pre-activation gradient
// (0 where the layer's output h is not positive). Returns that gradient's sum over rows (the bias's).
Tensor relu_backward_and_bias(Tensor& g, const Tensor& h) {
  const int64_t R = g.size(0), H = g.size(1), blocks = (R + kRowBlock - 1) / kRowBlock;
  Tensor partial = at::zeros({std::max<int64_t>(blocks, 1), H}, g.options());
  float* gr = g.data_ptr<float>();
  const float* hr = h.data_ptr<float>();
  float* part = partial.data_ptr<float>();
  const Vec zero(0.0f);
  at::parallel_for(0, blocks, 1, [&](int64_t begin, int64_t end) {
    for (int64_t block = begin; block < end; ++block) {
      const int64_t first = block * kRowBlock, last = std::min(R, first + kRowBlock);
      float* total = part + block * H;  // row by row, so that each row is read once, in order
      for (int64_t r = first; r < last; ++r) {
        for_chunks(H, [&](int64_t j, int count) {
          float* row = gr + r * H + j;
          const Vec v = Vec::blendv(zero, Vec::loadu(row, count), Vec::loadu(hr + r * H + j, count) > zero);
          v.store(row, count);
          (Vec::loadu(total + j, count) + v).store(total + j, count);
        });
      }
    }
  });
  return partial.sum(0);
}

}  // namespace

// The actor MLP x (R, D) -> relu -> relu -> logits (R, A). Returns logits and what the backward
// pass reads: h1 and h2 (R, H), the hidden layers' outputs.
std::vector<Tensor> mlp_forward(const Tensor& x, const Tensor& w1, const Tensor& b1, const Tensor& w2,
                                const Tensor& b2, const Tensor& w3, const Tensor& b3) {
  check_inputs("mlp_forward", {x, w1, b1, w2, b2, w3, b3});
  TORCH_CHECK(x.dim() == 2, "mlp_forward: x must be (rows, features)");
  const int64_t D = x.size(1), H = w1.size(0), A = w3.size(0);
  TORCH_CHECK(w1.sizes() == at::IntArrayRef({H, D}) && b1.numel() == H && w2.sizes() == at::IntArrayRef({H, H}) &&
                  b2.numel() == H && w3.sizes() == at::IntArrayRef({A, H}) && b3.numel() == A,
              "mlp_forward: weight shapes do not fit x (", x.size(0), ", ", D, ") and ", H, " hidden units");
  Tensor h1 = at::mm(x, w1.t());
  add_bias_relu(h1, b1);
  Tensor h2 = at::mm(h1, w2.t());
  add_bias_relu(h2, b2);
  return {at::addmm(b3, h2, w3.t()), h1, h2};
}

// The gradients of the logits' (R, A) gradient with respect to x (if need_x) and the weights, in
// mlp_forward's order; undefined tensors for what is not needed.
std::vector<Tensor> mlp_backward(const Tensor& grad, const Tensor& x, const Tensor& w1, const Tensor& w2,
                                 const Tensor& w3, const Tensor& h1, const Tensor& h2, bool need_x) {
  check_inputs("mlp_backward", {grad, x, w1, w2, w3, h1, h2});
  TORCH_CHECK(grad.size(0) == x.size(0) && h1.sizes() == h2.sizes() && h1.size(0) == x.size(0) &&
                  grad.size(1) == w3.size(0),
              "mlp_backward: saved tensors do not fit x");
  const Tensor g_w3 = at::mm(grad.t(), h2), g_b3 = grad.sum(0);
  Tensor g2 = at::mm(grad, w3);
  const Tensor g_b2 = relu_backward_and_bias(g2, h2);
  const Tensor g_w2 = at::mm(g2.t(), h1);
  Tensor g1 = at::mm(g2, w2);
  const Tensor g_b1 = relu_backward_and_bias(g1, h1);
  const Tensor g_w1 = at::mm(g1.t(), x);
  const Tensor g_x = need_x ? at::mm(g1, w1) : Tensor();
  return {g_x, g_w1, g_b1, g_w2, g_b2, g_w3, g_b3};
}

// x (M, N, D): every agent's [obs, action]. Returns q (M, 1) and what the backward pass reads:
// mean_x (M, D), h1 (M*N, H), mean_h1 (M, H), z2 (M*N, H) and p2 (M, H) (the second layer's
// agent and sample terms), pooled (M, H, before the ReLU).
std::vector<Tensor> pic_forward(const Tensor& x, const Tensor& w1s, const Tensor& b1, const Tensor& w1p,
                                const Tensor& w2s, const Tensor& b2, const Tensor& w2p, const Tensor& wv,
                                const Tensor& bv) {
  check_inputs("pic_forward", {x, w1s, b1, w1p, w2s, b2, w2p, wv, bv});
  TORCH_CHECK(x.dim() == 3 && x.size(1) >= 2, "pic_forward: x must be (batch, agents >= 2, features)");
  const int64_t M = x.size(0), N = x.size(1), D = x.size(2), H = w1s.size(0);
  TORCH_CHECK(w1s.sizes() == at::IntArrayRef({H, D}) && w1p.sizes() == w1s.sizes() && b1.numel() == H &&
                  w2s.sizes() == at::IntArrayRef({H, H}) && w2p.sizes() == w2s.sizes() && b2.numel() == H &&
                  wv.sizes() == at::IntArrayRef({1, H}) && bv.numel() == 1,
              "pic_forward: weight shapes do not fit x (", M, ", ", N, ", ", D, ") and ", H, " hidden units");
  const Tensor rows = x.view({M * N, D});
  const Tensor mean_x = mean_over_agents(rows, M, N);
  const Tensor p1 = at::addmm(b1, mean_x, w1p.t());
  Tensor h1 = at::mm(rows, w1s.t());
  Tensor mean_h1 = at::empty({M, H}, x.options());
  add_relu_and_mean(h1, p1, mean_h1, N);
  const Tensor p2 = at::addmm(b2, mean_h1, w2p.t());
  const Tensor z2 = at::mm(h1, w2s.t());
  Tensor pooled = at::empty({M, H}, x.options());
  max_over_agents(z2, p2, pooled, N);
  const Tensor q = at::addmm(bv, at::relu(pooled), wv.t());
  return {q, mean_x, h1, mean_h1, z2, p2, pooled};
}

// The gradients of q's (M, 1) gradient with respect to x (if need_x) and the weights, in
// pic_forward's order (if need_weights); undefined tensors for what is not needed.
std::vector<Tensor> pic_backward(const Tensor& grad_q, const Tensor& x, const Tensor& w1s, const Tensor& w1p,
                                 const Tensor& w2s, const Tensor& w2p, const Tensor& wv, const Tensor& mean_x,
                                 const Tensor& h1, const Tensor& mean_h1, const Tensor& z2, const Tensor& p2,
                                 const Tensor& pooled, bool need_x, bool need_weights) {
  check_inputs("pic_backward", {grad_q, x, w1s, w1p, w2s, w2p, wv, mean_x, h1, mean_h1, z2, p2, pooled});
  const int64_t M = x.size(0), N = x.size(1), D = x.size(2), H = w1s.size(0);
  TORCH_CHECK(grad_q.numel() == M && h1.numel() == M * N * H && z2.numel() == M * N * H && p2.numel() == M * H &&
                  pooled.numel() == M * H && mean_h1.numel() == M * H && mean_x.numel() == M * D,
              "pic_backward: saved tensors do not fit x");
  const Tensor gq = grad_q.reshape({M, 1});
  const Tensor grad_pooled = value_backward(gq.contiguous(), wv, pooled);  // (M, H) at the max, before the ReLU
  const Tensor grad_z2 = scatter_to_maximal(grad_pooled, z2, p2, pooled, N);  // (M*N, H)
  // layer 2's per-sample term p2 = mean_h1 W2p^T + b2 reaches every agent: its gradient is the
  // sum over agents of grad_z2, which is grad_pooled
  Tensor grad_h1 = at::mm(grad_z2, w2s);  // (M*N, H), the agents' own term
  const Tensor grad_mean_h1 = at::mm(grad_pooled, w2p);  // (M, H)
  Tensor grad_p1 = at::empty({M, H}, x.options());
  relu_backward_and_sum(grad_h1, grad_mean_h1, h1, grad_p1, N);  // grad_h1 is now layer 1's pre-activation gradient
  Tensor grad_x, g_w1s, g_b1, g_w1p, g_w2s, g_b2, g_w2p, g_wv, g_bv;
  if (need_x) {
    grad_x = at::mm(grad_h1, w1s).view({M, N, D});
    grad_x.add_(at::mm(grad_p1, w1p).div_(static_cast<double>(N)).unsqueeze(1));
  }
  if (need_weights) {
    g_w1s = at::mm(grad_h1.t(), x.view({M * N, D}));
    g_b1 = grad_p1.sum(0);
    g_w1p = at::mm(grad_p1.t(), mean_x);
    g_w2s = at::mm(grad_z2.t(), h1);
    g_b2 = grad_pooled.sum(0);
    g_w2p = at::mm(grad_pooled.t(), mean_h1);
    g_wv = at::mm(gq.t(), at::relu(pooled));
    g_bv = gq.sum(0);
  }
  return {grad_x, g_w1s, g_b1, g_w1p, g_w2s, g_b2, g_w2p, g_wv, g_bv};
}

PYBIND11_MODULE(TORCH_EXTENSION_NAME, m) {
  m.def("mlp_forward", &mlp_forward, "actor MLP forward: logits, h1, h2");
  m.def("mlp_backward", &mlp_backward, "its backward: grad_x and the weights' gradients");
  m.def("pic_forward", &pic_forward, "PIC critic forward: q, mean_x, h1, mean_h1, z2, p2, pooled");
  m.def("pic_backward", &pic_backward, "its backward: grad_x and the weights' gradients");
}
