"""Golden values for LODAC's loss functions (crates/lodac-algos/src/lodac/loss.rs, fractions.rs).

Writes lodac_golden.json next to this file. Every input is a fixed float32 array written into the JSON,
so the Rust test (tests/it/lodac_golden.rs) only evaluates its functions on them; the references are
computed here in float64 with numpy/scipy, written as CODAC's code computes them (dsac.py:14-28
`quantile_regression_loss`, codac.py:148-163 fractions, :224-288 CQL and Lagrange, :290-317 actor,
risks.py `distortion_de`; see /work/shared/reference/ANCHORS.md section 3).

Run: /work/main/.venv/bin/python crates/lodac-algos/tests/golden/make_lodac_golden.py
"""

import json
import os

import numpy as np
from scipy.special import ndtri, logsumexp

rng = np.random.default_rng(20261213)


def f32(x):
    return np.asarray(x, dtype=np.float32)


def arr(x):
    x = np.asarray(x, dtype=np.float64)
    return {"shape": list(x.shape), "data": [float(v) for v in x.ravel()]}


def random_partition(u):
    """CODAC: p = (u + 0.1) / sum(u + 0.1); tau = cumsum(p); tau_hat = midpoints (tau_0 = 0)."""
    u = np.asarray(u, dtype=np.float64)
    p = (u + 0.1) / (u + 0.1).sum(axis=-1, keepdims=True)
    tau = np.cumsum(p, axis=-1)
    prev = np.concatenate([np.zeros_like(tau[..., :1]), tau[..., :-1]], axis=-1)
    return (prev + tau) / 2.0, p


def quantile_huber(pred, target, tau_hat, weight, kappa):
    """dsac.py: rho = |tau - (sign(Z - y)/2 + 1/2)| * smooth_l1_beta=kappa(Z - y) * p'; sum_j, mean_{b,i}.

    With beta = kappa, PyTorch's smooth_l1 is 0.5 d^2 / kappa if |d| < kappa else |d| - kappa / 2, eq. 4.
    """
    z = pred[:, :, :, None]  # [K, B, N, 1]
    y = target[None, :, None, :]  # [1, B, 1, N']
    d = z - y
    a = np.abs(d)
    huber = np.where(a < kappa, 0.5 * d * d / kappa, a - 0.5 * kappa)
    sign = np.sign(d) / 2.0 + 0.5
    rho = np.abs(tau_hat[None, :, :, None] - sign) * huber * weight[None, :, None, :]
    return rho.sum(axis=-1).mean(axis=(1, 2))  # [K]


def cql_gap(q_cql, log_density, q_data):
    lse = logsumexp(q_cql - log_density[None], axis=-1)  # [K, B]
    return lse.mean(axis=1) - q_data.mean(axis=(1, 2))


def cvar_weight(tau, alpha):
    return np.where(tau < 1.0 - alpha, 1.0 / (1.0 - alpha), 0.0)


def wang_weight(tau, eta):
    return np.exp(eta * ndtri(tau) - 0.5 * eta * eta)


out = {}

# Fractions.
u = f32(rng.uniform(size=(2, 5)))
th, p = random_partition(u.astype(np.float64))
out["fractions"] = {"u": arr(u), "tau_hat": arr(th), "p": arr(p)}

# Quantile Huber loss, two kappas; one pair with delta exactly 0 (indicator 1/2).
K, B, N, N2 = 2, 3, 4, 5
pred = f32(rng.normal(size=(K, B, N)) * 1.5)
target = f32(rng.normal(size=(B, N2)) * 1.5)
target[0, 0] = pred[0, 0, 0]
tau_u = f32(rng.uniform(size=(B, N)))
tau_hat = f32(random_partition(tau_u.astype(np.float64))[0])
w_u = f32(rng.uniform(size=(B, N2)))
p_next = f32(random_partition(w_u.astype(np.float64))[1])
out["huber"] = {
    "pred": arr(pred),
    "target": arr(target),
    "tau_hat": arr(tau_hat),
    "target_weights": arr(p_next),
    "cases": [
        {"kappa": k, "loss": arr(quantile_huber(pred.astype(np.float64), target.astype(np.float64),
                                                 tau_hat.astype(np.float64), p_next.astype(np.float64), k))}
        for k in (1.0, 0.5)
    ],
}

