#!/usr/bin/env python3
"""Golden fixtures for lodac's world model, computed with PyTorch (torch 2.13 CPU).

Run from the repository root with the peer venv (see bench/peer/README.md):

    .venv-torch/bin/python crates/lodac-nn/tests/golden/make_wm_golden.py

It writes ``crates/lodac-nn/tests/golden/wm_golden.json``, read by
``crates/lodac-nn/tests/it/world_model_golden.rs`` (GRU cell, conv, transposed conv) and
``crates/lodac-algos/tests/it/world_model_golden.rs`` (the full ELBO of eq. 7 and its gradient). The Rust
tests need no PyTorch.

Weights are PyTorch's default initialisation under ``torch.manual_seed(0)``, rounded to float32 (the
values written); every reference output is computed from those float32 values in float64, so the only
error left in a comparison is the Rust side's float32 arithmetic.

Images are not stored: both sides generate them with ``pixel(i) = ((i * 2654435761) >> 13) & 255`` over
the flat NHWC index ``i`` (u64 arithmetic).
"""

import json
import math
import os
import sys

import torch
import torch.nn as nn

HERE = os.path.dirname(os.path.abspath(__file__))
ROOT = os.path.abspath(os.path.join(HERE, "..", "..", "..", ".."))
sys.path.insert(0, os.path.join(ROOT, "bench", "peer"))
import wm_torch  # noqa: E402


def flat(t):
    return [float(v) for v in t.detach().double().reshape(-1).tolist()]


def f32(t):
    return t.detach().float().double()


def pixels(n):
    i = torch.arange(n, dtype=torch.int64)
    # (i * 2654435761) mod 2^64 >> 13, & 255: the product fits in int64 for these n.
    return ((i * 2654435761) >> 13) & 255


def round_module(m):
    with torch.no_grad():
        for p in m.parameters():
            p.copy_(p.float().double())
    return m.double()


def main():
    torch.manual_seed(0)
    out = {"torch_version": torch.__version__}

    # --- GRU cell vs torch.nn.GRUCell ---------------------------------------------------------------
    gin, gh, gb = 5, 4, 3
    gru = round_module(nn.GRUCell(gin, gh))
    x = f32(torch.randn(gb, gin))
    h = f32(torch.randn(gb, gh))
    out["gru"] = {
        "input": gin, "hidden": gh, "batch": gb,
        "weight_ih": flat(gru.weight_ih), "weight_hh": flat(gru.weight_hh),
        "bias_ih": flat(gru.bias_ih), "bias_hh": flat(gru.bias_hh),
        "x": flat(x), "h": flat(h), "out": flat(gru(x, h)),
    }

    # --- one conv layer on u8 NHWC images (through x/255 - 0.5 and the NHWC -> NCHW transpose) --------
    n, hh, ww = 2, 10, 12
    conv = round_module(nn.Conv2d(3, 4, 4, 2))
    img = pixels(n * hh * ww * 3).reshape(n, hh, ww, 3)
    xin = img.permute(0, 3, 1, 2).double() / 255.0 - 0.5
    y = conv(xin)
    out["conv"] = {
        "n": n, "height": hh, "width": ww, "in": 3, "out": 4, "kernel": 4, "stride": 2,
        "weight": flat(conv.weight), "bias": flat(conv.bias),
        "y_shape": list(y.shape), "y": flat(y),
    }

    # --- transposed convs (both kernel sizes the decoder uses) -------------------------------------
    out["deconv"] = []
    for cin, cout, k, side in [(4, 3, 5, 3), (3, 2, 6, 4)]:
        dc = round_module(nn.ConvTranspose2d(cin, cout, k, 2))
        xd = f32(torch.randn(2, cin, side, side))
        yd = dc(xd)
        out["deconv"].append({
            "in": cin, "out": cout, "kernel": k, "stride": 2, "x_shape": list(xd.shape),
            "weight": flat(dc.weight), "bias": flat(dc.bias), "x": flat(xd),
            "y_shape": list(yd.shape), "y": flat(yd),
        })

    # --- the full ELBO of a tiny model on a tiny fixed batch with fixed noise ------------------------
    cfg = dict(action=2, stoch=3, deter=4, hidden=5, heads=2, depth=1, min_std=0.1)
    b, t = 2, 3
    model = round_module(wm_torch.WorldModel(**cfg))
    images = pixels(b * t * 64 * 64 * 3).to(torch.uint8).reshape(b, t, 64, 64, 3)
    action = f32(torch.rand(b, t, cfg["action"]) * 2 - 1)
    reward = f32(torch.randn(b, t))
    is_first = torch.tensor([[True, False, False], [False, True, False]])
    noise = f32(torch.randn(b, t, cfg["stoch"]))
    heads = [1, 0, 1]
    cases = []
    for kl_scale, free_nats, balance in [(1.0, 0.0, None), (0.5, 0.0, 0.8), (1.0, 1e3, None)]:
        model.zero_grad()
        r = wm_torch.elbo_loss(model, images, action, reward, is_first, noise, heads,
                               kl_scale=kl_scale, free_nats=free_nats, kl_balance=balance)
        r["loss"].backward()
        gnorm = math.sqrt(sum(float((p.grad**2).sum()) for p in model.parameters() if p.grad is not None))
        named = {k: v for k, v in model.lodac_state_dict().items()}
        # gradients of a few tensors under lodac's names/layouts
        grads = {
            "rssm.gru.hidden.weight": flat(model.rssm.gru.weight_hh.grad.t()),
            "rssm.prior.w1": flat(model.rssm.w1.grad),
            "encoder.convs.0.weight": flat(model.encoder.convs[0].weight.grad),
            "decoder.deconvs.3.weight": flat(model.decoder.deconvs[3].weight.grad),
        }
        cases.append({
            "kl_scale": kl_scale, "free_nats": free_nats, "kl_balance": balance,
            "loss": float(r["loss"].detach()), "image_ll": float(r["image_ll"].detach()),
            "reward_ll": float(r["reward_ll"].detach()),
            "kl": float(r["kl"].detach()), "grad_norm": gnorm, "grads": grads,
        })
    params = model.lodac_state_dict()
    out["elbo"] = {
        "config": cfg, "batch": b, "seq_len": t,
        "params": {k: {"shape": list(v.shape), "data": flat(v)} for k, v in sorted(params.items())},
        "num_params": sum(p.numel() for p in model.parameters()),
        "action": flat(action), "reward": flat(reward),
        "is_first": [bool(v) for v in is_first.reshape(-1).tolist()],
        "noise": flat(noise), "heads": heads, "cases": cases,
    }
    path = os.path.join(HERE, "wm_golden.json")
    with open(path, "w") as f:
        json.dump(out, f, separators=(",", ":"))
    print(f"wrote {path} ({os.path.getsize(path)} bytes)")


if __name__ == "__main__":
    main()
