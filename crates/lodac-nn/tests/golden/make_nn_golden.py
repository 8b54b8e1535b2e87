#!/usr/bin/env python3
"""Golden values for lodac-nn's tests (numpy only, float64 reference).

Writes nn_golden.json next to this script. Run from anywhere:

    .venv/bin/python crates/lodac-nn/tests/golden/make_nn_golden.py

Conventions follow lodac-nn (burn): a linear layer is y = x @ W + b with W of shape [d_in, d_out]
(the transpose of PyTorch's [out, in]). Adam is PyTorch's torch.optim.Adam formula (bias-corrected,
eps added outside the square root, L2 weight decay added to the gradient), with
torch.nn.utils.clip_grad_norm_ applied first (scale = min(1, max_norm / (total_norm + 1e-6))).
"""

import json
import os

import numpy as np

rng = np.random.default_rng(20240611)


def tensor(a):
    a = np.asarray(a, dtype=np.float64)
    return {"shape": list(a.shape), "data": [float(v) for v in a.reshape(-1)]}


def f32(a):
    # The Rust side stores f32: round the inputs to f32 so both sides start from the same numbers.
    return np.asarray(a, dtype=np.float32).astype(np.float64)


def act(name, x):
    if name == "relu":
        return np.maximum(x, 0.0)
    if name == "elu":
        return np.where(x > 0, x, np.expm1(np.minimum(x, 0.0)))
    if name == "tanh":
        return np.tanh(x)
    if name == "silu":
        return x / (1.0 + np.exp(-x))
    raise ValueError(name)


def layer_norm(x, gamma, beta, eps=1e-5):
    mu = x.mean(-1, keepdims=True)
    var = ((x - mu) ** 2).mean(-1, keepdims=True)  # biased variance, as torch.nn.LayerNorm
    return (x - mu) / np.sqrt(var + eps) * gamma + beta


def mlp_params(sizes, layer_norm_on):
    params = {}
    for i, (a, b) in enumerate(zip(sizes[:-2], sizes[1:-1])):
        params[f"hidden.{i}.weight"] = f32(rng.uniform(-1, 1, (a, b)) / np.sqrt(a))
        params[f"hidden.{i}.bias"] = f32(rng.uniform(-1, 1, (b,)) / np.sqrt(a))
        if layer_norm_on:
            params[f"norms.{i}.gamma"] = f32(rng.uniform(0.5, 1.5, (b,)))
            params[f"norms.{i}.beta"] = f32(rng.uniform(-0.5, 0.5, (b,)))
    a, b = sizes[-2], sizes[-1]
    params["output.weight"] = f32(rng.uniform(-1, 1, (a, b)) / np.sqrt(a))
    params["output.bias"] = f32(rng.uniform(-1, 1, (b,)) / np.sqrt(a))
    return params


def mlp_forward(params, x, n_hidden, activation, layer_norm_on):
    for i in range(n_hidden):
        x = x @ params[f"hidden.{i}.weight"] + params[f"hidden.{i}.bias"]
        if layer_norm_on:
            x = layer_norm(x, params[f"norms.{i}.gamma"], params[f"norms.{i}.beta"])
        x = act(activation, x)
    return x @ params["output.weight"] + params["output.bias"]


def mlp_cases():
    cases = []
    for activation in ["relu", "elu", "tanh", "silu"]:
        for ln in [False, True]:
            sizes = [3, 5, 4, 2]
            params = mlp_params(sizes, ln)
            x = f32(rng.normal(0, 1.5, (6, 3)))
            y = mlp_forward(params, x, len(sizes) - 2, activation, ln)
            cases.append(
                {
                    "input": sizes[0],
                    "hidden": sizes[1:-1],
                    "output": sizes[-1],
                    "activation": activation,
                    "layer_norm": ln,
                    "params": {k: tensor(v) for k, v in params.items()},
                    "x": tensor(x),
                    "y": tensor(y),
                }
            )
    return cases


