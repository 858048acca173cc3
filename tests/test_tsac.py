import dataclasses

import numpy as np
import pytest
import torch

from tsac_lite.algos import editing
from tsac_lite.algos.contract import Batch
from tsac_lite.algos.editing import EDITING_FUNCTIONS
from tsac_lite.algos.lagrangian import LagrangeMultiplier, lagrange_gradient
from tsac_lite.algos.networks import squashed_sample
from tsac_lite.algos.tsac import DENSE, SPARSE, TSAC, acp_loss, sp_loss
from tsac_lite.run.config import ConfigError, SACConfig, TrainConfig, TSACConfig

A_HAT = torch.tensor([0.6, -0.2, 0.1, -0.9])
DELTA = torch.tensor([-0.5, 0.9, 0.3, -0.4])


# ---------------------------------------------------------------- editing functions (Eq. 10 and the ablation)

def test_sp_dominated_by_hand():
    # 2 a_hat + delta = [0.7, 0.5, 0.5, -2.2] -> clip to [-1, 1]
    torch.testing.assert_close(editing.sp_dominated(A_HAT, DELTA), torch.tensor([0.7, 0.5, 0.5, -1.0]))


def test_acp_dominated_by_hand():
    # a_hat + 2 delta = [-0.4, 1.6, 0.7, -1.7]
    torch.testing.assert_close(editing.acp_dominated(A_HAT, DELTA), torch.tensor([-0.4, 1.0, 0.7, -1.0]))


def test_equal_by_hand():
    # a_hat + delta = [0.1, 0.7, 0.4, -1.3]
    torch.testing.assert_close(editing.equal(A_HAT, DELTA), torch.tensor([0.1, 0.7, 0.4, -1.0]))


def test_softclip_by_hand_and_smooth():
    x = torch.tensor([0.7, 0.5, 0.5, -2.2])
    expected = torch.tensor([0.604368, 0.462117, 0.462117, -0.975743])  # tanh of x, computed separately
    torch.testing.assert_close(editing.softclip(A_HAT, DELTA), expected, atol=1e-6, rtol=0)
    torch.testing.assert_close(editing.softclip(A_HAT, DELTA, bound=2.0), 2.0 * torch.tanh(x / 2.0))
    a_hat = torch.tensor([0.9], requires_grad=True)
    editing.softclip(a_hat, torch.tensor([0.9])).sum().backward()
    assert a_hat.grad.item() > 0  # unlike the hard clip, gradient survives beyond the box
    a_hat2 = torch.tensor([0.9], requires_grad=True)
    editing.sp_dominated(a_hat2, torch.tensor([0.9])).sum().backward()
    assert a_hat2.grad.item() == 0


@pytest.mark.parametrize("name", list(editing.EDITING_FUNCTIONS))
def test_every_editing_function_stays_in_bounds(name):
    g = torch.Generator().manual_seed(0)
    a_hat, delta = torch.rand(1000, 4, generator=g) * 2 - 1, torch.rand(1000, 4, generator=g) * 2 - 1
    for bound in (1.0, 0.5):
        out = editing.EDITING_FUNCTIONS[name](a_hat * bound, delta * bound, bound)
        assert out.abs().max() <= bound


# ---------------------------------------------------------------- distances (Eq. 11)

def test_hinge_zero_and_nonzero_and_no_gradient_to_q_hat():
    q_hat = torch.tensor([5.0, 2.0, 3.0], requires_grad=True)
    q_edit = torch.tensor([4.0, 2.5, 3.0], requires_grad=True)
    d = editing.hinge_distance(q_hat, q_edit)
    torch.testing.assert_close(d, torch.tensor([1.0, 0.0, 0.0]))
    d.sum().backward()
    assert q_hat.grad is None
    torch.testing.assert_close(q_edit.grad, torch.tensor([-1.0, 0.0, 0.0]))


def test_l2_distance_by_hand():
    a, a_hat = torch.tensor([[0.5, -0.5]], requires_grad=True), torch.tensor([[0.0, 0.5]], requires_grad=True)
    d = editing.l2_distance(a, a_hat)
    assert d.item() == pytest.approx(0.25 + 1.0)
    d.sum().backward()
    assert a_hat.grad is None


