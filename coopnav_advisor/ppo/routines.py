"""The paper's training routines (appendix A.7, Table A.2) as schedules over one loss composition.

A routine says, at each point of training (``progress`` in [0, 1)), which loss to use and with
which probability the teacher's action is executed instead of the student's (teacher forcing):

=====================  ==========================================  ==========================
method                 loss                                        teacher forcing
=====================  ==========================================  ==========================
ppo                    rl                                          0
bc                     il (student acts: on-policy BC)             0
bc_tf1                 il                                          1
dagger                 il                                          1 -> 0 linearly over the
                                                                   first ``stage_split``, then 0
bc_ppo                 static: il + rl                             0
bc_then_ppo            il, then rl after ``stage_split``           0
dagger_then_ppo        il (DAgger), then rl after ``stage_split``  1 -> 0 over stage 1, then 0
advisor                advisor                                     0
dagger_then_advisor    il (DAgger), then advisor                   1 -> 0 over stage 1, then 0
=====================  ==========================================  ==========================

Per-sample losses (``compose_policy_loss``), all from ``coopnav_advisor.losses``:

- ``il``  = CE(main, teacher action);
- ``rl``  = PPO clipped surrogate - ent_coef * entropy(main);
- ``static`` = il + rl, the released code's plain sum (``static_weight`` = w instead gives the
  convex mix w * il + (1 - w) * rl, the appendix's reading);
- ``advisor``: w = advisor_weight(CE(aux, teacher), alpha); main = mix_losses(il, rl, w).

A routine is a pipeline of one or two stages (``plan``); a two-stage routine spends
``stage_split`` of the steps in its first stage. Teacher forcing and the PPO clip decay within
each stage, as in the released code.

The auxiliary head is trained with pure imitation, CE(aux, teacher), in every ``advisor`` stage
and in the DAgger stage of ``dagger_then_advisor`` (so that it is ready when ADVISOR starts).
The critic is trained (value loss) whenever the stage has an RL term.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch

from coopnav_advisor.losses import advisor_weight, cross_entropy, mix_losses

__all__ = ["METHODS", "LOSS_KINDS", "Stage", "StagePlan", "plan", "stage_index", "stage_at", "compose_policy_loss",
           "ppo_surrogate", "value_loss"]

METHODS = (
    "ppo",
    "bc",
    "dagger",
    "bc_tf1",
    "bc_ppo",
    "bc_then_ppo",
    "dagger_then_ppo",
    "advisor",
    "dagger_then_advisor",
)
LOSS_KINDS = ("rl", "il", "static", "advisor")


@dataclass(frozen=True)
class Stage:
    """What a routine does at one point of training."""

    loss: str  # one of LOSS_KINDS
    teacher_forcing: float  # probability of executing the teacher's action
    train_aux: bool  # whether the auxiliary head gets its imitation loss
    uses_rl: bool  # whether the critic is trained


@dataclass(frozen=True)
class StagePlan:
    """One stage of a routine's pipeline: its loss, its length and its teacher forcing.

    Teacher forcing decays linearly from ``tf_start`` to ``tf_end`` over the stage's steps, and the
    PPO clip decays over the stage too (the released code restarts both in every stage).
    """

    loss: str
    steps: int
    tf_start: float = 0.0
    tf_end: float = 0.0
    train_aux: bool = False

    @property
    def uses_rl(self) -> bool:
        return self.loss != "il"

    def at(self, steps_in_stage: float) -> Stage:
        """The stage's behaviour after ``steps_in_stage`` of its steps."""
        done = min(max(steps_in_stage / self.steps, 0.0), 1.0)
        tf = self.tf_start + (self.tf_end - self.tf_start) * done
        return Stage(self.loss, tf, self.train_aux, self.uses_rl)


def check_method(method: str) -> str:
    if method not in METHODS:
        raise ValueError(f"unknown method {method!r}; allowed: {', '.join(METHODS)}")
    return method


def plan(method: str, total_steps: int, stage_split: float = 0.5) -> list[StagePlan]:
    """The pipeline of ``method`` over ``total_steps``: one or two ``StagePlan``s.

    The first of two stages lasts ``int(total_steps * stage_split)`` steps, the released code's
    rounding (its ``TF_RATIO``).
    """
    check_method(method)
    if not 0.0 < stage_split < 1.0:
        raise ValueError(f"stage_split must be in (0, 1), got {stage_split}")
    first = int(total_steps * stage_split)
    rest = total_steps - first
    one = {
        "ppo": [StagePlan("rl", total_steps)],
        "bc": [StagePlan("il", total_steps)],
        "bc_tf1": [StagePlan("il", total_steps, 1.0, 1.0)],
        "bc_ppo": [StagePlan("static", total_steps)],
        "advisor": [StagePlan("advisor", total_steps, train_aux=True)],
    }
    two = {
        "dagger": [StagePlan("il", first, 1.0, 0.0), StagePlan("il", rest)],
        "bc_then_ppo": [StagePlan("il", first), StagePlan("rl", rest)],
        "dagger_then_ppo": [StagePlan("il", first, 1.0, 0.0), StagePlan("rl", rest)],
        "dagger_then_advisor": [StagePlan("il", first, 1.0, 0.0, train_aux=True),
                                StagePlan("advisor", rest, train_aux=True)],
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
    loss = main.mean() + (aux.mean() if train_aux else 0.0)
    return loss, {"main": main, "aux": aux, "il": il, "weight": weight, "entropy": ent}


def value_loss(values: torch.Tensor, old_values: torch.Tensor, returns: torch.Tensor, clip: float | None) -> torch.Tensor:
    """Per-sample critic loss ``0.5 (V - R)^2``; with ``clip``, AllenAct's clipped form
    ``0.5 max((V - R)^2, (V_old + clamp(V - V_old, -clip, clip) - R)^2)``."""
    loss = (values - returns).pow(2)
    if clip is not None:
        clipped = old_values + (values - old_values).clamp(-clip, clip)
        loss = torch.max(loss, (clipped - returns).pow(2))
    return 0.5 * loss
