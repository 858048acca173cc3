import numpy as np
import pytest
import torch

from tsac_lite.algos.pcgrad import (
    LayerCalls,
    PCGradMTSAC,
    one_pass_task_gradients,
    per_task_gradients,
    per_task_mean,
    project_conflicting,
    projection_weights,
)
from tsac_lite.algos.sac import MTSAC
from tsac_lite.run.config import SACConfig


def test_conflicting_gradients_are_projected_by_hand():
    g1, g2 = torch.tensor([1.0, 0.0]), torch.tensor([-1.0, 1.0])  # g1 . g2 = -1 < 0
    out = project_conflicting(torch.stack([g1, g2]))
    # g1 - (g1.g2)/|g2|^2 g2 = [1, 0] + 0.5 [-1, 1] = [0.5, 0.5]; g2 - (g2.g1)/|g1|^2 g1 = [-1, 1] + [1, 0] = [0, 1]
    torch.testing.assert_close(out, (torch.tensor([0.5, 0.5]) + torch.tensor([0.0, 1.0])) / 2)


def test_non_conflicting_gradients_are_averaged_unchanged():
    grads = torch.tensor([[1.0, 2.0], [0.5, 0.1], [3.0, 0.0]])
    torch.testing.assert_close(project_conflicting(grads), grads.mean(0))


def test_projection_removes_the_conflict_and_order_is_random():
    g = torch.tensor([[1.0, 0.0, 0.0], [-1.0, 1.0, 0.0], [-1.0, -1.0, 1.0]])
    results = {tuple(project_conflicting(g, torch.Generator().manual_seed(s)).round(decimals=5).tolist())
               for s in range(20)}
    assert len(results) > 1  # with three mutually conflicting tasks the visiting order matters


# Three tasks that all conflict pairwise, chosen so that the visiting order, projecting against the original g_j
# rather than the already projected one, and testing the running g_i' rather than the original g_i each change the
# result.
CONFLICTING = [[2.0, 0.0, 1.0], [-1.0, 1.0, 0.0], [-1.0, -2.0, 1.0]]


def _pcgrad_by_hand(grads, orders):
    """Yu et al. (2020), Algorithm 1, in plain numpy: task i visits the others in ``orders[i]``, projecting its running
    g_i' off each original g_j it conflicts with; the mean over tasks."""
    g = np.asarray(grads, dtype=np.float64)
    out = []
    for i, order in enumerate(orders):
        gi = g[i].copy()
        for j in order:
            if j != i and gi @ g[j] < 0:
                gi = gi - (gi @ g[j]) / (g[j] @ g[j]) * g[j]
        out.append(gi)
    return np.mean(out, axis=0)


def _fixed_randperm(monkeypatch, orders):
    """Make torch.randperm hand out ``orders`` in turn (one per task) and record what it was asked."""
    queue, calls = list(orders), []

    def randperm(n, generator=None, **kwargs):
        calls.append((n, generator))
        return torch.tensor(queue.pop(0))

    monkeypatch.setattr(torch, "randperm", randperm)
    return calls


@pytest.mark.parametrize("order, expected", [
    # Order (0, 1, 2), by hand with fractions: g_0' = (2/3, 1/3, 4/3), g_1' = (-13/30, 8/15, 19/30),
    # g_2' = (-13/10, -13/10, 6/5).
    ((0, 1, 2), [-16 / 45, -13 / 90, 19 / 18]),
    # Order (2, 1, 0): g_0' = (3/4, 3/4, 7/6), g_1' = (-3/10, 2/3, 3/5), g_2' = (-7/10, -3/2, 7/5).
    ((2, 1, 0), [-1 / 12, -1 / 36, 19 / 18]),
])
def test_projection_in_a_fixed_order_matches_pcgrad_by_hand(monkeypatch, order, expected):
    g = torch.Generator().manual_seed(0)
    calls = _fixed_randperm(monkeypatch, [order] * 3)
    got = project_conflicting(torch.tensor(CONFLICTING, dtype=torch.float64), g)
    np.testing.assert_allclose(_pcgrad_by_hand(CONFLICTING, [order] * 3), expected, rtol=0, atol=1e-12)
    np.testing.assert_allclose(got.numpy(), expected, rtol=0, atol=1e-12)
    assert calls == [(3, g)] * 3  # one random order per task, drawn from the caller's generator


