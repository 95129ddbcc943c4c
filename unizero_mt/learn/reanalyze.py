"""Buffer reanalyze: fresh MCTS policy targets for stored windows, written back into the replay.

LightZero's UniZero (``buffer_reanalyze_freq=1/50`` for Atari, ``reanalyze_batch_size=160``,
``reanalyze_partition=0.75``) re-searches, every 50 collect iterations, 160 sequences of H steps
drawn from the oldest 75% of the buffer, with the target model and the collection's root
Dirichlet noise, and overwrites the stored visit distributions. Here: after every
1 / ``train.reanalyze_freq``-th collect phase (the same count: 1/50 is after every 50th phase; a
phase here is ``train.collect_steps_per_iter`` batched steps, LightZero Atari's is 160 env steps
per task), ``train.reanalyze_batch_size`` non-overlapping windows per task from the oldest
``train.reanalyze_partition`` of each env slot's rows, drawn uniformly (LightZero prefers game
segments reanalyzed fewer times). Each step's root attends, as while collecting, to the
previous ``search.infer_context`` steps of its own episode, read from the replay and encoded
with the same model. Continuous-action tasks are re-searched with the sampled search: each row gets
new visit targets over new root samples, both written back.
"""
from __future__ import annotations

import numpy as np
import torch

from unizero_mt.config import Config
from unizero_mt.data.replay import Rows, TaskReplay
from unizero_mt.model.context import Context
from unizero_mt.model.heads import TaskGroups
from unizero_mt.model.search_inference import start_search
from unizero_mt.search.interface import NodeEval
from unizero_mt.search.mcts import run_search
from unizero_mt.search.sampled import run_sampled_search


def _search(model: torch.nn.Module, frames: torch.Tensor, task_ids: torch.Tensor, context: Context,
            legal: torch.Tensor, cfg: Config, generator: torch.Generator,
            groups: TaskGroups) -> tuple[torch.Tensor, torch.Tensor | None]:
    """One batched search from roots ``frames`` [R, 3, 64, 64] (or vectors [R, O]) with their contexts, with root
    noise: the policy targets [R, A] (continuous: [R, K]) and, for a continuous model, the root samples [R, K, A]."""
    session, root, _ = start_search(model, frames, task_ids, context, cfg.search.num_simulations, groups)
    if isinstance(root, NodeEval):
        out = run_search(session, root, legal[task_ids], cfg.search, add_noise=True, greedy=False, generator=generator)
        return out.policy, None
    sampled = run_sampled_search(session, root, cfg.search, add_noise=True, greedy=False,  # type: ignore[arg-type]
                                 generator=generator)
    return sampled.policy, sampled.root_actions


def contexts(latents: torch.Tensor, actions: torch.Tensor, episode: torch.Tensor, lead: int) -> Context:
    """Contexts of the rows after the first ``lead`` of B row blocks: latents [B, L, D], actions and
    episode ids [B, L]. Row k's context is the up to ``lead`` rows just before it in its own episode
    (episode id -1: not stored). Returns the contexts of the B * (L - lead) roots, block-major."""
    b, length = episode.shape
    device = latents.device
    k = torch.arange(lead, length, device=device)  # [H] root rows
    back = torch.arange(1, lead + 1, device=device)  # [C] steps back
    same = (episode[:, k[:, None] - back[None, :]] == episode[:, k, None]) & (episode[:, k, None] >= 0)  # [B, H, C]
    count = same.long().cumprod(-1).sum(-1)  # [B, H] contiguous same-episode rows just before k
    idx = ((k - count)[..., None] + torch.arange(lead, device=device)).clamp(max=length - 1)  # [B, H, C] oldest first
    rows = torch.arange(b, device=device)[:, None, None]
    return Context(latents=latents[rows, idx].flatten(0, 1), actions=actions[rows, idx].flatten(0, 1),
                   length=count.flatten())


