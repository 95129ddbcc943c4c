"""n-step value targets and the averaged multitask loss against hand computations."""
import math

import pytest
import torch
import torch.nn.functional as F

from unizero_mt.config import (Config, ConfigError, LatentLoss, LatentNorm, ModelConfig, TasksConfig, TrainConfig,
                               validate)
from unizero_mt.learn.losses import LatentLossSpec, LossCoefficients, LossInputs, latent_loss, unizero_loss
from unizero_mt.learn.targets import n_step_value_targets

G = 0.9
PAPER = LossCoefficients.from_config(TrainConfig())  # 10, 1, 1, 0.5, 1e-4
MSE = LatentLossSpec(LatentLoss.mse, 0)


def rows(values, dtype=torch.float32):
    return torch.tensor([values], dtype=dtype)


def test_n_step_target_plain_bootstrap():
    # H=2, n=2: W=4 rows, no episode end. bootstrap holds V(row 2), V(row 3).
    r = rows([1.0, 2.0, 3.0, 4.0])
    false = rows([False] * 4, torch.bool)
    true = rows([True] * 4, torch.bool)
    target, mask = n_step_value_targets(r, false, true, true, torch.tensor([[10.0, 20.0]]), 2, G, 2)
    assert target[0, 0].item() == pytest.approx(1 + G * 2 + G ** 2 * 10)
    assert target[0, 1].item() == pytest.approx(2 + G * 3 + G ** 2 * 20)
    assert mask.all()


def test_n_step_target_stops_at_terminal():
    r = rows([1.0, 2.0, 3.0, 4.0, 5.0])
    terminal = rows([False, True, False, False, False], torch.bool)
    true = rows([True] * 5, torch.bool)
    # H=2, n=3: V rows 3, 4
    target, mask = n_step_value_targets(r, terminal, true, true, torch.tensor([[10.0, 20.0]]), 3, G, 2)
    assert target[0, 0].item() == pytest.approx(1 + G * 2)  # terminal after step 1: no bootstrap
    assert target[0, 1].item() == pytest.approx(2.0)
    assert mask.all()


def test_n_step_target_truncation_bootstraps_from_final_frame():
    # rows: 0,1,2 actions; row 3 final frame of a truncated episode; row 4.. next episode.
    r = rows([1.0, 2.0, 3.0, 0.0, 7.0, 7.0])
    terminal = rows([False] * 6, torch.bool)
    has_action = rows([True, True, True, False, True, True], torch.bool)
    same = rows([True, True, True, True, False, False], torch.bool)
    # H=3, n=3: bootstrap rows 3, 4, 5 -> V(row 3) = 10 is the final frame's value
    target, mask = n_step_value_targets(r, terminal, has_action, same, torch.tensor([[10.0, 99.0, 99.0]]), 3, G, 3)
    assert target[0, 0].item() == pytest.approx(1 + G * 2 + G ** 2 * 3 + G ** 3 * 10)
    # step 1 reaches the final frame at row 3 after 2 rewards; its value is available (row 3 >= n)
    assert target[0, 1].item() == pytest.approx(2 + G * 3 + G ** 2 * 10)
    assert target[0, 2].item() == pytest.approx(3 + G * 10)
    assert mask.all()


def test_n_step_target_masks_truncation_before_bootstrap_rows():
    r = rows([1.0, 0.0, 5.0, 5.0, 5.0])
    has_action = rows([True, False, True, True, True], torch.bool)
    same = rows([True, True, False, False, False], torch.bool)
    false = rows([False] * 5, torch.bool)
    # H=2, n=3: final frame at row 1 < n, its value is not computed -> masked
    target, mask = n_step_value_targets(r, false, has_action, same, torch.tensor([[0.0, 0.0]]), 3, G, 2)
    assert not mask[0, 0] and not mask[0, 1]


