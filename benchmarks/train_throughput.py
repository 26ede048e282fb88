"""Where a CoopNav training run spends its time, and what a full paper-budget run costs.

Prints, side by side in one process:
- collection: the paper code's way (one mpe2 environment, one actor call per step) against this
  project's (100 batched environments, one actor call per batch step);
- the learner update of each method (best of repeats, on a full 1024 batch), and beside it the
  time its matrix products take (each product timed in the same process, best of repeats) and
  the ratio of the two: what the update costs beyond its matrix products (see update_seconds);
- one evaluation of 200 episodes;
- the projected wall time of a full run: 1.5M steps, 15k updates, 60 evaluations.

    python benchmarks/train_throughput.py [--threads 2] [--repeats 60] [--methods rl,advisor]
    python benchmarks/train_throughput.py --threads 1 --updates-only   # ratios on a busy machine
"""

from __future__ import annotations

import argparse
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


def random_batch(seed: int) -> dict:
    g = torch.Generator().manual_seed(seed)
    return {
        "obs": torch.randn(1024, 3, 14, generator=g), "next_obs": torch.randn(1024, 3, 14, generator=g),
        "teacher_probs": torch.softmax(torch.randn(1024, 3, 5, generator=g), -1),
        "actions": torch.softmax(torch.randn(1024, 3, 5, generator=g), -1),
        "reward": torch.randn(1024, generator=g),
    }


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

    from coopnav_advisor.maddpg.learner import LearnerSettings, MADDPGLearner

    clock = update_clock()
    aten = torch.ops.aten
    products = {aten.mm, aten.addmm, aten.bmm, aten.baddbmm}

    class ProductTimer(TorchDispatchMode):
        def __init__(self):
            super().__init__()
            self.times: list[float] = []

        def __torch_dispatch__(self, func, types, args=(), kwargs=None):
            if func.overloadpacket not in products:
                return func(*args, **(kwargs or {}))
            start = clock()
            out = func(*args, **(kwargs or {}))
            self.times.append(clock() - start)
            return out

    torch.manual_seed(0)
    learner = MADDPGLearner(3, 14, LearnerSettings(method=method))
    batch, critic_batch = random_batch(0), random_batch(1)
    for _ in range(3):
        learner.update(batch, critic_batch)
    best, product_times = float("inf"), []
    for _ in range(repeats):  # interleaved, so that a change of load affects both alike
        start = clock()
        learner.update(batch, critic_batch)
        best = min(best, clock() - start)
        timer = ProductTimer()
        with timer:
            learner.update(batch, critic_batch)
        product_times.append(timer.times)
    matmul = np.min(np.array(product_times), axis=0).sum()
    return best, float(matmul)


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
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    clock = "thread CPU time" if args.threads == 1 else "wall time"
    print(f"torch {torch.__version__}, {torch.get_num_threads()} threads ({clock}), {os.cpu_count()} cores, "
          f"load average {os.getloadavg()[0]:.2f}, {platform.processor() or platform.machine()}")
    if args.updates_only:
        print("\nmethod         update ms  matmul ms  ratio")
        for method in args.methods.split(","):
            update, matmul = update_seconds(method, args.repeats)
            print(f"  {method:<12} {update * 1e3:8.2f}  {matmul * 1e3:8.2f}  {update / matmul:5.2f}x")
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