def test_each_task_visits_the_others_in_its_own_order(monkeypatch):
    orders = [(0, 1, 2), (2, 1, 0), (0, 1, 2)]  # task 0 visits 1 then 2, task 1 visits 2 then 0, task 2: 0 then 1
    _fixed_randperm(monkeypatch, orders)
    got = project_conflicting(torch.tensor(CONFLICTING, dtype=torch.float64))
    np.testing.assert_allclose(got.numpy(), _pcgrad_by_hand(CONFLICTING, orders), rtol=0, atol=1e-12)
    # which is neither of the results of one order shared by all tasks: the per-task orders are what was used
    for shared in set(orders):
        assert not np.allclose(got.numpy(), _pcgrad_by_hand(CONFLICTING, [shared] * 3))


def test_per_task_mean_and_gradients_agree_across_methods():
    values = torch.tensor([1.0, 3.0, 10.0, 2.0])
    torch.testing.assert_close(per_task_mean(values, torch.tensor([0, 0, 1, 2]), 4), torch.tensor([2.0, 10, 2, 0]))
    w = torch.tensor([1.0, -2.0], requires_grad=True)
    x = torch.tensor([[1.0, 2.0], [3.0, 1.0], [0.5, 0.5]])
    task = torch.tensor([0, 1, 1])
    losses = per_task_mean((x @ w) ** 2, task, 2)
    expected = torch.stack([2 * (x[0] @ w) * x[0], (2 * (x[1] @ w) * x[1] + 2 * (x[2] @ w) * x[2]) / 2])
    torch.testing.assert_close(per_task_gradients(losses, [w], "loop"), expected)
    losses = per_task_mean((x @ w) ** 2, task, 2)
    torch.testing.assert_close(per_task_gradients(losses, [w], "batched"), expected)
    with pytest.raises(ValueError, match="'batched', 'loop'"):
        per_task_gradients(losses, [w], "vmap")


def test_with_one_task_pcgrad_is_plain_mtsac():
    cfg = SACConfig(hidden_sizes=(16,))
    torch.manual_seed(0)
    plain = MTSAC(5, 2, 1, cfg)
    torch.manual_seed(0)
    surgery = PCGradMTSAC(5, 2, 1, cfg)
    g = torch.Generator().manual_seed(1)
    from tsac_lite.algos.contract import Batch

    b = Batch(obs=torch.randn(8, 5, generator=g), action=torch.rand(8, 2, generator=g),
              reward=torch.rand(8, generator=g), sparse_reward=torch.zeros(8),
              next_obs=torch.randn(8, 5, generator=g), terminal=torch.zeros(8), task=torch.zeros(8, dtype=torch.long))
    torch.manual_seed(2)
    plain.update(b)
    torch.manual_seed(2)
    surgery.update(b)
    for p, q in zip(plain.parameters(), surgery.parameters()):
        torch.testing.assert_close(p, q, rtol=1e-5, atol=1e-6)


