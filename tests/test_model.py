"""World model: KV-cached search inference against full forwards, per-task heads, latent norms."""
from __future__ import annotations

import random

import pytest
import torch
import torch.nn.functional as F

from unizero_mt.config import HeadSharing, LatentNorm, ModelConfig
from unizero_mt.model import Context, ContextWindow, WorldModel, start_search
from unizero_mt.model.heads import DecisionHead, TaskGroups

D, A, T, H, C = 32, 6, 3, 8, 3
ATOL = 2e-5


def small_cfg(**overrides) -> ModelConfig:
    base = dict(latent_dim=D, nlayer=2, nhead=4, dropout=0.1, encoder_channels=8, encoder_res_blocks=1,
                head_hidden=24, simnorm_dim=8)
    base.update(overrides)
    return ModelConfig(**base)


def perturb(module: torch.nn.Module, seed: int = 0) -> None:
    """Move every parameter off its init (zero-initialized last layers included) so outputs vary."""
    g = torch.Generator().manual_seed(seed)
    with torch.no_grad():
        for p in module.parameters():
            p.add_(torch.randn(p.shape, generator=g) * 0.1)


def make_model(seed: int = 0, **overrides) -> WorldModel:
    torch.manual_seed(seed)
    model = WorldModel(small_cfg(**overrides), num_tasks=T, num_actions=A, horizon=H)
    perturb(model, seed)
    return model.eval()


def frames(*shape: int, seed: int = 0) -> torch.Tensor:
    g = torch.Generator().manual_seed(seed)
    return torch.randint(0, 256, (*shape, 3, 64, 64), dtype=torch.uint8, generator=g)


@pytest.fixture(scope="module")
def model() -> WorldModel:
    return make_model()


# ---------------------------------------------------------------- support and latent norms

def test_support_transform_round_trips(model):
    s = model.support
    x = torch.cat([torch.linspace(-1e4, 1e4, 2001), torch.linspace(-2, 2, 401)])
    torch.testing.assert_close(s.inverse(s.transform(x)), x, rtol=1e-5, atol=1e-5)
    assert s.transform(torch.tensor([3.0])).item() == pytest.approx(1.0 + 0.003)


def test_two_hot_decodes_to_the_scalar(model):
    s = model.support
    x = torch.cat([torch.linspace(-2000, 2000, 801), torch.linspace(-1, 1, 201), torch.tensor([0.0, 0.37])])
    probs = s.two_hot(x)  # [N, bins]
    assert probs.shape == (x.numel(), s.bins)
    torch.testing.assert_close(probs.sum(-1), torch.ones(x.numel()))
    assert int((probs > 0).sum(-1).max()) <= 2
    torch.testing.assert_close(probs @ s.values(), s.transform(x), rtol=1e-5, atol=1e-5)
    torch.testing.assert_close(s.to_scalar(probs.log()), x, rtol=1e-4, atol=1e-4)
    clipped = s.two_hot(torch.tensor([1e7, -1e7]))
    assert clipped[0, -1] == 1 and clipped[1, 0] == 1


