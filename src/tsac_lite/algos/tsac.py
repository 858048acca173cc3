"""Task-Specific Action Correction (TSAC): a shared policy proposes, an action correction policy corrects.

Equation numbers are the paper's (Feng et al. 2024, arXiv:2404.05950):

* SP pi_phi(a_hat | s) and ACP pi_psi(delta | s, a_hat), both squashed Gaussians, reparameterised;
  the executed action is a = h(a_hat, delta) (Eq. 10 and the ablation's editing functions, ``tsac_lite.algos.editing``).
* Critics (Eq. 7): a dense Q(s, a; theta) on R_i and a sparse Q_s(s, a; theta_s) on R_i^s, each a twin with targets,
  computed as one four-member ensemble (members 0-1 dense, 2-3 sparse) on the same transitions; the next action
  a' = h(a_hat', delta') comes from the composed policy.
* SP loss (Eq. 9a): maximise Q(s, h(a_hat, delta)) + SP entropy, over phi only; the gradient reaches phi through
  a_hat directly and through the ACP's input (a_hat -> delta -> a), while psi is not updated.
* ACP loss (Eq. 9b): maximise -d(a, a_hat) + lambda Q_s(s, a) + ACP entropy, over psi only, with a_hat held constant;
  d is the hinge of Eq. 11, whose Q(s, a_hat) carries no gradient.
* lambda (Eq. 8b, 12): projected gradient descent on mean(R_s) + c (``tsac_lite.algos.lagrangian``).
* Two temperature sets, SP and ACP, one temperature per task each, with their own entropy targets.

The policy update exists twice. The reference (:meth:`TSAC.policy_losses`, :meth:`TSAC.policy_gradients`) is plain
autograd: both losses on one graph, each differentiated with respect to its own policy alone, the critic
backpropagated once per loss. The fused path (:meth:`TSAC.fused_policy_losses`), what training runs
(:attr:`TSAC.fused`), evaluates the critic once with dQ/da and gives both policies their gradients from one backward
pass; a test holds it to the reference's gradients on every parameter.
"""

from __future__ import annotations

import copy
from typing import NamedTuple

import numpy as np
import torch
from torch.func import functional_call

from tsac_lite.algos.contract import Agent, Batch, Policy
from tsac_lite.algos.editing import EDITING_FUNCTIONS, hinge_distance, l2_distance
from tsac_lite.algos.lagrangian import LagrangeMultiplier
from tsac_lite.algos.networks import Critic, SquashedGaussianActor, squashed_sample
from tsac_lite.algos.sac import (
    actor_loss,
    apply_gradients,
    critic_loss,
    make_temperatures,
    step_optimizer,
    target_entropy,
    td_target,
    temperature_loss,
)
from tsac_lite.algos.settings import ENTROPY_TERMS, SACConfig, TSACConfig

DENSE, SPARSE = slice(0, 2), slice(2, 4)
"""Members of the critic ensemble: the dense twin Q and the sparse twin Q_s."""


def sp_loss(q_edit: torch.Tensor, log_prob_sp: torch.Tensor, alpha_sp: torch.Tensor) -> torch.Tensor:
    """Eq. (9a) with SP's entropy term: mean(alpha_sp log pi_phi(a_hat | s) - Q(s, h(a_hat, delta)))."""
    return actor_loss(q_edit, log_prob_sp, alpha_sp)


def acp_loss(distance: torch.Tensor, q_sparse_edit: torch.Tensor, lam: torch.Tensor, log_prob_acp: torch.Tensor,
             alpha_acp: torch.Tensor) -> torch.Tensor:
    """Eq. (9b) with ACP's entropy term: mean(alpha_acp log pi_psi(delta | s, a_hat) + d(a, a_hat) - lambda Q_s(s, a)).

    lambda and alpha_acp are held constant here (they have their own updates).
    """
    return (alpha_acp.detach() * log_prob_acp + distance - lam.detach() * q_sparse_edit).mean()


class Composed(NamedTuple):
    """One draw of the composed policy pi_{psi o phi}."""

    a_hat: torch.Tensor
    log_prob_sp: torch.Tensor | None
    delta: torch.Tensor
    log_prob_acp: torch.Tensor | None
    action: torch.Tensor


