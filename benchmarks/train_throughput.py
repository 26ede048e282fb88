"""Where a CoopNav training run spends its time, and what a full paper-budget run costs.

Prints, side by side in one process:
- collection: the paper code's way (one mpe2 environment, one actor call per step) against this
  project's (100 batched environments, one actor call per batch step);
- the learner update of each method (best of repeats, on a full 1024 batch), and beside it the
  time its matrix products take (each product timed in the same process, best of repeats) and
  the ratio of the two: what the update costs beyond its matrix products (see update_seconds);
  with --updates-only also the update with the compiled networks against their Python forms;
- one evaluation of 200 episodes;
- the projected wall time of a full run: 1.5M steps, 15k updates, 60 evaluations.

    python benchmarks/train_throughput.py [--threads 2] [--repeats 60] [--methods rl,advisor]
    python benchmarks/train_throughput.py --threads 1 --updates-only   # ratios on a busy machine
    python benchmarks/train_throughput.py --threads 1 --updates-only --breakdown   # and the rest, by kind
"""

from __future__ import annotations

import argparse
import contextlib
import os
import platform
import statistics
import time

import numpy as np
import torch


def median_seconds(fn, repeats: int, warmup: int = 3) -> float:
    for _ in range(warmup):
        fn()
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        fn()
        times.append(time.perf_counter() - start)
    return statistics.median(times)


def collection_paper_style(steps: int = 2000) -> float:
    """Env-steps per second: one mpe2 env, one actor forward per step (the paper code's loop)."""
    from _mpe2_anchor import simple_spread

    from coopnav_advisor.actors import Actor, gumbel_softmax_sample

    env = simple_spread()[1].parallel_env(continuous_actions=True)
    actor = Actor(14)
    obs, _ = env.reset(seed=0)
    start = time.perf_counter()
    for t in range(steps):
        with torch.inference_mode():
            stacked = torch.from_numpy(np.stack([obs[a][:14] for a in env.agents]))
            actions = gumbel_softmax_sample(actor(stacked)).numpy()
        obs, _, _, trunc, _ = env.step({a: actions[i] for i, a in enumerate(env.agents)})
        if not env.agents:
            obs, _ = env.reset()
    return steps / (time.perf_counter() - start)


def collection_batched(batch_steps: int = 250, num_envs: int = 100, with_teacher: bool = True) -> float:
    """Env-steps per second of this project's collection (actor, teacher query, env, buffer)."""
    from coopnav_advisor.maddpg.buffer import ReplayBuffer
    from coopnav_advisor.maddpg.learner import LearnerSettings, MADDPGLearner
    from coopnav_advisor.maddpg.train import TrainConfig, _collect_step
    from coopnav_advisor.actors import Actor
    from coopnav_advisor.envs import BatchedCoopNav

    config = TrainConfig(method="advisor", num_envs=num_envs, visibility=1.6).resolved()
    env = BatchedCoopNav(num_envs=num_envs, visibility=1.6, seed=0)
    learner = MADDPGLearner(3, 14, LearnerSettings(method="advisor"))
    teacher = Actor(14).eval() if with_teacher else None
    buffer = ReplayBuffer(batch_steps * num_envs, 3, 14, 14)
    counters = {"step": 0, "episodes": 0}
    rng = np.random.default_rng(0)
    obs, tobs = env.reset()
    start = time.perf_counter()
    for t in range(batch_steps):
        obs, tobs = _collect_step(config, env, learner, teacher, buffer, obs, tobs, counters, rng)
        if (t + 1) % 25 == 0:
            obs, tobs = env.reset()
    return batch_steps * num_envs / (time.perf_counter() - start)


def random_batch(seed: int, size: int = 1024) -> dict:
    g = torch.Generator().manual_seed(seed)
    return {
        "obs": torch.randn(size, 3, 14, generator=g), "next_obs": torch.randn(size, 3, 14, generator=g),
        "teacher_probs": torch.softmax(torch.randn(size, 3, 5, generator=g), -1),
        "actions": torch.softmax(torch.randn(size, 3, 5, generator=g), -1),
        "reward": torch.randn(size, generator=g),
    }


PRODUCTS = {torch.ops.aten.mm, torch.ops.aten.addmm, torch.ops.aten.bmm, torch.ops.aten.baddbmm}


def update_clock():
    """CPU time of this thread with one torch thread (other jobs on a shared machine do not count
    in it), wall time with more (run those on an idle machine)."""
    return time.thread_time if torch.get_num_threads() == 1 else time.perf_counter


