"""PPO hyperparameters."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

KLMode = Literal["early_stop", "adaptive_lr"]
Surrogate = Literal["behaviour", "decoupled"]
ACTIVATIONS = ("relu", "tanh", "elu")
MATMUL_BACKENDS = ("onednn", "aten")


@dataclass(frozen=True)
class PPOConfig:
    """Network shape and PPO hyperparameters shared by the learner, actors and evaluator."""

    hidden_sizes: tuple[int, ...] = (256, 256)
    """Hidden layer widths of the policy MLP, and of the value MLP unless critic_hidden_sizes."""
    critic_hidden_sizes: tuple[int, ...] = ()
    """Hidden layer widths of the value MLP; empty: the same as hidden_sizes."""
    activation: str = "relu"
    """Hidden-layer nonlinearity: one of "relu", "tanh", "elu"."""
    init_log_std: float = -1.0
    """Initial log standard deviation of the Gaussian policy (with state_std: of every state)."""
    state_std: bool = False
    """Let the policy's log std depend on the state: the learnt vector plus a linear head on the
    policy's last hidden layer, zero at the start (`shared.rl.model.ActorCritic`); off: one
    vector for every state, PPO's own. A warm start from a policy without the head starts it at
    zero, so the copy acts as its source."""
    obs_clip: float = 10.0
    """Normalised observations are clipped to [-obs_clip, obs_clip]."""
    learning_rate: float = 3e-4
    """Adam learning rate (the initial one when kl_mode is "adaptive_lr")."""
    critic_learning_rate: float | None = None
    """Adam learning rate of the value network alone; None: learning_rate for both networks
    (one parameter group). The policy's learning rate can then be lowered for a steadier policy
    without slowing the critic; under kl_mode "adaptive_lr" only the policy's rate adapts. A
    run resumed across a change of it keeps Adam's state and takes the rates from the config."""
    adam_eps: float = 1e-5
    """Adam epsilon."""
    gamma: float = 0.95
    """Discount factor (DeepMimic uses 0.95)."""
    gae_lambda: float = 0.95
    """GAE lambda: bias-variance trade-off of the advantage estimate."""
    clip_ratio: float = 0.2
    """PPO clip range epsilon of the importance ratio against the behaviour policy."""
    surrogate: Surrogate = "behaviour"
    """Ratio pi/mu to the behaviour policy, or "decoupled": pi/pi_start weighted by pi_start/mu."""
    max_behaviour_weight: float = 2.0
    """Cap c of the decoupled surrogate's lag correction min(pi_start / mu, c)."""
    value_clip: float | None = None
    """Clip range of the value update around the batch's values; None disables clipping."""
    value_coef: float = 0.5
    """Weight of the value loss in the total loss."""
    entropy_coef: float = 0.0
    """Weight of the entropy bonus in the total loss."""
    value_norm_rate: float = 0.0
    """Standardise the value network's targets by running statistics of the returns, each
    batch weighing this much in them (PopArt: `shared.rl.model.ValueScale`; the critic's last
    layer is rescaled as they move, so V itself does not jump); 0: off, the network predicts
    returns in their own scale."""
    epochs: int = 5
    """Passes over each batch."""
    minibatch_size: int = 1024
    """Transitions per gradient step (the last minibatch of an epoch may be smaller)."""
    max_grad_norm: float = 1.0
    """Gradient norm clip: of all parameters together, or of each network alone under
    clip_per_network."""
    clip_per_network: bool = False
    """Clip the policy's gradient (log std included) and the value network's each to
    max_grad_norm on its own, instead of their global norm: the value loss's gradient then
    no longer scales the policy's step down (under Adam a step's scale still matters, through
    its moments' history and epsilon)."""
    normalize_advantages: bool = True
    """Standardise advantages over the whole batch before the epochs."""
    target_kl: float | None = 0.02
    """Approximate KL to the pre-update policy that triggers kl_mode; None disables it."""
    kl_mode: KLMode = "early_stop"
    """On high KL: "early_stop" ends the update after the epoch, "adaptive_lr" rescales the lr."""
    min_learning_rate: float = 1e-5
    """Lower bound of the adaptive learning rate."""
    max_learning_rate: float = 1e-2
    """Upper bound of the adaptive learning rate."""
    device: str = "auto"
    """Torch device for learning: "auto" (cuda when available), "cpu" or "cuda[:N]"."""
    matmul: str = "onednn"
    """Whose kernels multiply the linear layers' float32 matrices on the CPU: "onednn" (the
    learner's samples a second about doubled on this project's AMD machines, where ATen's MKL
    takes its AVX2 path; ATen's wherever oneDNN's op is missing) or "aten" (torch's default;
    shared/rl/linear.py). The same products either way, summed in another order."""
    noise_correlation: float = 0.0
    """Correlation rho in [0, 1) of the actors' exploration noise from one control step to the
    next (an AR(1) process per environment, restarted with each episode; served to the actors
    in the run config): 0, independent noise at every step (PPO's own); 0.5, noise that lasts
    about two steps. Each action's log-probability stays the policy's own."""

    demo_coef: float = 0.0
    """Weight of a behaviour-cloning term on demonstrations (the learner's `demonstrations`,
    DAPG: Rajeswaran et al. 2018): the squared error of the policy's mean action at the
    demonstrated states against the demonstrated actions, summed over the actions and averaged
    over a minibatch of them, added to each PPO step's loss. 0: off, PPO alone."""
    demo_half_life: float = 100.0
    """Updates over which demo_coef halves (DAPG's decaying weight: the demonstrations lead
    early, PPO's own returns later), counted by the learner's weights version, so a resumed
    run goes on where it stopped."""
    demo_minibatch_size: int = 256
    """Demonstrated steps drawn for each PPO step's cloning term."""
    mirror_coef: float = 0.0
    """Weight of a mirror-symmetry term (Yu et al. 2018): the squared error of the policy's
    mean action against the mirror of its mean action at the mirrored state, taken at each
    clip's own phase shift (half a cycle for the walk and run, none for the two-footed jump;
    `shared.env.mirror`), summed over the actions and averaged over each minibatch, added to
    each PPO step's loss. Residual actions and clips near their own mirror only; 0: off, PPO
    alone."""
    mirror_feedback: bool = False
    """Under mirror_coef, mirror only the policy's answer to where Bob is off his reference:
    mu(s) minus mu at the same inputs with Bob's state put on the reference, so that the
    nominal gait stays free to correct a clip that is not quite symmetric while the responses
    to deviations mirror."""

    def __post_init__(self) -> None:
        """Reject inconsistent values early, with the field name in the message."""
        if not self.hidden_sizes or any(h <= 0 for h in self.hidden_sizes):
            raise ValueError(f"hidden_sizes must be positive widths, got {self.hidden_sizes}")
        if any(h <= 0 for h in self.critic_hidden_sizes):
            raise ValueError(
                f"critic_hidden_sizes must be positive widths, got {self.critic_hidden_sizes}"
            )
        if self.activation not in ACTIVATIONS:
            raise ValueError(f"activation must be one of {ACTIVATIONS}, got {self.activation!r}")
        if self.matmul not in MATMUL_BACKENDS:
            raise ValueError(f"matmul must be one of {MATMUL_BACKENDS}, got {self.matmul!r}")
        if self.surrogate not in ("behaviour", "decoupled"):
            raise ValueError(f"surrogate must be behaviour or decoupled, got {self.surrogate!r}")
        if self.kl_mode not in ("early_stop", "adaptive_lr"):
            raise ValueError(f"kl_mode must be early_stop or adaptive_lr, got {self.kl_mode!r}")
        if not 0.0 <= self.gamma <= 1.0 or not 0.0 <= self.gae_lambda <= 1.0:
            raise ValueError("gamma and gae_lambda must lie in [0, 1]")
        if not 0.0 <= self.noise_correlation < 1.0:
            raise ValueError(f"noise_correlation must lie in [0, 1), got {self.noise_correlation}")
        if self.critic_learning_rate is not None and not self.critic_learning_rate > 0.0:
            raise ValueError(
                f"critic_learning_rate must be positive or None, got {self.critic_learning_rate}"
            )
        if not 0.0 <= self.value_norm_rate <= 1.0:
            raise ValueError(f"value_norm_rate must lie in [0, 1], got {self.value_norm_rate}")
        if not self.demo_coef >= 0.0 or not self.demo_half_life > 0.0:  # NaN included
            raise ValueError(
                f"demo_coef must be >= 0 and demo_half_life > 0, got {self.demo_coef} and "
                f"{self.demo_half_life}"
            )
        if not self.mirror_coef >= 0.0:  # NaN included
            raise ValueError(f"mirror_coef must be >= 0, got {self.mirror_coef}")
        if self.demo_minibatch_size < 1:
            raise ValueError(f"demo_minibatch_size must be >= 1, got {self.demo_minibatch_size}")
        if self.epochs < 1 or self.minibatch_size < 1:
            raise ValueError("epochs and minibatch_size must be at least 1")
        if self.clip_ratio <= 0.0 or self.max_grad_norm <= 0.0 or self.obs_clip <= 0.0:
            raise ValueError("clip_ratio, max_grad_norm and obs_clip must be positive")
        object.__setattr__(self, "hidden_sizes", tuple(int(h) for h in self.hidden_sizes))
        object.__setattr__(
            self, "critic_hidden_sizes", tuple(int(h) for h in self.critic_hidden_sizes)
        )

    def demo_weight(self, version: int) -> float:
        """Return the cloning term's weight for the update after weights ``version``:
        demo_coef halved every demo_half_life updates."""
        return self.demo_coef * 0.5 ** (version / self.demo_half_life)
