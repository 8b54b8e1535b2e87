"""PyTorch peer of one COMBO update, ``LatentAgent::update`` of ``ComboLearner`` (step ``combo``).

``crates/lodac-algos/src/combo/{learner,update}.rs`` (the CQL(H) estimator as d3rlpy's ``COMBOImpl``
computes it; OfflineRL-Kit's ``combo.py`` structure; ANCHORS.md section 5), shapes from ``[combo]``:

- batch: round(``real_ratio`` x ``batch_size``) real rows followed by the synthetic rest;
- target y = r + gamma (1 - d) min_k Q'_k(z', a'), a' ~ pi(z') (no entropy term); TD loss
  sum_k mean (Q_k - y)^2 over all rows;
- conservative term at the synthetic states: ``cql_action_samples`` M actions per group from U[-1, 1],
  pi(z) and pi(z') (evaluated at z), log-densities subtracted, one critic forward over 3 M N_s rows,
  ``cql_temperature`` T log-sum-exp over all 3 M samples of a state, minus the mean Q at the real pairs
  (a separate critic forward, as lodac), times ``conservative_weight``;
- critic Adam step (gradient norm logged), Polyak update; then the actor step on the updated critics
  (full backward, the critic weight gradients computed and dropped, as lodac), then the temperature step
  (``autotune_alpha``); 16 scalars read back.
"""

import math
import sys

import torch

import common
from common import Cfg, SpecError


def make_step(spec):
    c = Cfg(spec, "combo")
    f, a_dim = common.spec_int(spec, "feat_dim"), common.spec_int(spec, "action_dim")
    total = c["batch_size"]
    n_real = min(int(round(c["real_ratio"] * total)), total)  # ComboConfig::batch_sizes
    n_syn = total - n_real
    if n_real == 0 or n_syn == 0:
        raise SpecError(f"combo.batch_size = {total} with real_ratio = {c['real_ratio']}: both parts must be >= 1")
    gamma, tau, beta = c["gamma"], c["tau"], c["conservative_weight"]
    m, temp = c["cql_action_samples"], c["cql_temperature"]
    nets = common.SacNets(c, f, a_dim, c["actor_hidden"], c["critic_hidden"])
    actor, critic, target, log_alpha = nets.actor, nets.critic, nets.target, nets.log_alpha
    opt_critic, opt_actor = nets.opt_critic, nets.opt_actor
    real = common.host_batch(n_real, f, a_dim, 1)
    synthetic = common.host_batch(n_syn, f, a_dim, 2)
    log_uniform = -a_dim * math.log(2.0)
    print(f"combo: F={f} |A|={a_dim} critic {c['critic_hidden']} actor {c['actor_hidden']} batch "
          f"{n_real}+{n_syn} M={m}; params actor {common.num_params(actor)} critic {common.num_params(critic)}",
          file=sys.stderr)

    def lse(q, log_rho):
        x = (q - log_rho).view(3, n_syn, m).transpose(0, 1).reshape(n_syn, 3 * m)
        return (temp * torch.logsumexp(x / temp, 1)).mean()

    def step():
        batch = common.upload(real, synthetic)
        alpha = log_alpha.detach().exp()
        # Critic.
        with torch.no_grad():
            next_a, _ = actor.sample(batch.next_obs)
            y = batch.rewards + batch.not_done * gamma * target.min_q(batch.next_obs, next_a)
        q1, q2 = critic(batch.obs, batch.actions)
        qf1_loss, qf2_loss = (q1 - y).square().mean(), (q2 - y).square().mean()
        syn_obs, syn_next = batch.obs[n_real:], batch.next_obs[n_real:]
        uniform = torch.rand(n_syn * m, a_dim) * 2 - 1
        obs_rep = syn_obs.repeat_interleave(m, 0)
        next_rep = syn_next.repeat_interleave(m, 0)
        with torch.no_grad():
            a_obs, logp_obs = actor.sample(obs_rep)
            a_next, logp_next = actor.sample(next_rep)
        log_rho = torch.cat([logp_obs, logp_next, torch.full((n_syn * m, 1), log_uniform)], 0)
        cq1, cq2 = critic(torch.cat([obs_rep, obs_rep, obs_rep], 0), torch.cat([a_obs, a_next, uniform], 0))
        d1, d2 = critic(batch.obs[:n_real], batch.actions[:n_real])
        lse1, lse2 = lse(cq1, log_rho), lse(cq2, log_rho)
        gap_sum = lse1 - d1.mean() + lse2 - d2.mean()
        penalty = beta * gap_sum
        critic_total = qf1_loss + qf2_loss + penalty
        q1d, q2d = q1.detach(), q2.detach()
        # Each critic's loss and value read back, then their mean (docs/metrics.md), as lodac's learner.
        metrics = {
            "critic_loss": common.twin_mean(qf1_loss.item(), qf2_loss.item()),
            "q_mean": common.twin_mean(q1d.mean().item(), q2d.mean().item()),
            "q_real": ((q1d[:n_real].mean() + q2d[:n_real].mean()) / 2).item(),
            "q_synthetic": ((q1d[n_real:].mean() + q2d[n_real:].mean()) / 2).item(),
            "cql_lse": ((lse1.detach() + lse2.detach()) / 2).item(),
            "cql_gap": (gap_sum.detach() / 2).item(),
            "cql_penalty": penalty.item(), "critic_total_loss": critic_total.item(),
        }
        opt_critic.zero_grad()
        critic_total.backward()
        metrics["critic_grad_norm"] = common.grad_norm(critic.parameters()).item()
        opt_critic.step()
        common.polyak(target, critic, tau)
        # Actor.
        a, log_prob = actor.sample(batch.obs)
        a_loss = (log_prob * alpha - critic.min_q(batch.obs, a)).mean()
        opt_actor.zero_grad()
        a_loss.backward()
        metrics["actor_grad_norm"] = common.grad_norm(actor.parameters()).item()
        opt_actor.step()
        log_prob = log_prob.detach()
        alpha_loss = nets.temperature_step(log_prob)
        metrics.update({"actor_loss": a_loss.item(), "temperature_loss": alpha_loss,
                        "temperature": log_alpha.detach().exp().item(),
                        "entropy": -log_prob.mean().item()})
        return metrics

    return step
