"""Write tests/fixtures/released_advisor_grads.json: the released code's ADVISOR loss and gradient
fingerprints on the case of tests/released_case.py.

Needs the released code importable: AllenAct at commit 894c2ce1 with allenai/advisor's
``advisor_losses.py`` on the path, gym-minigrid and networkx (Python 3.8-era packages; a few
compatibility patches are needed on newer Pythons). Run from this repository's root:

    PYTHONPATH=<allenact>:<allenact>/projects/advisor python scripts/released_advisor_fixture.py
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

import gym
import numpy as np
import torch
from gym.spaces import Dict as SpaceDict

from advisor_losses import AdvisorWeightedStage
from allenact.algorithms.onpolicy_sync.losses import PPO
from allenact.base_abstractions.misc import Memory
from allenact.utils.experiment_utils import Builder, LinearDecay
from allenact_plugins.lighthouse_plugin.lighthouse_models import LinearAdvisorActorCritic
from allenact_plugins.minigrid_plugin.minigrid_models import MiniGridSimpleConvRNN

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "tests"))
from released_case import A, ALPHAS, CLIP, ENTROPY_COEF, H, VALUE_COEF, VOCAB, fingerprint, make_case, projection_vectors  # noqa: E402


def released_model() -> torch.nn.Module:
    image_space = gym.spaces.Box(low=0, high=max(VOCAB) - 1, shape=(7, 7, 3), dtype=int)
    return MiniGridSimpleConvRNN(
        action_space=gym.spaces.Discrete(A), observation_space=SpaceDict({"minigrid_ego_image": image_space}),
        num_objects=VOCAB[0], num_colors=VOCAB[1], num_states=VOCAB[2], hidden_size=H, rnn_type="LSTM",
        head_type=Builder(LinearAdvisorActorCritic, kwargs={"ensure_same_init_aux_weights": False}))


def main() -> None:
    weights, b = make_case()
    model = released_model()
    model.load_state_dict({k: torch.from_numpy(v) for k, v in weights.items()})
    t = {k: torch.from_numpy(v) for k, v in b.items()}
    observations = {"minigrid_ego_image": t["image"].float(),
                    "expert_action": torch.cat([t["expert"], torch.ones_like(t["expert"])], -1)}
    batch = {"observations": observations, "actions": t["actions"], "old_action_log_probs": t["old_log_probs"],
             "norm_adv_targ": t["norm_adv"], "values": t["values"], "returns": t["returns"], "masks": t["masks"]}
    vectors = projection_vectors({k: v.shape for k, v in weights.items()})
    results = {}
    for alpha in ALPHAS:
        ppo = PPO(clip_param=CLIP, value_loss_coef=VALUE_COEF, entropy_coef=ENTROPY_COEF,
                  clip_decay=LinearDecay(10**6))
        loss_fn = AdvisorWeightedStage(rl_loss=ppo, fixed_alpha=alpha, fixed_bound=0)
        model.zero_grad()
        out, _ = model(observations=observations, memory=Memory({"rnn": (t["memory"].clone(), 1)}),
                       prev_actions=t["actions"], masks=t["masks"])
        loss, _ = loss_fn.loss(step_count=0, batch=batch, actor_critic_output=out)
        loss.backward()
        grads = {k: p.grad.numpy() for k, p in model.named_parameters()}
        results[str(alpha)] = {"loss": float(loss), "gradients": fingerprint(grads, vectors)}
    path = ROOT / "tests" / "fixtures" / "released_advisor_grads.json"
    path.parent.mkdir(exist_ok=True)
    path.write_text(json.dumps({"source": "allenact 894c2ce1 + allenai/advisor advisor_losses.AdvisorWeightedStage",
                                "torch": torch.__version__, "numpy": np.__version__, "results": results}, indent=1))
    print(f"wrote {path}")


if __name__ == "__main__":
    main()
