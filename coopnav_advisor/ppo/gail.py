"""GAIL on the grid tasks, as the paper's released code (allenai/advisor: ``gail_models.py``,
``advisor_losses.py``: ``GAILDiscriminatorLoss``, ``GAILPPO``; ``minigrid_and_pd_experiments/gail.py``).

Discriminator (``Discriminator``): a recurrent classifier of (observation, action) sequences,
expert (label 1) against agent (label 0). Each step's observation embedding and action embedding
feed a GRU(256) whose state is zeroed at episode starts and starts each batch from a learned
vector (zeros at first; orthogonal GRU weights, zero biases, as AllenAct's ``RNNStateEncoder``);
an MLP 256 -> 128 -> tanh -> 128 -> tanh -> 1 gives the logit. Embeddings as released:
MiniGrid cells 8 per channel (7 x 7 x 24) and actions 64; PoisonedDoors observation and action
128 each. (2D-Lighthouse has no GAIL in the released code; it gets PoisonedDoors' design.)

Discriminator loss, per minibatch: BCE(D(expert batch), 1) + BCE(D(agent minibatch), 0) +
10 x gradient penalty. The penalty (``gradient_penalty``) mixes the GRU outputs of the two
batches, ``a * expert + (1 - a) * agent`` with one ``a ~ U(0, 1)`` per step and sequence, and
penalises ``(||dD/dmix|| - 1)^2``. As released, the norm is taken over dim 1 of the (T, N, 256)
gradient, the batch's N sequences (ikostrikov's flat (N, D) layout, where dim 1 is the
features, carried over to sequences), and no gradient flows through the GRU into the penalty.

Reward (``gail_rewards``): the discriminator's logit for the agent's own (observation, action),
divided by ``sqrt(var) + 1e-8`` where ``var`` is a running variance of the returns computed from
these rewards (``RunningMeanStd``, stable-baselines3's, updated after every minibatch with that
minibatch's returns, including the released code's unset last row of zeros). The env's reward
is never used for learning (it is still logged).

Update (``gail_update``), per rollout: the stage's discriminator epochs and PPO epochs run over
the same minibatches (fixed env groups in random order); where both run, one optimiser step
takes the sum of both losses (the discriminator is part of the released model: one Adam, one
gradient-norm clip). The PPO part recomputes each minibatch's rewards with the current
discriminator (where the discriminator also trains, they are the logits its loss computed for
that minibatch, at the same parameters), and its GAE, over the minibatch's first T - 1 steps
bootstrapped from the stored value of step T (the released code's reduced horizon), normalises
the advantages per minibatch, and uses the stage's clip, not decayed. Warm-up (A.7.1's "critical" pretraining): the first stage
trains the discriminator alone, 100 epochs per rollout (``routines.plan``).
"""

from __future__ import annotations

import math

import numpy as np
import torch
import torch.nn.functional as F
from torch import nn

from coopnav_advisor.ppo.demos import DemoBatch, DemoStreams
from coopnav_advisor.ppo.minigrid_model import cell_gate_inputs
from coopnav_advisor.ppo.models import init_lstm
from coopnav_advisor.ppo.recurrence import masked_gru as recurrent_gru
from coopnav_advisor.ppo.rollout import Rollout, gae
from coopnav_advisor.ppo.routines import StagePlan, compose_policy_loss, value_loss
from coopnav_advisor.ppo.update import UpdateSettings, minibatch_groups, normalise

__all__ = ["Discriminator", "RunningMeanStd", "masked_gru", "gradient_penalty", "discriminator_loss", "gail_rewards",
           "gail_update", "load_released_discriminator", "PENALTY_COEF"]

PENALTY_COEF = 10.0  # the released GAILDiscriminatorLoss's gradient_penalty_coeff


class RunningMeanStd:
    """Running mean and variance of a stream of numbers (stable-baselines3's ``RunningMeanStd``:
    Chan et al.'s parallel update, starting at mean 0, variance 1 with weight ``1e-4``)."""

    def __init__(self, epsilon: float = 1e-4) -> None:
        self.mean, self.var, self.count = 0.0, 1.0, epsilon

    def update(self, x: np.ndarray) -> None:
        x = np.asarray(x, dtype=np.float64).reshape(-1)
        batch_mean, batch_var, n = float(x.mean()), float(x.var()), x.size
        delta, total = batch_mean - self.mean, self.count + n
        m2 = self.var * self.count + batch_var * n + delta**2 * self.count * n / total
        self.mean, self.var, self.count = self.mean + delta * n / total, m2 / total, total

    def state(self) -> list[float]:
        return [self.mean, self.var, self.count]

    def load(self, state) -> None:
        self.mean, self.var, self.count = (float(v) for v in state)


