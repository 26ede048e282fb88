"""Population training: K hyperparameter draws of one grid routine, side by side in one process.

``train_population(configs)`` trains the K runs ``configs`` at once and leaves K run directories
in the format of ``ppo.train``'s: the same files, the same checkpoints (a draw's ``last.pt``
resumes as a single run, and a single run's as a draw); ``summary.json`` adds ``population`` (K),
and its wall time is the population's. Draw k is the single run of ``configs[k]``: its model is
initialised from ``torch.manual_seed(seed)`` as there, its actions and minibatch orders come from
a generator in the state the single run's global generator would be in, its teacher forcing from
its own numpy generator, its episodes from its own 20 environments, and it evaluates on the same
validation episodes. So each draw, K = 1 included, reproduces its single run up to float
rounding: the batched products sum in another order. Rounding grows over a long run, as between
two machines, and fastest where a branch flips on it (the PPO surrogate at clip 0, a stage's last
update).

What the draws share is the work per operation: one batched forward and backward of
``ppo.stacked.StackedModel`` for all K, one optimiser step of ``StackedAdam``. What may differ
between draws (``DRAW_FIELDS``): the seed, the learning rate, ADVISOR's alpha, the stage split
(so draws switch stages, and decay teacher forcing and the PPO clip, at their own steps) and the
run name. Everything else (task, routine, budget, PPO settings, evaluation) is one value for the
population; ``check_population`` says which field differs.

Supported: PoisonedDoors and the MiniGrid crossings (the recurrent models), every routine except
those that learn from demonstrations (``routines.DEMO_METHODS``: their batches and GAIL's
discriminator are per run); 2D-Lighthouse (a linear model whose runs stop early at different
times) trains as single runs. ``advisor-sweep run SPEC --population K`` groups a sweep's trials
into populations of these routines.
"""

from __future__ import annotations

import dataclasses
import math
import time
from collections import defaultdict
from dataclasses import asdict
from pathlib import Path
from typing import Any, Sequence

import numpy as np
import torch
from tqdm import tqdm

from coopnav_advisor import checkpoint
from coopnav_advisor.grid import CROSSING_TASKS, make_batched
from coopnav_advisor.ppo.config import TrainConfig
from coopnav_advisor.ppo.ppo import (EARLY_STOP_WINDOW, EVAL_FIELDS, METRIC_FIELDS, VALIDATION_SEED,
                                     advance_schedules, build_run_model, metrics_row, near_optimal_state,
                                     sampling_seed, save_checkpoint, stage_clip, validation_goals, write_resume_point)
from coopnav_advisor.ppo.recurrence import flushes_subnormals
from coopnav_advisor.ppo.rollout import Rollout, gae, sample_actions
from coopnav_advisor.ppo.routines import DEMO_METHODS, METHODS, Stage, compose_policy_loss, plan, stage_index, value_loss
from coopnav_advisor.ppo.stacked import StackedAdam, StackedModel, clip_grad_norm_per_draw
from coopnav_advisor.ppo.update import STAT_NAMES, minibatch_groups, normalise
from coopnav_advisor.runs import RunDirectory

__all__ = ["train_population", "check_population", "supports", "POPULATION_TASKS", "POPULATION_METHODS",
           "DRAW_FIELDS"]

POPULATION_TASKS = ("poisoned_doors", *CROSSING_TASKS)
POPULATION_METHODS = tuple(m for m in METHODS if m not in DEMO_METHODS)
#: the config fields in which the draws of one population may differ
DRAW_FIELDS = ("seed", "lr", "alpha", "stage_split", "name")


def supports(task: str, method: str) -> bool:
    """Whether runs of ``method`` on ``task`` can train as a population."""
    return task in POPULATION_TASKS and method in POPULATION_METHODS