@torch.no_grad()
def _groups(model: torch.nn.Module, host_ids: np.ndarray, repeat: int, device: torch.device) -> TaskGroups:
    """The head packing of the rows of blocks ``host_ids`` [b], each repeated ``repeat`` times, sized on the host."""
    heads = host_ids if model.num_head_sets > 1 else np.zeros_like(host_ids)
    ids = torch.from_numpy(host_ids).to(device).repeat_interleave(repeat)
    return model.task_groups(ids, int(np.bincount(heads).max()) * repeat)


def search_rows(model: torch.nn.Module, rows: Rows, host_ids: np.ndarray, legal: torch.Tensor, cfg: Config,
                generator: torch.Generator, roots_per_search: int) -> tuple[torch.Tensor, torch.Tensor | None]:
    """Policy targets [B, H, A] for the rows after the first ``search.infer_context`` of B row blocks
    of one task each (``host_ids`` [B]), ``roots_per_search`` roots per batched search. A continuous model
    gives targets [B, H, K] and their root samples [B, H, K, A]; a discrete one None for the samples.
    The heads' packing is sized from the host's task ids: nothing is read from the device but the results."""
    lead = cfg.search.infer_context
    device = legal.device
    task_ids = torch.from_numpy(host_ids).to(device)
    frames = torch.from_numpy(rows.frames).to(device)  # [B, L, 3, 64, 64] or [B, L, O]
    actions = torch.from_numpy(rows.action_vectors if model.continuous else rows.actions).to(device)
    episode = torch.from_numpy(rows.episode).to(device)
    b, length = episode.shape
    h = length - lead
    per_chunk = max(1, roots_per_search // h)  # blocks per search
    model.eval()
    policies, samples = [], []
    for i in range(0, b, per_chunk):
        part = slice(i, i + per_chunk)
        latents = model.encode(frames[part], task_ids[part], _groups(model, host_ids[part], 1, device))  # [b', L, D]
        context = contexts(latents, actions[part], episode[part], lead)
        roots = frames[part, lead:].flatten(0, 1)  # [b' * H, 3, 64, 64] or [b' * H, O]
        policy, root_actions = _search(model, roots, task_ids[part].repeat_interleave(h), context, legal, cfg,
                                       generator, _groups(model, host_ids[part], h, device))
        policies.append(policy.view(-1, h, policy.shape[-1]))
        if root_actions is not None:
            samples.append(root_actions.view(-1, h, *root_actions.shape[1:]))
    return torch.cat(policies), (torch.cat(samples) if samples else None)


def reanalyze_buffer(model: torch.nn.Module, replays: list[TaskReplay], legal: torch.Tensor, cfg: Config,
                     rng: np.random.Generator, generator: torch.Generator) -> int:
    """Re-search ``train.reanalyze_batch_size`` windows of every task that has enough stored and write the
    new policy targets back; returns the rows written (0 while no replay holds enough windows)."""
    tc, lead = cfg.train, cfg.search.infer_context
    picked = [(r, r.reanalyze_starts(tc.reanalyze_batch_size, tc.horizon, lead, tc.reanalyze_partition, rng))
              for r in replays]
    picked = [(r, p) for r, p in picked if p is not None]
    if not picked:
        return 0
    blocks = [r.rows(slots, starts - lead, lead + tc.horizon) for r, (slots, starts) in picked]
    rows = Rows.concat(blocks)
    task_ids = np.concatenate([np.full(len(blk.slot), r.task_id, np.int64) for (r, _), blk in zip(picked, blocks)])
    policy_t, samples_t = search_rows(model, rows, task_ids, legal, cfg, generator, cfg.env.num_envs * len(replays))
    policy = policy_t.float().cpu().numpy()
    samples = None if samples_t is None else samples_t.float().cpu().numpy()
    written, offset = 0, 0
    for r, (slots, starts) in picked:
        part = slice(offset, offset + len(slots))
        written += r.write_policy(slots, starts, policy[part], None if samples is None else samples[part])
        offset += len(slots)
    return written
