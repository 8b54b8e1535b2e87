"""PyTorch peer of one LODAC-O update, ``LatentAgent::update`` of ``LodacOLearner`` (step ``lodac-o``).

``crates/lodac-algos/src/lodac_o/{learner,update,loss,nets}.rs`` (O-RAAC, nuria95/O-RAAC ``ORAAC.py``,
``neural_networks.py``; BCQ's VAE; ANCHORS.md section 4), shapes from ``[lodac_o]``:

- VAE step on the ``batch_real`` rows only (uploaded on their own, as lodac): encoder ReLU MLP
  ``vae_hidden`` on [z, a] -> (mean, log_std clamped), reparameterised latent (size ``vae_latent`` or
  2 |A|), decoder ReLU MLP on [z, l] -> tanh; loss MSE + ``vae_kl_weight`` KL; three scalars read back;
- critic step on ``batch_real`` + ``batch_synthetic`` rows: N and N' fractions ~ U(0, 1) shared by the
  batch, a' = target perturbation actor at the decoded action of a clipped prior latent, target from
  the twin target IQN critics (``lodac_nn::IqnCritic``, E = ``embedding``), quantile Huber loss with
  weights 1/N'; Adam step with the gradient norm; four scalars and the norm read back;
- on every ``policy_delay``-th update (counting from 1, as lodac's ``step.index``): actor step with K =
  ``num_policy_quantiles`` fractions risk.distort(u), the critic only read (gradients to the actions
  only), then Polyak updates of the target actor and the target critic; four scalars read back.

With ``policy_delay = 2`` the timed updates alternate between the short and the long kind; the peer keeps
lodac's count, so the same warm-up and repetition counts give the same sequence on both sides.
"""

import sys

import torch
import torch.nn.functional as F

import common
from common import Cfg


class ActionVae(torch.nn.Module):
    def __init__(self, f, a, hidden, latent, log_std_min, log_std_max):
        super().__init__()
        self.encoder = common.mlp(f + a, hidden, 2 * latent)
        self.decoder = common.mlp(f + latent, hidden, a)
        self.latent, self.lo, self.hi = latent, log_std_min, log_std_max

    def decode(self, obs, latent):
        return torch.tanh(self.decoder(torch.cat([obs, latent], 1)))

    def forward(self, obs, actions):
        mean, log_std = self.encoder(torch.cat([obs, actions], 1)).split(self.latent, 1)
        log_std = log_std.clamp(self.lo, self.hi)
        latent = mean + log_std.exp() * torch.randn_like(mean)
        return self.decode(obs, latent), mean, log_std


class PerturbationActor(torch.nn.Module):
    def __init__(self, f, a, hidden, phi):
        super().__init__()
        self.net = common.mlp(f + a, hidden, a)
        self.phi = phi

    def forward(self, obs, vae_action):
        xi = self.phi * torch.tanh(self.net(torch.cat([obs, vae_action], 1)))
        return (vae_action + xi).clamp(-1.0, 1.0)