def check_population(configs: list[TrainConfig]) -> list[TrainConfig]:
    """The resolved configs, or a ValueError saying why they cannot train as one population."""
    if not configs:
        raise ValueError("a population needs at least one config")
    resolved = [c.resolved() for c in configs]
    first = resolved[0]
    if not supports(first.task, first.method):
        raise ValueError(f"{first.method} on {first.task} cannot train as a population; supported: tasks "
                         f"{', '.join(POPULATION_TASKS)} with methods {', '.join(POPULATION_METHODS)}")
    if first.early_stop:
        raise ValueError("early_stop stops each run at its own time; a population needs early_stop=False")
    if first.tensorboard:
        raise ValueError("tensorboard is written by single runs only; a population needs tensorboard=False "
                         "(its metrics.csv and eval.csv are the same record)")
    for c in resolved[1:]:
        for f in dataclasses.fields(TrainConfig):
            if f.name not in DRAW_FIELDS and getattr(c, f.name) != getattr(first, f.name):
                raise ValueError(f"the draws of a population may differ only in {', '.join(DRAW_FIELDS)}; "
                                 f"{f.name} is {getattr(first, f.name)!r} in {first.name} and "
                                 f"{getattr(c, f.name)!r} in {c.name}")
    paths = [Path(c.out_dir) / c.name for c in resolved]
    if len(set(paths)) != len(paths):
        raise ValueError("the draws of a population need run directories of their own (distinct out_dir/name)")
    return resolved


# ---- rollouts --------------------------------------------------------------------------------------

class _Draws:
    """Each draw's own random streams and environments (what makes draw k its own single run)."""

    def __init__(self, configs: list[TrainConfig], generators: list[torch.Generator],
                 rngs: list[np.random.Generator], env_seeds: list[int]) -> None:
        self.generators, self.rngs = generators, rngs
        self.envs = [make_batched(c.task, c.num_envs, seed=s, **c.env_kwargs()) for c, s in zip(configs, env_seeds)]


class _Collector:
    """``rollout.RolloutCollector`` for K draws: rollouts (T, K, B)."""

    def __init__(self, draws: _Draws, model: StackedModel) -> None:
        self.draws, self.model = draws, model
        self.K, self.B = model.K, draws.envs[0].num_envs
        self.obs = torch.stack([torch.from_numpy(env.reset()) for env in draws.envs])
        self.starts = torch.ones(self.K, self.B, dtype=torch.bool)
        self.state = model.initial_state(self.B)
        self.ep_return = np.zeros((self.K, self.B))
        self.ep_length = np.zeros((self.K, self.B), dtype=np.int64)

    @torch.no_grad()
    def collect(self, T: int, teacher_forcing: np.ndarray) -> Rollout:
        """``T`` steps; draw k executes the teacher's action with probability ``teacher_forcing[t, k]``.
        The rollout's ``finished_returns`` and ``finished_lengths`` are lists per draw."""
        K, B, envs = self.K, self.B, self.draws.envs
        obs_buf = torch.zeros(T, K, B, *self.obs.shape[2:], dtype=self.obs.dtype)
        starts_buf = torch.zeros(T, K, B, dtype=torch.bool)
        act_buf, teach_buf = torch.zeros(T, K, B, dtype=torch.long), torch.zeros(T, K, B, dtype=torch.long)
        logp_buf, val_buf, rew_buf, done_buf = (torch.zeros(T, K, B) for _ in range(4))
        rollout = Rollout(obs_buf, starts_buf, act_buf, teach_buf, logp_buf, val_buf, rew_buf, done_buf,
                          state0=self.state.clone(), next_value=torch.zeros(K, B),
                          finished_returns=[[] for _ in range(K)], finished_lengths=[[] for _ in range(K)])
        for t in range(T):
            logits, _, value, self.state = self.model.step(self.obs, self.state, self.starts)
            teacher = torch.from_numpy(np.stack([env.expert_actions() for env in envs]))
            action = torch.stack([sample_actions(logits[k], g) for k, g in enumerate(self.draws.generators)])
            for k in np.flatnonzero(teacher_forcing[t] > 0.0):
                forced = torch.from_numpy(self.draws.rngs[k].random(B) < teacher_forcing[t, k])
                action[k] = torch.where(forced, teacher[k], action[k])
            obs_buf[t], starts_buf[t], act_buf[t], teach_buf[t] = self.obs, self.starts, action, teacher
            logp_buf[t] = torch.log_softmax(logits, -1).gather(-1, action.unsqueeze(-1)).squeeze(-1)
            val_buf[t] = value
            steps = [env.step(a) for env, a in zip(envs, action.numpy())]
            reward = np.stack([s[1] for s in steps])
            done = np.stack([s[2] | s[3] for s in steps])
            rew_buf[t] = torch.from_numpy(reward)
            done_buf[t] = torch.from_numpy(done.astype(np.float32))
            self.ep_return += reward
            self.ep_length += 1
            for k in np.flatnonzero(done.any(1)):
                rollout.finished_returns[k].extend(self.ep_return[k, done[k]].tolist())
                rollout.finished_lengths[k].extend(self.ep_length[k, done[k]].tolist())
            self.ep_return[done] = 0.0
            self.ep_length[done] = 0
            self.obs = torch.stack([torch.from_numpy(env.reset_done(d)) for env, d in zip(envs, done)])
            self.starts = torch.from_numpy(done)
        rollout.next_value = self.model.step(self.obs, self.state, self.starts)[2]
        return rollout