# ---------------------------------------------------------------- Lagrange multiplier (Eq. 8b, 12)

def test_lagrange_gradient_is_mean_sparse_reward_plus_budget():
    assert lagrange_gradient(torch.tensor([1.0, 0.0, 0.0, 1.0]), budget=-0.3).item() == pytest.approx(0.2)


def test_lambda_grows_while_the_budget_is_missed_and_shrinks_to_zero_when_met():
    lam = LagrangeMultiplier(init=1.0, lr=0.1, budget=-0.5)
    grad = lam.step(torch.zeros(10))  # success 0 < 0.5: Lambda = -0.5
    assert grad.item() == pytest.approx(-0.5) and lam.value.item() == pytest.approx(1.05)
    lam.step(torch.ones(10))  # success 1 > 0.5: Lambda = +0.5
    assert lam.value.item() == pytest.approx(1.0)
    for _ in range(100):
        lam.step(torch.ones(10))
    assert lam.value.item() == 0.0  # projected onto lambda >= 0
    assert "value" in dict(lam.named_buffers())


def test_tsac_config_errors():
    for changes, message in [(dict(editing="mult"), "tsac.editing: 'mult' is not one of"),
                             (dict(budget=0.5), "tsac.budget: 0.5 must lie in \\[-1, 0\\]"),
                             (dict(lambda_init=-1.0), "tsac.lambda_init: -1.0"),
                             (dict(lambda_data="episode"), "tsac.lambda_data: 'episode'"),
                             (dict(entropy_in_targets="all"), "tsac.entropy_in_targets: 'all'")]:
        cfg = TrainConfig(algo="tsac", tsac=dataclasses.replace(TSACConfig(), **changes))
        with pytest.raises(ConfigError, match=message):
            cfg.validate()


# ---------------------------------------------------------------- losses (Eq. 9a, 9b) by hand

def test_sp_loss_by_hand():
    loss = sp_loss(torch.tensor([2.0, 4.0]), torch.tensor([-1.0, 1.0]), torch.tensor([0.5, 0.5]))
    assert loss.item() == pytest.approx(((-0.5 - 2.0) + (0.5 - 4.0)) / 2)


def test_acp_loss_by_hand():
    # mean(alpha_acp log pi_acp + d - lambda Q_s)
    loss = acp_loss(distance=torch.tensor([1.0, 0.0]), q_sparse_edit=torch.tensor([3.0, 5.0]),
                    lam=torch.tensor(2.0), log_prob_acp=torch.tensor([-2.0, 0.5]), alpha_acp=torch.tensor([0.1, 0.1]))
    assert loss.item() == pytest.approx(((-0.2 + 1.0 - 6.0) + (0.05 + 0.0 - 10.0)) / 2)


# ---------------------------------------------------------------- the agent

def tsac_agent(**tsac):
    torch.manual_seed(0)
    return TSAC(8, 4, 2, SACConfig(hidden_sizes=(16, 16)), TSACConfig(**tsac))


def batch(n=12, seed=0) -> Batch:
    g = torch.Generator().manual_seed(seed)
    return Batch(obs=torch.randn(n, 8, generator=g), action=torch.rand(n, 4, generator=g) * 2 - 1,
                 reward=torch.rand(n, generator=g) * 10, sparse_reward=(torch.arange(n) % 3 == 0).float(),
                 next_obs=torch.randn(n, 8, generator=g), terminal=(torch.arange(n) == 5).float(),
                 task=torch.arange(n) % 2)


