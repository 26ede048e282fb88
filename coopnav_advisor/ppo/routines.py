"""The paper's training routines (appendix A.7, Table A.2) as schedules over one loss composition.

A routine is a pipeline of one or two stages (``plan``). A stage says which loss the agent's own
rollouts get, with which probability the teacher's action is executed instead of the student's
(teacher forcing), and, for the demonstration routines, how many updates on batches of expert
demonstrations (``coopnav_advisor.grid.demos``) follow each rollout's update:

=====================  ==============================================  ==========================
method                 loss (on-policy; + per rollout off-policy)      teacher forcing
=====================  ==============================================  ==========================
ppo                    rl                                              0
bc                     il (student acts: on-policy BC)                 0
dagger                 il                                              1 -> 0 linearly over the
                                                                       first ``stage_split``, then 0
bc_tf1                 il                                              1
bc_ppo                 static: il + rl                                 0
bc_then_ppo            il, then rl after ``stage_split``               0
dagger_then_ppo        il (DAgger), then rl after ``stage_split``      1 -> 0 over stage 1, then 0
bc_tf1_then_ppo        il, then rl after ``stage_split``               1 in stage 1, then 0
bc_demo                none; demo il x (minibatches * epochs)          - (no rollouts)
bc_demo_ppo            rl (epochs / 2); demo il x (minibatches *       0
                       epochs / 2)
gail                   warm-up: discriminator only (100 epochs, the    0
                       first 10 rollouts); then rl on the
                       discriminator's reward + discriminator (5)
advisor                advisor                                         0
dagger_then_advisor    il (DAgger), then advisor                       1 -> 0 over stage 1, then 0
bc_tf1_then_advisor    il, then advisor                                1 in stage 1, then 0
advisor_demo_ppo       rl (epochs / 2); demo advisor x (minibatches    0
                       * epochs / 2)
=====================  ==============================================  ==========================

On-policy per-sample losses (``compose_policy_loss``), all from ``coopnav_advisor.losses``:

- ``il``  = CE(main, teacher action);
- ``rl``  = PPO clipped surrogate - ent_coef * entropy(main);
- ``static`` = il + rl, the released code's plain sum (``static_weight`` = w instead gives the
  convex mix w * il + (1 - w) * rl, the appendix's reading);
- ``advisor``: w = advisor_weight(CE(aux, teacher), alpha); main = mix_losses(il, rl, w).

Off-policy losses on demonstration batches (``compose_demo_loss``; no RL term, no critic):

- ``il`` = CE(main, expert action) (BC^demo, the released ``*OffPolicyExpertCELoss``);
- ``advisor`` = CE(aux, expert) + w * CE(main, expert), w = advisor_weight(CE(aux, expert), alpha)
  (eq. 10 of A.7.1, plus the auxiliary head's imitation, as the released
  ``*OffPolicyAdvisorLoss``).

Update counts are the released code's (``offpolicy_demo_defaults``, with its 4 epochs x 2
minibatches): a routine with both PPO and demonstrations runs ``epochs // 2`` PPO epochs and
``num_minibatches * (epochs // 2)`` demonstration updates per rollout; ``bc_demo`` runs
``num_minibatches * epochs`` demonstration updates per rollout and collects no rollouts (the
released code steps its envs only as a clock). GAIL (``coopnav_advisor.ppo.gail``) first trains
only its discriminator, 100 epochs per rollout for 10 rollouts (at most a tenth of the run), then
runs ``epochs`` PPO epochs on the discriminator's normalised reward with 5 discriminator epochs
over the same minibatches, its clip not decayed (the released ``GAILPPO``).

A two-stage routine spends ``stage_split`` of the steps in its first stage. Teacher forcing and
the PPO clip decay within each stage, as in the released code.

The auxiliary head is trained with pure imitation, CE(aux, teacher), in every ``advisor`` stage
and in the imitation stage of ``dagger_then_advisor`` and ``bc_tf1_then_advisor`` (the released
``AdvisorImitationStage``: main and auxiliary CE), so that it is ready when ADVISOR starts; in
``advisor_demo_ppo`` it learns on the demonstrations only. The critic is trained (value loss)
whenever the on-policy loss has an RL term.

Where the demonstration routines differ from the released code (``minigrid_and_pd_experiments/``
``pure_offpolicy.py``, ``ppo_with_offpolicy.py``, ``ppo_with_offpolicy_advisor.py``, ``gail.py``):

- ``bc_demo`` collects no rollouts; the released code collects them (the student acting) only to
  count steps, and never learns from them.
- Demonstration batches: each pass deals the trajectories in a uniformly shuffled order. The
  released MiniGrid iterator cycles each stream through 8 index ranges of the dataset (it sorts
  trajectories by ``len`` of their 4-tuple, which is 4 for all), each shuffled; PoisonedDoors'
  draws fresh random doors from numpy's unseeded global generator at each pass, where here one
  seeded dataset is reshuffled.
- An odd ``epochs`` gives ``max(1, epochs // 2)`` PPO epochs next to demonstrations (the released
  code asserts an even count); GAIL's warm-up is capped at a tenth of a budget shorter than 100
  rollouts (the released code asserts it).
- 2D-Lighthouse has no demonstration routines in the released code; they run there as on the
  other tasks (GAIL with PoisonedDoors' discriminator design).
"""

