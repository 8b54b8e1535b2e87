"""PyTorch peer of one LOMPO update, ``LatentAgent::update`` of ``LompoLearner`` (step ``lompo``).

``crates/lodac-algos/src/lompo/{learner,update}.rs`` (rmrafailov/LOMPO ``lompo.py:347-413``, ANCHORS.md
section 1.4), shapes from the ``[lompo]`` section:

- batch: ``batch_real`` + ``batch_synthetic`` host rows, concatenated (real first);
- target y = r + gamma (1 - d) min_k Q'_k(z', mu(z')) with the online deterministic actor
  mu = tanh(ELU MLP ``actor_hidden``), twin ELU critics ``critic_hidden``;
- critic loss sum_k mean (Q_k(z, a) - y)^2 and actor loss -mean min_k Q_k(z, mu(z)), **both** from the
  networks before the update (LOMPO's order); each loss backpropagated in full (the actor loss also
  reaches the critic weights, whose gradients lodac computes and drops, and so does this peer);
- global-norm clip ``max_grad_norm`` on each optimizer (LOMPO's ``tools.Adam(clip=100)``), both Adam
  steps, Polyak update of the target critics; 10 scalars read back.
"""

import sys

import torch

import common
from common import Cfg


class DeterministicActor(torch.nn.Module):
    def __init__(self, obs_dim, hidden, action_dim):
        super().__init__()
        self.net = common.mlp(obs_dim, hidden, action_dim, "elu")

    def forward(self, obs):
        return torch.tanh(self.net(obs))


def make_step(spec):
    c = Cfg(spec, "lompo")
    f, a_dim = common.spec_int(spec, "feat_dim"), common.spec_int(spec, "action_dim")
    n_real, n_syn = c["batch_real"], c["batch_synthetic"]
    gamma, tau, clip = c["gamma"], c["tau"], c["max_grad_norm"]
    actor = DeterministicActor(f, c["actor_hidden"], a_dim)
    critic = common.TwinQ(f, a_dim, c["critic_hidden"], "elu")
    target = common.target_network(critic)
    opt_critic = torch.optim.Adam(critic.parameters(), lr=c["critic_lr"])
    opt_actor = torch.optim.Adam(actor.parameters(), lr=c["actor_lr"])
    real = common.host_batch(n_real, f, a_dim, 1)
    synthetic = common.host_batch(n_syn, f, a_dim, 2)
    print(f"lompo: F={f} |A|={a_dim} critic {c['critic_hidden']} actor {c['actor_hidden']} batch "
          f"{n_real}+{n_syn}; params actor {common.num_params(actor)} critic {common.num_params(critic)}",
          file=sys.stderr)

    def step():
        batch = common.upload(real, synthetic)
        with torch.no_grad():
            next_q = target.min_q(batch.next_obs, actor(batch.next_obs))
            y = batch.rewards + batch.not_done * gamma * next_q
        q1, q2 = critic(batch.obs, batch.actions)
        qf1_loss, qf2_loss = (q1 - y).square().mean(), (q2 - y).square().mean()
        a_loss = -critic.min_q(batch.obs, actor(batch.obs)).mean()
        q1d, q2d = q1.detach(), q2.detach()
        q_real = (q1d[:n_real].mean() + q2d[:n_real].mean()) / 2
        q_syn = (q1d[n_real:].mean() + q2d[n_real:].mean()) / 2
        opt_actor.zero_grad()
        a_loss.backward()
        opt_critic.zero_grad()  # drops the critic gradients the actor loss left
        (qf1_loss + qf2_loss).backward()
        critic_norm = torch.nn.utils.clip_grad_norm_(critic.parameters(), clip)
        actor_norm = torch.nn.utils.clip_grad_norm_(actor.parameters(), clip)
        opt_critic.step()
        opt_actor.step()
        common.polyak(target, critic, tau)
        # Each critic's loss and value read back, then their mean (docs/metrics.md), as lodac's learner.
        return {
            "critic_loss": common.twin_mean(qf1_loss.item(), qf2_loss.item()),
            "q_mean": common.twin_mean(q1d.mean().item(), q2d.mean().item()),
            "q_target": y.mean().item(), "q_real": q_real.item(),
            "q_synthetic": q_syn.item(), "actor_loss": a_loss.item(),
            "critic_grad_norm": critic_norm.item(), "actor_grad_norm": actor_norm.item(),
        }

    return step
