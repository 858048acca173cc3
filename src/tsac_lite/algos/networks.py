"""Networks: MLPs and ensembles of MLPs evaluated in one batched pass, a squashed Gaussian actor, critic
ensembles and the encoders of the plain trunk."""

from __future__ import annotations

import math

import torch
import torch.nn.functional as F
from torch import nn

from tsac_lite.algos.precision import OutputLinear, in_fp32


def mlp(in_dim: int, hidden_sizes: tuple[int, ...], out_dim: int) -> nn.Sequential:
    """Linear-ReLU stack: ``in_dim -> hidden_sizes... -> out_dim`` with no activation on the output.

    The output layer is an :class:`~tsac_lite.algos.precision.OutputLinear`: fp32 even under bf16 autocast."""
    layers: list[nn.Module] = []
    for width in hidden_sizes:
        layers += [nn.Linear(in_dim, width), nn.ReLU()]
        in_dim = width
    layers.append(OutputLinear(in_dim, out_dim))
    return nn.Sequential(*layers)


class EnsembleLinear(nn.Module):
    """``members`` independent linear layers applied in one batched matrix product.

    Input (B, in) is shared by all members; input (members, B, in) gives each member its own rows.
    Each member is initialised like ``nn.Linear``: uniform in +-1/sqrt(in_features). An ``output`` layer computes in
    fp32 even under bf16 autocast (``tsac_lite.algos.precision``).
    """

    def __init__(self, members: int, in_features: int, out_features: int, output: bool = False):
        super().__init__()
        self.output = output
        bound = 1.0 / math.sqrt(in_features)
        self.weight = nn.Parameter(torch.empty(members, in_features, out_features).uniform_(-bound, bound))
        self.bias = nn.Parameter(torch.empty(members, 1, out_features).uniform_(-bound, bound))

    def forward(self, x: torch.Tensor, members: slice = slice(None)) -> torch.Tensor:
        """Apply the layer of every member (or of ``members`` only, a slice: no copy of the weights)."""
        # All members use the parameters themselves, not a view: autocast then casts each weight once per context.
        full = members == slice(None)
        weight, bias = (self.weight, self.bias) if full else (self.weight[members], self.bias[members])
        if self.output:
            return in_fp32(self._product, x, weight, bias)
        return self._product(x, weight, bias)

    @staticmethod
    def _product(x: torch.Tensor, weight: torch.Tensor, bias: torch.Tensor) -> torch.Tensor:
        if x.dim() == 2:  # one input for every member: a view, no copy
            x = x.expand(weight.shape[0], -1, -1)
        # One fused product-and-bias; a separate "+ bias" would promote bf16 products to fp32 under autocast.
        return torch.baddbmm(bias, x, weight)


class EnsembleMLP(nn.Module):
    """``members`` independent Linear-ReLU stacks ``dims[0] -> ... -> dims[-1]`` (no activation on the output),
    computed together: one batched product per layer (:class:`EnsembleLinear`), output (members, B, dims[-1])."""

    def __init__(self, members: int, dims: tuple[int, ...]):
        super().__init__()
        self.members = members
        self.layers = nn.ModuleList(EnsembleLinear(members, i, o, output=k == len(dims) - 2)
                                    for k, (i, o) in enumerate(zip(dims[:-1], dims[1:])))

    def forward(self, x: torch.Tensor, members: slice = slice(None)) -> torch.Tensor:
        """Every member's output (or the ``members`` slice's); ``x`` is (B, in), shared, or (members, B, in)."""
        for i, layer in enumerate(self.layers):
            x = layer(x, members)
            if i < len(self.layers) - 1:
                x = F.relu(x)
        return x


class Critic(EnsembleMLP):
    """An ensemble of Q-networks Q_k(s, a), k = 1..members, computed together: output shape (members, B).

    MT-SAC uses two members (the twin critics); TSAC uses four (twin dense Q and twin sparse Q_s, Eq. 7).
    """

    def __init__(self, obs_dim: int, act_dim: int, hidden_sizes: tuple[int, ...], members: int = 2):
        super().__init__(members, (obs_dim + act_dim, *hidden_sizes, 1))

    def forward(self, obs: torch.Tensor, action: torch.Tensor, members: slice = slice(None)) -> torch.Tensor:
        """Q-values of every member (or of the ``members`` slice only), shape (members, B). ``obs`` and ``action``
        are (B, d), shared by the members, or (members, B, d), each member reading its own rows."""
        return super().forward(torch.cat([obs, action], dim=-1), members).squeeze(-1)


class IdentityEncoder(nn.Module):
    """Features = the observation itself (state and one-hot task id)."""

    def __init__(self, obs_dim: int):
        super().__init__()
        self.out_dim = obs_dim

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        return obs


