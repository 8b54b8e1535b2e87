#!/usr/bin/env python3
"""PyTorch peer of lodac's world-model training step (``world_model::train_step``; step ``world-model`` of
``steps.py``).

Same model (``wm_torch.WorldModel``: identical shapes and parameter counts as ``lodac_nn::WorldModel``,
with the learned reward-std head when ``reward_std = "learned"``), same step: ``u8`` NHWC frames to
``x / 255 - 0.5`` NCHW floats, encoder over all B x T frames, posterior unrolled over T, all K prior
heads batched with a per-step one-hot mask, decoder over B x T, eq. 7's loss (``kl_scale``,
``free_nats``, ``kl_balance``), backward, global-norm clip ``clip``, Adam(``lr``, ``eps``), then the five
loss scalars read back in one go and the gradient norm. Random data: frames uniform in 0..255, actions in
[-1, 1), rewards in [-1, 1) (as ``lodac bench``), ``is_first`` on the first step of each sequence.

Standalone, with the shapes of ``crates/lodac-algos/benches/world_model.rs`` (point_mass_risky, |A| = 2):

    .venv-torch/bin/python bench/peer/world_model.py [debug cpu paper]
"""

import statistics
import sys

import torch

import common
import wm_torch
from common import Cfg, SpecError


def make_step(spec):
    c = Cfg(spec, "world_model")
    a_dim = common.spec_int(spec, "action_dim")
    s, b, t, k = c["stoch"], c["batch"], c["seq_len"], c["heads"]
    reward_std = c.get("reward_std", "unit")
    if reward_std not in ("unit", "learned"):
        raise SpecError(f"world_model.reward_std = {reward_std!r}: expected 'unit' or 'learned'")
    model = wm_torch.WorldModel(a_dim, s, c["deter"], c["hidden"], k, c["depth"], c.get("min_std", 0.1),
                                learned_reward_std=reward_std == "learned")
    opt = torch.optim.Adam(model.parameters(), lr=c["lr"], eps=c["eps"])
    clip = c["clip"]
    kl_scale, free_nats, kl_balance = c.get("kl_scale", 1.0), c.get("free_nats", 0.0), c.get("kl_balance")
    images = torch.randint(0, 256, (b, t, 64, 64, 3), dtype=torch.uint8)
    action = torch.rand(b, t, a_dim) * 2 - 1
    reward = torch.rand(b, t) * 2 - 1
    is_first = torch.zeros(b, t, dtype=torch.bool)
    is_first[:, 0] = True
    params = list(model.parameters())
    print(f"world-model: |A|={a_dim} stoch {s} deter {c['deter']} hidden {c['hidden']} heads {k} depth "
          f"{c['depth']} reward_std {reward_std}, B={b} T={t}, params {common.num_params(model)}", file=sys.stderr)

    def step():
        noise = torch.randn(b, t, s)
        heads = torch.randint(0, k, (t,)).tolist()
        r = wm_torch.elbo_loss(model, images, action, reward, is_first, noise, heads, kl_scale=kl_scale,
                               free_nats=free_nats, kl_balance=kl_balance, batched=True)
        opt.zero_grad(set_to_none=True)
        r["loss"].backward()
        if clip > 0:
            norm = torch.nn.utils.clip_grad_norm_(params, clip)
        else:
            norm = common.grad_norm(params)
        opt.step()
        values = torch.stack([r[key].detach().reshape(()) for key in
                              ("loss", "image_ll", "reward_ll", "kl", "kl_loss")]).tolist()
        return values + [norm.item()]

    return step


# (stoch, deter, hidden, heads, depth, batch, seq_len) of WorldModelConfig::{debug, cpu, paper}
BENCH_PRESETS = {
    "debug": (8, 16, 16, 2, 4, 4, 8),
    "cpu": (32, 128, 128, 7, 16, 64, 16),
    "paper": (64, 256, 256, 7, 32, 64, 50),
}


def main():
    torch.set_num_threads(2)
    for name in sys.argv[1:] or ["debug", "cpu", "paper"]:
        if name not in BENCH_PRESETS:
            sys.exit(f"unknown preset {name!r}: expected one of {sorted(BENCH_PRESETS)}")
        keys = ("stoch", "deter", "hidden", "heads", "depth", "batch", "seq_len")
        cfg = dict(zip(keys, BENCH_PRESETS[name]), lr=6e-4, eps=1e-7, clip=100.0)
        torch.manual_seed(0)
        spec = {"step": "world-model", "preset": name, "action_dim": 2, "config": cfg}
        ms = common.time_steps(make_step(spec), {"debug": 20, "cpu": 5, "paper": 3}[name], 1)
        print(f"torch world-model {name}: step median {statistics.median(ms):.1f} ms (min {min(ms):.1f}, "
              f"{len(ms)} reps)")


if __name__ == "__main__":
    main()