def update_seconds(method: str, repeats: int) -> tuple[float, float]:
    """Seconds of one update (actor batch + the critic's own batch, as training does) and the
    seconds its matrix products take, each the best of ``repeats`` runs in this process.

    Best-of: other work only ever adds time, so the minimum is the closest to the cost itself.
    The products (aten mm/addmm/bmm/baddbmm, forward and backward) are timed one by one through a
    TorchDispatchMode, which sees every aten call: an update runs the same products in the same
    order every time, so the k-th product's best time is summed over k.
    """
    from torch.utils._python_dispatch import TorchDispatchMode

    clock = update_clock()

    class ProductTimer(TorchDispatchMode):
        def __init__(self):
            super().__init__()
            self.times: list[float] = []

        def __torch_dispatch__(self, func, types, args=(), kwargs=None):
            if func.overloadpacket not in PRODUCTS:
                return func(*args, **(kwargs or {}))
            start = clock()
            out = func(*args, **(kwargs or {}))
            self.times.append(clock() - start)
            return out

    best, timers, _ = interleaved_updates(method, repeats, ProductTimer)
    matmul = np.min(np.array([timer.times for timer in timers]), axis=0).sum()
    return best, float(matmul)


def interleaved_updates(method: str, repeats: int, mode_class):
    """The best time of ``repeats`` updates of a fresh learner and, interleaved with them (so that
    a change of load affects both alike), as many updates under a new ``mode_class()`` dispatch
    mode each: (best seconds, the modes, the learner)."""
    from coopnav_advisor.maddpg.learner import LearnerSettings, MADDPGLearner

    clock = update_clock()
    torch.manual_seed(0)
    learner = MADDPGLearner(3, 14, LearnerSettings(method=method))
    batch, critic_batch = random_batch(0), random_batch(1)
    for _ in range(3):
        learner.update(batch, critic_batch)
    best, modes = float("inf"), []
    for _ in range(repeats):
        start = clock()
        learner.update(batch, critic_batch)
        best = min(best, clock() - start)
        modes.append(mode_class())
        with modes[-1]:
            learner.update(batch, critic_batch)
    return best, modes, learner


def python_forms_seconds(method: str, repeats: int) -> tuple[float, float]:
    """The best update time with the compiled networks and with their Python forms
    (``kernels.python_loops()``), interleaved on one learner so that a change of load affects both."""
    from coopnav_advisor import kernels
    from coopnav_advisor.maddpg.learner import LearnerSettings, MADDPGLearner

    clock = update_clock()
    torch.manual_seed(0)
    learner = MADDPGLearner(3, 14, LearnerSettings(method=method))
    batch, critic_batch = random_batch(0), random_batch(1)
    best = {"compiled": float("inf"), "python": float("inf")}
    for _ in range(3):
        learner.update(batch, critic_batch)
    for _ in range(repeats):
        for form in best:
            with kernels.python_loops() if form == "python" else contextlib.nullcontext():
                best[form] = min(best[form], _timed(clock, lambda: learner.update(batch, critic_batch)))
    return best["compiled"], best["python"]


BREAKDOWN = ("products", "activation passes", "optimiser, clip, soft update", "other ops")


def update_breakdown(method: str, repeats: int) -> tuple[float, dict[str, float], int, float]:
    """Where one update's time goes: the best update time, the seconds of its aten calls by kind
    (each call's best of ``repeats``, summed), the number of activation passes, and the best
    time of the same update on a batch of 4 (Python and autograd bookkeeping, next to no work).

    Kinds: matrix products; activation passes (any other call, views aside, that reads or
    writes a tensor of at least half the (batch * agents, hidden) activations); the optimiser,
    gradient clipping and soft updates (foreach and fused calls); all other calls (views, the
    small tensors of the 5-, 14- and 19-wide layers, statistics). What the calls do not cover
    is Python, autograd bookkeeping and allocation outside the kernels.
    """
    from torch.utils._python_dispatch import TorchDispatchMode
    from torch.utils._pytree import tree_leaves

    clock = update_clock()
    big = 1024 * 3 * 128 // 2

    def kind(func, args, out) -> str:
        if func.overloadpacket in PRODUCTS:
            return "products"
        name = func.overloadpacket.__name__
        if name.startswith("_foreach") or name.startswith("_fused"):
            return "optimiser, clip, soft update"
        tensors = [t for t in tree_leaves((args, out)) if isinstance(t, torch.Tensor)]
        if not func.is_view and any(t.numel() >= big for t in tensors):
            return "activation passes"
        return "other ops"

    class Timer(TorchDispatchMode):
        def __init__(self):
            super().__init__()
            self.calls: list[tuple[str, float]] = []

        def __torch_dispatch__(self, func, types, args=(), kwargs=None):
            start = clock()
            out = func(*args, **(kwargs or {}))
            elapsed = clock() - start
            self.calls.append((kind(func, args, out), elapsed))
            return out

    best, timers, learner = interleaved_updates(method, repeats, Timer)
    runs = [timer.calls for timer in timers]
    kinds = [k for k, _ in runs[0]]
    same = [run for run in runs if [k for k, _ in run] == kinds]  # a rare branch adds calls
    fastest = np.min(np.array([[t for _, t in run] for run in same]), axis=0)
    seconds = {name: float(sum(t for k, t in zip(kinds, fastest) if k == name)) for name in BREAKDOWN}
    # the same update on 4 samples: kernels next to nothing, what is left is fixed per-update cost
    small, small_critic = random_batch(0, 4), random_batch(1, 4)
    fixed = min(_timed(clock, lambda: learner.update(small, small_critic)) for _ in range(repeats))
    return best, seconds, kinds.count("activation passes"), fixed