class StateOnlyEncoder(nn.Module):
    """Features = the state without its one-hot task id (the last ``num_tasks`` numbers of the observation): the
    input of mtrl's MT-SAC, which tells tasks apart only by their temperatures."""

    def __init__(self, obs_dim: int, num_tasks: int):
        super().__init__()
        if not 0 < num_tasks < obs_dim:
            raise ValueError(f"obs_dim={obs_dim} leaves no state beside a one-hot of {num_tasks} tasks")
        self.out_dim = obs_dim - num_tasks

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        return obs[..., : self.out_dim]


_LOG_2 = math.log(2.0)
_HALF_LOG_2PI = 0.5 * math.log(2.0 * math.pi)


def tanh_log_det(u: torch.Tensor) -> torch.Tensor:
    """log |d tanh(u) / du| = log(1 - tanh(u)^2), written stably as 2 (log 2 - u - softplus(-2u))."""
    return 2.0 * (_LOG_2 - u - F.softplus(-2.0 * u))


def squashed_sample(mean: torch.Tensor, log_std: torch.Tensor,
                    eps: torch.Tensor | None = None) -> tuple[torch.Tensor, torch.Tensor]:
    """a = tanh(mean + std * eps), eps ~ N(0, I) (drawn here unless given), and
    log pi(a) = log N(u; mean, std) - sum log(1 - tanh(u)^2)."""
    eps = torch.randn_like(mean) if eps is None else eps
    u = mean + log_std.exp() * eps
    log_prob = (-0.5 * eps.pow(2) - log_std - _HALF_LOG_2PI - tanh_log_det(u)).sum(-1)
    return torch.tanh(u), log_prob


class SquashedGaussianActor(nn.Module):
    """pi(a | x) = tanh(u), u ~ N(mu(x), sigma(x)^2): actions in (-1, 1), reparameterised.

    The log-std is bounded smoothly to [log_std_min, log_std_max] by a rescaled tanh (as mtrl).
    """

    def __init__(self, in_dim: int, act_dim: int, hidden_sizes: tuple[int, ...],
                 log_std_min: float = -20.0, log_std_max: float = 2.0, net: nn.Module | None = None):
        super().__init__()
        self.net = mlp(in_dim, hidden_sizes, 2 * act_dim) if net is None else net
        """Maps x to [mean, raw log-std] (2 x act_dim); an MLP unless another trunk (Soft Modularization) is given."""
        self.log_std_min, self.log_std_max = log_std_min, log_std_max

    def forward(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Mean and bounded log-std of the pre-squash Gaussian."""
        mean, raw = self.net(x).chunk(2, dim=-1)
        log_std = self.log_std_min + 0.5 * (self.log_std_max - self.log_std_min) * (torch.tanh(raw) + 1.0)
        return mean, log_std

    def sample(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """A reparameterised action and its log-density log pi(a | x), shapes (B, act_dim) and (B,)."""
        return squashed_sample(*self(x))

    def deterministic(self, x: torch.Tensor) -> torch.Tensor:
        """The evaluation action tanh(mu(x))."""
        return torch.tanh(self(x)[0])


INITIALISATIONS = ("torch", "xavier")
"""How the linear layers of a network start: PyTorch's default, or mtrl's Xavier-uniform weights with zero biases."""


def xavier_initialise(module: nn.Module) -> None:
    """Give every linear layer in ``module`` Xavier-uniform weights and zero biases, in place (mtrl's ``weight_init``).

    An :class:`EnsembleLinear` is initialised member by member, each as the ``in -> out`` layer it is:
    U(+-sqrt(6 / (in + out))). Any other module that holds parameters of its own raises a TypeError, so that no layer
    is left at another initialisation unnoticed.
    """
    for sub in module.modules():
        if isinstance(sub, nn.Linear):
            nn.init.xavier_uniform_(sub.weight)
            if sub.bias is not None:
                nn.init.zeros_(sub.bias)
        elif isinstance(sub, EnsembleLinear):
            _, fan_in, fan_out = sub.weight.shape
            bound = math.sqrt(6.0 / (fan_in + fan_out))
            with torch.no_grad():
                sub.weight.uniform_(-bound, bound)
                sub.bias.zero_()
        elif any(True for _ in sub.parameters(recurse=False)):
            raise TypeError(f"xavier_initialise: {type(sub).__name__} holds parameters of its own and is not a linear "
                            "layer")


def soft_update(target: nn.Module, source: nn.Module, tau: float) -> None:
    """Polyak averaging: target <- (1 - tau) target + tau source."""
    with torch.no_grad():
        torch._foreach_lerp_(list(target.parameters()), list(source.parameters()), tau)