def test_pcgrad_update_differs_from_mtsac_when_tasks_conflict():
    """Two tasks with the same states and actions but opposite rewards pull the critic in opposite directions."""
    from tsac_lite.algos.contract import Batch

    cfg = SACConfig(hidden_sizes=(16,))
    g = torch.Generator().manual_seed(3)
    obs, action, nxt = torch.randn(4, 6, generator=g), torch.rand(4, 2, generator=g), torch.randn(4, 6, generator=g)
    b = Batch(obs=obs.repeat(2, 1), action=action.repeat(2, 1), reward=torch.tensor([10.0] * 4 + [-10.0] * 4),
              sparse_reward=torch.zeros(8), next_obs=nxt.repeat(2, 1), terminal=torch.ones(8),
              task=torch.tensor([0] * 4 + [1] * 4))
    dots = []
    for cls in (MTSAC, PCGradMTSAC):
        torch.manual_seed(0)
        agent = cls(6, 2, 2, cfg)
        params = list(agent.critic.parameters())
        # Terminal transitions: each task's critic loss is mean (Q_k(s, a) - r)^2, computed here independently.
        per_sample = (agent.critic(b.obs, b.action) - b.reward).pow(2).sum(0)
        task_grads = per_task_gradients(per_task_mean(per_sample, b.task, 2), params, "loop")
        assert task_grads[0] @ task_grads[1] < 0  # the tasks conflict
        torch.manual_seed(2)
        agent.update(b)
        applied = torch.cat([p.grad.reshape(-1) for p in params])
        dots.append(task_grads @ applied)
    assert dots[0].min() < 0  # MT-SAC's mean gradient increases one task's loss to first order
    assert dots[1].min() >= -1e-6 * dots[1].abs().max()  # PCGrad's does not (two tasks: g . g_i >= 0 for both)


def test_both_gradient_methods_are_config_options_and_give_the_same_update():
    from tsac_lite.algos.contract import Batch
    from tsac_lite.run.agents import make_agent
    from tsac_lite.run.config import ConfigError, PCGradConfig, TrainConfig

    batch = Batch(obs=torch.cat([torch.randn(6, 3), torch.eye(2).repeat_interleave(3, 0)], 1),
                  action=torch.rand(6, 2) * 2 - 1, reward=torch.rand(6), sparse_reward=torch.zeros(6),
                  next_obs=torch.randn(6, 5), terminal=torch.zeros(6), task=torch.arange(2).repeat_interleave(3))
    states = []
    for method in ("one-pass", "loop", "batched"):
        torch.manual_seed(0)
        cfg = TrainConfig(algo="pcgrad", benchmark="MT10", sac=SACConfig(hidden_sizes=(8,)),
                          pcgrad=PCGradConfig(gradient_method=method))
        agent = make_agent(cfg, 5, 2, 2)
        assert agent.pcgrad.gradient_method == method
        agent.update(batch)
        states.append(agent.state_dict())
    for other in states[1:]:
        for k in states[0]:
            torch.testing.assert_close(states[0][k], other[k], rtol=1e-5, atol=1e-6)
    assert PCGradConfig().gradient_method == "one-pass"
    with pytest.raises(ConfigError, match="pcgrad.gradient_method: 'vmap'"):
        PCGradConfig(gradient_method="vmap").validate()


class _TaskSignCritic(torch.nn.Module):
    """Twin critics Q_m(s, a) = w_m * c_k * a_0 for the task k of the state's one-hot (the last three numbers), with
    c = (1, -1, 0.5): task 0 values a large first action, task 1 a small one, so their actor gradients conflict."""

    def __init__(self):
        super().__init__()
        self.w = torch.nn.Parameter(torch.tensor([[5.0], [4.0]]))

    def forward(self, obs, action, members=slice(None)):
        return self.w[members] * (obs[:, -3:] @ torch.tensor([1.0, -1.0, 0.5]) * action[:, 0])


