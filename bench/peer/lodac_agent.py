#!/usr/bin/env python3
"""PyTorch peer of one LODAC update, ``LatentAgent::update`` of ``LodacLearner`` (steps ``lodac`` and
``lodac-neutral`` of ``steps.py``).

The same update as ``crates/lodac-algos/src/lodac/{learner,update,loss}.rs``, written the way CODAC
writes it (JasonMa2016/CODAC ``distributional/codac.py``, ``dsac.py``; ANCHORS.md section 3), all shapes
from the ``[lodac]`` section:

1. concatenate the ``batch_real`` + ``batch_synthetic`` host rows and make tensors;
2. critic: fractions (tau_hat, p) [B, N] and (tau_hat', p') [B, N'] (random partition or uniform);
   a' ~ pi(z') (the current policy), target y = r + gamma (1 - d) (min_k Z'_k(z', a'; tau_hat') -
   beta log pi(a'|z')) (no beta term under ``backup = "plain"``); quantile Huber loss over N x N' pairs;
   CQL at one fraction column m over ``cql_uniform_actions`` + ``cql_policy_actions`` pi(z) +
   ``cql_next_policy_actions`` pi(z') actions, push-up over the batch or the real rows
   (``cql_push_up``), penalty alpha' (w gap - zeta), Lagrange step of log alpha' (``cql_lagrange``);
   critic Adam step with the global gradient norm;
3. actor: fresh fractions, risk weights w(tau_hat) p (CVaR_alpha: 1{tau < 1 - alpha} / (1 - alpha);
   neutral: 1), reparameterised a~ ~ pi(z), loss mean(beta log pi - min_k sum_i w p Z_k); the critic is
   only read (gradients to the actions, none to its weights, as lodac's ``no_grad`` copy);
4. temperature step to -|A| (``autotune_alpha``); 5. Polyak update of the target critics;
6. every logged scalar read back with ``.item()`` (13, as lodac's metrics).

Standalone, with the shapes of ``crates/lodac-algos/benches/lodac.rs``:

    .venv-torch/bin/python bench/peer/lodac_agent.py [debug cpu paper]
"""

import math
import statistics
import sys

import torch

import common
from common import Cfg, SpecError

LN_HALF = -math.log(2.0)


