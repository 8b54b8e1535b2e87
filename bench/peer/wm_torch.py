"""LOMPO's latent world model (ANCHORS.md section 1.2/1.3) in PyTorch, the peer of lodac's Rust model.

Shared by ``bench/peer/world_model.py`` (speed, side by side) and
``crates/lodac-nn/tests/golden/make_wm_golden.py`` (golden fixtures). Same shapes, parameter counts and
equations as ``lodac_nn::WorldModel`` and ``lodac_algos::world_model::elbo_loss``:

- encoder: 4 x Conv2d(k4, s2) ReLU, depths d, 2d, 4d, 8d; input x/255 - 0.5, NCHW; flatten (c, h, w)
- RSSM: img_in Linear([stoch, action] -> H) elu, GRUCell(H -> D); K prior heads
  Linear(D -> H) elu Linear(H -> 2S); posterior Linear([deter, embed] -> H) elu Linear(H -> 2S);
  std = softplus + min_std; is_first zeroes the previous state and the action
- reward: Linear(F, H) elu Linear(H, H) elu Linear(H, 1), F = D + S, feature = [deter, stoch]; with
  ``learned_reward_std`` a second such MLP (built last, as lodac's ``reward_std``) gives
  std = softplus(raw) + 0.1 and the reward likelihood is N(r; mean, std^2)
- decoder: Linear(F, 32d), 1x1, ConvTranspose2d 32d->4d k5, 4d->2d k5, 2d->d k6, d->3 k6 (stride 2)
- loss (eq. 7): kl_scale * max(KL, free) - image_ll - reward_ll, unit-variance Gaussians summed over
  pixels, means over B x T; optional DreamerV2 KL balancing.
"""

import math

import torch
import torch.nn as nn
import torch.nn.functional as F

HALF_LN_2PI = 0.5 * math.log(2 * math.pi)
REWARD_MIN_STD = 0.1  # lodac_nn::world_model::REWARD_MIN_STD


class Encoder(nn.Module):
    def __init__(self, d):
        super().__init__()
        ch = [3, d, 2 * d, 4 * d, 8 * d]
        self.convs = nn.ModuleList([nn.Conv2d(ch[i], ch[i + 1], 4, 2) for i in range(4)])

    def forward(self, x):
        for c in self.convs:
            x = F.relu(c(x))
        return x.flatten(1)


class Decoder(nn.Module):
    def __init__(self, feat, d):
        super().__init__()
        self.dense = nn.Linear(feat, 32 * d)
        layers = [(32 * d, 4 * d, 5), (4 * d, 2 * d, 5), (2 * d, d, 6), (d, 3, 6)]
        self.deconvs = nn.ModuleList([nn.ConvTranspose2d(i, o, k, 2) for i, o, k in layers])

    def forward(self, f):
        x = self.dense(f)[:, :, None, None]
        for i, c in enumerate(self.deconvs):
            x = c(x)
            if i < len(self.deconvs) - 1:
                x = F.relu(x)
        return x


def _uniform(shape, fan_in):
    b = 1.0 / math.sqrt(fan_in)
    return nn.Parameter(torch.empty(shape).uniform_(-b, b))


class Rssm(nn.Module):
    def __init__(self, stoch, deter, hidden, action, embed, heads, min_std):
        super().__init__()
        self.stoch, self.deter, self.min_std, self.heads = stoch, deter, min_std, heads
        self.img_in = nn.Linear(stoch + action, hidden)
        self.gru = nn.GRUCell(hidden, deter)
        self.w1 = _uniform((heads, deter, hidden), deter)
        self.b1 = _uniform((heads, 1, hidden), deter)
        self.w2 = _uniform((heads, hidden, 2 * stoch), hidden)
        self.b2 = _uniform((heads, 1, 2 * stoch), hidden)
        self.obs1 = nn.Linear(deter + embed, hidden)
        self.obs2 = nn.Linear(hidden, 2 * stoch)

    def stats(self, raw):
        m, s = raw.chunk(2, -1)
        return m, F.softplus(s) + self.min_std

    def observe(self, embed, action, is_first, noise):
        """embed [B,T,E], action [B,T,A], is_first [B,T] bool, noise [B,T,S] -> deter, stoch, mean, std."""
        b, t, _ = embed.shape
        keep = (~is_first).to(embed.dtype)
        action = action * keep[..., None]
        deter = embed.new_zeros(b, self.deter)
        stoch = embed.new_zeros(b, self.stoch)
        out = []
        for i in range(t):
            deter = deter * keep[:, i, None]
            stoch = stoch * keep[:, i, None]
            x = F.elu(self.img_in(torch.cat([stoch, action[:, i]], -1)))
            deter = self.gru(x, deter)
            y = F.elu(self.obs1(torch.cat([deter, embed[:, i]], -1)))
            mean, std = self.stats(self.obs2(y))
            stoch = mean + std * noise[:, i]
            out.append((deter, stoch, mean, std))
        return [torch.stack(z, 1) for z in zip(*out)]

    def prior_head(self, deter, k):
        x = F.elu(deter @ self.w1[k] + self.b1[k])
        return self.stats(x @ self.w2[k] + self.b2[k])

    def prior_per_step(self, deter, heads, batched=False):
        """deter [B,T,D], heads: T ints -> mean, std [B,T,S]."""
        b, t, d = deter.shape
        if not batched:  # the plain reference: one head call per step
            ms = [self.prior_head(deter[:, i], heads[i]) for i in range(t)]
            return torch.stack([m for m, _ in ms], 1), torch.stack([s for _, s in ms], 1)
        # the same batched form as the Rust model: all K heads over B x T, one-hot mask per step
        x = deter.reshape(1, b * t, d).expand(self.heads, b * t, d)
        x = F.elu(torch.bmm(x, self.w1) + self.b1)
        raw = (torch.bmm(x, self.w2) + self.b2).reshape(self.heads, b, t, -1)
        mask = deter.new_zeros(self.heads, 1, t, 1)
        mask[torch.as_tensor(heads), 0, torch.arange(t), 0] = 1.0
        return self.stats((raw * mask).sum(0))