@pytest.mark.parametrize("terms", ["none", "sp", "acp", "both"])
def test_critic_targets_recomputed_independently(terms):
    """Eq. 7 for both critics: y_s = r_s + gamma (1 - d) min Q_s', y = c r + gamma (1 - d) (min Q' - entropy), with
    the target critic (moved away from the online one, so that reading the wrong one shows), a reward scale c and a
    discount other than the defaults, and temperatures that differ by task; the sparse reward is never scaled."""
    torch.manual_seed(0)
    agent = TSAC(8, 4, 2, SACConfig(hidden_sizes=(16, 16), reward_scale=3.0, gamma=0.9),
                 TSACConfig(entropy_in_targets=terms))
    b = batch()
    with torch.no_grad():
        for p in agent.critic_target.parameters():
            p.add_(torch.randn_like(p) * 0.5)
        agent.log_alpha_sp.copy_(torch.tensor([0.3, -1.0]))
        agent.log_alpha_acp.copy_(torch.tensor([-2.0, 0.5]))
    torch.manual_seed(3)
    target = agent.critic_targets(b)
    torch.manual_seed(3)
    with torch.no_grad():
        a_hat, lp_sp = agent.sp.sample(b.next_obs)
        delta, lp_acp = agent.acp.sample(torch.cat([b.next_obs, a_hat], -1))
        a = torch.clamp(2 * a_hat + delta, -1, 1)
        qs = agent.critic_target(b.next_obs, a)
        assert not torch.allclose(qs, agent.critic(b.next_obs, a))  # the two critics tell apart
        alpha_sp = torch.tensor([0.3, -1.0]).exp()[b.task]
        alpha_acp = torch.tensor([-2.0, 0.5]).exp()[b.task]
        entropy = {"none": 0.0, "sp": alpha_sp * lp_sp, "acp": alpha_acp * lp_acp,
                   "both": alpha_sp * lp_sp + alpha_acp * lp_acp}[terms]
        y = 3.0 * b.reward + 0.9 * (1 - b.terminal) * (torch.minimum(qs[0], qs[1]) - entropy)
        y_s = b.sparse_reward + 0.9 * (1 - b.terminal) * torch.minimum(qs[2], qs[3])
    torch.testing.assert_close(target, torch.stack([y, y, y_s, y_s]))
    assert target[2, 5] == b.sparse_reward[5]  # terminal: no bootstrap


def _reach(loss, params):
    grads = torch.autograd.grad(loss, list(params), allow_unused=True, retain_graph=True)
    return any(g is not None and g.abs().sum() > 0 for g in grads)


def test_gradient_paths_of_the_policy_losses():
    """policy_gradients takes Eq. 9a's gradient in phi and Eq. 9b's in psi and nothing else; in the graph both losses
    also reach the other policy and the critic, which is why the update never asks for those gradients."""
    agent, b = tsac_agent(), batch()
    losses = agent.policy_losses(b)
    assert _reach(losses["sp_loss"], agent.acp.parameters())  # psi's value shapes delta, so 9a depends on it
    assert _reach(losses["acp_loss"], agent.critic.parameters())
    # Neither reaches the temperatures or lambda: both are constants of the losses.
    assert not _reach(losses["sp_loss"] + losses["acp_loss"], [agent.log_alpha_sp, agent.log_alpha_acp])
    sp_grads, acp_grads = agent.policy_gradients(losses)
    assert [g.shape for g in sp_grads] == [p.shape for p in agent.sp.parameters()]
    assert [g.shape for g in acp_grads] == [p.shape for p in agent.acp.parameters()]
    assert all(g.abs().sum() > 0 for g in sp_grads[-2:]) and all(g.abs().sum() > 0 for g in acp_grads[-2:])


def _updated(agent, b, seed=7):
    torch.manual_seed(seed)
    agent.update(b)
    return {name: p.detach().clone() for name, p in agent.named_parameters()}


def _assert_moved_only(runs, prefixes):
    """Every parameter outside ``prefixes`` ends bit for bit equal in both runs; those inside differ somewhere (Adam's
    first step is lr sign(g) where |g| >> eps, so one parameter can end equal under two different gradients)."""
    for name in runs[0]:
        if not name.startswith(prefixes):
            assert torch.equal(runs[0][name], runs[1][name]), name
    assert any(not torch.equal(runs[0][n], runs[1][n]) for n in runs[0] if n.startswith(prefixes)), prefixes


