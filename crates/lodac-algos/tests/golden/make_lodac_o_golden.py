"""Golden values for LODAC-O's loss functions (crates/lodac-algos/src/lodac_o/loss.rs).

Writes lodac_o_golden.json next to this file. Every input is a fixed float32 array written into the
JSON, so the Rust test (tests/it/lodac_o.rs) only evaluates its functions on them; the references are
computed here in float64 with numpy, written as O-RAAC's and BCQ's code computes them
(ORAAC.py:95-217, losses.py:42-80, BCQ's VAE loss; see /work/shared/reference/ANCHORS.md section 4.3),
with this project's lower-tail CVaR fractions (tau ~ U(0, 1 - alpha)) and the min over twin critics.

Run: /work/main/.venv/bin/python crates/lodac-algos/tests/golden/make_lodac_o_golden.py
"""

import json
import os

import numpy as np

rng = np.random.default_rng(20261214)


def f32(x):
    return np.asarray(x, dtype=np.float32)


def arr(x):
    x = np.asarray(x, dtype=np.float64)
    return {"shape": list(x.shape), "data": [float(v) for v in x.ravel()]}


def vae_loss(recon, actions, mean, log_std, kl_weight):
    """BCQ: recon = F.mse_loss(recon, a); KL = -0.5 (1 + log std^2 - mean^2 - std^2).mean()."""
    rec = np.mean((recon - actions) ** 2)
    std = np.exp(log_std)
    kl = -0.5 * np.mean(1.0 + np.log(std**2) - mean**2 - std**2)
    return rec + kl_weight * kl, rec, kl


def critic_loss(pred, rewards, not_done, next_q, taus, kappa, gamma):
    """O-RAAC's quantile Huber loss: target y_j = r + gamma (1 - d) Zbar(tau'_j) (min over critics),
    loss = mean_{b,i,j} |tau_i - 1{y_j - Z_i < 0}| H(y_j - Z_i) per critic."""
    y = rewards + gamma * not_done * next_q.min(axis=0)  # [B, N']
    d = y[None, :, None, :] - pred[:, :, :, None]  # [C, B, N, N']
    a = np.abs(d)
    huber = np.where(a < kappa, 0.5 * d * d / kappa, a - 0.5 * kappa)
    ind = (d < 0).astype(np.float64)
    rho = np.abs(taus[None, None, :, None] - ind) * huber
    return rho.mean(axis=(1, 2, 3)), y


def risk_fractions(u, alpha):
    """CVaR_alpha on the return scale: tau = u (1 - alpha), the worst 1 - alpha."""
    return np.clip(u * (1.0 - alpha), 1e-6, 1 - 1e-6)


def actor_loss(q):
    """-mean_b min_c mean_k Z_c(z_b, a_b; tau_k)."""
    rho = q.mean(axis=2).min(axis=0)
    return -rho.mean(), rho


out = {}

# VAE loss: B = 5, A = 3, L = 6.
recon = f32(rng.uniform(-1, 1, (5, 3)))
actions = f32(rng.uniform(-1, 1, (5, 3)))
mean = f32(rng.normal(0, 0.7, (5, 6)))
log_std = f32(rng.uniform(-2, 1, (5, 6)))
loss, rec, kl = vae_loss(*(x.astype(np.float64) for x in (recon, actions, mean, log_std)), 0.5)
out["vae"] = {
    "recon": arr(recon),
    "actions": arr(actions),
    "mean": arr(mean),
    "log_std": arr(log_std),
    "kl_weight": 0.5,
    "loss": float(loss),
    "recon_loss": float(rec),
    "kl": float(kl),
}

# Critic loss: C = 2, B = 4, N = 5, N' = 6; one terminal row; |delta| on both sides of kappa.
pred = f32(rng.normal(0, 1.5, (2, 4, 5)))
rewards = f32(rng.normal(0, 1, (4, 1)))
not_done = f32([[1.0], [0.0], [1.0], [1.0]])
next_q = f32(rng.normal(0.5, 1.5, (2, 4, 6)))
taus = f32(rng.uniform(0, 1, 5))
closs, y = critic_loss(
    pred.astype(np.float64),
    rewards.astype(np.float64),
    not_done.astype(np.float64),
    next_q.astype(np.float64),
    taus.astype(np.float64),
    1.0,
    0.99,
)
out["critic"] = {
    "pred": arr(pred),
    "rewards": arr(rewards),
    "not_done": arr(not_done),
    "next_q": arr(next_q),
    "taus": arr(taus),
    "kappa": 1.0,
    "gamma": 0.99,
    "loss": arr(closs),
    "target": arr(y),
}

# Risk fractions and actor loss: K = 8 fractions of CVaR_0.7, C = 2, B = 3.
u = rng.uniform(0, 1, 8)
out["fractions"] = {"u": arr(u), "alpha": 0.7, "taus": arr(risk_fractions(u, 0.7))}
q = f32(rng.normal(0, 1, (2, 3, 8)))
aloss, rho = actor_loss(q.astype(np.float64))
out["actor"] = {"q": arr(q), "loss": float(aloss), "rho": arr(rho)}

path = os.path.join(os.path.dirname(os.path.abspath(__file__)), "lodac_o_golden.json")
with open(path, "w") as f:
    json.dump(out, f, indent=1)
    f.write("\n")
print("wrote", path)