def make_step(spec):
    """Build networks, optimizers and the two host batches from a SPEC; -> the update as a closure."""
    c = Cfg(spec, "lodac")
    f, a_dim = common.spec_int(spec, "feat_dim"), common.spec_int(spec, "action_dim")
    risk = common.check_risk(c["risk"], "lodac")
    if spec.get("step") == "lodac-neutral" and risk["kind"] != "neutral":
        print(f"lodac-neutral: the SPEC's risk is {risk}; using neutral", file=sys.stderr)
        risk = {"kind": "neutral"}
    backup = c.get("backup", "soft")
    push_up = c.get("cql_push_up", "batch")
    if backup not in ("soft", "plain"):
        raise SpecError(f"lodac.backup = {backup!r}: expected 'soft' or 'plain'")
    if push_up not in ("batch", "real"):
        raise SpecError(f"lodac.cql_push_up = {push_up!r}: expected 'batch' or 'real'")
    kind = c.get("fractions", "random_partition")
    n, n2 = c["num_quantiles"], c["num_target_quantiles"]
    kappa, gamma, tau = c["kappa"], c["gamma"], c["tau"]
    b_real, b_syn = c["batch_real"], c["batch_synthetic"]
    cql_counts = (c["cql_uniform_actions"], c["cql_policy_actions"], c["cql_next_policy_actions"])
    cql_w, cql_thr = c["cql_weight"], c["cql_threshold"]
    cql_on = cql_w > 0 and sum(cql_counts) > 0
    lagrange, cql_max = c["cql_lagrange"], c["cql_alpha_max"]
    autotune = c["autotune_alpha"]
    target_entropy = c.get("target_entropy", -float(a_dim))
    clamp = c.get("risk_weight_clamp")

    actor = common.TanhGaussianActor(f, c["actor_hidden"], a_dim, c["log_std_min"], c["log_std_max"])
    critic = common.iqn_critic(spec, f, a_dim, c["critic_hidden"], c["critic_layers"], c["embedding"])
    target = common.target_network(critic)
    log_alpha = torch.tensor([math.log(c["initial_alpha"])], requires_grad=True)
    log_alpha_prime = torch.tensor([math.log(max(c["cql_alpha"], 1e-300))], requires_grad=True)
    opt_actor = torch.optim.Adam(actor.parameters(), lr=c["actor_lr"])
    opt_critic = torch.optim.Adam(critic.parameters(), lr=c["critic_lr"])
    opt_alpha = torch.optim.Adam([log_alpha], lr=c["alpha_lr"])
    opt_cql = torch.optim.Adam([log_alpha_prime], lr=c["cql_alpha_lr"])
    actor_params = list(actor.parameters())
    real = common.host_batch(b_real, f, a_dim, 1)
    synthetic = common.host_batch(b_syn, f, a_dim, 2)
    print(f"lodac: F={f} |A|={a_dim} critic {c['critic_hidden']}x{c['critic_layers']} E={c['embedding']} "
          f"actor {c['actor_hidden']} N={n} N'={n2} batch {b_real}+{b_syn} CQL {cql_counts} risk {risk} "
          f"backup {backup} push-up {push_up}; params actor {common.num_params(actor)} critic "
          f"{common.num_params(critic)}", file=sys.stderr)

    def policy_actions(obs, m):
        """m samples per row of obs, detached: ([B, m, A], [B, m])."""
        b = obs.shape[0]
        rep = obs.unsqueeze(1).expand(b, m, f).reshape(b * m, f)
        act, logp = actor.sample(rep)
        return act.view(b, m, a_dim), logp.view(b, m)

    def update_critic(batch):
        b = len(batch)
        tau_hat, _ = common.fractions(kind, b, n)
        tau_next, p_next = common.fractions(kind, b, n2)
        with torch.no_grad():
            next_a, next_logp = actor.sample(batch.next_obs)
            next_q = target(batch.next_obs, next_a.view(b, 1, a_dim), tau_next).view(2, b, n2)
            soft = next_q.min(0).values
            if backup == "soft":
                soft = soft - log_alpha.exp() * next_logp
            y = batch.rewards + batch.not_done * gamma * soft
        q = critic(batch.obs, batch.actions.view(b, 1, a_dim), tau_hat).view(2, b, n)
        qr = common.quantile_huber(q, y, tau_hat, p_next, kappa)
        loss = qr.sum()
        alpha_prime = log_alpha_prime.detach().exp().clamp(max=cql_max)
        gap_value = penalty_value = 0.0
        if cql_on:
            m = int(torch.randint(0, n, ()).item())
            mu, mp, mn = cql_counts
            actions, log_density = [], []
            if mu > 0:
                actions.append(torch.rand(b, mu, a_dim) * 2 - 1)
                log_density.append(torch.full((b, mu), LN_HALF * a_dim))
            with torch.no_grad():
                for obs, count in ((batch.obs, mp), (batch.next_obs, mn)):
                    if count > 0:
                        act, logp = policy_actions(obs, count)
                        actions.append(act)
                        log_density.append(logp)
            actions, log_density = torch.cat(actions, 1), torch.cat(log_density, 1)
            q_cql = critic(batch.obs, actions, tau_hat[:, m:m + 1]).view(2, b, -1)
            q_up = q if push_up == "batch" else q[:, :b_real]
            gap = torch.logsumexp(q_cql - log_density, 2).mean(1) - q_up.reshape(2, -1).mean(1)
            penalty = (cql_w * gap - cql_thr) * alpha_prime
            loss = loss + penalty.sum()
            gap_value = gap.detach().mean().item()
            penalty_value = penalty.detach().mean().item()
            if lagrange:
                l_loss = -(log_alpha_prime.exp().clamp(0, cql_max) * (cql_w * gap.detach() - cql_thr).mean())
                opt_cql.zero_grad()
                l_loss.backward()
                opt_cql.step()
        qd = q.detach()
        metrics = {
            "critic_loss": qr.detach().mean().item(),
            "cql_gap": gap_value,
            "cql_penalty": penalty_value,
            "cql_alpha": alpha_prime.item(),
            "q_mean": qd.mean().item(),
            "q_spread": (qd.max(2).values - qd.min(2).values).mean().item(),
        }
        opt_critic.zero_grad()
        loss.backward()
        metrics["critic_grad_norm"] = common.grad_norm(critic.parameters()).item()
        opt_critic.step()
        return metrics

    def update_actor(batch):
        b = len(batch)
        tau_hat, p = common.fractions(kind, b, n)
        w = common.risk_weight(risk, tau_hat)
        if clamp is not None:
            w = w.clamp(max=clamp)
        rw = w * p
        a, log_prob = actor.sample(batch.obs)
        q = critic(batch.obs, a.view(b, 1, a_dim), tau_hat).view(2, b, n)
        rho = (q * rw).sum(2).min(0).values
        loss = (log_prob.view(b) * log_alpha.detach().exp() - rho).mean()
        metrics = {"actor_loss": loss.item(), "entropy": -log_prob.detach().mean().item(),
                   "risk_value": rho.detach().mean().item()}
        opt_actor.zero_grad()
        loss.backward(inputs=actor_params)  # the critic is only read: no weight gradients for it
        metrics["actor_grad_norm"] = common.grad_norm(actor_params).item()
        opt_actor.step()
        return metrics, log_prob.detach()

    def step():
        batch = common.upload(real, synthetic)
        metrics = update_critic(batch)
        a_metrics, log_prob = update_actor(batch)
        metrics.update(a_metrics)
        alpha_loss = 0.0
        if autotune:
            t_loss = (-log_alpha.exp() * (log_prob + target_entropy)).mean()
            alpha_loss = t_loss.item()
            opt_alpha.zero_grad()
            t_loss.backward()
            opt_alpha.step()
        common.polyak(target, critic, tau)
        metrics["temperature_loss"] = alpha_loss
        metrics["temperature"] = log_alpha.detach().exp().item()
        return metrics

    return step