class TSAC(Agent):
    """TSAC on the plain MT-SAC trunk: SP and ACP read the state with its one-hot task id."""

    class Metrics(NamedTuple):
        critic_loss: torch.Tensor
        """Dense critic loss (Eq. 7)."""
        sparse_critic_loss: torch.Tensor
        """Sparse critic loss (Eq. 7 on R^s)."""
        sp_loss: torch.Tensor
        """Eq. 9a."""
        acp_loss: torch.Tensor
        """Eq. 9b."""
        sp_temperature_loss: torch.Tensor
        acp_temperature_loss: torch.Tensor
        q: torch.Tensor
        """Mean dense Q on the batch."""
        q_sparse: torch.Tensor
        """Mean sparse Q_s on the batch."""
        lambda_: torch.Tensor
        """The Lagrange multiplier after this update (column 'lambda')."""
        lagrange_gradient: torch.Tensor
        """mean(R^s) + c of the last lambda step (NaN before the first rollout step)."""
        delta_abs: torch.Tensor
        """Mean |delta| of the sampled corrections."""
        hinge_active: torch.Tensor
        """Fraction of the batch where the hinge of Eq. 11 is active."""
        distance: torch.Tensor
        """Mean d(a, a_hat)."""
        sp_entropy: torch.Tensor
        acp_entropy: torch.Tensor
        alpha_sp: torch.Tensor
        alpha_acp: torch.Tensor
        batch_reward: torch.Tensor
        batch_sparse_reward: torch.Tensor
        delta_det_abs: torch.Tensor
        """Mean |delta| of the deterministic corrections."""
        clip_saturation: torch.Tensor
        """Fraction of executed action components at the clip (|a| >= 1)."""

    acting_modules = ("encoder", "sp", "acp")
    fused: bool = True
    """Whether :meth:`update` trains through :meth:`fused_policy_losses` (one critic pass serves both losses) or
    through the reference, :meth:`policy_losses` and :meth:`policy_gradients`. Both give the same gradients to float
    rounding (tests/test_tsac.py); the fused path is the default because it measured faster on the whole training
    loop at the paper's widths (docs/benchmarks.md, ``benchmarks/tsac_paths.py``)."""
    watched = ("critic_loss", "sparse_critic_loss", "sp_loss", "acp_loss", "sp_temperature_loss",
               "acp_temperature_loss", "q", "q_sparse")

    def __init__(self, obs_dim: int, act_dim: int, num_tasks: int, cfg: SACConfig, tsac: TSACConfig,
                 device: torch.device | str = "cpu", encoder: torch.nn.Module | None = None, precision: str = "fp32"):
        super().__init__(cfg, device, obs_dim, encoder, precision)
        self.tsac, self.num_tasks, self.act_dim = tsac, num_tasks, act_dim
        self.edit = EDITING_FUNCTIONS[tsac.editing]
        default_entropy = target_entropy(cfg, act_dim)
        self.sp_target_entropy = default_entropy if tsac.sp_target_entropy is None else tsac.sp_target_entropy
        self.acp_target_entropy = default_entropy if tsac.acp_target_entropy is None else tsac.acp_target_entropy
        bounds, feat = (cfg.log_std_min, cfg.log_std_max), self.encoder.out_dim
        self.sp = SquashedGaussianActor(feat, act_dim, cfg.hidden_sizes, *bounds)
        self.acp = SquashedGaussianActor(feat + act_dim, act_dim, cfg.hidden_sizes, *bounds)
        self.critic = Critic(feat, act_dim, cfg.hidden_sizes, members=4)
        self.critic_target = copy.deepcopy(self.critic).requires_grad_(False)
        self.log_alpha_sp = make_temperatures(num_tasks, cfg.init_temperature)
        acp_init = cfg.init_temperature if tsac.acp_init_temperature is None else tsac.acp_init_temperature
        self.log_alpha_acp = make_temperatures(num_tasks, acp_init)
        self.log_alpha_acp.requires_grad_(not tsac.acp_temperature_fixed)
        self.lagrange = LagrangeMultiplier(tsac.lambda_init, tsac.lambda_lr, tsac.budget)
        self.to(self.device)
        self.add_optimizer("sp", self.sp.parameters(), cfg.actor_lr)
        self.add_optimizer("acp", self.acp.parameters(), cfg.actor_lr)
        self.add_optimizer("critic", self.critic_parameters(), cfg.critic_lr)
        self.add_optimizer("alpha_sp", [self.log_alpha_sp], cfg.alpha_lr, clipped=False)
        self.add_optimizer("alpha_acp", [self.log_alpha_acp], cfg.alpha_lr, clipped=False)
        self.distance_terms = {"hinge": self.hinge_terms, "l2": self.l2_terms}[tsac.distance]
        """d(a, a_hat) of the ACP loss with its gradient terms (:meth:`hinge_terms` or :meth:`l2_terms`)."""
        self.entropy_terms = ENTROPY_TERMS[tsac.entropy_in_targets]
        """Which temperatures' entropy terms the dense TD target subtracts: (SP's, ACP's)."""
        self._rollout_lagrange_gradient = torch.tensor(float("nan"))

    # -- acting -----------------------------------------------------------------------------------------------------

    def compose(self, obs: torch.Tensor, deterministic: bool = False) -> Composed:
        """a_hat ~ pi_phi(. | s), delta ~ pi_psi(. | s, a_hat), a = h(a_hat, delta); ``obs`` are encoder features."""
        if deterministic:
            a_hat = self.sp.deterministic(obs)
            delta = self.acp.deterministic(torch.cat([obs, a_hat], -1))
            return Composed(a_hat, None, delta, None, self.edit(a_hat, delta))
        a_hat, log_prob_sp = self.sp.sample(obs)
        delta, log_prob_acp = self.acp.sample(torch.cat([obs, a_hat], -1))
        return Composed(a_hat, log_prob_sp, delta, log_prob_acp, self.edit(a_hat, delta))

    def policy(self, obs: torch.Tensor, deterministic: bool) -> torch.Tensor:
        return self.compose(self.encoder(obs), deterministic).action

    def uncorrected(self, a_hat: torch.Tensor) -> torch.Tensor:
        """h(a_hat, 0): the action the SP's proposal becomes without any correction (clip(2 a_hat) under Eq. 10)."""
        return self.edit(a_hat, torch.zeros_like(a_hat))

    @torch.inference_mode()
    def act_sp_alone(self, obs: np.ndarray) -> np.ndarray:
        """The deterministic SP without its correction: h(tanh(mu_phi(s)), 0), for evaluating the SP alone."""
        x = torch.as_tensor(obs, dtype=torch.float32, device=self.device)
        return self.uncorrected(self.sp.deterministic(self.encoder(x))).cpu().numpy()

    def evaluation_policies(self) -> dict[str, Policy]:
        """The SP alone (delta = 0), as ``eval_success_sp``, where ``tsac.eval_sp_alone`` asks for it."""
        return {"sp": self.act_sp_alone} if self.tsac.eval_sp_alone else {}

    def observe(self, sparse_reward: np.ndarray) -> None:
        """With ``lambda_data='rollout'``, one lambda step on the latest rollout's sparse rewards (Eq. 12)."""
        if self.tsac.lambda_data == "rollout":
            rewards = torch.as_tensor(sparse_reward, dtype=torch.float32, device=self.device)
            self._rollout_lagrange_gradient = self.lagrange.step(rewards)

    # -- learning ---------------------------------------------------------------------------------------------------

    def critic_targets(self, b: Batch, f_next: torch.Tensor | None = None,
                       f_next_target: torch.Tensor | None = None) -> torch.Tensor:
        """Eq. (7) for both critics, shape (4, B): dense members get y, sparse members y_s.

        y = r + gamma (1 - d) (min Q'(s', a') - entropy term), y_s = r_s + gamma (1 - d) min Q_s'(s', a'), with
        a' = h(a_hat', delta') from the composed policy and the entropy term set by ``entropy_in_targets``.
        ``f_next`` and ``f_next_target`` are the encoder's and target encoder's features of s' (computed if absent).
        """
        cfg = self.cfg
        with torch.no_grad():
            if f_next is None:
                f_next, f_next_target = self.encoder(b.next_obs), self.encoder_target(b.next_obs)
            nxt = self.compose(f_next)
            next_q = self.critic_target(f_next_target, nxt.action)
            with_sp, with_acp = self.entropy_terms
            entropy = torch.zeros_like(b.reward)
            if with_sp:
                entropy = entropy + self.log_alpha_sp.exp()[b.task] * nxt.log_prob_sp
            if with_acp:
                entropy = entropy + self.log_alpha_acp.exp()[b.task] * nxt.log_prob_acp
            y = td_target(b.reward * cfg.reward_scale, b.terminal, next_q[DENSE].min(0).values - entropy, cfg.gamma)
            y_s = td_target(b.sparse_reward, b.terminal, next_q[SPARSE].min(0).values, cfg.gamma)
        return torch.stack([y, y, y_s, y_s])

    def policy_losses(self, b: Batch, f: torch.Tensor | None = None) -> dict[str, torch.Tensor]:
        """The SP and ACP losses (Eq. 9a, 9b with their entropy terms) on one draw of the composed policy, one graph.

        The reference update, written as the paper writes it. ``f`` are the encoder's features of s, used detached
        (computed if absent). One action per state, as Algorithm 1 draws it: a_hat ~ pi_phi(. | s),
        delta ~ pi_psi(. | s, a_hat), a = h(a_hat, delta); the dense and the sparse members of the critic ensemble at
        a give Q(s, a) and Q_s(s, a). Both losses are functions of phi and psi alike; which policy each one trains is
        decided by :meth:`policy_gradients`, which differentiates each with respect to its own policy's parameters.
        """
        alpha_sp = self.log_alpha_sp.detach().exp()[b.task]
        alpha_acp = self.log_alpha_acp.detach().exp()[b.task]
        lam = self.lagrange.value
        obs = (self.encoder(b.obs) if f is None else f).detach()

        a_hat, log_prob_sp = self.sp.sample(obs)  # a_hat ~ pi_phi(. | s)
        mean, log_std = self.acp(torch.cat([obs, a_hat], -1))
        delta, log_prob_acp = squashed_sample(mean, log_std)  # delta ~ pi_psi(. | s, a_hat)
        a = self.edit(a_hat, delta)  # Eq. 10 (or the ablation's h)
        q_edit = self.critic(obs, a, DENSE).min(0).values  # Q(s, a; theta), the min of the dense twin
        q_sparse_edit = self.critic(obs, a, SPARSE).min(0).values  # Q_s(s, a; theta_s), the sparse twin's
        distance, active = self.distance(obs, a_hat, a, q_edit)  # d(a, a_hat), a_hat a constant in it

        sp_value = (alpha_sp * log_prob_sp - q_edit).mean()  # Eq. 9a: max_phi E[Q(s, a)] + SP entropy
        acp_value = (alpha_acp * log_prob_acp + distance - lam * q_sparse_edit).mean()  # Eq. 9b + ACP entropy
        return {
            "sp_loss": sp_value, "acp_loss": acp_value,
            "log_prob_sp": log_prob_sp, "log_prob_acp": log_prob_acp, "delta": delta, "distance": distance,
            "hinge_active": active.mean(), "q_edit": q_edit, "q_sparse_edit": q_sparse_edit,
            "delta_det": torch.tanh(mean.detach()), "clip_saturation": (a.detach().abs() >= 1.0).float().mean(),
        }

    def policy_gradients(self, losses: dict[str, torch.Tensor]) -> tuple[tuple[torch.Tensor, ...], ...]:
        """Eq. 9a's gradient in phi alone and Eq. 9b's in psi alone, from :meth:`policy_losses`' graph.

        * d(9a)/dphi reaches phi through a_hat directly (a = h(a_hat, delta)) and through the ACP's input
          (a_hat -> delta -> a); psi is held where it is, as no gradient of 9a in psi is taken.
        * d(9b)/dpsi: a_hat does not depend on psi, so it is a constant here, and so is the hinge's Q(s, a_hat).

        Neither reaches the critic, the temperatures or lambda: only the policies' parameters are asked for.
        """
        sp_params, acp_params = list(self.sp.parameters()), list(self.acp.parameters())
        sp_grads = torch.autograd.grad(losses["sp_loss"], sp_params, retain_graph=True)  # Eq. 9a into phi
        acp_grads = torch.autograd.grad(losses["acp_loss"], acp_params)  # Eq. 9b into psi
        return sp_grads, acp_grads

    def distance(self, obs: torch.Tensor, a_hat: torch.Tensor, a: torch.Tensor,
                 q_edit: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """d(a, a_hat) of Eq. 9b and where it is non-zero: Eq. 11's hinge max(0, Q(s, reference) - Q(s, a)), the
        reference a_hat or h(a_hat, 0) (``hinge_reference``) and its Q a constant, or ||a - a_hat||^2 with a_hat a
        constant (``distance = 'l2'``)."""
        if self.tsac.distance == "l2":
            distance = l2_distance(a, a_hat)
            return distance, (distance > 0).float()
        reference = a_hat.detach() if self.tsac.hinge_reference == "a_hat" else self.uncorrected(a_hat.detach())
        with torch.no_grad():
            q_reference = self.critic(obs, reference, DENSE).min(0).values
        return hinge_distance(q_reference, q_edit), (q_reference > q_edit.detach()).float()

    # -- the fused path: the reference's gradients from one pass of the critic ensemble -----------------------

    def fused_policy_losses(self, b: Batch, f: torch.Tensor | None = None) -> dict[str, torch.Tensor]:
        """The fused path: the reference's losses and gradients (Eq. 9a, 9b), each loss reaching only its own policy.

        ``f`` are the encoder's features of s, used detached (computed if absent).

        Both losses see the same sample a = h(a_hat, delta), delta ~ pi_psi(. | s, a_hat), one action per state as
        Algorithm 1 draws it, and one pass of the critic ensemble at a serves both:

        * the SP loss reaches phi through a_hat directly and through the ACP's input (a_hat -> delta -> a), with psi
          frozen: its delta is the ACP evaluated on the live a_hat with detached parameters;
        * the ACP loss reaches psi with a_hat held constant: its delta is the ACP on the detached a_hat;
        * both deltas share one noise draw, so they are the same number, and so are the two edited actions; the
          critic is evaluated once at that action, with dQ/da of every member (see :meth:`critic_at`), and each
          loss takes its Q-gradient through its own copy of a.
        """
        alpha_sp = self.log_alpha_sp.detach().exp()[b.task]
        alpha_acp = self.log_alpha_acp.detach().exp()[b.task]
        obs = (self.encoder(b.obs) if f is None else f).detach()

        a_hat, log_prob_sp = self.sp.sample(obs)
        fixed_hat = a_hat.detach()
        mean, log_std = self.acp(torch.cat([obs, fixed_hat], -1))
        frozen_acp = {name: p.detach() for name, p in self.acp.named_parameters()}
        mean_sp, log_std_sp = functional_call(self.acp, frozen_acp, (torch.cat([obs, a_hat], -1),))
        noise = torch.randn_like(mean)
        delta, log_prob_acp = squashed_sample(mean, log_std, noise)
        delta_sp, _ = squashed_sample(mean_sp, log_std_sp, noise)
        a = self.edit(fixed_hat, delta)  # psi's copy of the edited action
        a_sp = self.edit(a_hat, delta_sp)  # phi's copy, the same value

        q, dq_da = self.critic_at(obs, a.detach())
        q_edit, dense = q[DENSE].min(0)
        q_sparse_edit, sparse = q[SPARSE].min(0)
        grad_edit = _member_rows(dq_da[DENSE], dense)  # dQ(s, a)/da of the twin that gave the min
        grad_sparse = _member_rows(dq_da[SPARSE], sparse)
        lam = self.lagrange.value
        distance, active, grad_distance, distance_gradient = self.distance_terms(obs, fixed_hat, a, q_edit, grad_edit)
        sp_value = sp_loss(q_edit, log_prob_sp, alpha_sp)
        acp_value = acp_loss(distance, q_sparse_edit, lam, log_prob_acp, alpha_acp)
        n = len(a)
        # Each loss as its value plus a term of value zero whose gradient is the loss's: the Q-terms enter through
        # <dloss/da, a> with dloss/da from the critic pass above, the rest through the policies' own graphs.
        sp_grad_terms = (alpha_sp * log_prob_sp).mean() - (grad_edit * a_sp).sum() / n
        acp_grad_terms = (alpha_acp * log_prob_acp).mean() + ((grad_distance - lam * grad_sparse) * a).sum() / n
        if distance_gradient is not None:
            acp_grad_terms = acp_grad_terms + distance_gradient
        return {
            "sp_loss": _with_gradient(sp_value, sp_grad_terms), "acp_loss": _with_gradient(acp_value, acp_grad_terms),
            "log_prob_sp": log_prob_sp, "log_prob_acp": log_prob_acp, "delta": delta, "distance": distance,
            "hinge_active": active.mean(), "q_edit": q_edit, "q_sparse_edit": q_sparse_edit,
            "delta_det": torch.tanh(mean.detach()), "clip_saturation": (a.detach().abs() >= 1.0).float().mean(),
        }

    def hinge_terms(self, obs: torch.Tensor, fixed_hat: torch.Tensor, a: torch.Tensor, q_edit: torch.Tensor,
                    grad_edit: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, None]:
        """Eq. 11's d = max(0, Q(s, reference) - Q(s, a)), whether it is active, and dd/da (= -dQ/da where active);
        the reference is a_hat, or h(a_hat, 0) with ``hinge_reference='uncorrected'``, and carries no gradient."""
        reference = fixed_hat if self.tsac.hinge_reference == "a_hat" else self.uncorrected(fixed_hat)
        with torch.no_grad():
            q_hat = self.critic(obs, reference, DENSE).min(0).values
        active = (q_hat > q_edit).float()
        return hinge_distance(q_hat, q_edit), active, -active.unsqueeze(-1) * grad_edit, None

    def l2_terms(self, obs: torch.Tensor, fixed_hat: torch.Tensor, a: torch.Tensor, q_edit: torch.Tensor,
                 grad_edit: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]:
        """d = ||a - a_hat||^2, whether it is non-zero, no gradient through Q, and the term that carries its own
        gradient (through a)."""
        distance = l2_distance(a, fixed_hat)
        return distance, (distance > 0).float(), torch.zeros_like(grad_edit), distance.mean()

    def critic_at(self, obs: torch.Tensor, action: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Q of every critic member at (s, a), shape (members, B), and dQ_k(s, a)/da, shape (members, B, act_dim).

        One forward and one input-gradient pass of the ensemble; no gradient reaches the critic's parameters or
        ``obs``. Each member gets its own copy of the action, so one backward pass yields every member's gradient.
        """
        members = self.critic.members
        with torch.enable_grad():
            a = action.detach().unsqueeze(0).expand(members, -1, -1).clone().requires_grad_(True)
            x = obs.detach().unsqueeze(0).expand(members, -1, -1)
            q = self.critic(x, a)
            with torch.autocast(obs.device.type, enabled=False):  # the backward pass keeps the forward's dtypes
                (dq_da,) = torch.autograd.grad(q.sum(), a)
        return q.detach(), dq_da

    def update(self, batch: Batch) -> dict[str, torch.Tensor]:
        """Algorithm 1's iteration on one mini-batch: critics, lambda (batch mode), SP, ACP, temperatures, targets."""
        b, opt = batch.to(self.device), self.optimizers

        with self.autocast():
            f, f_next, f_next_target = self.encode(b)
            q = self.critic(f, b.action)
            target = self.critic_targets(b, f_next, f_next_target)  # Eq. 7: y for Q, y_s for Q_s
            loss_q = critic_loss(q[DENSE], target[DENSE])  # Eq. 7's TD error of Q(s, a; theta)
            loss_q_sparse = critic_loss(q[SPARSE], target[SPARSE])  # Eq. 7's on R^s, of Q_s(s, a; theta_s)
        apply_gradients(opt["critic"], loss_q + loss_q_sparse, self.critic_parameters(), self.grad_clip_of("critic"))

        if self.tsac.lambda_data == "batch":
            lagrange_grad = self.lagrange.step(b.sparse_reward)  # Eq. 12 on the mini-batch, then lambda's step
        else:
            lagrange_grad = self._rollout_lagrange_gradient  # Eq. 12 was taken on the rollout (observe)

        sp_params, acp_params = list(self.sp.parameters()), list(self.acp.parameters())
        if self.fused:
            with self.autocast():
                losses = self.fused_policy_losses(b, f)
            # Each fused loss reaches only its own policy, so one backward pass serves both.
            grads = torch.autograd.grad(losses["sp_loss"] + losses["acp_loss"], sp_params + acp_params)
            sp_grads, acp_grads = grads[:len(sp_params)], grads[len(sp_params):]
        else:
            with self.autocast():
                losses = self.policy_losses(b, f)  # Eq. 9a and 9b on one draw of the composed policy
            sp_grads, acp_grads = self.policy_gradients(losses)  # Eq. 9a into phi alone, Eq. 9b into psi alone
        step_optimizer(opt["sp"], sp_params, sp_grads, self.grad_clip_of("sp"))
        step_optimizer(opt["acp"], acp_params, acp_grads, self.grad_clip_of("acp"))

        # SAC's temperature loss for each policy's entropy term of Eq. 9: mean(alpha (-log pi - H_target)), per task
        loss_alpha_sp = temperature_loss(self.log_alpha_sp[b.task], losses["log_prob_sp"], self.sp_target_entropy)
        loss_alpha_acp = temperature_loss(self.log_alpha_acp[b.task], losses["log_prob_acp"],
                                          self.acp_target_entropy)
        apply_gradients(opt["alpha_sp"], loss_alpha_sp, [self.log_alpha_sp], self.grad_clip_of("alpha_sp"))
        if not self.tsac.acp_temperature_fixed:
            apply_gradients(opt["alpha_acp"], loss_alpha_acp, [self.log_alpha_acp], self.grad_clip_of("alpha_acp"))

        self.update_targets()
        d = {k: v.detach() for k, v in losses.items()}
        return self.report(self.Metrics(
            critic_loss=loss_q.detach(), sparse_critic_loss=loss_q_sparse.detach(),
            sp_loss=d["sp_loss"], acp_loss=d["acp_loss"], sp_temperature_loss=loss_alpha_sp.detach(),
            acp_temperature_loss=loss_alpha_acp.detach(), q=q[DENSE].detach().mean(),
            q_sparse=q[SPARSE].detach().mean(), lambda_=self.lagrange.value.clone(),
            lagrange_gradient=lagrange_grad.detach().clone(), delta_abs=d["delta"].abs().mean(),
            hinge_active=d["hinge_active"], distance=d["distance"].mean(),
            sp_entropy=-d["log_prob_sp"].mean(), acp_entropy=-d["log_prob_acp"].mean(),
            alpha_sp=self.log_alpha_sp.detach().exp()[b.task].mean(),
            alpha_acp=self.log_alpha_acp.detach().exp()[b.task].mean(),
            batch_reward=b.reward.mean(), batch_sparse_reward=b.sparse_reward.mean(),
            delta_det_abs=d["delta_det"].abs().mean(), clip_saturation=d["clip_saturation"],
        ))

    def temperatures(self) -> dict[str, np.ndarray]:
        return {"alpha_sp": self.log_alpha_sp.detach().exp().cpu().numpy(),
                "alpha_acp": self.log_alpha_acp.detach().exp().cpu().numpy()}


def _member_rows(values: torch.Tensor, member: torch.Tensor) -> torch.Tensor:
    """Row b of member ``member[b]``: (members, B, d) -> (B, d), as the min over members routes its gradient."""
    return values.gather(0, member.view(1, -1, 1).expand(1, -1, values.shape[-1])).squeeze(0)


def _with_gradient(value: torch.Tensor, gradient_terms: torch.Tensor) -> torch.Tensor:
    """``value`` (detached) as a number, with the gradient of ``gradient_terms``."""
    return value.detach() + gradient_terms - gradient_terms.detach()