def make_step(spec):
    c = Cfg(spec, "lodac_o")
    f, a_dim = common.spec_int(spec, "feat_dim"), common.spec_int(spec, "action_dim")
    risk = common.check_risk(c["risk"], "lodac_o")
    latent = c.get("vae_latent", 2 * a_dim)
    n, n2, k = c["num_quantiles"], c["num_target_quantiles"], c["num_policy_quantiles"]
    kappa, gamma, tau, delay = c["kappa"], c["gamma"], c["tau"], c["policy_delay"]
    clip, kl_w = c["vae_latent_clip"], c["vae_kl_weight"]
    b_real, b_syn = c["batch_real"], c["batch_synthetic"]
    vae = ActionVae(f, a_dim, c["vae_hidden"], latent, c["vae_log_std_min"], c["vae_log_std_max"])
    actor = PerturbationActor(f, a_dim, c["actor_hidden"], c["phi"])
    critic = common.iqn_critic(spec, f, a_dim, c["critic_hidden"], c["critic_layers"], c["embedding"])
    target_actor, target_critic = common.target_network(actor), common.target_network(critic)
    opt_vae = torch.optim.Adam(vae.parameters(), lr=c["vae_lr"])
    opt_actor = torch.optim.Adam(actor.parameters(), lr=c["actor_lr"])
    opt_critic = torch.optim.Adam(critic.parameters(), lr=c["critic_lr"])
    actor_params = list(actor.parameters())
    real = common.host_batch(b_real, f, a_dim, 1)
    synthetic = common.host_batch(b_syn, f, a_dim, 2)
    updates = [0]
    print(f"lodac-o: F={f} |A|={a_dim} vae {c['vae_hidden']} L={latent} actor {c['actor_hidden']} critic "
          f"{c['critic_hidden']}x{c['critic_layers']} E={c['embedding']} N={n} N'={n2} K={k} batch "
          f"{b_real}+{b_syn} delay {delay}; params vae {common.num_params(vae)} actor "
          f"{common.num_params(actor)} critic {common.num_params(critic)}", file=sys.stderr)

    def prior(rows):
        return torch.randn(rows, latent).clamp(-clip, clip)

    def update_vae(batch):
        recon, mean, log_std = vae(batch.obs, batch.actions)
        rec = F.mse_loss(recon, batch.actions)
        kl = -0.5 * (1 + 2 * log_std - mean.square() - (2 * log_std).exp()).mean()
        loss = rec + kl_w * kl
        opt_vae.zero_grad()
        loss.backward()
        opt_vae.step()
        return {"vae_loss": loss.item(), "vae_recon": rec.item(), "vae_kl": kl.item()}

    def update_critic(batch):
        b = len(batch)
        taus, taus_next = torch.rand(n), torch.rand(n2)
        lat = prior(b)
        with torch.no_grad():
            next_a = target_actor(batch.next_obs, vae.decode(batch.next_obs, lat))
            next_q = target_critic(batch.next_obs, next_a.view(b, 1, a_dim), taus_next.view(1, n2)).view(2, b, n2)
            y = batch.rewards + batch.not_done * gamma * next_q.min(0).values
        q = critic(batch.obs, batch.actions.view(b, 1, a_dim), taus.view(1, n)).view(2, b, n)
        losses = common.quantile_huber(q, y, taus.expand(b, n), torch.full((b, n2), 1.0 / n2), kappa)
        qd = q.detach()
        metrics = {"critic_loss": losses.detach().mean().item(), "q_mean": qd.mean().item(),
                   "q_spread": (qd.max(2).values - qd.min(2).values).mean().item(), "q_target": y.mean().item()}
        opt_critic.zero_grad()
        losses.sum().backward()
        metrics["critic_grad_norm"] = common.grad_norm(critic.parameters()).item()
        opt_critic.step()
        return metrics

    def update_actor(batch):
        b = len(batch)
        taus = common.risk_distort(risk, torch.rand(k)).clamp(1e-6, 1 - 1e-6)
        lat = prior(b)
        with torch.no_grad():
            vae_a = vae.decode(batch.obs, lat)
        a = actor(batch.obs, vae_a)
        perturbation = (a.detach() - vae_a).abs().mean().item()
        q = critic(batch.obs, a.view(b, 1, a_dim), taus.view(1, k)).view(2, b, k)
        rho = q.mean(2).min(0).values
        loss = -rho.mean()
        metrics = {"actor_loss": loss.item(), "risk_value": rho.detach().mean().item(), "perturbation": perturbation}
        opt_actor.zero_grad()
        loss.backward(inputs=actor_params)  # the critic is only read: no weight gradients for it
        metrics["actor_grad_norm"] = common.grad_norm(actor_params).item()
        opt_actor.step()
        return metrics

    def step():
        updates[0] += 1
        batch = common.upload(real, synthetic)
        metrics = update_vae(common.upload(real))  # lodac's step.real_batch(): the real rows again
        metrics.update(update_critic(batch))
        if updates[0] % delay == 0:
            metrics.update(update_actor(batch))
            common.polyak(target_actor, actor, tau)
            common.polyak(target_critic, critic, tau)
        return metrics

    return step
