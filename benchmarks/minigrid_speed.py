"""Speed of the MiniGrid crossing tasks: MiniGrid's own CrossingEnv beside this project's loops.

    python benchmarks/minigrid_speed.py [--task wc_corrupt] [--env-steps 20000] [--train-steps 20000]

Prints, in one process and one torch thread:
  1. MiniGrid's CrossingEnv (the anchor) stepped with random actions, one env, its own resets;
  2. ``BatchedCrossing`` (20 envs in one loop) with random actions, with and without the expert's
     action every step (the expert's BFS table is built once per episode), the released expert
     compiled and in Python (``grid.released_expert``), the views compiled and in numpy
     (``grid/crossing_views.cpp``); and following the expert's actions (short
     episodes, a new layout each, as late in training);
  2b. the crossing model's acting step alone (``MiniGridActorCritic.step`` without gradient, on a
     rollout's observations), compiled (``lstm_act``) and as the Python step;
  3. ``advisor-grid-train``'s loop (``train``) on the task, without its closing evaluation:
     end-to-end environment steps per second and the implied time per 1M steps; as it runs, with
     the expert in Python, with the views in numpy, with the update summing each view's input
     rows by the one-hot product instead of the compiled ``rows_sum``, acting by the Python step instead of the
     compiled ``lstm_act``, acting by the 147 rows of the folded input table instead of the 49 of
     its per-content table, and acting through the dense input product (each as before those
     were written); with ``--method gail`` also with the
     discriminator's input layer as the dense product (before ``minigrid_model.cell_gate_inputs``)
     and with the PPO part's rewards from a discriminator forward of their own (before they were
     the same minibatch's discriminator-loss logits);
  4. one evaluation of 200 episodes of an untrained policy, each way (views included), and in an
     env that keeps the expert (sticky corruption's distance tables), as evaluation did before
     ``env_kwargs(validation=True)`` dropped it.
Each row gives steps per second of wall time and of this process's CPU time (one thread; the
CPU figure is what a dedicated core would give, and barely moves with the machine's load).
"""

from __future__ import annotations

import argparse
import contextlib
import tempfile
import time

import numpy as np
import torch

from coopnav_advisor.grid.crossing import CROSSING_TASKS, BatchedCrossing


def _timed(fn) -> tuple[float, float]:
    """(wall seconds, process CPU seconds) of ``fn()``."""
    wall, cpu = time.perf_counter(), time.process_time()
    fn()
    return time.perf_counter() - wall, time.process_time() - cpu


def minigrid_speed(task: str, steps: int) -> tuple[int, float, float]:
    from minigrid.envs.crossing import CrossingEnv

    c = CROSSING_TASKS[task]
    env = CrossingEnv(size=c["size"], num_crossings=c["num_crossings"], obstacle_type=c["obstacle"])
    env.reset(seed=0)
    actions = np.random.default_rng(0).integers(0, 3, steps)

    def loop():
        for a in actions:
            _, _, term, trunc, _ = env.step(int(a))
            if term or trunc:
                env.reset()
    return (steps, *_timed(loop))