def _timed(clock, fn) -> float:
    start = clock()
    fn()
    return clock() - start


def sample_seconds(repeats: int) -> float:
    from coopnav_advisor.maddpg.buffer import ReplayBuffer
    from coopnav_advisor.maddpg.train import _to_tensors

    buffer = ReplayBuffer(1_000_000, 3, 14, 14, seed=0)
    buffer.size = buffer.capacity  # sampling cost depends on the size, not the contents
    return median_seconds(lambda: _to_tensors(buffer.sample(1024)), repeats)


def evaluation_seconds(repeats: int = 5) -> float:
    from coopnav_advisor.actors import Actor
    from coopnav_advisor.evaluation import evaluate

    actor = Actor(14)
    return median_seconds(lambda: evaluate(actor, 1.6, episodes=200), repeats, warmup=1)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--repeats", type=int, default=60)
    parser.add_argument("--methods", default="rl,dagger,bc_rl_static,advisor")
    parser.add_argument("--updates-only", action="store_true",
                        help="time only the updates and their matrix products")
    parser.add_argument("--breakdown", action="store_true",
                        help="with --updates-only: also where each update's time goes, by kind of call")
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    clock = "thread CPU time" if args.threads == 1 else "wall time"
    print(f"torch {torch.__version__}, {torch.get_num_threads()} threads ({clock}), {os.cpu_count()} cores, "
          f"load average {os.getloadavg()[0]:.2f}, {platform.processor() or platform.machine()}")
    if args.updates_only:
        print("\nmethod         update ms  matmul ms  ratio   | compiled / Python forms of the networks, interleaved")
        for method in args.methods.split(","):
            update, matmul = update_seconds(method, args.repeats)
            compiled, python = python_forms_seconds(method, args.repeats)
            print(f"  {method:<12} {update * 1e3:8.2f}  {matmul * 1e3:8.2f}  {update / matmul:5.2f}x  | "
                  f"{compiled * 1e3:.2f} / {python * 1e3:.2f} ms, {python / compiled:.2f}x faster")
        if args.breakdown:
            print("\nms per update: update | " + " | ".join(BREAKDOWN)
                  + " | outside the calls (update - calls) | update on a batch of 4")
            for method in args.methods.split(","):
                update, seconds, passes, fixed = update_breakdown(method, args.repeats)
                parts = [f"{seconds[name] * 1e3:.2f}" + (f" ({passes})" if name == "activation passes" else "")
                         for name in BREAKDOWN]
                print(f"  {method:<12} {update * 1e3:.2f} | " + " | ".join(parts) +
                      f" | {(update - sum(seconds.values())) * 1e3:.2f} | {fixed * 1e3:.2f}")
        return

    paper = collection_paper_style()
    ours = collection_batched()
    print("\ncollection (env-steps/s, actor + teacher + env + buffer)")
    print(f"  paper-style: 1 mpe2 env, actor per step   {paper:>10,.0f}")
    print(f"  batched: 100 envs (this project)          {ours:>10,.0f}   x{ours / paper:.1f}")

    sample = sample_seconds(args.repeats)
    evaluation = evaluation_seconds()
    print(f"\nreplay sample of 1024 from 1e6: {sample * 1e3:.2f} ms;  evaluation of 200 episodes: {evaluation:.2f} s")
    print("\nmethod         update ms  matmul ms  ratio   projected full run (1.5M steps, 15k updates, 60 evals)")
    for method in args.methods.split(","):
        update, matmul = update_seconds(method, args.repeats)
        samples = 1 if method == "dagger" else 2  # the critic samples its own batch
        updates = 15_000 * (update + samples * sample)
        total = 1_500_000 / ours + updates + 60 * evaluation
        print(f"  {method:<12} {update * 1e3:8.2f}  {matmul * 1e3:8.2f}  {update / matmul:5.2f}x  "
              f"{total / 60:5.1f} min (updates {updates / 60:.1f}, collection {1_500_000 / ours / 60:.1f}, "
              f"evaluation {60 * evaluation / 60:.1f})")
    paper_total = 1_500_000 / paper
    print(f"\npaper-style collection alone for 1.5M steps: {paper_total / 60:.1f} min")


if __name__ == "__main__":
    main()