# ---- the update --------------------------------------------------------------------------------------

def _by_loss(stages: list[Stage]) -> dict[tuple[str, bool, bool], list[int]]:
    """The draws grouped by what their loss is: (loss kind, train_aux, uses_rl) -> draw indices."""
    groups: dict[tuple[str, bool, bool], list[int]] = defaultdict(list)
    for k, stage in enumerate(stages):
        groups[(stage.loss, stage.train_aux, stage.uses_rl)].append(k)
    return groups


def _roles(model: StackedModel, stages: list[Stage]) -> dict[str, torch.Tensor]:
    """(K,) bool per parameter: whether draw k's loss reaches it (torch gives the others no gradient)."""
    critic = torch.tensor([s.uses_rl for s in stages])
    aux = torch.tensor([s.train_aux for s in stages])
    every = torch.ones(len(stages), dtype=torch.bool)
    return {name: critic if name.startswith("critic.") else aux if name.startswith("aux_actor.") else every
            for name in model.names}


def _draw_rows(x: torch.Tensor, draws: torch.Tensor) -> torch.Tensor:
    """(T, K, b, ...) -> (G, T * b, ...) for the draws ``draws``: each draw's samples in the single run's order."""
    picked = x[:, draws].movedim(1, 0)
    return picked.reshape(picked.shape[0], -1, *picked.shape[3:])


def population_update(model: StackedModel, optimizer: StackedAdam, rollout: Rollout, advantages: torch.Tensor,
                      stages: list[Stage], generators: list[torch.Generator], *, epochs: int, num_minibatches: int,
                      clip: torch.Tensor, alpha: torch.Tensor, cfg: TrainConfig) -> dict[str, np.ndarray]:
    """``update.ppo_update`` for every draw at once, draw k with its own ``stages[k]``, ``clip[k]``
    and ``alpha[k]`` and its own minibatch order; returns each statistic's mean per draw (K,)."""
    K = model.K
    T, _, B = rollout.actions.shape
    returns = advantages + rollout.values
    rl_draws = [k for k, s in enumerate(stages) if s.uses_rl]
    if cfg.norm_adv and cfg.adv_norm_scope == "rollout" and rl_draws:
        advantages = normalise(advantages, dim=(0, 2))  # each draw's own mean and std
    value_clip = clip if cfg.clip_value_loss else None
    groups = {key: torch.tensor(draws) for key, draws in _by_loss(stages).items()}
    active = _roles(model, stages)
    params = [p for _, p in model.named_stacked()]
    sums = {name: torch.zeros(K) for name in STAT_NAMES}
    draw_index = torch.arange(K).unsqueeze(1)
    n = 0
    for _ in range(epochs):
        orders = [minibatch_groups(B, num_minibatches, g) for g in generators]
        for j in range(num_minibatches):
            envs = torch.stack([order[j] for order in orders])  # (K, b): draw k's envs of this minibatch

            def pick(x: torch.Tensor) -> torch.Tensor:
                return x[:, draw_index, envs]

            logits, aux_logits, values = model.unroll(pick(rollout.obs), pick(rollout.starts),
                                                      rollout.state0[draw_index, envs])
            adv = pick(advantages)
            if cfg.norm_adv and cfg.adv_norm_scope == "minibatch":
                adv = normalise(adv, dim=(0, 2))
            loss = logits.new_zeros(())
            for (kind, train_aux, uses_rl), draws in groups.items():
                policy_loss, parts = compose_policy_loss(
                    kind, _draw_rows(logits, draws), _draw_rows(aux_logits, draws),
                    _draw_rows(pick(rollout.teacher), draws), _draw_rows(pick(rollout.actions), draws),
                    _draw_rows(pick(rollout.log_probs), draws), _draw_rows(adv, draws),
                    clip=clip[draws].unsqueeze(1), ent_coef=cfg.ent_coef, alpha=alpha[draws].unsqueeze(1),
                    static_weight=cfg.static_weight, train_aux=train_aux)
                critic = value_loss(_draw_rows(values, draws), _draw_rows(pick(rollout.values), draws),
                                    _draw_rows(pick(returns), draws),
                                    None if value_clip is None else value_clip[draws].unsqueeze(1)).mean(-1)
                loss = loss + policy_loss + (cfg.vf_coef * critic.sum() if uses_rl else 0.0)
                with torch.no_grad():
                    for name, value in (("policy_loss", parts["main"]), ("value_loss", critic),
                                        ("entropy", parts["entropy"]), ("il_loss", parts["il"]),
                                        ("aux_loss", parts["aux"]), ("advisor_weight_mean", parts["weight"])):
                        sums[name][draws] += value.reshape(len(draws), -1).mean(-1)
            optimizer.zero_grad()
            loss.backward()
            clip_grad_norm_per_draw(params, cfg.max_grad_norm)
            optimizer.step(active)
            n += 1
    return {name: (total / n).numpy() for name, total in sums.items()}