def test_every_loss_of_a_three_task_update_steps_with_pcgrad_of_its_own_task_gradients(monkeypatch):
    """Critic, actor and temperature losses each step with Algorithm 1 of Yu et al. (2020) applied to the gradients
    of that loss's per-task means, computed here one task at a time and projected in numpy with fixed orders."""
    import tsac_lite.algos.pcgrad as pcgrad_module
    from tsac_lite.algos.contract import Batch

    class TaskSignPCGrad(PCGradMTSAC):
        def make_critic(self, in_dim, act_dim):
            return _TaskSignCritic()

    orders = [(1, 2, 0), (2, 0, 1), (0, 1, 2)]  # task i visits the others in orders[i], for every loss
    calls = iter(range(10**6))
    monkeypatch.setattr(torch, "randperm", lambda n, generator=None, **kw: torch.tensor(orders[next(calls) % 3]))
    torch.manual_seed(0)
    agent = TaskSignPCGrad(6, 2, 3, SACConfig(hidden_sizes=(16,), init_temperature=0.01))  # Q drives the actor
    names = {id(opt): name for name, opt in agent.optimizers.items()}
    expected_params = {"critic": agent.critic_parameters(), "actor": list(agent.actor.parameters()),
                       "alpha": [agent.log_alpha]}
    by_hand, plain_mean, applied, conflicts = {}, {}, {}, {}
    original_apply = PCGradMTSAC.apply_loss

    def apply_loss(self, name, per_sample, task, params):
        def flat(loss):
            grads = torch.autograd.grad(loss, params, retain_graph=True, allow_unused=True)
            return torch.cat([(g if g is not None else torch.zeros_like(p)).reshape(-1).double()
                              for g, p in zip(grads, params)]).numpy()

        rows = np.stack([flat(per_sample[task == k].mean()) for k in range(3)])
        conflicts[name] = any(rows[i] @ rows[j] < 0 for i in range(3) for j in range(i))
        by_hand[name] = _pcgrad_by_hand(rows, orders)
        plain_mean[name] = flat(per_sample.mean())  # what MT-SAC would step with
        return original_apply(self, name, per_sample, task, params)

    def step_optimizer(optimizer, params, grads, grad_clip=None):
        name = names[id(optimizer)]
        assert [id(p) for p in params] == [id(p) for p in expected_params[name]]
        applied[name] = torch.cat([g.reshape(-1) for g in grads]).double().numpy()

    monkeypatch.setattr(PCGradMTSAC, "apply_loss", apply_loss)
    monkeypatch.setattr(pcgrad_module, "step_optimizer", step_optimizer)
    g = torch.Generator().manual_seed(4)
    task = torch.tensor([0, 0, 1, 1, 1, 2, 2, 2, 2])  # unequal counts: the mean of task means is not the batch mean
    onehot = torch.eye(3)[task]
    b = Batch(obs=torch.cat([torch.randn(9, 3, generator=g), onehot], 1), action=torch.rand(9, 2, generator=g) * 2 - 1,
              reward=torch.tensor([100.0, -100.0, 0.0])[task], sparse_reward=torch.zeros(9),
              next_obs=torch.cat([torch.randn(9, 3, generator=g), onehot], 1), terminal=torch.zeros(9), task=task)
    agent.update(b)
    assert set(applied) == set(by_hand) == {"critic", "actor", "alpha"}
    assert conflicts["critic"] and conflicts["actor"]  # the projection changes both networks' steps
    for name in applied:
        np.testing.assert_allclose(applied[name], by_hand[name], rtol=1e-4, atol=1e-6, err_msg=name)
        assert not np.allclose(applied[name], plain_mean[name], rtol=1e-3, atol=1e-6), name


def _mtsac_losses(agent, batch):
    """MT-SAC's per-sample critic and actor losses on ``batch``, with the forward passes recorded by a LayerCalls."""
    from tsac_lite.algos.sac import actor_loss, critic_loss

    calls = LayerCalls(agent.actor, agent.critic)
    calls.recording = True
    f = agent.encoder(batch.obs)
    critic = critic_loss(agent.critic(f, batch.action), batch.reward, per_sample=True)
    action, log_prob = agent.actor.sample(f)
    actor = actor_loss(agent.critic(f, action).min(0).values, log_prob, torch.full_like(log_prob, 0.1),
                       per_sample=True)
    calls.recording = False
    return calls, critic, actor


