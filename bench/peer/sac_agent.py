"""PyTorch peer of one SAC update, ``SacLearner::update`` (step ``sac``), CleanRL's
``sac_continuous_action.py`` as ``crates/lodac-algos/src/sac/{learner,update}.rs`` follows it, shapes from
``[sac]``:

- sample ``batch_size`` rows (host-side indices, as lodac's ``ReplayBuffer::sample``) from a filled buffer
  of ``buffer_size`` transitions (SPEC key, default 10 000 as ``benches/sac.rs``) and make tensors;
- critic: a' ~ pi(s'), y = r + gamma (1 - d) (min_k Q'_k(s', a') - alpha log pi(a'|s')), sum of the two
  MSEs, Adam step, Polyak update of the target critics;
- actor: mean(alpha log pi(a~|s) - min_k Q_k(s, a~)) (full backward: the critic weight gradients are
  computed and dropped, as lodac's); temperature step on the same log pi (``autotune_alpha``);
- 8 scalars read back (CleanRL's tags).
"""

import sys

import numpy as np
import torch

import common
from common import Cfg


def make_step(spec):
    c = Cfg(spec, "sac")
    obs_dim, a_dim = common.spec_int(spec, "obs_dim"), common.spec_int(spec, "action_dim")
    size = int(spec.get("buffer_size", 10_000))
    bs, gamma, tau = c["batch_size"], c["gamma"], c["tau"]
    nets = common.SacNets(c, obs_dim, a_dim, c["hidden"], c["hidden"])
    actor, critic, target, log_alpha = nets.actor, nets.critic, nets.target, nets.log_alpha
    opt_critic, opt_actor = nets.opt_critic, nets.opt_actor
    buf = common.host_batch(size, obs_dim, a_dim, 0)
    buf.rewards[:] = 0.5  # filled_buffer() of benches/sac.rs
    rng = np.random.default_rng(3)
    print(f"sac: obs {obs_dim} |A|={a_dim} hidden {c['hidden']} batch {bs} buffer {size}; params actor "
          f"{common.num_params(actor)} critic {common.num_params(critic)}", file=sys.stderr)

    def step():
        idx = rng.integers(0, size, bs)
        batch = common.upload(common.HostBatch(buf.obs[idx], buf.actions[idx], buf.rewards[idx],
                                               buf.next_obs[idx], buf.terminals[idx]))
        alpha = log_alpha.detach().exp()
        # Critic, then the target.
        with torch.no_grad():
            next_a, next_logp = actor.sample(batch.next_obs)
            next_q = target.min_q(batch.next_obs, next_a) - alpha * next_logp
            y = batch.rewards + batch.not_done * gamma * next_q
        q1, q2 = critic(batch.obs, batch.actions)
        qf1_loss, qf2_loss = (q1 - y).square().mean(), (q2 - y).square().mean()
        opt_critic.zero_grad()
        (qf1_loss + qf2_loss).backward()
        opt_critic.step()
        common.polyak(target, critic, tau)
        # Actor.
        a, log_prob = actor.sample(batch.obs)
        a_loss = (alpha * log_prob - critic.min_q(batch.obs, a)).mean()
        opt_actor.zero_grad()
        a_loss.backward()
        opt_actor.step()
        log_prob = log_prob.detach()
        alpha_loss = nets.temperature_step(log_prob)
        # Each critic's value read back, as lodac's SacLearner does, then their mean (docs/metrics.md).
        return {
            "critic_loss": common.twin_mean(qf1_loss.item(), qf2_loss.item()),
            "q_mean": common.twin_mean(q1.detach().mean().item(), q2.detach().mean().item()),
            "actor_loss": a_loss.item(), "temperature_loss": alpha_loss,
            "temperature": log_alpha.detach().exp().item(), "entropy": -log_prob.mean().item(),
        }

    return step