def _inputs(num_tasks=2, b_per_task=2, h=3, a=4, k=5, d=6, seed=0):
    g = torch.Generator().manual_seed(seed)
    b = num_tasks * b_per_task

    def rand(*shape):
        return torch.randn(*shape, generator=g)

    def dist(*shape):
        return torch.softmax(rand(*shape), -1)

    step = torch.ones(b, h, dtype=torch.bool)
    step[0, 2] = False
    latent, value = step.clone(), step.clone()  # three different masks, so a mix-up shows
    latent[1, 1] = False
    value[0, 0] = value[b - 1, 1] = False
    return LossInputs(next_latents=rand(b, h, d), target_latents=rand(b, h, d), reward_logits=rand(b, h, k),
                      reward_target=dist(b, h, k), policy_logits=rand(b, h, a), policy_target=dist(b, h, a),
                      value_logits=rand(b, h, k), value_target=dist(b, h, k), step_mask=step, latent_mask=latent,
                      value_mask=value, legal=torch.ones(b, a, dtype=torch.bool),
                      task_ids=torch.arange(num_tasks).repeat_interleave(b_per_task))


def test_loss_equals_hand_computation():
    x = _inputs()
    coef = PAPER
    total, terms = unizero_loss(x, coef, MSE, 2)
    per_task = []
    for t in range(2):
        def mean(f, mask, t=t):
            cells = [(i, j) for i in range(4) for j in range(3) if x.task_ids[i] == t and mask[i, j]]
            return sum(f(i, j) for i, j in cells) / len(cells)

        def ce(target, logits, mask):
            return mean(lambda i, j: -(target[i, j] * F.log_softmax(logits[i, j], -1)).sum(), mask)

        latent = mean(lambda i, j: ((x.next_latents[i, j] - x.target_latents[i, j]) ** 2).mean(), x.latent_mask)
        reward = ce(x.reward_target, x.reward_logits, x.step_mask)
        policy = ce(x.policy_target, x.policy_logits, x.step_mask)
        value = ce(x.value_target, x.value_logits, x.value_mask)

        def entropy_at(i, j):
            q = torch.softmax(x.policy_logits[i, j], -1)
            return -(q * q.log()).sum()

        entropy = mean(entropy_at, x.step_mask)
        per_task.append(10 * latent + reward + policy + 0.5 * value - 1e-4 * entropy)
        for name, expected in (("latent", latent), ("reward", reward), ("policy", policy), ("value", value),
                               ("entropy", entropy)):
            assert terms[name][t].item() == pytest.approx(expected.item(), rel=1e-5), name
    assert terms["total"].tolist() == pytest.approx([v.item() for v in per_task], rel=1e-5)
    assert total.item() == pytest.approx(sum(v.item() for v in per_task) / 2, rel=1e-5)


def test_multitask_loss_is_mean_of_single_task_losses():
    x = _inputs(num_tasks=3, b_per_task=2, seed=3)
    total, terms = unizero_loss(x, PAPER, MSE, 3)
    singles = []
    for t in range(3):
        sel = x.task_ids == t
        fields = {f: getattr(x, f)[sel] for f in x.__dataclass_fields__}
        fields["task_ids"] = torch.zeros(int(sel.sum()), dtype=torch.long)
        sub = LossInputs(**fields)
        singles.append(unizero_loss(sub, PAPER, MSE, 1)[0].item())
    assert total.item() == pytest.approx(sum(singles) / 3, rel=1e-5)
    assert terms["total"].tolist() == pytest.approx(singles, rel=1e-5)


def test_illegal_actions_get_no_probability_in_policy_and_entropy():
    x = _inputs()
    x.legal[:, 3] = False
    x.policy_target[..., 3] = 0
    x.policy_target = x.policy_target / x.policy_target.sum(-1, keepdim=True)
    _, terms = unizero_loss(x, PAPER, MSE, 2)
    log_p = F.log_softmax(x.policy_logits[..., :3], -1)  # the 3 legal actions only, by hand
    entropy = -(log_p.exp() * log_p).sum(-1)
    policy = -(x.policy_target[..., :3] * log_p).sum(-1)
    for t in range(2):
        cells = (x.task_ids[:, None] == t) & x.step_mask
        assert terms["entropy"][t].item() == pytest.approx(entropy[cells].mean().item(), rel=1e-5)
        assert terms["policy"][t].item() == pytest.approx(policy[cells].mean().item(), rel=1e-5)
    assert torch.all(terms["entropy"] <= math.log(3) + 1e-5)


