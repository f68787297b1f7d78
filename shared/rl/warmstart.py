"""Start a policy from a trained one whose observation is a prefix of the new observation.

Adding velocity commands or a skill one-hot appends inputs to the observation (the layout in
`shared.env.observation`), so a walking policy can seed a commanded walker or a skill selector:
every weight is copied, the first layers' columns of the new inputs start at zero (the copy acts
exactly as its source until learning moves them), and the normaliser keeps the source's
statistics for the shared inputs and starts the new ones at mean 0, variance 1 and count 0,
so that the first batch sets theirs (their weights are zero: the policy does not change).

The target may also end its observation in inputs that only its critic reads (a push under way,
`ActorCritic.critic_inputs`): they are appended inputs like any other, into the critic alone.

The target's hidden layers may also be wider than the source's (as many layers, none narrower):
a wider value network, say. The new units keep the target's fresh initial weights into them and
start with zero weights out of them, so again the copy acts exactly as its source.

A value scale (`ValueScale`, PopArt) may be on in either and off in the other: a target with
one the source lacks starts it at mean 0 and std 1 (its V is the copied network's, exactly);
a source's scale that the target lacks is folded into the target's last critic layer.

A state std head (`ppo.state_std`) the target has and the source lacks starts at zero:
the copy's log std is the source's vector in every state. A source's head cannot be dropped
without changing the policy, so a target without one is refused.
"""

from __future__ import annotations

import torch

from shared.rl.model import ActorCritic, rescale_output


class WarmStartError(ValueError):
    """The source policy cannot seed the target (different shape beyond appended inputs)."""


@torch.no_grad()
def warm_start(target: ActorCritic, source: ActorCritic) -> None:
    """Copy ``source`` into ``target``, whose observation appends inputs to the source's and
    whose hidden layers may be wider (the module's docstring)."""
    if target.act_dim != source.act_dim:
        raise WarmStartError(
            f"the source policy has {source.act_dim} actions, the target {target.act_dim}"
        )
    _check_widths("hidden sizes", source.hidden_sizes, target.hidden_sizes)
    _check_widths("critic hidden sizes", source.critic_hidden_sizes, target.critic_hidden_sizes)
    if target.activation != source.activation:
        raise WarmStartError(
            f"activation {source.activation!r} cannot seed a {target.activation!r} network"
        )
    if target.obs_dim < source.obs_dim:
        raise WarmStartError(
            f"the source observes {source.obs_dim} inputs, more than the target's {target.obs_dim}"
        )
    if source.critic_inputs and (source.obs_dim, source.critic_inputs) != (
        target.obs_dim,
        target.critic_inputs,
    ):
        raise WarmStartError(
            f"the source's last {source.critic_inputs} inputs are its critic's alone: it seeds "
            "only a target with the same observation"
        )
    if not source.critic_inputs and source.obs_dim > target.policy_dim:
        raise WarmStartError(
            f"the source's policy reads {source.obs_dim} inputs, the target's only "
            f"{target.policy_dim} (its last {target.critic_inputs} are its critic's alone)"
        )
    if source.std_head is not None and target.std_head is None:
        raise WarmStartError(
            "the source's log std depends on the state (ppo.state_std): it seeds only a "
            "target with a state std head"
        )
    shared = source.obs_dim
    theirs = source.state_dict()
    for name, mine in target.state_dict().items():
        if name.startswith("value_scale.") and source.value_scale is None:
            continue  # the target's own value scale: it starts at the identity
        if name.startswith("std_head.") and source.std_head is None:
            continue  # the target's own head: zero, the source's vector in every state
        value = theirs[name]
        if mine.shape == value.shape:
            mine.copy_(value)
        elif name.startswith("normalizer."):  # per-input statistics
            mine[:shared] = value
            mine[shared:] = 1.0 if name.endswith("var") else 0.0  # count 0: the first batch's
        elif mine.ndim == 2:  # a layer's weights [out, in]: new inputs into old units at zero
            rows, cols = value.shape
            mine[:rows, :cols] = value
            mine[:rows, cols:] = 0.0
        else:  # a layer's biases: new units keep theirs (zero)
            mine[: len(value)] = value
    if source.value_scale is not None and target.value_scale is None:
        scale = source.value_scale
        identity = (torch.zeros((), dtype=torch.float64), torch.ones((), dtype=torch.float64))
        rescale_output(target.critic[-1], (scale.mean, scale.std), identity)  # mean 0, std 1


def _check_widths(what: str, source: tuple[int, ...], target: tuple[int, ...]) -> None:
    if len(source) != len(target) or any(t < s for s, t in zip(source, target, strict=True)):
        raise WarmStartError(
            f"the source policy's {what} {source} cannot seed {target}: as many layers, "
            "none narrower"
        )
