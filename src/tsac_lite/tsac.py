"""Task-Specific Action Correction (TSAC): a shared policy proposes, an action correction policy corrects.

Equation numbers refer to ``shared/paper/tsac.tex``:

* SP pi_phi(a_hat | s) and ACP pi_psi(delta | s, a_hat), both squashed Gaussians, reparameterised;
  the executed action is a = h(a_hat, delta) (Eq. 10 and the ablation's editing functions, ``tsac_lite.editing``).
* Critics (Eq. 7): a dense Q(s, a; theta) on R_i and a sparse Q_s(s, a; theta_s) on R_i^s, each a twin with targets,
  computed as one four-member ensemble (members 0-1 dense, 2-3 sparse) on the same transitions; the next action
  a' = h(a_hat', delta') comes from the composed policy.
* SP loss (Eq. 9a): maximise Q(s, h(a_hat, delta)) + SP entropy, over phi only; the gradient reaches phi through
  a_hat directly and through the ACP's input (a_hat -> delta -> a), while psi is not updated.
* ACP loss (Eq. 9b): maximise -d(a, a_hat) + lambda Q_s(s, a) + ACP entropy, over psi only, with a_hat held constant;
  d is the hinge of Eq. 11, whose Q(s, a_hat) carries no gradient.
* lambda (Eq. 8b, 12): projected gradient descent on mean(R_s) + c (``tsac_lite.lagrangian``).
* Two temperature sets, SP and ACP, one temperature per task each, with their own entropy targets.
"""

from __future__ import annotations

import copy
from typing import NamedTuple

import numpy as np
import torch
from torch.func import functional_call