@pytest.mark.parametrize("fused", [False, True])
def test_each_policy_is_stepped_by_its_own_loss_alone(fused):
    """lambda enters Eq. 9b only: two updates from one state that differ in lambda alone step the SP identically and
    the ACP differently. alpha_sp enters Eq. 9a only (with no SP entropy term in the critic's target): two updates
    that differ in it alone step the ACP identically and the SP differently. The critics are stepped before the
    policies, by their own loss, and end equal both times. On the reference and on the fused path."""
    b = batch()
    for entropy in ("acp", "none"):
        runs = []
        for lam in (0.2, 5.0):
            agent = tsac_agent(entropy_in_targets=entropy, lambda_init=lam, lambda_lr=0.0)
            agent.fused = fused
            runs.append(_updated(agent, b))
        _assert_moved_only(runs, ("acp.",))
        runs = []
        for log_alpha in (-1.0, 1.0):
            agent = tsac_agent(entropy_in_targets=entropy)
            agent.fused = fused
            with torch.no_grad():
                agent.log_alpha_sp.fill_(log_alpha)
            runs.append(_updated(agent, b))
        _assert_moved_only(runs, ("sp.", "log_alpha_sp"))


def test_sp_gradient_also_flows_through_the_acp_input():
    """The SP gradient must include the path a_hat -> ACP input -> delta -> a (Fig. 3), psi being frozen."""
    agent, b = tsac_agent(editing="equal"), batch()
    params = list(agent.sp.parameters())
    torch.manual_seed(5)
    g_lib = torch.autograd.grad(agent.policy_losses(b)["sp_loss"], params)

    def manual(cut_acp_input: bool):
        torch.manual_seed(5)
        a_hat, lp = agent.sp.sample(b.obs)
        inp = a_hat.detach() if cut_acp_input else a_hat
        mean, log_std = agent.acp(torch.cat([b.obs, inp], -1))
        eps = torch.randn_like(mean)
        delta = torch.tanh(mean + log_std.exp() * eps)
        a = torch.clamp(a_hat + delta, -1, 1)
        q = agent.critic(b.obs, a)[DENSE].min(0).values
        alpha = agent.log_alpha_sp.exp()[b.task].detach()
        return torch.autograd.grad((alpha * lp - q).mean(), params)

    with_path, without_path = manual(False), manual(True)
    for g, w in zip(g_lib, with_path):
        torch.testing.assert_close(g, w, rtol=1e-4, atol=1e-6)
    assert any(not torch.allclose(w, c) for w, c in zip(with_path, without_path))


def test_critic_losses_reach_no_policy():
    agent, b = tsac_agent(), batch()
    target = agent.critic_targets(b)
    q = agent.critic(b.obs, b.action)
    from tsac_lite.algos.sac import critic_loss

    loss = critic_loss(q[DENSE], target[DENSE]) + critic_loss(q[SPARSE], target[SPARSE])
    assert _reach(loss, agent.critic.parameters())
    assert not _reach(loss, list(agent.sp.parameters()) + list(agent.acp.parameters()))


def test_acp_gradient_is_eq9b_by_hand_under_the_papers_editing():
    """The ACP's gradient of Eq. 9b under sp_dominated editing (the clip), rebuilt by hand from one draw: alpha_acp
    log pi_psi + relu(Q(s, a_hat) - Q(s, a)) - lambda Q_s(s, a), with Q(s, a_hat) a plain number (the hinge's
    reference: test_hinge_zero_and_nonzero_and_no_gradient_to_q_hat checks that it carries no gradient)."""
    agent, b = tsac_agent(), batch()
    params = list(agent.acp.parameters())
    torch.manual_seed(2)
    g_lib = torch.autograd.grad(agent.policy_losses(b)["acp_loss"], params)
    torch.manual_seed(2)
    a_hat, _ = agent.sp.sample(b.obs)  # one draw of a_hat, then one of delta's noise, shared by both losses
    a_hat = a_hat.detach()
    delta, lp = agent.acp.sample(torch.cat([b.obs, a_hat], -1))
    a = torch.clamp(2 * a_hat + delta, -1, 1)
    q = agent.critic(b.obs, a)
    q_edit, q_s = q[DENSE].min(0).values, q[SPARSE].min(0).values
    q_hat = agent.critic(b.obs, a_hat)[DENSE].min(0).values.detach().numpy()
    d = torch.relu(torch.as_tensor(q_hat) - q_edit)
    alpha = agent.log_alpha_acp.exp()[b.task].detach()
    manual = (alpha * lp + d - agent.lagrange.value * q_s).mean()
    for g, m in zip(g_lib, torch.autograd.grad(manual, params)):
        torch.testing.assert_close(g, m, rtol=1e-4, atol=1e-6)


