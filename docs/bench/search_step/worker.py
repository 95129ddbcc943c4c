"""A persistent collection worker: reads 'step' lines, runs that many collection steps, prints CPU s per step.

COMPILE=1 compiles the static search step (TreeSession.expand); pass search.static_shapes=true with it.
"""
import json, os, sys, time
import torch
torch.set_num_threads(1)
from dataclasses import replace
from unizero_mt.hydra_app import compose
from unizero_mt.collect import Actor, collect_step
from unizero_mt.run_setup import build_model, legal_actions, new_replay
if os.environ.get("COMPILE") == "1":
    from unizero_mt.model.unizero import search_inference as si
    si.TreeSession.expand = torch.compile(si.TreeSession.expand, dynamic=False)
cfg = compose(["+experiment=minatar_cpu", "train.precision=fp32"] + sys.argv[1:])
legal = legal_actions(cfg, torch.device("cpu"))
torch.manual_seed(0)
model = build_model(cfg, legal).eval()
g = torch.Generator().manual_seed(123)
with torch.no_grad():
    for prm in model.parameters():
        prm.add_(0.1 * torch.randn(prm.shape, generator=g))
actor = Actor(model, cfg, legal, cfg.env.num_envs, training=True, seed=0)
sized = replace(cfg, train=replace(cfg.train, buffer_capacity=1000 * cfg.env.num_envs))
replays = [new_replay(sized, model, legal, k) for k in range(len(actor.games))]
gen = torch.Generator().manual_seed(0)
t0 = time.perf_counter()
for _ in range(3):
    collect_step(actor, replays, gen)
print("ready", round(time.perf_counter() - t0, 1), flush=True)
for line in sys.stdin:
    n = int(line)
    c0 = time.process_time(); w0 = time.perf_counter()
    for _ in range(n):
        collect_step(actor, replays, gen)
    c1 = time.process_time(); w1 = time.perf_counter()
    out, _ = actor.search(torch.Generator().manual_seed(7))
    h = float((out.visit_counts.double() * torch.arange(out.visit_counts.numel()).view_as(out.visit_counts)).sum())
    print(json.dumps({"cpu": (c1 - c0) / n, "wall": (w1 - w0) / n, "visits": h, "rv": float(out.root_value.sum())}), flush=True)