from __future__ import annotations

from dataclasses import dataclass

import torch

from coopnav_advisor.losses import advisor_weight, cross_entropy, mix_losses

__all__ = ["METHODS", "DEMO_METHODS", "LOSS_KINDS", "DEMO_LOSS_KINDS", "Stage", "StagePlan", "plan", "stage_index",
           "stage_at", "compose_policy_loss", "compose_demo_loss", "ppo_surrogate", "value_loss",
           "GAIL_WARMUP_ROLLOUTS", "GAIL_WARMUP_EPOCHS", "GAIL_DISCRIMINATOR_EPOCHS"]

METHODS = (
    "ppo",
    "bc",
    "dagger",
    "bc_tf1",
    "bc_ppo",
    "bc_then_ppo",
    "dagger_then_ppo",
    "bc_tf1_then_ppo",
    "bc_demo",
    "bc_demo_ppo",
    "gail",
    "advisor",
    "dagger_then_advisor",
    "bc_tf1_then_advisor",
    "advisor_demo_ppo",
)
#: The routines that learn from demonstrations (and need a dataset, ``coopnav_advisor.grid.demos``).
DEMO_METHODS = ("bc_demo", "bc_demo_ppo", "gail", "advisor_demo_ppo")
LOSS_KINDS = ("rl", "il", "static", "advisor")
DEMO_LOSS_KINDS = ("il", "advisor")
#: GAIL's schedule in the released code (its defaults "from ikostrikov"): the discriminator's
#: warm-up lasts 10 rollouts of 100 epochs each, then 5 discriminator epochs per rollout.
GAIL_WARMUP_ROLLOUTS, GAIL_WARMUP_EPOCHS, GAIL_DISCRIMINATOR_EPOCHS = 10, 100, 5


@dataclass(frozen=True)
class Stage:
    """What a routine does at one point of training."""

    loss: str  # one of LOSS_KINDS, or "none" (no on-policy update)
    teacher_forcing: float  # probability of executing the teacher's action
    train_aux: bool  # whether the auxiliary head gets its imitation loss
    uses_rl: bool  # whether the critic is trained
    label: str = ""  # the stage's name in metrics.csv (the loss, plus any off-policy part)