# The LodacConfig defaults (crates/lodac-algos/src/lodac/config.rs) and the shapes of benches/lodac.rs.
DEFAULTS = {
    "critic_hidden": 256, "critic_layers": 2, "embedding": 64, "actor_hidden": [256, 256],
    "log_std_min": -20.0, "log_std_max": 2.0, "num_quantiles": 32, "num_target_quantiles": 32,
    "fractions": "random_partition", "kappa": 1.0, "gamma": 0.99, "tau": 5e-3, "critic_lr": 3e-4,
    "actor_lr": 3e-4, "alpha_lr": 3e-4, "autotune_alpha": True, "initial_alpha": 1.0, "backup": "soft",
    "risk": {"kind": "cvar", "alpha": 0.7}, "cql_uniform_actions": 10, "cql_policy_actions": 10,
    "cql_next_policy_actions": 10, "cql_weight": 10.0, "cql_threshold": 10.0, "cql_push_up": "batch",
    "cql_lagrange": True, "cql_alpha": 1.0, "cql_alpha_lr": 3e-4, "cql_alpha_max": 1e6, "batch_real": 128,
    "batch_synthetic": 128,
}
BENCH_PRESETS = {
    "debug": (24, 2, {"critic_hidden": 32, "actor_hidden": [32, 32], "batch_real": 32, "batch_synthetic": 32}),
    "cpu": (160, 6, {"critic_hidden": 128, "num_quantiles": 16, "num_target_quantiles": 16,
                     "autotune_alpha": False, "initial_alpha": 0.2, "cql_push_up": "real"}),
    "paper": (320, 6, {}),
}


def main():
    torch.set_num_threads(2)
    for name in sys.argv[1:] or ["debug", "cpu", "paper"]:
        if name not in BENCH_PRESETS:
            sys.exit(f"unknown preset {name!r}: expected one of {sorted(BENCH_PRESETS)}")
        f, a, over = BENCH_PRESETS[name]
        torch.manual_seed(0)
        spec = {"step": "lodac", "preset": name, "feat_dim": f, "action_dim": a, "config": {**DEFAULTS, **over}}
        ms = common.time_steps(make_step(spec), 20 if name == "debug" else 5, 1)
        print(f"torch lodac {name}: update median {statistics.median(ms):.1f} ms (min {min(ms):.1f}, {len(ms)} reps)")


if __name__ == "__main__":
    main()