# ---- evaluation ----------------------------------------------------------------------------------------

@torch.no_grad()
def evaluate_population(model: StackedModel, task: str, env_kwargs: dict, episodes: int,
                        seed: int = VALIDATION_SEED, lighthouse_goals: str = "released",
                        samples_seeds: Sequence[int] | None = None) -> list[dict[str, float]]:
    """``ppo.evaluate`` of every draw (each on the same ``episodes`` validation episodes; draw k's
    samples from ``samples_seeds[k]``, all from ``seed`` when None)."""
    K = model.K
    envs = [make_batched(task, episodes, seed=seed, **env_kwargs) for _ in range(K)]
    if samples_seeds is None:
        samples_seeds = [seed] * K
    if len(samples_seeds) != K:
        raise ValueError(f"samples_seeds must hold one seed per draw ({K}), got {len(samples_seeds)}")
    generators = [torch.Generator().manual_seed(s) for s in samples_seeds]
    goals = validation_goals(task, episodes, lighthouse_goals)
    obs = torch.stack([torch.from_numpy(env.reset(goals=goals)) for env in envs])
    state = model.initial_state(episodes)
    starts = torch.ones(K, episodes, dtype=torch.bool)
    alive = np.ones((K, episodes), dtype=bool)
    returns, lengths = np.zeros((K, episodes)), np.zeros((K, episodes))
    success = np.zeros((K, episodes), dtype=bool)
    while alive.any():
        logits, _, _, state = model.step(obs, state, starts)
        # a draw whose episodes have all ended is left alone: its results are final, and its
        # environments would only start (and, on the crossings, generate) episodes no one reads
        for k in np.flatnonzero(alive.any(1)):
            _, r, term, trunc, _ = envs[k].step(sample_actions(logits[k], generators[k]).numpy())
            returns[k, alive[k]] += r[alive[k]]
            lengths[k, alive[k]] += 1
            success[k] |= alive[k] & term & (r > 0)
            alive[k] &= ~(term | trunc)
            if alive[k].any():
                obs[k] = torch.from_numpy(envs[k].reset_done(term | trunc))
                starts[k] = torch.from_numpy(term | trunc)
    return [{"mean_return": float(returns[k].mean()), "mean_episode_length": float(lengths[k].mean()),
             "success_rate": float(success[k].mean())} for k in range(K)]


# ---- the run directories ---------------------------------------------------------------------------------

def _counters(cfg: TrainConfig) -> dict[str, Any]:
    return {"update": 0, "step": 0, "wall_time": 0.0, "next_eval": cfg.eval_every or math.inf,
            "next_ckpt": cfg.checkpoint_every or math.inf}


def _save_resume_point(run: RunDirectory, model: StackedModel, optimizer: StackedAdam, draws: _Draws, k: int,
                       cfg: TrainConfig, lr: float, counters: dict, last_eval: dict) -> None:
    """Draw ``k``'s ``last.pt``, in the format of ``ppo.train``'s (its global generator = the draw's)."""
    write_resume_point(run, {"model": model.draw_state_dict(k), "optimizer": optimizer.draw_state_dict(k, lr),
                             "torch_rng": draws.generators[k].get_state(), "rng": draws.rngs[k].bit_generator.state,
                             "counters": dict(counters), "extras": {}}, cfg, last_eval)


def _restored_step(cfg: TrainConfig) -> int | None:
    """The step a killed run resumes from (read from its resume point itself, which is written
    before its card), or None for a run not started yet; a clear error for a run that cannot
    resume (killed before its first resume point, or finished)."""
    run = RunDirectory(Path(cfg.out_dir) / cfg.name)
    if not run.exists():
        return None
    run.check_resumable()
    tensors, _ = checkpoint.load_checkpoint(run.checkpoints / "last.pt")  # CheckpointNotFoundError if none yet
    return int(tensors["counters"]["step"])