@dataclass(frozen=True)
class StagePlan:
    """One stage of a routine's pipeline: its losses, its length and its teacher forcing.

    Teacher forcing decays linearly from ``tf_start`` to ``tf_end`` over the stage's steps, and the
    PPO clip decays over the stage too (the released code restarts both in every stage) unless
    ``clip_decay`` is False.

    ``loss`` is what each rollout's on-policy update minimises ("none": no on-policy update),
    over ``epochs`` epochs (None: the run's). After it come ``demo_updates`` updates with the
    off-policy ``demo_loss`` on demonstration batches. ``reward`` = "discriminator" (GAIL) replaces
    the env's reward by the discriminator's, which is trained for ``discriminator_epochs`` epochs
    over each rollout's minibatches.
    """

    loss: str
    steps: int
    tf_start: float = 0.0
    tf_end: float = 0.0
    train_aux: bool = False
    epochs: int | None = None
    demo_loss: str | None = None
    demo_updates: int = 0
    reward: str = "env"
    discriminator_epochs: int = 0
    clip_decay: bool = True

    def __post_init__(self) -> None:
        if self.loss not in (*LOSS_KINDS, "none"):
            raise ValueError(f"loss must be one of {', '.join(LOSS_KINDS)}, none; got {self.loss!r}")
        if self.demo_loss not in (None, *DEMO_LOSS_KINDS):
            raise ValueError(f"demo_loss must be None or one of {', '.join(DEMO_LOSS_KINDS)}, got {self.demo_loss!r}")
        if (self.demo_loss is None) != (self.demo_updates == 0):
            raise ValueError("demo_loss and demo_updates > 0 go together")
        if self.reward not in ("env", "discriminator"):
            raise ValueError(f"reward must be 'env' or 'discriminator', got {self.reward!r}")

    @property
    def uses_rl(self) -> bool:
        return self.loss not in ("il", "none")

    @property
    def collects(self) -> bool:
        """Whether the stage collects rollouts (an on-policy update or a discriminator needs them)."""
        return self.loss != "none" or self.discriminator_epochs > 0

    @property
    def label(self) -> str:
        if self.reward == "discriminator":
            return "gail" if self.loss != "none" else "discriminator"
        on = [] if self.loss == "none" else [self.loss]
        return "+".join(on + ([f"demo_{self.demo_loss}"] if self.demo_loss else []))

    def at(self, steps_in_stage: float) -> Stage:
        """The stage's behaviour after ``steps_in_stage`` of its steps."""
        done = min(max(steps_in_stage / self.steps, 0.0), 1.0) if self.steps > 0 else 1.0
        tf = self.tf_start + (self.tf_end - self.tf_start) * done
        return Stage(self.loss, tf, self.train_aux, self.uses_rl, self.label)


def check_method(method: str) -> str:
    if method not in METHODS:
        raise ValueError(f"unknown method {method!r}; allowed: {', '.join(METHODS)}")
    return method