def batched_speed(task: str, steps: int, expert: bool, num_envs: int = 20,
                  follow: bool = False) -> tuple[int, float, float]:
    """Random actions (with the expert asked at every step if ``expert``), or the expert's own
    actions (``follow``: short episodes, a new layout every few dozen steps, as late in training)."""
    env = BatchedCrossing.from_task(task, num_envs, seed=0)
    env.reset()
    actions = np.random.default_rng(0).integers(0, env.num_actions, (steps // num_envs, num_envs))
    def loop():
        for a in actions:
            if expert or follow:
                told = env.expert_actions()
                a = told if follow else a
            _, _, term, trunc, _ = env.step(a)
            env.reset_done(term | trunc)
    return (actions.size, *_timed(loop))


def _python_expert():
    """A context in which the crossing tasks ask the Python ``ReleasedExpert`` (the compiled
    recurrence loops stay on)."""
    from unittest import mock

    from coopnav_advisor.grid import released_expert

    return mock.patch.object(released_expert, "released_expert", released_expert.ReleasedExpert)


def _numpy_views():
    """A context in which the crossing envs compute their views in numpy, as before
    ``grid/crossing_views.cpp`` (the other compiled code stays on)."""
    from unittest import mock

    return mock.patch.object(BatchedCrossing, "_views", BatchedCrossing._views_numpy)


def _dense_discriminator():
    """A context in which GAIL's discriminator projects a crossing view by the dense product over
    its concatenated embeddings, as before ``cell_gate_inputs``."""
    from unittest import mock

    import torch.nn.functional as F

    from coopnav_advisor.ppo.gail import Discriminator

    tables = Discriminator.gate_inputs

    def gate_inputs(self, obs, actions):
        if not self.cells:
            return tables(self, obs, actions)
        return F.linear(self.embed(obs, actions), self.rnn.weight_ih, self.rnn.bias_ih)

    return mock.patch.object(Discriminator, "gate_inputs", gate_inputs)


def _fresh_reward_forward():
    """A context in which GAIL's PPO part runs the discriminator again for its rewards, as before
    they were taken from the same minibatch's discriminator loss."""
    from unittest import mock

    from coopnav_advisor.ppo import gail

    ppo_loss = gail._ppo_loss

    def without_logits(*args):
        return ppo_loss(*args[:-1])

    return mock.patch.object(gail, "_ppo_loss", without_logits)


def _python_acting():
    """A context in which the MiniGrid model acts by its Python step (``content_table``, the LSTM
    cell and the heads as tensor operations), as before the compiled ``lstm_act``."""
    from unittest import mock

    from coopnav_advisor.ppo.minigrid_model import MiniGridActorCritic

    return mock.patch.object(MiniGridActorCritic, "_compiled_step", lambda self, obs, state, starts: None)


def _one_hot_input_rows():
    """A context in which the crossing model's update (and GAIL's discriminator) sums each view's
    input rows by the one-hot product, as before the compiled ``rows_sum`` (the per-content table
    is still built as now, without the transposed weight copy of before:
    ``crossing_update_speed.py`` times the earlier input layer whole)."""
    from unittest import mock

    from coopnav_advisor.ppo import minigrid_model

    return mock.patch.object(minigrid_model, "sum_selected_rows", minigrid_model.one_hot_rows_sum)


@contextlib.contextmanager
def _dense_acting():
    """A context in which the MiniGrid model acts through the dense input product, as before
    ``folded_table`` (the update's gradient paths are untouched)."""
    from unittest import mock

    from coopnav_advisor.ppo.minigrid_model import MiniGridActorCritic

    folded = MiniGridActorCritic.input_projection

    def input_projection(self, obs):
        if torch.is_grad_enabled():
            return folded(self, obs)
        lstm = self.lstm
        return torch.addmm(lstm.bias_ih_l0 + lstm.bias_hh_l0, self.encode(obs), lstm.weight_ih_l0.t())

    with _python_acting(), mock.patch.object(MiniGridActorCritic, "input_projection", input_projection):
        yield


@contextlib.contextmanager
def _folded_rows_acting():
    """A context in which the MiniGrid model acts by the 147 rows of ``folded_table`` per
    observation, as before ``content_table``."""
    from unittest import mock

    from coopnav_advisor.ppo.minigrid_model import MiniGridActorCritic

    with _python_acting(), mock.patch.object(MiniGridActorCritic, "content_table", lambda self, code: (None, None)):
        yield


def acting_step_speed(task: str, calls: int = 2000, num_envs: int = 20) -> tuple[int, float, float]:
    """``model.step`` without gradient on a rollout's observations (``calls`` steps of ``num_envs``
    envs), the model untrained."""
    from coopnav_advisor.grid import make_batched
    from coopnav_advisor.ppo import TrainConfig
    from coopnav_advisor.ppo.ppo import build_run_model
    from coopnav_advisor.ppo.rollout import RolloutCollector

    cfg = TrainConfig(task=task, method="advisor").resolved()
    torch.manual_seed(0)
    model = build_run_model(cfg)
    collector = RolloutCollector(make_batched(task, num_envs, seed=0, **cfg.env_kwargs()), model,
                                 np.random.default_rng(0))
    rollout = collector.collect(100, [0.0] * 100)

    def loop():
        with torch.no_grad():
            state = rollout.state0
            for k in range(calls):
                state = model.step(rollout.obs[k % 100], state, rollout.starts[k % 100])[3]
    return (calls * num_envs, *_timed(loop))


def evaluation_speed(task: str, episodes: int = 200, with_expert: bool = False) -> tuple[int, float, float]:
    from coopnav_advisor.ppo import TrainConfig
    from coopnav_advisor.ppo.ppo import build_run_model, evaluate

    torch.manual_seed(0)
    cfg = TrainConfig(task=task).resolved()
    model = build_run_model(cfg)
    env_kwargs = cfg.env_kwargs(validation=True)
    if with_expert:
        env_kwargs["expert"] = cfg.crossing_expert
    result = {}
    wall, cpu = _timed(lambda: result.update(evaluate(model, task, env_kwargs, episodes)))
    return (int(result["mean_episode_length"] * episodes), wall, cpu)


def train_speed(task: str, steps: int, method: str) -> tuple[int, float, float]:
    from unittest import mock

    from coopnav_advisor.ppo import TrainConfig, ppo, train

    # the run's closing evaluation is left out: it is not training, and with an untrained policy on
    # a 25x25 grid one episode can take all of its 2500 steps at batch 1
    no_eval = {"mean_return": 0.0, "mean_episode_length": 0.0, "success_rate": 0.0}
    with tempfile.TemporaryDirectory() as tmp, mock.patch.object(ppo, "evaluate", return_value=no_eval):
        cfg = TrainConfig(task=task, method=method, total_steps=steps, eval_every=0, out_dir=tmp, progress=False)
        wall, cpu = _timed(lambda: train(cfg))
    return (cfg.resolved().total_steps, wall, cpu)


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--task", default="lc_once_switch", choices=list(CROSSING_TASKS))
    parser.add_argument("--env-steps", type=int, default=20_000)
    parser.add_argument("--train-steps", type=int, default=20_000)
    parser.add_argument("--method", default="advisor")
    args = parser.parse_args()
    torch.set_num_threads(1)
    c = CROSSING_TASKS[args.task]
    print(f"task {args.task}: {c['obstacle']} S{c['size']}N{c['num_crossings']}, switch={c['switch']}, "
          f"N_C={c['corrupt_within']}")
    train_speed(args.task, 4000, args.method)  # imports and first-call costs, which the rows leave out
    rows = [
        ("MiniGrid CrossingEnv, 1 env, random actions (anchor)", minigrid_speed(args.task, args.env_steps)),
        ("BatchedCrossing, 20 envs, random actions", batched_speed(args.task, args.env_steps, expert=False)),
        ("BatchedCrossing, 20 envs, random actions + expert", batched_speed(args.task, args.env_steps, expert=True)),
    ]
    with _python_expert():
        rows.append(("BatchedCrossing, 20 envs, random actions + expert in Python",
                     batched_speed(args.task, args.env_steps, expert=True)))
    with _numpy_views():
        rows.append(("BatchedCrossing, 20 envs, random actions + expert, views in numpy",
                     batched_speed(args.task, args.env_steps, expert=True)))
    rows.append(("BatchedCrossing, 20 envs, following the expert", batched_speed(args.task, args.env_steps, True, follow=True)))
    with _python_expert():
        rows.append(("BatchedCrossing, 20 envs, following the expert in Python",
                     batched_speed(args.task, args.env_steps, True, follow=True)))
    rows.append(("MiniGridActorCritic.step, 20 envs, no gradient (env steps acted)", acting_step_speed(args.task)))
    with _python_acting():
        rows.append(("MiniGridActorCritic.step, the Python step (before lstm_act)", acting_step_speed(args.task)))
    rows.append((f"train() {args.method}, 20 envs x 100 steps, 4 epochs x 2 minibatches",
                 train_speed(args.task, args.train_steps, args.method)))
    with _python_expert():
        rows.append((f"train() {args.method}, the expert in Python", train_speed(args.task, args.train_steps, args.method)))
    with _numpy_views():
        rows.append((f"train() {args.method}, the views in numpy", train_speed(args.task, args.train_steps, args.method)))
    with _one_hot_input_rows():
        rows.append((f"train() {args.method}, the update's input rows by the one-hot product",
                     train_speed(args.task, args.train_steps, args.method)))
    with _python_acting():
        rows.append((f"train() {args.method}, acting by the Python step (before lstm_act)",
                     train_speed(args.task, args.train_steps, args.method)))
    with _folded_rows_acting():
        rows.append((f"train() {args.method}, acting by the 147 rows of folded_table",
                     train_speed(args.task, args.train_steps, args.method)))
    with _dense_acting():
        rows.append((f"train() {args.method}, acting through the dense input product",
                     train_speed(args.task, args.train_steps, args.method)))
    if args.method == "gail":
        with _dense_discriminator():
            rows.append(("train() gail, the discriminator's input by the dense product",
                         train_speed(args.task, args.train_steps, args.method)))
        with _fresh_reward_forward():
            rows.append(("train() gail, its rewards by a discriminator forward of their own",
                         train_speed(args.task, args.train_steps, args.method)))
    rows.append(("evaluate(), 200 episodes, untrained policy (episode steps)", evaluation_speed(args.task)))
    rows.append(("evaluate(), the same, in an env with the expert", evaluation_speed(args.task, with_expert=True)))
    with _numpy_views():
        rows.append(("evaluate(), the same, the views in numpy", evaluation_speed(args.task)))
    with _python_acting():
        rows.append(("evaluate(), the same, acting by the Python step (before lstm_act)", evaluation_speed(args.task)))
    with _folded_rows_acting():
        rows.append(("evaluate(), the same, acting by the 147 rows of folded_table", evaluation_speed(args.task)))
    with _dense_acting():
        rows.append(("evaluate(), the same, acting through the dense input product", evaluation_speed(args.task)))
    print(f"{'':72s} {'steps/s':>9s} {'min per 1M':>11s} {'CPU steps/s':>12s} {'CPU min per 1M':>15s}")
    for name, (n, wall, cpu) in rows:
        print(f"{name:72s} {n / wall:9.0f} {wall / n * 1e6 / 60:11.1f} {n / cpu:12.0f} {cpu / n * 1e6 / 60:15.1f}")


if __name__ == "__main__":
    main()