def train_population(configs: list[TrainConfig], *, resume: bool = False) -> list[dict[str, Any]]:
    """Train ``configs`` as one population (see the module docstring); returns each run's summary.

    With ``resume``, every run that has a resume point continues from it (runs killed at different
    steps continue as separate populations) and the runs not started yet start; a run directory
    without a resume point (killed before its first one) is an error, before anything is
    written (delete it to start that run over). Without ``resume``, an existing run is never
    overwritten (``coopnav_advisor.runs.RunExistsError``).
    """
    cfgs = check_population(configs)
    if resume:
        by_step: dict[int, list[int]] = defaultdict(list)
        for k, c in enumerate(cfgs):
            step = _restored_step(c)
            by_step[-1 if step is None else step].append(k)
        if len(by_step) > 1:  # lockstep needs one step: each group of runs continues on its own
            summaries: dict[int, dict[str, Any]] = {}
            for members in by_step.values():
                for k, s in zip(members, train_population([configs[k] for k in members], resume=True)):
                    summaries[k] = s
            return [summaries[k] for k in range(len(cfgs))]
    return _train(cfgs, resume)


def _train(cfgs: list[TrainConfig], resume: bool) -> list[dict[str, Any]]:
    runs = [RunDirectory(Path(c.out_dir) / c.name) for c in cfgs]
    resuming = [resume and run.exists() for run in runs]
    if any(resuming) and not all(resuming):
        raise ValueError("a population either starts every run or resumes every run; "
                         f"{sum(resuming)} of {len(runs)} exist")
    if any(resuming):  # the recorded configs are the runs'; the machine settings are the caller's
        cfgs = [TrainConfig.from_run_json({**run.read_config(), "progress": c.progress,
                                           "torch_threads": c.torch_threads, "out_dir": c.out_dir,
                                           "name": c.name}).resolved() if again else c
                for c, run, again in zip(cfgs, runs, resuming)]
        cfgs = check_population(cfgs)
    first, K = cfgs[0], len(cfgs)
    T, B = first.rollout_steps, first.num_envs
    steps_per_update = T * B
    num_updates = math.ceil(first.total_steps / steps_per_update)
    stages = [plan(c.method, c.total_steps, c.stage_split, epochs=c.epochs, num_minibatches=c.num_minibatches,
                   steps_per_rollout=steps_per_update) for c in cfgs]
    for run, c, again in zip(runs, cfgs, resuming):
        run.start(asdict(c), resume=again)
    torch.set_num_threads(first.torch_threads)

    models, generators = [], []
    for c in cfgs:  # as ppo.train: the model from the seed, then the rest of the stream drives the run
        torch.manual_seed(c.seed)
        models.append(build_run_model(c))
        generators.append(torch.Generator().manual_seed(0))
        generators[-1].set_state(torch.get_rng_state())
    rngs = [np.random.default_rng(c.seed) for c in cfgs]
    model = StackedModel(models)
    lrs = torch.tensor([c.lr for c in cfgs], dtype=torch.float64)
    optimizer = StackedAdam(model.named_stacked(), lrs, eps=first.adam_eps)
    counters = _counters(first)
    if any(resuming):
        for k, run in enumerate(runs):
            tensors, _ = checkpoint.load_checkpoint(run.checkpoints / "last.pt")
            model.load_draw(k, tensors["model"])
            optimizer.load_draw(k, tensors["optimizer"])
            generators[k].set_state(tensors["torch_rng"])
            rngs[k].bit_generator.state = tensors["rng"]
            restored = dict(tensors["counters"])  # the same in every draw (lockstep) but for the early stop's
            restored.pop("early_stop", None)  # memory, unused here (no early stop in a population) ...
            restored.pop("recent_lengths", None)  # ... or, in older resume points, its episodes
            if k and restored["step"] != counters["step"]:
                raise ValueError(f"the runs of a population resume from one step; {run.path} is at step "
                                 f"{restored['step']}, {runs[0].path} at {counters['step']}")
            counters = restored
    env_seeds = [c.seed if not any(resuming) else c.seed * 1_000_003 + counters["step"] for c in cfgs]
    draws = _Draws(cfgs, generators, rngs, env_seeds)
    collector = _Collector(draws, model)
    resume_every = max(1, num_updates // 10)
    keep = counters["step"] if any(resuming) else None
    metrics_logs = [run.log("metrics.csv", METRIC_FIELDS, keep_until_step=keep) for run in runs]
    eval_logs = [run.log("eval.csv", EVAL_FIELDS, keep_until_step=keep) for run in runs]
    start_time = time.time() - counters["wall_time"]
    bar = tqdm(total=num_updates * steps_per_update, initial=counters["step"], disable=not first.progress,
               desc=f"{first.task}-{first.method} x{K}", unit="step")

    def run_eval(step: int) -> list[dict[str, float]]:
        results = evaluate_population(model, first.task, first.env_kwargs(validation=True), first.eval_episodes,
                                      lighthouse_goals=first.lighthouse_test_goals,
                                      samples_seeds=[sampling_seed(c.eval_sampling, c.seed) for c in cfgs])
        for log, result in zip(eval_logs, results):
            log.write({"step": step, "wall_time": round(time.time() - start_time, 2), **result})
        return results

    def lr_at(step: int) -> torch.Tensor:
        return lrs * (1.0 - step / first.total_steps) if first.lr_schedule == "linear" else lrs

    flushing = flushes_subnormals()
    torch.set_flush_denormal(True)  # as ppo.train: subnormal floats are slow
    try:
        last_eval: list[dict[str, float]] = [{} for _ in range(K)]
        while counters["update"] < num_updates:
            step = counters["step"]
            where = [stage_index(s, step) for s in stages]
            plans = [s[i] for s, (i, _) in zip(stages, where)]
            taken = [t for _, t in where]
            lr = lr_at(step)
            optimizer.set_lr(lr)
            forcing = np.array([[p.at(tk + t * B).teacher_forcing for p, tk in zip(plans, taken)] for t in range(T)])
            rollout = collector.collect(T, forcing)
            step += steps_per_update
            now = [p.at(tk) for p, tk in zip(plans, taken)]
            clip = torch.tensor([stage_clip(c, p, tk + steps_per_update) for c, p, tk in zip(cfgs, plans, taken)])
            advantages = gae(rollout.rewards, rollout.values, rollout.dones, rollout.next_value,
                             first.gamma, first.gae_lambda)
            stats = population_update(model, optimizer, rollout, advantages, now, generators,
                                      epochs=first.epochs, num_minibatches=first.num_minibatches, clip=clip,
                                      alpha=torch.tensor([c.alpha for c in cfgs]), cfg=first)
            counters["update"] += 1
            counters["step"] = step
            wall = round(time.time() - start_time, 2)
            for k, log in enumerate(metrics_logs):
                lengths = rollout.finished_lengths[k]
                log.write(metrics_row(step, wall, now[k], rollout.finished_returns[k], lengths, float(clip[k]),
                                      float(lr[k]), {name: float(value[k]) for name, value in stats.items()}))
            finished = counters["update"] == num_updates
            eval_due, ckpt_due = advance_schedules(counters, step, first)
            if not finished:
                if eval_due:
                    last_eval = run_eval(step)
                if eval_due or counters["update"] % resume_every == 0:
                    counters["wall_time"] = time.time() - start_time
                    for k, (run, c) in enumerate(zip(runs, cfgs)):
                        _save_resume_point(run, model, optimizer, draws, k, c, float(lr[k]),
                                           {**counters, "early_stop": near_optimal_state(EARLY_STOP_WINDOW * c.max_steps)},
                                           last_eval[k])
                if ckpt_due:
                    for k, (run, c) in enumerate(zip(runs, cfgs)):
                        save_checkpoint(run.checkpoints / f"step{step}.pt", model.draw_state_dict(k), c,
                                        {"step": step, **last_eval[k]})
            bar.update(steps_per_update)
        finals = run_eval(counters["step"])
    finally:
        torch.set_flush_denormal(flushing)
        bar.close()
        for log in (*metrics_logs, *eval_logs):
            log.close()
    wall = time.time() - start_time
    summaries = []
    for k, (run, c) in enumerate(zip(runs, cfgs)):
        summary = {"name": c.name, "task": c.task, "method": c.method, "seed": c.seed, "steps": counters["step"],
                   "stopped_early": False, "wall_time": round(wall, 2),
                   "steps_per_second": round(counters["step"] / wall, 1), "population": K, **finals[k]}
        save_checkpoint(run.checkpoints / "final.pt", model.draw_state_dict(k), c, summary)
        run.write_json(run.SUMMARY, summary)
        summaries.append(summary)
    return summaries