from tsac_lite.config import SACConfig, TSACConfig
from tsac_lite.editing import EDITING_FUNCTIONS, hinge_distance, l2_distance
from tsac_lite.lagrangian import LagrangeMultiplier
from tsac_lite.networks import Critic, SquashedGaussianActor, squashed_sample
from tsac_lite.replay import Batch
from tsac_lite.sac import (
    Agent,
    actor_loss,
    apply_gradients,
    critic_loss,
    make_temperatures,
    step_optimizer,
    td_target,
    temperature_loss,
)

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

    metric_names = ("critic_loss", "sparse_critic_loss", "sp_loss", "acp_loss", "sp_temperature_loss",
                    "acp_temperature_loss", "q", "q_sparse", "lambda", "lagrange_gradient", "delta_abs",
                    "hinge_active", "distance", "sp_entropy", "acp_entropy", "alpha_sp", "alpha_acp",
                    "batch_reward", "batch_sparse_reward")

    def __init__(self, obs_dim: int, act_dim: int, num_tasks: int, cfg: SACConfig, tsac: TSACConfig,
                 device: torch.device | str = "cpu", encoder: torch.nn.Module | None = None):
        super().__init__(cfg, device, obs_dim, encoder)
        self.tsac, self.num_tasks, self.act_dim = tsac, num_tasks, act_dim
        self.edit = EDITING_FUNCTIONS[tsac.editing]
        default_entropy = float(-act_dim if cfg.target_entropy is None else cfg.target_entropy)
        self.sp_target_entropy = default_entropy if tsac.sp_target_entropy is None else tsac.sp_target_entropy
        self.acp_target_entropy = default_entropy if tsac.acp_target_entropy is None else tsac.acp_target_entropy
        bounds, feat = (cfg.log_std_min, cfg.log_std_max), self.encoder.out_dim
        self.sp = SquashedGaussianActor(feat, act_dim, cfg.hidden_sizes, *bounds)
        self.acp = SquashedGaussianActor(feat + act_dim, act_dim, cfg.hidden_sizes, *bounds)
        self.critic = Critic(feat, act_dim, cfg.hidden_sizes, members=4)
        self.critic_target = copy.deepcopy(self.critic).requires_grad_(False)
        self.log_alpha_sp = make_temperatures(num_tasks, cfg.init_temperature)
        self.log_alpha_acp = make_temperatures(num_tasks, cfg.init_temperature)
        self.lagrange = LagrangeMultiplier(tsac.lambda_init, tsac.lambda_lr, tsac.budget)
        self.to(self.device)
        self.optimizers = {"sp": self._adam(self.sp.parameters(), cfg.actor_lr),
                           "acp": self._adam(self.acp.parameters(), cfg.actor_lr),
                           "critic": self._adam(self.critic_parameters(), cfg.critic_lr),
                           "alpha_sp": self._adam([self.log_alpha_sp], cfg.alpha_lr),
                           "alpha_acp": self._adam([self.log_alpha_acp], cfg.alpha_lr)}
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
            terms = self.tsac.entropy_in_targets
            entropy = torch.zeros_like(b.reward)
            if terms in ("both", "sp"):
                entropy = entropy + self.log_alpha_sp.exp()[b.task] * nxt.log_prob_sp
            if terms in ("both", "acp"):
                entropy = entropy + self.log_alpha_acp.exp()[b.task] * nxt.log_prob_acp
            y = td_target(b.reward * cfg.reward_scale, b.terminal, next_q[DENSE].min(0).values - entropy, cfg.gamma)
            y_s = td_target(b.sparse_reward, b.terminal, next_q[SPARSE].min(0).values, cfg.gamma)
        return torch.stack([y, y, y_s, y_s])

    def policy_losses(self, b: Batch, f: torch.Tensor | None = None) -> dict[str, torch.Tensor]:
        """SP and ACP losses (Eq. 9a, 9b) on a batch, each reaching only its own policy's parameters.

        ``f`` are the encoder's features of s, used detached (computed if absent).

        The SP branch runs the ACP with its parameters detached: the gradient flows from Q through delta back into
        a_hat, but never into psi. The ACP branch feeds a detached a_hat: psi is trained with the proposal fixed.
        """
        alpha_sp = self.log_alpha_sp.detach().exp()[b.task]
        alpha_acp = self.log_alpha_acp.detach().exp()[b.task]
        obs = (self.encoder(b.obs) if f is None else f).detach()

        a_hat, log_prob_sp = self.sp.sample(obs)
        frozen_acp = {name: p.detach() for name, p in self.acp.named_parameters()}
        delta_sp, _ = squashed_sample(*functional_call(self.acp, frozen_acp, (torch.cat([obs, a_hat], -1),)))
        a_sp = self.edit(a_hat, delta_sp)

        fixed_hat = a_hat.detach()
        delta, log_prob_acp = self.acp.sample(torch.cat([obs, fixed_hat], -1))
        a = self.edit(fixed_hat, delta)

        q_sp_edit = self.critic(obs, a_sp, DENSE).min(0).values  # the SP branch needs the dense twin only
        q = self.critic(obs, a)
        q_edit, q_sparse_edit = q[DENSE].min(0).values, q[SPARSE].min(0).values
        if self.tsac.distance == "hinge":
            with torch.no_grad():
                q_hat = self.critic(obs, fixed_hat, DENSE).min(0).values
            distance = hinge_distance(q_hat, q_edit)
            active = (q_hat > q_edit).float().mean()
        else:
            distance = l2_distance(a, fixed_hat)
            active = (distance > 0).float().mean()
        lam = self.lagrange.value
        return {
            "sp_loss": sp_loss(q_sp_edit, log_prob_sp, alpha_sp),
            "acp_loss": acp_loss(distance, q_sparse_edit, lam, log_prob_acp, alpha_acp),
            "log_prob_sp": log_prob_sp, "log_prob_acp": log_prob_acp, "delta": delta, "distance": distance,
            "hinge_active": active, "q_edit": q_edit, "q_sparse_edit": q_sparse_edit,
        }

    def update(self, batch: Batch) -> dict[str, torch.Tensor]:
        """Algorithm 1's iteration on one mini-batch: critics, lambda (batch mode), SP, ACP, temperatures, targets."""
        cfg, b, opt = self.cfg, batch.to(self.device), self.optimizers

        f, f_next, f_next_target = self.encode(b)
        q = self.critic(f, b.action)
        target = self.critic_targets(b, f_next, f_next_target)
        loss_q = critic_loss(q[DENSE], target[DENSE])
        loss_q_sparse = critic_loss(q[SPARSE], target[SPARSE])
        apply_gradients(opt["critic"], loss_q + loss_q_sparse, self.critic_parameters(), cfg.grad_clip)

        if self.tsac.lambda_data == "batch":
            lagrange_grad = self.lagrange.step(b.sparse_reward)
        else:
            lagrange_grad = self._rollout_lagrange_gradient

        losses = self.policy_losses(b, f)
        sp_params, acp_params = list(self.sp.parameters()), list(self.acp.parameters())
        # Each loss reaches only its own policy (see policy_losses), so one backward pass serves both.
        grads = torch.autograd.grad(losses["sp_loss"] + losses["acp_loss"], sp_params + acp_params)
        step_optimizer(opt["sp"], sp_params, grads[:len(sp_params)], cfg.grad_clip)
        step_optimizer(opt["acp"], acp_params, grads[len(sp_params):], cfg.grad_clip)

        loss_alpha_sp = temperature_loss(self.log_alpha_sp[b.task], losses["log_prob_sp"], self.sp_target_entropy)
        loss_alpha_acp = temperature_loss(self.log_alpha_acp[b.task], losses["log_prob_acp"],
                                          self.acp_target_entropy)
        apply_gradients(opt["alpha_sp"], loss_alpha_sp, [self.log_alpha_sp])
        apply_gradients(opt["alpha_acp"], loss_alpha_acp, [self.log_alpha_acp])

        self.update_targets()
        d = {k: v.detach() for k, v in losses.items()}
        return {
            "critic_loss": loss_q.detach(), "sparse_critic_loss": loss_q_sparse.detach(),
            "sp_loss": d["sp_loss"], "acp_loss": d["acp_loss"], "sp_temperature_loss": loss_alpha_sp.detach(),
            "acp_temperature_loss": loss_alpha_acp.detach(), "q": q[DENSE].detach().mean(),
            "q_sparse": q[SPARSE].detach().mean(), "lambda": self.lagrange.value.clone(),
            "lagrange_gradient": lagrange_grad.detach().clone(), "delta_abs": d["delta"].abs().mean(),
            "hinge_active": d["hinge_active"], "distance": d["distance"].mean(),
            "sp_entropy": -d["log_prob_sp"].mean(), "acp_entropy": -d["log_prob_acp"].mean(),
            "alpha_sp": self.log_alpha_sp.detach().exp()[b.task].mean(),
            "alpha_acp": self.log_alpha_acp.detach().exp()[b.task].mean(),
            "batch_reward": b.reward.mean(), "batch_sparse_reward": b.sparse_reward.mean(),
        }

    def temperatures(self) -> dict[str, np.ndarray]:
        return {"alpha_sp": self.log_alpha_sp.detach().exp().cpu().numpy(),
                "alpha_acp": self.log_alpha_acp.detach().exp().cpu().numpy()}