@pytest.mark.parametrize("task", [
    torch.arange(3).repeat_interleave(4),  # sorted, equal counts: one product per layer
    torch.tensor([2, 0, 1, 0, 2, 2, 1, 0, 0, 2, 1, 0]),  # shuffled, equal counts
    torch.tensor([2, 0, 0, 0, 2, 2, 0, 0, 0, 2, 2, 0]),  # unequal, and task 1 absent: its gradient is zero
])
def test_one_pass_task_gradients_are_each_tasks_own_gradients(task):
    """Per-task gradients from one backward pass to the linear layers' outputs, against one autograd pass per task
    through the whole graph, for both losses of both networks; the critic's actor-loss pass is recorded too and
    must not leak into the actor's gradients."""
    torch.manual_seed(0)
    agent = MTSAC(5, 2, 3, SACConfig(hidden_sizes=(8, 8)))
    g = torch.Generator().manual_seed(5)
    from tsac_lite.algos.contract import Batch

    n = len(task)
    batch = Batch(obs=torch.randn(n, 5, generator=g), action=torch.rand(n, 2, generator=g) * 2 - 1,
                  reward=torch.randn(n, generator=g), sparse_reward=torch.zeros(n), next_obs=torch.randn(n, 5),
                  terminal=torch.zeros(n), task=task)
    for which, params in (("critic", list(agent.critic.parameters())), ("actor", list(agent.actor.parameters()))):
        torch.manual_seed(1)
        calls, critic, actor = _mtsac_losses(agent, batch)
        per_sample = critic if which == "critic" else actor
        expected = []
        for k in range(3):
            rows = per_sample[task == k]
            loss = rows.mean() if len(rows) else per_sample.sum() * 0.0
            grads = torch.autograd.grad(loss, params, retain_graph=True, allow_unused=True)
            expected.append(torch.cat([(gr if gr is not None else torch.zeros_like(p)).reshape(-1)
                                       for gr, p in zip(grads, params)]))
        got = torch.cat(one_pass_task_gradients(per_sample, task, 3, params, calls), dim=1)
        torch.testing.assert_close(got, torch.stack(expected), rtol=1e-5, atol=1e-6)
        assert (got.abs().sum(1) > 0).tolist() == [bool((task == k).any()) for k in range(3)]


def test_one_pass_refuses_what_it_cannot_split_by_task():
    torch.manual_seed(0)
    agent = MTSAC(5, 2, 2, SACConfig(hidden_sizes=(8,)))
    calls = LayerCalls(agent.critic, agent.actor)
    calls.recording = True
    with pytest.raises(ValueError, match="every member of an EnsembleLinear"):  # the members slice by position
        agent.critic(torch.randn(4, 5), torch.rand(4, 2), members=slice(0, 1))
    with pytest.raises(ValueError, match="every member of an EnsembleLinear"):  # and by keyword
        agent.critic.layers[0](torch.randn(4, 7), members=slice(0, 1))
    actor = list(agent.actor.parameters())
    task = torch.tensor([0, 1])
    calls.calls.clear()
    per_sample = agent.actor.net(torch.randn(2, 3, 5)).sum((1, 2))  # a 3-D input: its rows are not transitions
    with pytest.raises(ValueError, match="one row per transition"):
        one_pass_task_gradients(per_sample, task, 2, actor, calls)
    calls.calls.clear()
    obs, next_obs = torch.randn(2, 5), torch.randn(2, 5)
    both = agent.actor.net(torch.cat([obs, next_obs]))  # two rows per transition in one call
    with pytest.raises(ValueError, match=r"one row per transition \(2\)"):
        one_pass_task_gradients(both[:2].sum(1) + both[2:].sum(1), task, 2, actor, calls)
    calls.calls.clear()
    calls.recording = False  # a forward pass the recorder did not see: no gradient may come out as zeros
    with pytest.raises(ValueError, match="no recorded forward pass"):
        one_pass_task_gradients(agent.actor.net(obs).sum(1), task, 2, actor, calls)