class Discriminator(nn.Module):
    """D(observations, actions, starts) -> logits (T, B); see the module docstring."""

    def __init__(self, task: str, obs_size: int, num_actions: int, rnn_size: int = 256, hidden: int = 128) -> None:
        super().__init__()
        from coopnav_advisor.grid import CROSSING_TASKS

        if task in CROSSING_TASKS:
            from coopnav_advisor.grid.crossing import OBS_VOCAB, VIEW

            self.cells = True
            self.obs_embed = nn.Embedding(sum(OBS_VOCAB), 8)  # the three channels' tables as one, offset rows
            self.register_buffer("offsets", torch.tensor([0, OBS_VOCAB[0], OBS_VOCAB[0] + OBS_VOCAB[1]]),
                                 persistent=False)
            obs_dim, action_dim = VIEW * VIEW * 3 * 8, 64
        else:
            self.cells = False
            self.obs_embed = nn.Embedding(obs_size, 128)
            obs_dim, action_dim = 128, 128
        self.action_embed = nn.Embedding(num_actions, action_dim)
        self.rnn = nn.GRUCell(obs_dim + action_dim, rnn_size)  # holds the GRU's parameters; see ``encode``
        init_lstm(self.rnn.weight_ih, self.rnn.weight_hh, self.rnn.bias_ih, self.rnn.bias_hh)  # AllenAct's RNN init
        self.start_state = nn.Parameter(torch.zeros(rnn_size))
        self.classifier = nn.Sequential(nn.Linear(rnn_size, hidden), nn.Tanh(), nn.Linear(hidden, hidden), nn.Tanh(),
                                        nn.Linear(hidden, 1))

    def embed(self, obs: torch.Tensor, actions: torch.Tensor) -> torch.Tensor:
        """The GRU's input (T, B, obs_dim + action_dim): each step's observation and action embeddings."""
        o = self.obs_embed(obs + self.offsets).flatten(-4) if self.cells else self.obs_embed(obs)
        return torch.cat([o, self.action_embed(actions)], dim=-1)

    def gate_inputs(self, obs: torch.Tensor, actions: torch.Tensor) -> torch.Tensor:
        """``W_ih x + b_ih`` (T, B, 3 rnn_size) for the inputs x of ``embed``."""
        # W_ih [e_o; e_a] = W_o e_o + W_a e_a. The actions are few (a small table, a row per step);
        # so are PoisonedDoors' 4 observations, and a crossing view's distinct cell contents
        # (``cell_gate_inputs``): no (T B x 1240) @ (1240 x 3H) product over the steps
        cell = self.rnn
        obs_dim = cell.weight_ih.shape[1] - self.action_embed.embedding_dim
        w_obs, w_action = cell.weight_ih.split([obs_dim, self.action_embed.embedding_dim], 1)
        by_action = torch.addmm(cell.bias_ih, self.action_embed.weight, w_action.t())
        if self.cells:
            lead = obs.shape[:-3]
            by_obs = cell_gate_inputs(obs.reshape(-1, *obs.shape[-3:]), self.obs_embed, self.offsets, w_obs, None)
            return by_obs.view(*lead, -1) + by_action[actions]
        by_obs = self.obs_embed.weight @ w_obs.t()
        return by_obs[obs] + by_action[actions]

    def encode(self, obs: torch.Tensor, actions: torch.Tensor, starts: torch.Tensor) -> torch.Tensor:
        """GRU outputs (T, B, rnn_size) of a batch of sequences (obs (T, B, ...), actions and starts (T, B))."""
        gi = self.gate_inputs(obs, actions)
        keep = (~starts).to(gi.dtype).unsqueeze(-1)
        return recurrent_gru(gi, self.start_state.expand(gi.shape[1], -1), keep, self.rnn.weight_hh, self.rnn.bias_hh)

    def forward(self, obs: torch.Tensor, actions: torch.Tensor, starts: torch.Tensor) -> torch.Tensor:
        return self.classifier(self.encode(obs, actions, starts)).squeeze(-1)


