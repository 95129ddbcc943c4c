"""The latent/SSL loss against a shuffled target: its gap opens in a healthy tiny run of each world model and stays
shut when the SSL projection is forced to a constant (the collapse a per-row norm allowed), and the MuZero
recipes resolve to their named values."""
import numpy as np
import pytest
import torch

from unizero_mt.config import LrBoundaryUnit, Optimizer, TaskLossReduction
from unizero_mt.data.replay import Windows
from unizero_mt.health import THRESHOLDS, relative_gap
from unizero_mt.hydra_app import compose
from unizero_mt.learn.optimizer import LrSchedule
from unizero_mt.run_setup import build_learner, build_model, legal_actions, obs_spec

TINY = ["+experiment=smoke", "tasks=minatar2", "model.latent_dim=32", "model.head_hidden=32",
        "model.encoder_channels=8",
        "model.ssl_proj_dim=32", "model.ssl_pred_dim=16", "train.precision=fp32", "train.horizon=3",
        "train.td_steps=1", "train.augmentation=none"]
MARGIN = THRESHOLDS["latent_gap"].bound  # the health threshold: a run below it warns


def windows(cfg, rng: np.random.Generator, batch: int = 8) -> Windows:
    """Each window shows one frame of its own throughout, so every next observation is predictable from the
    root, and windows differ: a prediction that uses its root beats a shuffled target."""
    w = cfg.train.horizon + cfg.train.td_steps
    a = 6
    frames = np.repeat(rng.integers(0, 2, (batch, 1, *obs_spec(cfg).shape), dtype=np.uint8), w, axis=1)
    return Windows(frames=frames, actions=rng.integers(0, a, (batch, w)),
                   action_vectors=np.zeros((batch, w, 0), np.float32),
                   root_actions=np.zeros((batch, w, 0, 0), np.float32),
                   rewards=np.zeros((batch, w), np.float32), terminal=np.zeros((batch, w), bool),
                   has_action=np.ones((batch, w), bool), same_episode=np.ones((batch, w), bool),
                   policy=np.full((batch, w, a), 1 / a, np.float32), task_ids=np.arange(batch) % 2,
                   slot=np.zeros(batch, np.int64), start=np.zeros(batch, np.int64))


def train_gap(overrides: list[str], updates: int, constant_projection: bool = False) -> float:
    """The relative latent gap, averaged over the last 5 of ``updates`` updates on a fixed set of windows."""
    cfg = compose(TINY + overrides)
    torch.manual_seed(0)
    legal = legal_actions(cfg, torch.device("cpu"))
    model = build_model(cfg, legal)
    learner = build_learner(model, cfg, legal)
    if constant_projection:  # every row projects to one learned vector: the collapsed solution, reached at once
        bias = torch.nn.Parameter(torch.randn(cfg.model.ssl_proj_dim))
        model.ssl.register_parameter("constant", bias)
        learner.optimizer.add_param_group({"params": [bias], "weight_decay": 0.0})
        model.ssl.forward = lambda latent, with_grad: (bias if with_grad else bias.detach()).expand(
            *latent.shape[:-1], -1) + 0 * latent.sum(-1, keepdim=True)
    rng = np.random.default_rng(0)
    batches = [windows(cfg, rng) for _ in range(2)]
    gaps = []
    for i in range(updates):
        result = learner.update(batches[i % 2])
        assert not result.skipped
        gaps.append(relative_gap(result.terms["latent"], result.terms["latent_shuffled"]).mean())
    return float(np.mean(gaps[-5:]))


def test_muzero_ssl_gap_opens_in_a_healthy_run():
    assert train_gap(["model.kind=muzero", "train.recipe=small_budget"], 20) > 4 * MARGIN


def test_muzero_ssl_gap_stays_shut_for_a_constant_projection():
    assert abs(train_gap(["model.kind=muzero", "train.recipe=small_budget"], 10, constant_projection=True)) < 1e-3


def test_unizero_latent_gap_opens_in_a_healthy_run():
    assert train_gap(["train.lr=1e-3", "search.infer_context=2"], 40) > 4 * MARGIN


def test_relative_gap_of_hand_computed_losses():
    np.testing.assert_allclose(relative_gap(np.array([-0.9, 0.1, -0.5]), np.array([0.0, 0.3, -0.5])),
                               [1.0, 0.5, 0.0])


@pytest.mark.parametrize("single", [False, True])
def test_muzero_recipes_resolve_to_their_named_values(single):
    tasks = ["tasks=minatar_breakout"] if single else ["tasks=minatar3"]
    paper = compose(["+experiment=minatar_study", "model.kind=muzero", *tasks]).train
    small = compose(["+experiment=minatar_study", "model.kind=muzero", "train.recipe=small_budget", *tasks]).train
    assert (paper.optimizer, paper.lr, paper.lr_boundary_unit) == (Optimizer.sgd, 0.2, LrBoundaryUnit.updates)
    assert paper.task_loss_reduction is TaskLossReduction.sum
    assert LrSchedule.from_config(paper)(4_999) == 0.2 and LrSchedule.from_config(paper)(60_000) == pytest.approx(2e-3)
    assert (small.optimizer, small.lr, small.task_loss_reduction) == (Optimizer.adamw, 3e-4, TaskLossReduction.mean)
    assert small.task_batch_size == paper.task_batch_size == (256 if single else 16)
    for recipe in (paper, small):  # the paper's table, in both
        assert (recipe.latent_coef, recipe.value_coef, recipe.hard_update_interval) == (2.0, 0.25, 100)


def test_an_unknown_recipe_is_refused_naming_the_key():
    with pytest.raises(SystemExit) as exit_info:
        compose(["model.kind=muzero", "train.recipe=fast"])
    assert exit_info.value.code == 2