def _applied_gradients(monkeypatch, method, batch, copy_first=False):
    """The gradients each optimiser of a fresh PCGrad agent (EnsembleLinear critic, MLP actor) steps with in one
    update by ``method``, and the agent's recorder afterwards."""
    import copy

    import tsac_lite.algos.pcgrad as pcgrad_module
    from tsac_lite.run.config import PCGradConfig

    torch.manual_seed(0)
    agent = PCGradMTSAC(5, 2, 3, SACConfig(hidden_sizes=(8, 8)), pcgrad=PCGradConfig(gradient_method=method))
    if copy_first:
        agent = copy.deepcopy(agent)
    names = {id(opt): name for name, opt in agent.optimizers.items()}
    applied = {}
    from tsac_lite.algos.sac import step_optimizer as original  # not a wrapper an earlier call left in place

    def step_optimizer(optimizer, params, grads, grad_clip=None):
        grads = list(grads)
        applied[names[id(optimizer)]] = torch.cat([g.reshape(-1) for g in grads])
        original(optimizer, params, grads, grad_clip)

    monkeypatch.setattr(pcgrad_module, "step_optimizer", step_optimizer)
    torch.manual_seed(2)
    agent.update(batch)
    return applied, agent


def test_one_pass_steps_with_the_loops_gradients_and_leaves_nothing_recorded(monkeypatch):
    """The gradients each loss steps with (not only the parameters after Adam's first, sign-like step), by one-pass
    against the loop; also on a deep copy of the agent, whose recorder watches the copy's layers."""
    from tsac_lite.algos.contract import Batch

    g = torch.Generator().manual_seed(6)
    task = torch.tensor([1, 0, 2, 2, 0, 1, 1, 0, 2, 0, 1, 2])
    batch = Batch(obs=torch.randn(12, 5, generator=g), action=torch.rand(12, 2, generator=g) * 2 - 1,
                  reward=torch.tensor([5.0, -5.0, 1.0])[task], sparse_reward=torch.zeros(12),
                  next_obs=torch.randn(12, 5, generator=g), terminal=torch.zeros(12), task=task)
    loop, _ = _applied_gradients(monkeypatch, "loop", batch)
    for copy_first in (False, True):
        one_pass, agent = _applied_gradients(monkeypatch, "one-pass", batch, copy_first)
        assert set(one_pass) == set(loop) == {"critic", "actor", "alpha"}
        for name in loop:
            torch.testing.assert_close(one_pass[name], loop[name], rtol=1e-5, atol=1e-7, msg=name)
        assert agent.layer_calls.calls == [] and not agent.layer_calls.recording
        assert set(agent.layer_calls.owners()) == {id(p) for p in [*agent.actor.parameters(),
                                                                  *agent.critic.parameters()]}
    with pytest.raises(AttributeError):
        agent.update(None)  # an update that fails still stops recording and forgets its calls
    assert agent.layer_calls.calls == [] and not agent.layer_calls.recording


def test_projection_weights_recombine_the_task_gradients_into_pcgrads_update(monkeypatch):
    _fixed_randperm(monkeypatch, [(0, 1, 2)] * 3)
    g = torch.tensor(CONFLICTING, dtype=torch.float64)
    w = projection_weights(g @ g.T)
    # By hand from the fractions of the order (0, 1, 2) above: the mean (-16/45, -13/90, 19/18) solved for w.
    np.testing.assert_allclose((w @ g).numpy(), [-16 / 45, -13 / 90, 19 / 18], rtol=0, atol=1e-12)
    assert w.shape == (3,) and not torch.allclose(w, torch.full((3,), 1 / 3, dtype=torch.float64))
