#!/usr/bin/env python3
"""Golden values for the tanh-Gaussian actor of lodac-nn (numpy only, float64 reference).

Writes actor_golden.json next to this script:

    python3 crates/lodac-nn/tests/golden/make_actor_golden.py

The actor is an MLP (ReLU, y = x @ W + b with W [d_in, d_out]) with 2*|A| outputs: mean = out[:, :A],
log_std = clip(out[:, A:], -5, 2). With standard normal noise eps: u = mean + exp(log_std) * eps,
a = tanh(u), and log pi(a|s) = sum(Normal(mean, std).log_prob(u)) - sum(log(1 - tanh(u)^2)), where the
Jacobian term is computed here directly as log1p(-tanh(u)^2) in float64 (only where that is accurate)
and otherwise with the identity 2*(log 2 - u - softplus(-2u)); the Rust side always uses the identity.
"""

import json
import os

import numpy as np

rng = np.random.default_rng(7)
OBS, HIDDEN, A, B = 3, [5, 4], 2, 6
LOG_STD_MIN, LOG_STD_MAX = -5.0, 2.0


def f32(a):
    return np.asarray(a, dtype=np.float32).astype(np.float64)


def tensor(a):
    a = np.asarray(a, dtype=np.float64)
    return {"shape": list(a.shape), "data": [float(v) for v in a.reshape(-1)]}


sizes = [OBS] + HIDDEN + [2 * A]
params = {}
layers = []
for i, (d_in, d_out) in enumerate(zip(sizes[:-1], sizes[1:])):
    w = f32(rng.normal(0, 1.0, (d_in, d_out)))
    b = f32(rng.normal(0, 0.5, (d_out,)))
    name = f"net.hidden.{i}" if i < len(HIDDEN) else "net.output"
    params[f"{name}.weight"] = w
    params[f"{name}.bias"] = b
    layers.append((w, b))
# Push the log-std of the second action above the upper clamp for some rows and the mean far out, so the
# clamp and the saturated tanh are exercised.
params["net.output.bias"][A + 1] += 2.5
params["net.output.bias"][0] += 3.0
layers[-1] = (params["net.output.weight"], params["net.output.bias"])

obs = f32(rng.normal(0, 1.5, (B, OBS)))
noise = f32(rng.normal(0, 1.0, (B, A)))

x = obs
for i, (w, b) in enumerate(layers):
    x = x @ w + b
    if i < len(layers) - 1:
        x = np.maximum(x, 0.0)
mean = x[:, :A]
log_std = np.clip(x[:, A:], LOG_STD_MIN, LOG_STD_MAX)
std = np.exp(log_std)
u = mean + std * noise
a = np.tanh(u)
gauss = -0.5 * ((u - mean) / std) ** 2 - log_std - 0.5 * np.log(2 * np.pi)


def softplus(z):
    return np.maximum(z, 0) + np.log1p(np.exp(-np.abs(z)))


direct = np.log1p(-np.tanh(u) ** 2)
identity = 2.0 * (np.log(2.0) - u - softplus(-2.0 * u))
jac = np.where(np.abs(u) < 5.0, direct, identity)
assert np.allclose(direct[np.abs(u) < 5], identity[np.abs(u) < 5], atol=1e-9)
log_prob = (gauss - jac).sum(-1, keepdims=True)

out = {
    "obs_dim": OBS,
    "hidden": HIDDEN,
    "action_dim": A,
    "params": {k: tensor(v) for k, v in params.items()},
    "obs": tensor(obs),
    "noise": tensor(noise),
    "mean_action": tensor(np.tanh(mean)),
    "action": tensor(a),
    "log_prob": tensor(log_prob),
    "max_abs_u": float(np.abs(u).max()),
}
path = os.path.join(os.path.dirname(os.path.abspath(__file__)), "actor_golden.json")
with open(path, "w") as f:
    json.dump(out, f, indent=1)
print(f"wrote {path}; max |u| = {out['max_abs_u']:.2f}")