def adam_cases():
    """A 3 -> [4] tanh -> 2 MLP fitted by MSE (mean over all elements), hand-written backprop."""
    cases = []
    for max_grad_norm, weight_decay in [(0.5, 0.0), (None, 0.1)]:
        sizes = [3, 4, 2]
        params = mlp_params(sizes, False)
        x = f32(rng.normal(0, 1, (8, 3)))
        target = f32(rng.normal(0, 3, (8, 2)))
        lr, b1, b2, eps = 0.05, 0.9, 0.999, 1e-8
        p = {k: v.copy() for k, v in params.items()}
        m = {k: np.zeros_like(v) for k, v in p.items()}
        v = {k: np.zeros_like(v) for k, v in p.items()}
        losses, norms, after = [], [], []
        for t in range(1, 7):
            w1, bb1, w2, bb2 = p["hidden.0.weight"], p["hidden.0.bias"], p["output.weight"], p["output.bias"]
            h = np.tanh(x @ w1 + bb1)
            out = h @ w2 + bb2
            losses.append(float(((out - target) ** 2).mean()))
            d_out = 2.0 * (out - target) / out.size
            g = {"output.weight": h.T @ d_out, "output.bias": d_out.sum(0)}
            d_pre = (d_out @ w2.T) * (1.0 - h**2)
            g["hidden.0.weight"] = x.T @ d_pre
            g["hidden.0.bias"] = d_pre.sum(0)
            total = np.sqrt(sum(float((gi**2).sum()) for gi in g.values()))
            norms.append(total)
            if max_grad_norm is not None:
                scale = min(1.0, max_grad_norm / (total + 1e-6))
                g = {k: gi * scale for k, gi in g.items()}
            for k in p:
                gk = g[k] + weight_decay * p[k]
                m[k] = b1 * m[k] + (1 - b1) * gk
                v[k] = b2 * v[k] + (1 - b2) * gk**2
                m_hat = m[k] / (1 - b1**t)
                v_hat = v[k] / (1 - b2**t)
                p[k] = p[k] - lr * m_hat / (np.sqrt(v_hat) + eps)
            after.append({k: tensor(val) for k, val in p.items()})
        cases.append(
            {
                "sizes": sizes,
                "activation": "tanh",
                "lr": lr,
                "max_grad_norm": max_grad_norm,
                "weight_decay": weight_decay,
                "params": {k: tensor(val) for k, val in params.items()},
                "x": tensor(x),
                "target": tensor(target),
                "losses": losses,
                "grad_norms": norms,
                "params_after": after,
            }
        )
    return cases


def polyak_cases():
    cases = []
    for tau in [0.005, 0.3, 1.0]:
        sizes = [3, 4, 2]
        target = mlp_params(sizes, False)
        online = mlp_params(sizes, False)
        result = {k: tau * online[k] + (1 - tau) * target[k] for k in target}
        cases.append(
            {
                "sizes": sizes,
                "tau": tau,
                "target": {k: tensor(v) for k, v in target.items()},
                "online": {k: tensor(v) for k, v in online.items()},
                "result": {k: tensor(v) for k, v in result.items()},
            }
        )
    return cases


def logsumexp_ref(x, axis):
    m = np.max(x, axis=axis, keepdims=True)
    m = np.where(np.isfinite(m), m, 0.0)
    return np.log(np.exp(x - m).sum(axis=axis, keepdims=True)) + m


def logsumexp_cases():
    x = np.array(
        [
            [1.0, 2.0, 3.0, 4.0],
            [1000.0, 1000.0, -1000.0, 999.0],
            [-1000.0, -1000.0, -1000.0, -1000.0],
            [0.5, -0.25, 88.0, 89.0],
            [-3.0, 0.0, 3.0, 1e-3],
        ]
    )
    return [{"x": tensor(x), "dim": d, "y": tensor(logsumexp_ref(x, d))} for d in [0, 1]]


def main():
    out = {
        "mlp": mlp_cases(),
        "adam": adam_cases(),
        "polyak": polyak_cases(),
        "logsumexp": logsumexp_cases(),
    }
    path = os.path.join(os.path.dirname(os.path.abspath(__file__)), "nn_golden.json")
    with open(path, "w") as f:
        json.dump(out, f, indent=1)
        f.write("\n")
    print(f"wrote {path}")


if __name__ == "__main__":
    main()