def test_update_batch_mode_moves_lambda_by_eq12_and_both_temperature_sets():
    agent = tsac_agent(lambda_data="batch", lambda_lr=0.1, budget=-0.5)
    b = batch()
    before = {k: v.copy() for k, v in agent.temperatures().items()}
    metrics = agent.update(b)
    expected_grad = b.sparse_reward.mean().item() - 0.5
    assert metrics["lagrange_gradient"].item() == pytest.approx(expected_grad)
    assert agent.lagrange.value.item() == pytest.approx(1.0 - 0.1 * expected_grad)
    assert set(metrics) == set(agent.metric_names)
    after = agent.temperatures()
    assert set(after) == {"alpha_sp", "alpha_acp"}
    assert all((after[k] != before[k]).all() for k in after)
    agent.observe(torch.ones(2).numpy())  # batch mode: the rollout does not move lambda
    assert agent.lagrange.value.item() == pytest.approx(1.0 - 0.1 * expected_grad)


@pytest.mark.parametrize("target, direction", [(50.0, 1), (-50.0, -1)])
def test_each_temperature_moves_towards_its_own_entropy_target(target, direction):
    """alpha grows while the policy's entropy is below its target and shrinks while above (SAC's temperature rule,
    for the SP and the ACP each): a target far above any entropy of a 4-d squashed Gaussian raises both temperatures
    of every task in the batch, one far below lowers them; the other policy's target is left at its default."""
    for which in ("sp", "acp"):
        agent = tsac_agent(**{f"{which}_target_entropy": target})
        before = agent.temperatures()
        agent.update(batch())
        after = agent.temperatures()
        moved = np.sign(after[f"alpha_{which}"] - before[f"alpha_{which}"])
        assert (moved == direction).all(), (which, before, after)


def test_rollout_mode_moves_lambda_in_observe():
    agent = tsac_agent(lambda_data="rollout", lambda_lr=0.2, budget=-0.25)
    agent.observe(torch.tensor([1.0, 0.0]).numpy())  # Lambda = 0.5 - 0.25
    assert agent.lagrange.value.item() == pytest.approx(1.0 - 0.2 * 0.25)
    lam = agent.lagrange.value.item()
    metrics = agent.update(batch())
    assert agent.lagrange.value.item() == lam and metrics["lagrange_gradient"].item() == pytest.approx(0.25)


def test_executed_action_is_the_edited_one_and_deterministic_for_evaluation():
    agent = tsac_agent(editing="acp_dominated")
    obs = torch.randn(5, 8)
    with torch.no_grad():
        c = agent.compose(obs, deterministic=True)
        torch.testing.assert_close(c.action, torch.clamp(c.a_hat + 2 * c.delta, -1, 1))
        torch.testing.assert_close(c.a_hat, torch.tanh(agent.sp(obs)[0]))
        torch.testing.assert_close(c.delta, torch.tanh(agent.acp(torch.cat([obs, c.a_hat], -1))[0]))
    act = agent.act(obs.numpy(), deterministic=True)
    torch.testing.assert_close(torch.as_tensor(act), c.action)


def test_full_state_round_trip_keeps_lambda():
    a = tsac_agent(lambda_data="batch", lambda_lr=0.5)
    a.update(batch())
    b = tsac_agent()
    b.load_full_state(a.full_state())
    assert b.lagrange.value.item() == a.lagrange.value.item() != 1.0