def test_simnorm_groups_sum_to_one(model):
    z = model.encode(frames(5))
    assert z.dtype == torch.float32 and z.shape == (5, D)
    torch.testing.assert_close(z.view(5, D // 8, 8).sum(-1), torch.ones(5, D // 8))
    with torch.no_grad():
        out = model(frames(2, 3), torch.randint(0, A, (2, 3)), torch.tensor([0, 2]))
    torch.testing.assert_close(out.next_latents.view(2, 3, D // 8, 8).sum(-1), torch.ones(2, 3, D // 8))
    assert z.std(0).max() > 1e-3  # latents depend on the frame


@pytest.mark.parametrize("norm", [LatentNorm.softmax, LatentNorm.sigmoid, LatentNorm.none])
def test_other_latent_norms(norm):
    z = make_model(latent_norm=norm).encode(frames(4))
    if norm is LatentNorm.softmax:
        torch.testing.assert_close(z.sum(-1), torch.ones(4))
    elif norm is LatentNorm.sigmoid:
        assert bool(((z > 0) & (z < 1)).all())
    else:
        assert bool((z < 0).any()) and not torch.allclose(z.view(4, -1, 8).sum(-1), torch.ones(4, D // 8))


# ---------------------------------------------------------------- per-task heads

def test_batched_heads_equal_per_task_loop():
    torch.manual_seed(1)
    head = DecisionHead(num_sets=4, dim=D, hidden=24, num_actions=A, bins=11)
    perturb(head, 1)
    ids = torch.tensor([2, 0, 2, 2, 3, 0, 2])  # unbalanced, task 1 absent
    h = torch.randn(len(ids), 5, D)
    policy, value = head(h, TaskGroups(ids, 4))

    def reference(mlp, x, t):
        y = F.gelu(x @ mlp.fc1.weight[t] + mlp.fc1.bias[t])
        return y @ mlp.fc2.weight[t] + mlp.fc2.bias[t]

    for b, t in enumerate(ids.tolist()):
        torch.testing.assert_close(policy[b], reference(head.policy, h[b], t), atol=1e-5, rtol=1e-5)
        torch.testing.assert_close(value[b], reference(head.value, h[b], t), atol=1e-5, rtol=1e-5)


def test_task_groups_reject_unknown_task():
    with pytest.raises(ValueError, match="task ids"):
        TaskGroups(torch.tensor([0, 3]), 3)


def test_task_sample_sends_gradient_only_to_its_heads_and_trunk():
    model = make_model(dropout=0.0).train()
    task = 1
    out = model(frames(2, 3), torch.randint(0, A, (2, 3)), torch.tensor([task, 2]))
    loss = sum(x[0].square().sum() for x in (out.policy_logits, out.value_logits, out.reward_logits,
                                             out.next_latents, out.latents))
    loss.backward()
    for name, p in model.named_parameters():
        assert p.grad is not None, name
        if name.startswith(("decision_head", "dynamics_head")):
            for t in range(T):
                moved = bool(p.grad[t].abs().sum() > 0)
                assert moved == (t == task), f"{name}[{t}]"
        else:
            assert p.grad.abs().sum() > 0, name


def test_shared_heads_ignore_the_task_id():
    model = make_model(heads=HeadSharing.shared)
    assert model.num_head_sets == 1 and model.decision_head.policy.fc1.weight.shape[0] == 1
    f, a = frames(1, 2).repeat(3, 1, 1, 1, 1), torch.randint(0, A, (1, 2)).repeat(3, 1)
    with torch.no_grad():
        out = model(f, a, torch.tensor([0, 1, 2]))
    torch.testing.assert_close(out.policy_logits[0], out.policy_logits[2])
    per_task = make_model()
    with torch.no_grad():
        out = per_task(f, a, torch.tensor([0, 1, 2]))
    assert not torch.allclose(out.policy_logits[0], out.policy_logits[2], atol=1e-3)


def test_parameter_counts():
    model = make_model()
    n = model.num_parameters()
    assert n["total"] == sum(p.numel() for p in model.parameters())
    one_task = WorldModel(small_cfg(), 1, A, H).num_parameters()
    assert n["shared"] == one_task["shared"] and n["heads"] == T * one_task["heads"]
    deeper = WorldModel(small_cfg(nlayer=3), T, A, H).num_parameters()
    assert deeper["backbone"] - n["backbone"] == 12 * D * D + 13 * D  # one block
    assert deeper["heads"] == n["heads"] and deeper["encoder"] == n["encoder"]


# ---------------------------------------------------------------- training forward

def test_forward_shapes_and_checks(model):
    with torch.no_grad():
        out = model(frames(2, H), torch.randint(0, A, (2, H)), torch.tensor([0, 1]))
    assert out.policy_logits.shape == (2, H, A) and out.value_logits.shape == (2, H, 101)
    assert out.reward_logits.shape == (2, H, 101) and out.next_latents.shape == (2, H, D)
    assert out.policy_logits.std() > 1e-2


def test_forward_past_the_horizon_sees_only_the_last_h_steps(model):
    """A longer sequence: with one layer its last step's outputs equal those of the last H steps
    alone (each token sees its own and H - 1 previous steps, and rotary positions are relative),
    while the first H steps are unchanged by what follows them."""
    length = 2 * H + 3
    f, a, tasks = frames(1, length, seed=4), torch.randint(0, A, (1, length)), torch.tensor([1])
    with torch.no_grad():
        latents = model.encode(f)
        full = model.forward_latents(latents, a, tasks)
        start = model.forward_latents(latents[:, :H], a[:, :H], tasks)
        one = make_model(seed=1, nlayer=1)
        one_full = one.forward_latents(latents, a, tasks)
        tail = one.forward_latents(latents[:, -H:], a[:, -H:], tasks)
    torch.testing.assert_close(full.policy_logits[:, :H], start.policy_logits, atol=ATOL, rtol=0)
    torch.testing.assert_close(one_full.policy_logits[0, -1], tail.policy_logits[0, -1], atol=ATOL, rtol=0)
    torch.testing.assert_close(one_full.next_latents[0, -1], tail.next_latents[0, -1], atol=ATOL, rtol=0)
    assert not torch.allclose(one_full.policy_logits[0, -2], tail.policy_logits[0, -2], atol=1e-4)


def test_forward_is_causal_and_batch_independent(model):
    f, a, tasks = frames(3, 5, seed=3), torch.randint(0, A, (3, 5)), torch.tensor([2, 0, 1])
    with torch.no_grad():
        full = model(f, a, tasks)
        alone = model(f[1:2, :3], a[1:2, :3], tasks[1:2])
    torch.testing.assert_close(alone.policy_logits[0], full.policy_logits[1, :3], atol=ATOL, rtol=0)
    torch.testing.assert_close(alone.next_latents[0], full.next_latents[1, :3], atol=ATOL, rtol=0)


def test_autocast_bf16_outputs_are_float32(model):
    window = ContextWindow(2, C, D, "cpu")
    window.push(torch.tensor([0, 1]), model.encode(frames(2)), torch.tensor([1, 2]))
    with torch.no_grad(), torch.autocast("cpu", dtype=torch.bfloat16):
        out = model(frames(2, 3), torch.randint(0, A, (2, 3)), torch.tensor([0, 1]))
        session, root, z = start_search(model, frames(2, seed=1), torch.tensor([0, 1]),
                                        window.gather(torch.tensor([0, 1])), 3)
        child = session.expand(torch.zeros(2, dtype=torch.long), torch.tensor([0, 3]), torch.ones(2, dtype=torch.long))
    for t in (*vars(out).values(), *vars(root).values(), *vars(child).values(), z):
        assert t.dtype == torch.float32 and bool(t.isfinite().all())
    assert session.cache.dtype == torch.bfloat16


# ---------------------------------------------------------------- search inference

def root_reference(model, lat, act, z, task):
    """Full forward over one root's context steps (lat [n, D], act [n]) plus its state z [D]."""
    latents = torch.cat([lat, z[None]])[None]
    actions = torch.cat([act, torch.zeros(1, dtype=torch.long)])[None]
    with torch.no_grad():
        return model.forward_latents(latents, actions, torch.tensor([task]))


def test_context_window_slides_oldest_first():
    w = ContextWindow(3, 2, 4, "cpu")
    slots = torch.tensor([0, 2])
    for step in range(3):
        w.push(slots, torch.full((2, 4), float(step)), torch.tensor([step, 10 + step]))
    ctx = w.gather(torch.tensor([2, 1, 0]))
    assert ctx.length.tolist() == [2, 0, 2]
    assert ctx.actions[0].tolist() == [11, 12] and ctx.latents[2, :, 0].tolist() == [1.0, 2.0]


def test_root_step_equals_full_forward_as_window_slides(model):
    """Steps pushed one by one past the window's length C; slot 1 resets mid-episode."""
    slots, tasks = torch.tensor([0, 1, 2]), torch.tensor([1, 0, 1])
    window = ContextWindow(3, C, D, "cpu")
    history: list[list[tuple[torch.Tensor, int]]] = [[], [], []]
    for step in range(C + 3):
        if step == 4:
            window.reset(torch.tensor([False, True, False]))
            history[1] = []
        f = frames(3, seed=10 + step)
        session, root, z = start_search(model, f, tasks, window.gather(slots), 1)
        torch.testing.assert_close(z, model.encode(f), atol=ATOL, rtol=0)
        actions = torch.tensor([(step + r) % A for r in range(3)])
        for r in range(3):
            past = history[r][-C:]
            lat = torch.stack([p[0] for p in past]) if past else torch.zeros(0, D)
            act = torch.tensor([p[1] for p in past], dtype=torch.long)
            ref = root_reference(model, lat, act, z[r], int(tasks[r]))
            torch.testing.assert_close(root.prior_logits[r], ref.policy_logits[0, -1], atol=ATOL, rtol=0)
            torch.testing.assert_close(root.value[r], model.support.to_scalar(ref.value_logits[0, -1]),
                                       atol=1e-4, rtol=1e-5)
            history[r].append((z[r], int(actions[r])))
        assert root.reward.abs().max() == 0 and root.prior_logits.std() > 1e-2
        window.push(slots, z, actions)
    assert window.length.tolist() == [C, 2, C]


def test_resetting_one_slot_leaves_the_others_unchanged(model):
    window = ContextWindow(3, C, D, "cpu")
    slots, tasks = torch.tensor([0, 1, 2]), torch.tensor([0, 1, 2])
    for step in range(4):
        window.push(slots, model.encode(frames(3, seed=step)), torch.tensor([step, step + 1, step + 2]) % A)
    f = frames(3, seed=99)
    before_ctx = window.gather(slots)
    _, before, _ = start_search(model, f, tasks, before_ctx, 1)
    window.reset(torch.tensor([False, True, False]))
    after_ctx = window.gather(slots)
    _, after, z = start_search(model, f, tasks, after_ctx, 1)
    assert after_ctx.length.tolist() == [C, 0, C]
    for r in (0, 2):
        assert torch.equal(after_ctx.latents[r], before_ctx.latents[r])
        torch.testing.assert_close(after.prior_logits[r], before.prior_logits[r], atol=1e-6, rtol=0)
        torch.testing.assert_close(after.value[r], before.value[r], atol=1e-6, rtol=0)
    fresh = root_reference(model, torch.zeros(0, D), torch.zeros(0, dtype=torch.long), z[1], 1)
    torch.testing.assert_close(after.prior_logits[1], fresh.policy_logits[0, 0], atol=ATOL, rtol=0)
    assert not torch.allclose(after.prior_logits[1], before.prior_logits[1], atol=1e-3)
    window.clear()
    assert window.length.tolist() == [0, 0, 0]


def build_context(model: WorldModel, lengths: list[int], seed: int) -> Context:
    ctx = Context.empty(len(lengths), C, D, "cpu")
    ctx.latents.copy_(model.encode(frames(len(lengths) * C, seed=seed)).view(len(lengths), C, D))
    ctx.actions.copy_(torch.randint(0, A, (len(lengths), C), generator=torch.Generator().manual_seed(seed)))
    ctx.length.copy_(torch.tensor(lengths))
    return ctx


def run_tree(model, f, tasks, ctx, parents, actions):
    """Expand node k from parents[k-1][r] by actions[k-1][r]; returns the session, root, evals."""
    session, root, _ = start_search(model, f, tasks, ctx, len(parents))
    evals = [session.expand(torch.tensor(p), torch.tensor(a), torch.full((len(p),), k + 1))
             for k, (p, a) in enumerate(zip(parents, actions))]
    return session, root, evals


def random_tree(roots: int, sims: int, seed: int, line: int = 0):
    """Random parents; root 0's first ``line`` simulations go straight down."""
    rng = random.Random(seed)
    depth = [[0] for _ in range(roots)]
    parents, actions = [], []
    for k in range(sims):
        p = [rng.randrange(len(depth[r])) for r in range(roots)]
        if k < line:
            p[0] = k
        for r in range(roots):
            depth[r].append(depth[r][p[r]] + 1)
        parents.append(p)
        actions.append([rng.randrange(A) for _ in range(roots)])
    return parents, actions, depth


@pytest.mark.parametrize("sims, line", [(12, 4), (30, 24)], ids=["shallow", "depth_24"])
def test_tree_path_equals_full_forward(model, sims, line):
    """Every node's outputs equal a full forward over context, root and path with the sliding
    window, to 1e-5 in fp32; root 0 goes ``line`` levels straight down (3x the horizon)."""
    lengths, tasks = [3, 1, 0, 2], torch.tensor([2, 0, 2, 1])
    ctx = build_context(model, lengths, seed=5)
    f = frames(4, seed=6)
    parents, actions, _ = random_tree(4, sims, seed=0, line=line)
    session, root, evals = run_tree(model, f, tasks, ctx, parents, actions)
    assert int(session.depth[0].max()) >= line and int(session.depth.max(1).values.min()) >= 2
    for r in range(4):
        n = lengths[r]
        for k, e in enumerate(evals, start=1):
            path, node = [], k  # (action, node) pairs from the root down to node k
            while node:
                path.append((actions[node - 1][r], node))
                node = parents[node - 1][r]
            path.reverse()
            lat = torch.cat([ctx.latents[r, :n], session.latents[r, [0] + [nd for _, nd in path]]])
            act = torch.cat([ctx.actions[r, :n], torch.tensor([a for a, _ in path] + [0])])
            with torch.no_grad():
                ref = model.forward_latents(lat[None], act[None], tasks[r:r + 1])
            t = n + len(path)  # the child's step
            torch.testing.assert_close(session.latents[r, k], ref.next_latents[0, t - 1], atol=1e-5, rtol=0)
            torch.testing.assert_close(e.reward[r], model.support.to_scalar(ref.reward_logits[0, t - 1]),
                                       atol=1e-4, rtol=1e-5)
            torch.testing.assert_close(e.prior_logits[r], ref.policy_logits[0, t], atol=1e-5, rtol=0)
            torch.testing.assert_close(e.value[r], model.support.to_scalar(ref.value_logits[0, t]),
                                       atol=1e-4, rtol=1e-5)
    assert torch.stack([e.reward for e in evals]).std() > 1e-3


def test_search_of_a_root_is_independent_of_the_other_roots(model):
    lengths, tasks = [3, 0, 2], torch.tensor([1, 1, 0])
    ctx = build_context(model, lengths, seed=8)
    f = frames(3, seed=9)
    parents, actions, _ = random_tree(3, 6, seed=1)
    _, root, evals = run_tree(model, f, tasks, ctx, parents, actions)
    for r in range(3):
        one = Context(ctx.latents[r:r + 1], ctx.actions[r:r + 1], ctx.length[r:r + 1])
        _, root1, evals1 = run_tree(model, f[r:r + 1], tasks[r:r + 1], one,
                                    [[p[r]] for p in parents], [[a[r]] for a in actions])
        torch.testing.assert_close(root1.prior_logits[0], root.prior_logits[r], atol=ATOL, rtol=0)
        for e, e1 in zip(evals, evals1):
            torch.testing.assert_close(e1.prior_logits[0], e.prior_logits[r], atol=ATOL, rtol=0)
            torch.testing.assert_close(e1.reward[0], e.reward[r], atol=1e-4, rtol=1e-5)


def test_expand_runs_two_single_token_passes(model):
    """A simulation costs the two new tokens: the context and the path are read from the cache."""
    ctx = build_context(model, [3, 2], seed=11)
    session, _, _ = start_search(model, frames(2, seed=12), torch.tensor([0, 1]), ctx, 3)
    seen: list[tuple[int, ...]] = []
    hook = model.transformer.blocks[0].register_forward_hook(lambda mod, inp, out: seen.append(tuple(inp[0].shape)))
    try:
        for k in (1, 2, 3):
            session.expand(torch.full((2,), k - 1), torch.tensor([1, 4]), torch.full((2,), k))
    finally:
        hook.remove()
    assert seen == [(2, 1, D)] * 6


def test_encoder_in_place_activations_give_the_out_of_place_gradients():
    import copy

    from unizero_mt.model.encoder import Encoder

    torch.manual_seed(0)
    encoder = Encoder(ModelConfig(latent_dim=32, encoder_channels=8, encoder_res_blocks=1))
    reference = copy.deepcopy(encoder)
    for module in reference.modules():
        if isinstance(module, torch.nn.LeakyReLU):
            module.inplace = False
    assert any(isinstance(m, torch.nn.LeakyReLU) and m.inplace for m in encoder.modules())
    frames = torch.randint(0, 256, (5, 3, 64, 64), dtype=torch.uint8)
    for model in (encoder, reference):
        model(frames).square().sum().backward()
    for (name, p), q in zip(encoder.named_parameters(), reference.parameters()):
        torch.testing.assert_close(p.grad, q.grad, msg=name)
