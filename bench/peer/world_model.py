#!/usr/bin/env python3
"""PyTorch peer of lodac's world-model training step (crates/lodac-algos/benches/world_model.rs).

Same model (wm_torch.WorldModel: identical shapes and parameter counts), same step: encoder over all
B x T frames, posterior unrolled over T, all K prior heads batched with a per-step one-hot mask, decoder
over B x T, eq. 7's loss, backward, global-norm clip 100, Adam(lr 6e-4, eps 1e-7). CPU, 2 threads.

    .venv-torch/bin/python bench/peer/world_model.py [debug cpu paper]
"""

import sys
import time

import torch

import wm_torch

# (stoch, deter, hidden, heads, depth, batch, seq_len) of WorldModelConfig::{debug, cpu, paper}
PRESETS = {
    "debug": (8, 16, 16, 2, 4, 4, 8),
    "cpu": (32, 128, 128, 7, 16, 16, 16),
    "paper": (64, 256, 256, 7, 32, 64, 50),
}
ACTION = 2  # point_mass_risky


def bench(name, reps):
    s, d, h, k, depth, b, t = PRESETS[name]
    torch.manual_seed(0)
    model = wm_torch.WorldModel(ACTION, s, d, h, k, depth)
    opt = torch.optim.Adam(model.parameters(), lr=6e-4, eps=1e-7)
    images = torch.randint(0, 256, (b, t, 64, 64, 3), dtype=torch.uint8)
    action = torch.rand(b, t, ACTION) * 2 - 1
    reward = torch.randn(b, t)
    is_first = torch.zeros(b, t, dtype=torch.bool)
    is_first[:, 0] = True

    def step():
        noise = torch.randn(b, t, s)
        heads = torch.randint(0, k, (t,)).tolist()
        r = wm_torch.elbo_loss(model, images, action, reward, is_first, noise, heads, batched=True)
        opt.zero_grad(set_to_none=True)
        r["loss"].backward()
        torch.nn.utils.clip_grad_norm_(model.parameters(), 100.0)
        opt.step()
        return float(r["loss"].detach())

    step()
    times = []
    for _ in range(reps):
        t0 = time.perf_counter()
        step()
        times.append(time.perf_counter() - t0)
    times.sort()
    n = sum(p.numel() for p in model.parameters())
    print(f"torch {name}: params {n}, B={b} T={t}, step median {1e3 * times[len(times) // 2]:.1f} ms "
          f"(min {1e3 * times[0]:.1f}, {reps} reps)")


def main():
    torch.set_num_threads(2)
    names = sys.argv[1:] or ["debug", "cpu", "paper"]
    for name in names:
        bench(name, {"debug": 20, "cpu": 5, "paper": 3}[name])


if __name__ == "__main__":
    main()