# Each editing function written out here, independently of tsac_lite.algos.editing (A = 1).
EDITED_BY_HAND = {
    "sp_dominated": lambda a_hat, delta: torch.clamp(2 * a_hat + delta, -1, 1),
    "acp_dominated": lambda a_hat, delta: torch.clamp(a_hat + 2 * delta, -1, 1),
    "equal": lambda a_hat, delta: torch.clamp(a_hat + delta, -1, 1),
    "softclip": lambda a_hat, delta: torch.tanh(2 * a_hat + delta),
}


@pytest.mark.parametrize("editing", sorted(EDITED_BY_HAND))
@pytest.mark.parametrize("distance, reference", [("hinge", "a_hat"), ("hinge", "uncorrected"), ("l2", "a_hat")])
def test_policy_gradients_are_those_of_the_losses_written_out(distance, reference, editing):
    """policy_losses and policy_gradients against Eq. 9a and 9b written out here on the same draw, for every
    editing function, both distances and both hinge references: the values, d(9a)/dphi with psi's parameters
    detached (9a reaches phi through a_hat and through the ACP's input), and d(9b)/dpsi with a_hat detached everywhere
    and the hinge's reference Q a plain number."""
    assert set(EDITED_BY_HAND) == set(EDITING_FUNCTIONS)  # every editing function is covered
    agent, b = tsac_agent(editing=editing, distance=distance, hinge_reference=reference, lambda_init=0.7), batch()
    sp_params, acp_params = list(agent.sp.parameters()), list(agent.acp.parameters())
    torch.manual_seed(4)
    losses = agent.policy_losses(b)
    g_sp, g_acp = agent.policy_gradients(losses)

    h = EDITED_BY_HAND[editing]
    alpha_sp, alpha_acp = agent.log_alpha_sp.exp()[b.task].detach(), agent.log_alpha_acp.exp()[b.task].detach()
    torch.manual_seed(4)
    a_hat, lp_sp = agent.sp.sample(b.obs)
    eps = torch.randn(len(b), 4)  # delta's noise, drawn after a_hat's as the library draws it
    frozen_psi = {name: p.detach() for name, p in agent.acp.named_parameters()}
    mean, log_std = torch.func.functional_call(agent.acp, frozen_psi, (torch.cat([b.obs, a_hat], -1),))
    delta_sp, _ = squashed_sample(mean, log_std, eps)
    sp = (alpha_sp * lp_sp - agent.critic(b.obs, h(a_hat, delta_sp))[DENSE].min(0).values).mean()

    fixed_hat = a_hat.detach()
    delta, lp_acp = squashed_sample(*agent.acp(torch.cat([b.obs, fixed_hat], -1)), eps)
    a = h(fixed_hat, delta)
    q = agent.critic(b.obs, a)
    q_edit, q_s = q[DENSE].min(0).values, q[SPARSE].min(0).values
    if distance == "hinge":
        ref = fixed_hat if reference == "a_hat" else h(fixed_hat, torch.zeros_like(fixed_hat))
        d = torch.relu(torch.as_tensor(agent.critic(b.obs, ref)[DENSE].min(0).values.detach().numpy()) - q_edit)
    else:
        d = (a - fixed_hat).pow(2).sum(-1)
    acp = (alpha_acp * lp_acp + d - 0.7 * q_s).mean()
    assert losses["sp_loss"].item() == pytest.approx(sp.item(), rel=1e-6)
    assert losses["acp_loss"].item() == pytest.approx(acp.item(), rel=1e-6)
    for got, want in zip(g_sp, torch.autograd.grad(sp, sp_params)):
        torch.testing.assert_close(got, want, rtol=1e-5, atol=1e-7)
    for got, want in zip(g_acp, torch.autograd.grad(acp, acp_params)):
        torch.testing.assert_close(got, want, rtol=1e-5, atol=1e-7)