def plan(method: str, total_steps: int, stage_split: float = 0.5, *, epochs: int = 4, num_minibatches: int = 2,
         steps_per_rollout: int = 2000) -> list[StagePlan]:
    """The pipeline of ``method`` over ``total_steps``: one or two ``StagePlan``s.

    The first of two stages lasts ``int(total_steps * stage_split)`` steps, the released code's
    rounding (its ``TF_RATIO``). ``epochs`` and ``num_minibatches`` (the run's PPO settings) fix the
    demonstration routines' update counts; ``steps_per_rollout`` fixes GAIL's warm-up (10 rollouts,
    at most a tenth of the run: the released code asserts that bound, here it caps small budgets).
    """
    check_method(method)
    if not 0.0 < stage_split < 1.0:
        raise ValueError(f"stage_split must be in (0, 1), got {stage_split}")
    first = int(total_steps * stage_split)
    rest = total_steps - first
    half = max(1, epochs // 2)  # the released code: update_repeats // 2 when PPO shares the rollout with demos
    warmup = max(1, min(GAIL_WARMUP_ROLLOUTS * steps_per_rollout, total_steps // 10))
    one = {
        "ppo": [StagePlan("rl", total_steps)],
        "bc": [StagePlan("il", total_steps)],
        "bc_tf1": [StagePlan("il", total_steps, 1.0, 1.0)],
        "bc_ppo": [StagePlan("static", total_steps)],
        "advisor": [StagePlan("advisor", total_steps, train_aux=True)],
        "bc_demo": [StagePlan("none", total_steps, epochs=0, demo_loss="il", demo_updates=num_minibatches * epochs)],
        "bc_demo_ppo": [StagePlan("rl", total_steps, epochs=half, demo_loss="il", demo_updates=num_minibatches * half)],
        "advisor_demo_ppo": [StagePlan("rl", total_steps, epochs=half, demo_loss="advisor",
                                       demo_updates=num_minibatches * half)],
    }
    two = {
        "dagger": [StagePlan("il", first, 1.0, 0.0), StagePlan("il", rest)],
        "bc_then_ppo": [StagePlan("il", first), StagePlan("rl", rest)],
        "dagger_then_ppo": [StagePlan("il", first, 1.0, 0.0), StagePlan("rl", rest)],
        "bc_tf1_then_ppo": [StagePlan("il", first, 1.0, 1.0), StagePlan("rl", rest)],
        "dagger_then_advisor": [StagePlan("il", first, 1.0, 0.0, train_aux=True),
                                StagePlan("advisor", rest, train_aux=True)],
        "bc_tf1_then_advisor": [StagePlan("il", first, 1.0, 1.0, train_aux=True),
                                StagePlan("advisor", rest, train_aux=True)],
        "gail": [StagePlan("none", warmup, epochs=0, reward="discriminator", discriminator_epochs=GAIL_WARMUP_EPOCHS),
                 StagePlan("rl", total_steps - warmup, reward="discriminator",
                           discriminator_epochs=GAIL_DISCRIMINATOR_EPOCHS, clip_decay=False)],
    }
    return one.get(method) or two[method]


def stage_index(stages: list[StagePlan], step: int) -> tuple[int, int]:
    """(index of the stage that ``step`` falls in, steps already taken in it)."""
    start = 0
    for k, stage in enumerate(stages):
        if step < start + stage.steps or k == len(stages) - 1:
            return k, step - start
        start += stage.steps
    raise AssertionError("unreachable")


def stage_at(method: str, progress: float, stage_split: float = 0.5) -> Stage:
    """The stage of ``method`` at ``progress`` (fraction of training done, in [0, 1])."""
    total = 1_000_000
    stages = plan(method, total, stage_split)
    k, taken = stage_index(stages, int(round(progress * total)))
    return stages[k].at(taken)


def ppo_surrogate(
    logits: torch.Tensor, actions: torch.Tensor, old_log_probs: torch.Tensor, advantages: torch.Tensor, clip: float
) -> torch.Tensor:
    """Per-sample PPO clipped surrogate loss ``-min(r A, clip(r, 1 - eps, 1 + eps) A)``."""
    log_probs = torch.log_softmax(logits, dim=-1).gather(-1, actions.unsqueeze(-1)).squeeze(-1)
    ratio = torch.exp(log_probs - old_log_probs)
    return -torch.min(ratio * advantages, ratio.clamp(1.0 - clip, 1.0 + clip) * advantages)


def entropy(logits: torch.Tensor) -> torch.Tensor:
    """Per-sample entropy of the categorical policy given by ``logits``."""
    log_p = torch.log_softmax(logits, dim=-1)
    return -(log_p.exp() * log_p).sum(-1)


def compose_policy_loss(
    kind: str,
    logits: torch.Tensor,
    aux_logits: torch.Tensor,
    teacher_actions: torch.Tensor,
    actions: torch.Tensor,
    old_log_probs: torch.Tensor,
    advantages: torch.Tensor,
    *,
    clip: float,
    ent_coef: float,
    alpha: float,
    static_weight: float | None = None,
    train_aux: bool = False,
) -> tuple[torch.Tensor, dict[str, torch.Tensor]]:
    """Scalar actor loss (main head + auxiliary head) of one minibatch, and per-sample parts.

    The samples lie along the last dim of ``teacher_actions`` (and of ``actions``, ...; ``logits``
    one dim more). Leading dims, if any, are independent draws of a population
    (``coopnav_advisor.ppo.population``): the loss is the sum over them of each draw's own mean,
    and ``clip`` and ``alpha`` may be tensors with one value per draw (shape (K, 1)).

    Returns ``(loss, parts)`` with ``parts`` holding the per-sample ``main``, ``aux``, ``il``,
    ``weight`` (imitation weight per sample) and ``entropy`` tensors, for logging and tests.
    """
    if kind not in LOSS_KINDS:
        raise ValueError(f"unknown loss kind {kind!r}; allowed: {', '.join(LOSS_KINDS)}")
    il = cross_entropy(logits, teacher_actions)
    ent = entropy(logits)
    aux = cross_entropy(aux_logits, teacher_actions)
    if kind == "il":
        main, weight = il, torch.ones_like(il)
    else:
        rl = ppo_surrogate(logits, actions, old_log_probs, advantages, clip) - ent_coef * ent
        if kind == "rl":
            main, weight = rl, torch.zeros_like(rl)
        elif kind == "static" and static_weight is None:  # the released code: the plain sum
            main, weight = il + rl, torch.ones_like(il)
        elif kind == "static":
            main, weight = mix_losses(il, rl, static_weight), torch.full_like(il, static_weight)
        else:  # advisor
            weight = advisor_weight(aux, alpha)
            main = mix_losses(il, rl, weight)
    per_draw = main.mean(-1) + (aux.mean(-1) if train_aux else 0.0)
    return per_draw.sum(), {"main": main, "aux": aux, "il": il, "weight": weight, "entropy": ent}


def compose_demo_loss(
    kind: str, logits: torch.Tensor, aux_logits: torch.Tensor, expert_actions: torch.Tensor, *, alpha: float,
) -> tuple[torch.Tensor, dict[str, torch.Tensor]]:
    """Scalar loss of one batch of demonstration steps, and per-sample parts (off-policy: no RL term).

    ``il``: CE(main, expert). ``advisor``: CE(aux, expert) + w * CE(main, expert) with
    w = advisor_weight(CE(aux, expert), alpha), detached (A.7.1 eq. 10, the released
    ``AdvisorWeightedStage`` with no RL loss). ``parts`` holds per-sample ``main``, ``aux``, ``il``
    and ``weight``.
    """
    if kind not in DEMO_LOSS_KINDS:
        raise ValueError(f"unknown demonstration loss {kind!r}; allowed: {', '.join(DEMO_LOSS_KINDS)}")
    il = cross_entropy(logits, expert_actions)
    aux = cross_entropy(aux_logits, expert_actions)
    if kind == "il":
        weight = torch.ones_like(il)
        main, loss = il, il.mean()
    else:
        weight = advisor_weight(aux, alpha)
        main = weight * il
        loss = main.mean() + aux.mean()
    return loss, {"main": main, "aux": aux, "il": il, "weight": weight}


def value_loss(values: torch.Tensor, old_values: torch.Tensor, returns: torch.Tensor, clip: float | None) -> torch.Tensor:
    """Per-sample critic loss ``0.5 (V - R)^2``; with ``clip``, AllenAct's clipped form
    ``0.5 max((V - R)^2, (V_old + clamp(V - V_old, -clip, clip) - R)^2)``."""
    loss = (values - returns).pow(2)
    if clip is not None:
        clipped = old_values + (values - old_values).clamp(-clip, clip)
        loss = torch.max(loss, (clipped - returns).pow(2))
    return 0.5 * loss
