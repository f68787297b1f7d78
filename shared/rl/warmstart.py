"""Start a policy from a trained one whose observation is a prefix of the new observation.

Adding velocity commands or a skill one-hot appends inputs to the observation (the layout in
`shared.env.observation`), so a walking policy can seed a commanded walker or a skill selector:
every weight is copied, the first layers' columns of the new inputs start at zero (the copy acts
exactly as its source until learning moves them), and the normaliser keeps the source's
statistics for the shared inputs and starts the new ones at mean 0, variance 1.
"""

from __future__ import annotations

import torch

from shared.rl.model import ActorCritic


class WarmStartError(ValueError):
    """The source policy cannot seed the target (different shape beyond appended inputs)."""


@torch.no_grad()
def warm_start(target: ActorCritic, source: ActorCritic) -> None:
    """Copy ``source`` into ``target``, whose observation appends inputs to the source's."""
    if target.act_dim != source.act_dim or target.hidden_sizes != source.hidden_sizes:
        raise WarmStartError(
            f"the source policy has {source.act_dim} actions and hidden sizes "
            f"{source.hidden_sizes}; the target has {target.act_dim} and {target.hidden_sizes}"
        )
    if target.activation != source.activation:
        raise WarmStartError(
            f"activation {source.activation!r} cannot seed a {target.activation!r} network"
        )
    if target.obs_dim < source.obs_dim:
        raise WarmStartError(
            f"the source observes {source.obs_dim} inputs, more than the target's {target.obs_dim}"
        )
    shared = source.obs_dim
    theirs = source.state_dict()
    for name, mine in target.state_dict().items():
        value = theirs[name]
        if mine.shape == value.shape:
            mine.copy_(value)
        elif name.endswith("0.weight"):  # a first layer: [hidden, obs]
            mine.zero_()
            mine[:, :shared] = value
        else:  # the normaliser's per-input mean and variance
            mine[:shared] = value
            mine[shared:] = 0.0 if name.endswith("mean") else 1.0