class WorldModel(nn.Module):
    def __init__(self, action, stoch, deter, hidden, heads, depth, min_std=0.1, learned_reward_std=False):
        super().__init__()
        self.encoder = Encoder(depth)
        self.rssm = Rssm(stoch, deter, hidden, action, 32 * depth, heads, min_std)
        f = deter + stoch
        self.reward = nn.Sequential(
            nn.Linear(f, hidden), nn.ELU(), nn.Linear(hidden, hidden), nn.ELU(), nn.Linear(hidden, 1)
        )
        self.decoder = Decoder(f, depth)
        self.reward_std = None
        if learned_reward_std:  # lodac_nn::WorldModel builds it last, after the decoder
            self.reward_std = nn.Sequential(
                nn.Linear(f, hidden), nn.ELU(), nn.Linear(hidden, hidden), nn.ELU(), nn.Linear(hidden, 1)
            )

    def lodac_state_dict(self):
        """Parameters under lodac's names, in burn's layouts (Linear weights transposed)."""
        out = {}
        for i, c in enumerate(self.encoder.convs):
            out[f"encoder.convs.{i}.weight"] = c.weight
            out[f"encoder.convs.{i}.bias"] = c.bias
        r = self.rssm
        for name, lin in [("rssm.img_in", r.img_in), ("rssm.obs1", r.obs1), ("rssm.obs2", r.obs2)]:
            out[f"{name}.weight"] = lin.weight.t()
            out[f"{name}.bias"] = lin.bias
        out["rssm.gru.input.weight"] = r.gru.weight_ih.t()
        out["rssm.gru.input.bias"] = r.gru.bias_ih
        out["rssm.gru.hidden.weight"] = r.gru.weight_hh.t()
        out["rssm.gru.hidden.bias"] = r.gru.bias_hh
        for n in ["w1", "b1", "w2", "b2"]:
            out[f"rssm.prior.{n}"] = getattr(r, n)

        def mlp(prefix, seq):
            # lodac_nn::Mlp's names: hidden.{i} then output, weights as [in, out].
            lins = [m for m in seq if isinstance(m, nn.Linear)]
            for i, lin in enumerate(lins[:-1]):
                out[f"{prefix}.hidden.{i}.weight"] = lin.weight.t()
                out[f"{prefix}.hidden.{i}.bias"] = lin.bias
            out[f"{prefix}.output.weight"] = lins[-1].weight.t()
            out[f"{prefix}.output.bias"] = lins[-1].bias

        mlp("reward", self.reward)
        out["decoder.dense.weight"] = self.decoder.dense.weight.t()
        out["decoder.dense.bias"] = self.decoder.dense.bias
        for i, c in enumerate(self.decoder.deconvs):
            out[f"decoder.deconvs.{i}.weight"] = c.weight
            out[f"decoder.deconvs.{i}.bias"] = c.bias
        if self.reward_std is not None:
            mlp("reward_std", self.reward_std)
        return {k: v.detach().contiguous() for k, v in out.items()}


def kl_gauss(mq, sq, mp, sp):
    return (torch.log(sp / sq) + (sq**2 + (mq - mp) ** 2) / (2 * sp**2) - 0.5).sum(-1)


def elbo_loss(model, images_u8, action, reward, is_first, noise, heads, kl_scale=1.0, free_nats=0.0,
              kl_balance=None, batched=False):
    """images_u8 [B,T,64,64,3] uint8 tensor; the rest float / bool. Returns a dict of scalars."""
    b, t = action.shape[:2]
    img = images_u8.reshape(b * t, 64, 64, 3).permute(0, 3, 1, 2).to(action.dtype) / 255.0 - 0.5
    embed = model.encoder(img).reshape(b, t, -1)
    deter, stoch, mean, std = model.rssm.observe(embed, action, is_first, noise)
    pm, ps = model.rssm.prior_per_step(deter, heads, batched=batched)
    feat = torch.cat([deter, stoch], -1)
    recon = model.decoder(feat.reshape(b * t, -1))
    pixels = 64 * 64 * 3
    image_ll = (-0.5 * (img - recon) ** 2).sum((1, 2, 3)).mean() - pixels * HALF_LN_2PI
    rhat = model.reward(feat)[..., 0]
    if model.reward_std is None:
        reward_ll = (-0.5 * (reward - rhat) ** 2).mean() - HALF_LN_2PI
    else:
        rstd = F.softplus(model.reward_std(feat)[..., 0]) + REWARD_MIN_STD
        reward_ll = (-0.5 * ((reward - rhat) / rstd) ** 2 - torch.log(rstd)).mean() - HALF_LN_2PI
    kl = kl_gauss(mean, std, pm, ps).mean()
    if kl_balance is None:
        kl_term = torch.clamp(kl, min=free_nats)
    else:
        lhs = kl_gauss(mean, std, pm.detach(), ps.detach()).mean()  # trains the posterior
        rhs = kl_gauss(mean.detach(), std.detach(), pm, ps).mean()  # trains the prior
        kl_term = (1 - kl_balance) * torch.clamp(lhs, min=free_nats) + kl_balance * torch.clamp(rhs, min=free_nats)
    kl_loss = kl_scale * kl_term
    loss = kl_loss - image_ll - reward_ll
    return {"loss": loss, "image_ll": image_ll, "reward_ll": reward_ll, "kl": kl, "kl_loss": kl_loss, "recon": recon}