def load_released_discriminator(discriminator: Discriminator, weights: dict[str, torch.Tensor]) -> Discriminator:
    """Copy a released MiniGrid discriminator's parameters (``MiniGridDiscriminatorRNN``'s names,
    without the actor-critic's ``discriminator.`` prefix) into ``discriminator``; returns it.

    The released three cell tables (object, colour, state) go to their rows of our one table, at
    ``offsets``; its GRU's ``_l0`` weights to our cell's, and its start state of shape (1, 1, H)
    to ours of (H,). The classifier has the same layout on both sides.
    """
    if not discriminator.cells:
        raise ValueError("only the MiniGrid discriminator has a released layout to load here")
    with torch.no_grad():
        for name, offset in zip(("object", "color", "state"), discriminator.offsets.tolist()):
            table = weights[f"{name}_embedding.weight"]
            discriminator.obs_embed.weight[offset:offset + len(table)] = table
        discriminator.action_embed.weight.copy_(weights["action_embedding.weight"])
        for part in ("weight_ih", "weight_hh", "bias_ih", "bias_hh"):
            getattr(discriminator.rnn, part).copy_(weights[f"state_encoder.rnn.{part}_l0"])
        discriminator.start_state.copy_(weights["start_hidden_state"].view(-1))
        discriminator.classifier.load_state_dict(
            {k.removeprefix("classifier."): v for k, v in weights.items() if k.startswith("classifier.")})
    return discriminator


def masked_gru(cell: nn.GRUCell, x: torch.Tensor, h0: torch.Tensor, keep: torch.Tensor) -> torch.Tensor:
    """Outputs (T, B, H) of the GRU with ``cell``'s parameters over ``x`` (T, B, I) from ``h0`` (B, H),
    the state multiplied by ``keep`` (T, B, 1) before each step (0 at episode starts: AllenAct's
    ``RNNStateEncoder``). ``nn.GRUCell``'s equations, with the input projection of all steps done
    as one matrix product outside the loop and the recurrence in ``recurrence.masked_gru`` (its
    backward hand-written).
    """
    gi = nn.functional.linear(x, cell.weight_ih, cell.bias_ih)
    return recurrent_gru(gi, h0, keep, cell.weight_hh, cell.bias_hh)


def gradient_penalty(discriminator: Discriminator, expert_encoded: torch.Tensor,
                     agent_encoded: torch.Tensor) -> torch.Tensor:
    """The released code's penalty ``mean((||dD/dmix||_dim1 - 1)^2)`` on the two batches' GRU
    outputs (T, N, H), with no gradient into them (see the module docstring)."""
    e, p = expert_encoded.detach(), agent_encoded.detach()
    a = torch.rand(*e.shape[:2], 1).expand_as(e)
    mix = (a * e + (1 - a) * p).requires_grad_(True)
    out = discriminator.classifier(mix)
    (grad,) = torch.autograd.grad(out, mix, torch.ones_like(out), create_graph=True)
    # The norm over dim 1 taken over the last dim of a (T, H, N) copy: the same values to float
    # rounding, where PyTorch reduces the middle dim of a (T, N, H) tensor several times slower
    # (benchmarks/gail_penalty_speed.py). A norm, not sqrt(sum of squares): its gradient at 0 is 0.
    norms = grad.transpose(1, 2).contiguous().norm(2, dim=-1)
    return (norms - 1).pow(2).mean()


def discriminator_loss(discriminator: Discriminator, expert: DemoBatch, obs: torch.Tensor, actions: torch.Tensor,
                       starts: torch.Tensor) -> tuple[torch.Tensor, dict[str, float]]:
    """BCE(D(expert), 1) + BCE(D(agent), 0) + ``PENALTY_COEF`` x gradient penalty, and its parts."""
    loss, stats, _ = _discriminator_loss_and_agent_logits(discriminator, expert, obs, actions, starts)
    return loss, stats


def _discriminator_loss_and_agent_logits(discriminator: Discriminator, expert: DemoBatch, obs: torch.Tensor,
                                         actions: torch.Tensor, starts: torch.Tensor):
    """``discriminator_loss`` and, detached, the agent's logits D(obs, actions) (T, B) it computed."""
    if expert.obs.shape != obs.shape:
        raise ValueError(f"expert batch {tuple(expert.obs.shape)} and agent minibatch {tuple(obs.shape)} must match")
    # both batches in one GRU pass, side by side (the same as two passes: each sequence is its own)
    both = discriminator.encode(torch.cat([expert.obs, obs], 1), torch.cat([expert.actions, actions], 1),
                                torch.cat([expert.starts, starts], 1))
    expert_encoded, agent_encoded = both.split(obs.shape[1], dim=1)
    expert_logits = discriminator.classifier(expert_encoded).squeeze(-1)
    agent_logits = discriminator.classifier(agent_encoded).squeeze(-1)
    bce = (F.binary_cross_entropy_with_logits(expert_logits, torch.ones_like(expert_logits))
           + F.binary_cross_entropy_with_logits(agent_logits, torch.zeros_like(agent_logits)))
    # the released code re-encodes both batches without gradient; the same values, computed once here
    penalty = gradient_penalty(discriminator, expert_encoded, agent_encoded)
    stats = {"discriminator_loss": float(bce.detach()), "gradient_penalty": float(penalty.detach())}
    return bce + PENALTY_COEF * penalty, stats, agent_logits.detach()