def test_the_fused_losses_each_reach_only_their_own_policy():
    """The fused path's losses are built so that autograd over everything gives each policy its own loss's gradient:
    the SP loss reaches phi and not psi, the ACP loss psi and not phi, neither the critic nor the temperatures."""
    agent, b = tsac_agent(), batch()
    losses = agent.fused_policy_losses(b)
    assert _reach(losses["sp_loss"], agent.sp.parameters())
    assert not _reach(losses["sp_loss"], agent.acp.parameters())
    assert _reach(losses["acp_loss"], agent.acp.parameters())
    assert not _reach(losses["acp_loss"], agent.sp.parameters())
    assert not _reach(losses["sp_loss"] + losses["acp_loss"],
                      list(agent.critic.parameters()) + [agent.log_alpha_sp, agent.log_alpha_acp])


@pytest.mark.parametrize("editing", sorted(EDITED_BY_HAND))
@pytest.mark.parametrize("distance, reference", [("hinge", "a_hat"), ("hinge", "uncorrected"), ("l2", "a_hat")])
@pytest.mark.parametrize("lambda_init", [0.0, 0.7])
def test_the_fused_path_gives_the_reference_gradients(distance, reference, editing, lambda_init):
    """What training runs (TSAC.fused) against the reference, on the same draw in fp32: every parameter's gradient of
    SP and ACP agrees to 1e-6 relative (the largest difference over the tensor's largest magnitude), the two loss
    values and the metrics the update logs agree too; for every editing function, both distances, both hinge
    references, with lambda zero and not."""
    agent = tsac_agent(editing=editing, distance=distance, hinge_reference=reference, lambda_init=lambda_init)
    b = batch(n=40, seed=3)
    with torch.no_grad():  # temperatures that differ by task, so that the per-task indexing counts
        agent.log_alpha_sp.copy_(torch.tensor([0.3, -1.0]))
        agent.log_alpha_acp.copy_(torch.tensor([-2.0, 0.5]))
    params = list(agent.sp.parameters()) + list(agent.acp.parameters())
    torch.manual_seed(11)
    reference_losses = agent.policy_losses(b)
    want = [g for grads in agent.policy_gradients(reference_losses) for g in grads]
    torch.manual_seed(11)
    fused_losses = agent.fused_policy_losses(b)
    got = torch.autograd.grad(fused_losses["sp_loss"] + fused_losses["acp_loss"], params)
    assert len(got) == len(want) == len(params)
    for (name, _), g, w in zip(list(agent.sp.named_parameters()) + list(agent.acp.named_parameters()), got, want):
        assert g.dtype == w.dtype == torch.float32
        scale = w.abs().max().item()
        assert scale > 0, name
        assert (g - w).abs().max().item() <= 1e-6 * scale, (name, (g - w).abs().max().item() / scale)
    for key in ("sp_loss", "acp_loss", "distance", "hinge_active", "q_edit", "q_sparse_edit", "delta", "delta_det",
                "log_prob_sp", "log_prob_acp", "clip_saturation"):
        torch.testing.assert_close(fused_losses[key].detach(), reference_losses[key].detach(), rtol=1e-6, atol=1e-6)


def test_training_runs_the_fused_path_and_the_reference_steps_alike():
    """TSAC.fused selects the path update takes; one update by each from one state ends with parameters equal to
    float rounding, and the gradients the SP's and the ACP's optimisers stepped with (left in ``.grad``) agree to 1e-6
    of each tensor's largest magnitude. The gradients are compared as well as the parameters because Adam's first
    step is about lr sign(g): parameters alone would miss a gradient of the right sign and the wrong size."""
    assert TSAC.fused
    ends, stepped = [], []
    for fused in (True, False):
        agent = tsac_agent(lambda_data="batch")
        agent.fused = fused
        ends.append(_updated(agent, batch()))
        stepped.append({f"{prefix}.{name}": p.grad.clone() for prefix, policy in (("sp", agent.sp), ("acp", agent.acp))
                        for name, p in policy.named_parameters()})
    for name in ends[0]:
        torch.testing.assert_close(ends[0][name], ends[1][name], rtol=1e-5, atol=1e-7)
    assert stepped[0].keys() == stepped[1].keys() and stepped[0]
    for name, g in stepped[0].items():
        scale = stepped[1][name].abs().max().item()
        assert scale > 0, name
        assert (g - stepped[1][name]).abs().max().item() <= 1e-6 * scale, name