# Two steps of a D=4 latent in 2 SimNorm groups of V=2; the second target group has a zero entry.
PRED = torch.tensor([[0.5, 0.5, 0.25, 0.75], [0.9, 0.1, 0.5, 0.5]])
TARGET = torch.tensor([[0.5, 0.5, 0.5, 0.5], [0.6, 0.4, 1.0, 0.0]])


def test_group_kl_latent_loss_by_hand():
    out = latent_loss(PRED, TARGET, LatentLossSpec(LatentLoss.group_kl, 2))
    step0 = (0.0 + (0.5 * math.log(0.5 / 0.25) + 0.5 * math.log(0.5 / 0.75))) / 2
    step1 = ((0.6 * math.log(0.6 / 0.9) + 0.4 * math.log(0.4 / 0.1)) + math.log(1.0 / 0.5)) / 2  # 0 log 0 = 0
    assert out.tolist() == pytest.approx([step0, step1], rel=1e-6)
    one_group = latent_loss(PRED[:1], TARGET[:1] / 2, LatentLossSpec(LatentLoss.group_kl, 4))  # softmax latents
    assert one_group.item() == pytest.approx(sum(0.25 * math.log(0.25 / q) for q in PRED[0].tolist()), rel=1e-6)


def test_group_kl_is_finite_where_the_prediction_has_a_zero():
    pred = torch.tensor([[1.0, 0.0]], requires_grad=True)
    out = latent_loss(pred, torch.tensor([[0.5, 0.5]]), LatentLossSpec(LatentLoss.group_kl, 2))
    out.sum().backward()
    assert out.item() == pytest.approx(0.5 * math.log(0.5) + 0.5 * math.log(0.5 / 1e-6), rel=1e-6)
    assert torch.isfinite(pred.grad).all()


def test_mse_and_cosine_latent_losses_by_hand():
    mse = latent_loss(PRED, TARGET, MSE)
    assert mse.tolist() == pytest.approx([(0.25 ** 2 * 2) / 4, (0.3 ** 2 * 2 + 0.5 ** 2 * 2) / 4], rel=1e-6)
    cosine = latent_loss(PRED, TARGET, LatentLossSpec(LatentLoss.cosine, 0))
    dot0, n0 = 0.5 * 0.5 * 2 + 0.5 * (0.25 + 0.75), math.sqrt(0.5 + 0.0625 + 0.5625) * 1.0
    dot1, n1 = 0.54 + 0.04 + 0.5, math.sqrt(0.82 + 0.5) * math.sqrt(0.52 + 1.0)
    assert cosine.tolist() == pytest.approx([1 - dot0 / n0, 1 - dot1 / n1], rel=1e-5)


def test_l2_sum_latent_loss_is_the_papers_summed_squared_distance_by_hand():
    out = latent_loss(PRED, TARGET, LatentLossSpec(LatentLoss.l2_sum, 0))
    # step 0: (0, 0, -0.25, 0.25) -> 0.125; step 1: (0.3, -0.3, -0.5, 0.5) -> 0.18 + 0.5
    assert out.tolist() == pytest.approx([0.125, 0.68], rel=1e-6)
    assert out.tolist() == pytest.approx((4 * latent_loss(PRED, TARGET, MSE)).tolist(), rel=1e-6)


def test_group_kl_needs_distribution_latents():
    cfg = Config(tasks=TasksConfig(name="t", games=["Pong"]), model=ModelConfig(latent_norm=LatentNorm.sigmoid))
    with pytest.raises(ConfigError, match="train.latent_loss"):
        validate(cfg)
    cfg.train.latent_loss = LatentLoss.mse
    validate(cfg)
    cfg.model.latent_norm = LatentNorm.softmax
    cfg.train.latent_loss = LatentLoss.group_kl
    validate(cfg)
    assert LatentLossSpec.from_config(cfg).group_size == cfg.model.latent_dim
    assert LatentLossSpec.from_config(Config()).group_size == 8