@torch.no_grad()
def gail_rewards(discriminator: Discriminator, obs: torch.Tensor, actions: torch.Tensor, starts: torch.Tensor,
                 returns_rms: RunningMeanStd, logits: torch.Tensor | None = None) -> torch.Tensor:
    """The agent's rewards (T, B): the discriminator's logits over the running std of the returns.

    ``logits``: those logits, if the caller has them at the discriminator's current parameters
    (the discriminator loss of the same minibatch computes them before the optimiser step)."""
    if logits is None:
        logits = discriminator(obs, actions, starts)
    return logits / (math.sqrt(returns_rms.var) + 1e-8)


def _ppo_loss(model: nn.Module, discriminator: Discriminator, rollout: Rollout, mb: torch.Tensor,
              returns_rms: RunningMeanStd, s: UpdateSettings, gamma: float, lam: float,
              agent_logits: torch.Tensor | None = None):
    obs, starts, actions = rollout.obs[:, mb], rollout.starts[:, mb], rollout.actions[:, mb]
    values = rollout.values[:, mb]
    rewards = gail_rewards(discriminator, obs, actions, starts, returns_rms, logits=agent_logits)
    # the released code's reduced horizon: steps 0..T-2, bootstrapped from the stored value of step T-1
    advantages = gae(rewards[:-1], values[:-1], rollout.dones[:-1, mb], values[-1], gamma, lam)
    returns = advantages + values[:-1]
    returns_rms.update(np.concatenate([returns.reshape(-1).numpy(), np.zeros(len(mb))]))
    if s.norm_adv:
        advantages = normalise(advantages)
    logits, aux_logits, new_values = model.unroll(obs, starts, rollout.state0[mb])
    flat = lambda x: x[:-1].reshape(-1, *x.shape[2:])  # noqa: E731
    policy_loss, parts = compose_policy_loss(
        "rl", flat(logits), flat(aux_logits), flat(rollout.teacher[:, mb]), flat(actions),
        flat(rollout.log_probs[:, mb]), advantages.reshape(-1), clip=s.clip, ent_coef=s.ent_coef, alpha=s.alpha)
    critic = value_loss(flat(new_values), flat(values), returns.reshape(-1), s.clip if s.clip_value_loss else None).mean()
    stats = {"policy_loss": float(parts["main"].detach().mean()), "value_loss": float(critic.detach()),
             "entropy": float(parts["entropy"].detach().mean()), "discriminator_reward": float(rewards.mean())}
    return policy_loss + s.vf_coef * critic, stats


def gail_update(model: nn.Module, discriminator: Discriminator, optimizer: torch.optim.Optimizer, rollout: Rollout,
                expert: DemoStreams, stage: StagePlan, s: UpdateSettings, returns_rms: RunningMeanStd,
                gamma: float, lam: float) -> dict[str, float]:
    """One rollout's GAIL update (see the module docstring); returns the mean of each statistic."""
    ppo_epochs = s.epochs if stage.loss != "none" else 0
    params = [*model.parameters(), *discriminator.parameters()]
    sums: dict[str, float] = {}
    counts: dict[str, int] = {}
    for epoch in range(max(ppo_epochs, stage.discriminator_epochs)):
        for mb in minibatch_groups(rollout.shape[1], s.num_minibatches):
            loss, stats, agent_logits = 0.0, {}, None
            if epoch < stage.discriminator_epochs:
                d_loss, d_stats, agent_logits = _discriminator_loss_and_agent_logits(
                    discriminator, expert.next_batch(), rollout.obs[:, mb], rollout.actions[:, mb],
                    rollout.starts[:, mb])
                loss, stats = loss + d_loss, {**stats, **d_stats}
            if epoch < ppo_epochs:  # its rewards: the logits the discriminator loss just computed, if any
                p_loss, p_stats = _ppo_loss(model, discriminator, rollout, mb, returns_rms, s, gamma, lam,
                                            agent_logits)
                loss, stats = loss + p_loss, {**stats, **p_stats}
            optimizer.zero_grad(set_to_none=True)
            loss.backward()
            nn.utils.clip_grad_norm_(params, s.max_grad_norm)
            optimizer.step()
            for name, value in stats.items():
                sums[name] = sums.get(name, 0.0) + value
                counts[name] = counts.get(name, 0) + 1
    return {name: sums[name] / counts[name] for name in sums}