# CQL gap, penalty and Lagrange loss: 2 uniform + 2 policy + 2 next-policy actions, |A| = 2.
L, A = 6, 2
q_cql = f32(rng.normal(size=(K, B, L)) * 2.0)
q_data = f32(rng.normal(size=(K, B, N)))
logp = f32(rng.normal(size=(B, 4)) - 1.0)
log_density = np.concatenate([np.full((B, 2), A * np.log(0.5), dtype=np.float32), logp], axis=1).astype(np.float32)
gap = cql_gap(q_cql.astype(np.float64), log_density.astype(np.float64), q_data.astype(np.float64))
alpha_prime = 0.7
weight, threshold, alpha_max = 10.0, 10.0, 1e6
penalty = alpha_prime * (weight * gap - threshold)
excess = (weight * gap - threshold).mean()
lagrange = -alpha_prime * excess
# d lagrange / d log alpha' = -alpha' * excess (alpha' below the clip).
out["cql"] = {
    "q_cql": arr(q_cql),
    "log_density": arr(log_density),
    "q_data": arr(q_data),
    "gap": arr(gap),
    "alpha_prime": alpha_prime,
    "weight": weight,
    "threshold": threshold,
    "alpha_max": alpha_max,
    "penalty": arr(penalty),
    "lagrange_loss": float(lagrange),
    "lagrange_grad": float(-alpha_prime * excess),
    # cql_push_up = "real": the push-up is the mean over the first 2 (B_latent) rows only, the
    # log-sum-exp the mean over all 3 rows (no new random draws, so the values above do not move).
    "real_rows": 2,
    "gap_real": arr(logsumexp(q_cql.astype(np.float64) - log_density.astype(np.float64)[None], axis=-1).mean(axis=1)
                    - q_data.astype(np.float64)[:, :2, :].mean(axis=(1, 2))),
}

# TD target.
rewards = f32(rng.normal(size=(B, 1)))
not_done = f32([[1.0], [0.0], [1.0]])
next_q = f32(rng.normal(size=(K, B, N2)))
next_logp = f32(rng.normal(size=(B, 1)))
beta, gamma = 0.2, 0.99
y = rewards + gamma * not_done * (next_q.min(axis=0) - beta * next_logp)
out["td_target"] = {
    "rewards": arr(rewards), "not_done": arr(not_done), "next_q": arr(next_q),
    "next_log_prob": arr(next_logp), "beta": beta, "gamma": gamma, "y": arr(y),
}

# Actor objective with CVaR_0.7 and Wang(-0.75) weights on random-partition fractions.
q_act = f32(rng.normal(size=(K, B, N)))
act_u = f32(rng.uniform(size=(B, N)))
act_tau, act_p = random_partition(act_u.astype(np.float64))
act_logp = f32(rng.normal(size=(B, 1)))
beta_a = 0.3
cases = []
for name, w in (("cvar", cvar_weight(act_tau, 0.7)), ("wang", wang_weight(act_tau, -0.75))):
    rw = w * act_p
    rho = (q_act.astype(np.float64) * rw[None]).sum(axis=-1).min(axis=0)  # [B]
    loss = (beta_a * act_logp[:, 0] - rho).mean()
    cases.append({"risk": name, "risk_weights": arr(rw), "rho": arr(rho), "loss": float(loss)})
out["actor"] = {"q": arr(q_act), "u": arr(act_u), "log_prob": arr(act_logp), "beta": beta_a, "cases": cases}

path = os.path.join(os.path.dirname(os.path.abspath(__file__)), "lodac_golden.json")
with open(path, "w") as f:
    json.dump(out, f, indent=1)
print("wrote", path)
