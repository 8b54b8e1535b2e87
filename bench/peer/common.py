"""Shared parts of the PyTorch peers (``steps.py`` and the ``*_agent.py`` / ``world_model.py`` modules).

Everything here mirrors a piece of lodac's Rust code, named in each docstring:

- ``Cfg``, ``SpecError``: reading a SPEC's resolved config section, with a clear error for a missing key.
- ``HostBatch``, ``host_batch``, ``upload``: the random host batches of ``crates/lodac-algos/benches/*.rs``
  (uniform in [-1, 1), terminals 0) and ``Batch::from_host`` (concatenate on the host, then upload).
- ``mlp``, ``TanhGaussianActor``, ``TwinQ``: ``lodac_nn::{Mlp, TanhGaussianActor, TwinQ}``.
- ``IqnTwin``: ``lodac_nn::IqnCritic`` (twin weights stacked on a leading axis of 2, the first layer split
  into a per-state and a per-action product); ``CodacQuantilePair``: the same function written as CODAC's
  two ``QuantileMlp`` modules (an alternative, ``"critic_impl": "codac"`` in a SPEC).
- ``quantile_huber``, ``fractions``, ``risk_weight``, ``risk_distort`` (neutral, CVaR, Wang, CPW): ``lodac_algos::distributional``,
  ``lodac::fractions`` and ``lodac_core::risk``.
- ``SacNets``: the networks, temperature and Adams SAC and COMBO share.
- ``polyak``, ``grad_norm``, ``twin_mean``, ``time_steps``.
"""

import copy
import math
import time

import numpy as np
import torch
import torch.nn as nn
import torch.nn.functional as F

LN_2 = math.log(2.0)
HALF_LOG_2PI = 0.5 * math.log(2.0 * math.pi)


class SpecError(Exception):
    """A SPEC that cannot be run (unknown step, missing key, unsupported value)."""


class Cfg:
    """A config section from a SPEC; ``cfg["key"]`` raises ``SpecError`` naming ``section.key``."""

    def __init__(self, spec, section):
        if not isinstance(spec.get("config"), dict):
            raise SpecError(f"SPEC for step {spec.get('step')!r} has no 'config' object (the [{section}] section)")
        self.d = spec["config"]
        self.section = section

    def __getitem__(self, key):
        if key not in self.d:
            raise SpecError(f"config key {self.section}.{key} is missing from the SPEC")
        return self.d[key]

    def get(self, key, default=None):
        v = self.d.get(key, default)
        return default if v is None else v


def spec_int(spec, key):
    if key not in spec:
        raise SpecError(f"SPEC for step {spec.get('step')!r} has no {key!r}")
    return int(spec[key])


# ---------------------------------------------------------------------------------------------- data


class HostBatch:
    """Row-major float32 host arrays, as ``lodac_data::HostBatch``."""

    def __init__(self, obs, actions, rewards, next_obs, terminals):
        self.obs, self.actions, self.rewards = obs, actions, rewards
        self.next_obs, self.terminals = next_obs, terminals


def host_batch(n, feat, act, seed):
    """``batch()`` of the Rust benches: every value uniform in [-1, 1), terminals 0."""
    rng = np.random.default_rng(seed)
    u = lambda *shape: rng.uniform(-1.0, 1.0, shape).astype(np.float32)
    return HostBatch(u(n, feat), u(n, act), u(n), u(n, feat), np.zeros(n, np.float32))


class Batch:
    """A device batch: obs [n, F], actions [n, A], rewards [n, 1], next_obs [n, F], not_done [n, 1]."""

    def __init__(self, obs, actions, rewards, next_obs, not_done):
        self.obs, self.actions, self.rewards = obs, actions, rewards
        self.next_obs, self.not_done = next_obs, not_done

    def __len__(self):
        return self.obs.shape[0]


def upload(*parts):
    """``real.concat(synthetic)`` then ``Batch::from_host``: concatenate on the host, compute ``1 - terminal``,
    make tensors (on the CPU the "upload" is a copy, as burn's ``TensorData``)."""
    cat = (lambda xs: np.concatenate(xs, 0)) if len(parts) > 1 else (lambda xs: xs[0].copy())
    t = lambda xs: torch.from_numpy(cat(xs))
    return Batch(
        t([p.obs for p in parts]),
        t([p.actions for p in parts]),
        t([p.rewards for p in parts]).unsqueeze(1),
        t([p.next_obs for p in parts]),
        torch.from_numpy(1.0 - cat([p.terminals for p in parts])).unsqueeze(1),
    )


# ------------------------------------------------------------------------------------------ networks

ACTIVATIONS = {"relu": nn.ReLU, "elu": nn.ELU, "tanh": nn.Tanh, "silu": nn.SiLU}


def mlp(inp, hidden, out, act="relu"):
    """``MlpConfig::new(inp, hidden, out).with_activation(act)``: Linear + activation per hidden layer, a
    linear output layer; PyTorch's default init (the same bound as lodac's)."""
    layers, d = [], inp
    for w in hidden:
        layers += [nn.Linear(d, w), ACTIVATIONS[act]()]
        d = w
    layers.append(nn.Linear(d, out))
    return nn.Sequential(*layers)


class TanhGaussianActor(nn.Module):
    """``lodac_nn::TanhGaussianActor``: one ReLU MLP with ``2 |A|`` outputs (mean, log-std clamped), a
    reparameterised ``tanh`` sample and its exact log-density (``log(1 - tanh(u)^2)`` written as
    ``2 (ln 2 - u - softplus(-2u))``, as ``torch.distributions.TanhTransform``)."""

    def __init__(self, obs_dim, hidden, action_dim, log_std_min, log_std_max):
        super().__init__()
        self.net = mlp(obs_dim, hidden, 2 * action_dim)
        self.action_dim = action_dim
        self.log_std_min, self.log_std_max = float(log_std_min), float(log_std_max)

    def forward(self, obs):
        mean, log_std = self.net(obs).split(self.action_dim, -1)
        return mean, log_std.clamp(self.log_std_min, self.log_std_max)

    def sample(self, obs):
        """-> (action [n, A], log_prob [n, 1])."""
        mean, log_std = self(obs)
        noise = torch.randn_like(mean)
        u = mean + log_std.exp() * noise
        gaussian = -0.5 * noise.square() - log_std - HALF_LOG_2PI
        correction = 2.0 * (LN_2 - u - F.softplus(-2.0 * u))
        return torch.tanh(u), (gaussian - correction).sum(-1, keepdim=True)


class TwinQ(nn.Module):
    """``lodac_nn::TwinQ``: two MLPs on ``[obs, action]``."""

    def __init__(self, obs_dim, action_dim, hidden, act="relu"):
        super().__init__()
        self.q1 = mlp(obs_dim + action_dim, hidden, 1, act)
        self.q2 = mlp(obs_dim + action_dim, hidden, 1, act)

    def forward(self, obs, action):
        x = torch.cat([obs, action], 1)
        return self.q1(x), self.q2(x)

    def min_q(self, obs, action):
        q1, q2 = self(obs, action)
        return torch.min(q1, q2)


class SacNets:
    """SAC's networks and learned temperature with their Adams, as ``lodac_algos::sac::SacNets`` and
    COMBO's ``ComboNets`` (the same parts): tanh-Gaussian actor, twin Q and its target, log alpha. Built
    in that order, so torch's generator draws the same weights as before this class existed."""

    def __init__(self, c, obs_dim, a_dim, actor_hidden, critic_hidden):
        self.actor = TanhGaussianActor(obs_dim, actor_hidden, a_dim, c["log_std_min"], c["log_std_max"])
        self.critic = TwinQ(obs_dim, a_dim, critic_hidden)
        self.target = target_network(self.critic)
        self.log_alpha = torch.tensor([math.log(c["initial_alpha"])], requires_grad=True)
        self.opt_critic = torch.optim.Adam(self.critic.parameters(), lr=c["critic_lr"])
        self.opt_actor = torch.optim.Adam(self.actor.parameters(), lr=c["actor_lr"])
        self.opt_alpha = torch.optim.Adam([self.log_alpha], lr=c["alpha_lr"])
        self.autotune = c["autotune_alpha"]
        self.target_entropy = c.get("target_entropy", -float(a_dim))

    def temperature_step(self, log_prob):
        """SAC v2's temperature step on the actor step's detached ``log pi``; its loss (0 when the
        temperature is fixed)."""
        if not self.autotune:
            return 0.0
        t_loss = (-self.log_alpha.exp() * (log_prob + self.target_entropy)).mean()
        self.opt_alpha.zero_grad()
        t_loss.backward()
        self.opt_alpha.step()
        return t_loss.item()


def target_network(net):
    """A copy that records no gradients (``lodac_nn::target_network``)."""
    t = copy.deepcopy(net)
    t.requires_grad_(False)
    return t


@torch.no_grad()
def polyak(target, online, tau):
    """``target <- tau * online + (1 - tau) * target`` per parameter (``lodac_nn::polyak_update``)."""
    for pt, p in zip(target.parameters(), online.parameters()):
        pt.mul_(1.0 - tau).add_(p, alpha=tau)


def grad_norm(params):
    """The global 2-norm of the gradients (what ``lodac_nn::Adam::step`` returns), as a 0-d tensor."""
    grads = [p.grad for p in params if p.grad is not None]
    if hasattr(torch.nn.utils, "get_total_norm"):
        return torch.nn.utils.get_total_norm(grads)
    return torch.linalg.vector_norm(torch.stack([torch.linalg.vector_norm(g) for g in grads]))


def twin_mean(q1, q2):
    """``lodac_algos::shared::twin_mean``: one logged value for both twin critics from their two host
    values, ``(q1 + q2) / 2`` in f32 as the Rust metrics compute it (not in Python's f64)."""
    return float((np.float32(q1) + np.float32(q2)) / np.float32(2))


def _uniform(shape, fan_in):
    b = 1.0 / math.sqrt(fan_in)
    return nn.Parameter(torch.empty(shape).uniform_(-b, b))


class TwinLinear(nn.Module):
    """Two linear layers stacked (``lodac_nn::iqn::TwinLinear``; CORL's ``VectorizedLinear``)."""

    def __init__(self, d_in, d_out):
        super().__init__()
        self.weight = _uniform((2, d_in, d_out), d_in)
        self.bias = _uniform((2, 1, d_out), d_in)

    def forward(self, x):
        """x [2 or 1, rows, d_in] -> [2, rows, d_out]."""
        return x @ self.weight + self.bias


class TwinLayerNorm(nn.Module):
    """LayerNorm over the last axis with each critic's own scale and shift (``TwinLayerNorm``)."""

    def __init__(self, d):
        super().__init__()
        self.gamma = nn.Parameter(torch.ones(2, 1, d))
        self.beta = nn.Parameter(torch.zeros(2, 1, d))

    def forward(self, x):
        return F.layer_norm(x, x.shape[-1:]) * self.gamma + self.beta


class IqnTwin(nn.Module):
    """``lodac_nn::IqnCritic`` (CODAC's ``QuantileMlp`` x 2, batched the way lodac batches it):

    base_k = ReLU(LN(z W_z + a W_a + b)) (the state product once per row, the action product per (row,
    action)), phi_k = Sigmoid(LN(Linear(cos(pi i tau)))), h = base * phi per (row, action, fraction), then
    ``layers - 1`` x ReLU(LN(Linear(H -> H))) and Linear(H -> 1). Both critics in every matmul.
    """

    def __init__(self, obs_dim, action_dim, hidden, layers, embedding):
        super().__init__()
        self.obs_dim, self.hidden = obs_dim, hidden
        self.base = TwinLinear(obs_dim + action_dim, hidden)
        self.base_norm = TwinLayerNorm(hidden)
        self.tau_embed = TwinLinear(embedding, hidden)
        self.tau_norm = TwinLayerNorm(hidden)
        self.layers = nn.ModuleList([TwinLinear(hidden, hidden) for _ in range(layers - 1)])
        self.norms = nn.ModuleList([TwinLayerNorm(hidden) for _ in range(layers - 1)])
        self.output = TwinLinear(hidden, 1)
        self.register_buffer("i", math.pi * torch.arange(1, embedding + 1, dtype=torch.float32))

    def forward(self, obs, actions, taus):
        """obs [B, F], actions [B, M, A], taus [B or 1, N] -> [2, B, M, N]."""
        b, f = obs.shape
        _, m, a = actions.shape
        bt, n = taus.shape
        h = self.hidden
        w = self.base.weight
        state = obs @ w[:, :f] + self.base.bias  # [2, B, H]
        action = actions.reshape(1, b * m, a) @ w[:, f:]  # [2, B*M, H]
        x = state.unsqueeze(2) + action.view(2, b, m, h)
        base = F.relu(self.base_norm(x.view(2, b * m, h)))
        emb = torch.cos(taus.unsqueeze(-1) * self.i).view(1, bt * n, -1)
        phi = torch.sigmoid(self.tau_norm(self.tau_embed(emb)))
        hx = (base.view(2, b, m, 1, h) * phi.view(2, bt, 1, n, h)).view(2, b * m * n, h)
        for layer, norm in zip(self.layers, self.norms):
            hx = F.relu(norm(layer(hx)))
        return self.output(hx).view(2, b, m, n)


class QuantileMlp(nn.Module):
    """One of CODAC's ``QuantileMlp`` critics (networks.py), ``layers`` linear layers after the merge."""

    def __init__(self, inp, hidden, layers, embedding):
        super().__init__()
        self.base = nn.Sequential(nn.Linear(inp, hidden), nn.LayerNorm(hidden), nn.ReLU())
        self.tau = nn.Sequential(nn.Linear(embedding, hidden), nn.LayerNorm(hidden), nn.Sigmoid())
        merge = []
        for _ in range(layers - 1):
            merge += [nn.Linear(hidden, hidden), nn.LayerNorm(hidden), nn.ReLU()]
        self.merge = nn.Sequential(*merge, nn.Linear(hidden, 1))
        self.register_buffer("i", math.pi * torch.arange(1, embedding + 1, dtype=torch.float32))

    def forward(self, z, a, tau):
        """z [B, F], a [B, M, A], tau [B or 1, N] -> [B, M, N]."""
        b, m, _ = a.shape
        x = torch.cat([z.unsqueeze(1).expand(b, m, z.shape[1]), a], -1)
        h = self.base(x)  # [B, M, H]
        phi = self.tau(torch.cos(tau.unsqueeze(-1) * self.i))  # [Bt, N, H]
        return self.merge(h.unsqueeze(2) * phi.unsqueeze(1)).squeeze(-1)


class CodacQuantilePair(nn.Module):
    """Two CODAC ``QuantileMlp`` modules with ``IqnTwin``'s interface (``"critic_impl": "codac"``)."""

    def __init__(self, obs_dim, action_dim, hidden, layers, embedding):
        super().__init__()
        self.z = nn.ModuleList([QuantileMlp(obs_dim + action_dim, hidden, layers, embedding) for _ in range(2)])

    def forward(self, obs, actions, taus):
        return torch.stack([c(obs, actions, taus) for c in self.z])


def iqn_critic(spec, obs_dim, action_dim, hidden, layers, embedding):
    kind = spec.get("critic_impl", "twin")
    if kind == "twin":
        return IqnTwin(obs_dim, action_dim, hidden, layers, embedding)
    if kind == "codac":
        return CodacQuantilePair(obs_dim, action_dim, hidden, layers, embedding)
    raise SpecError(f"critic_impl = {kind!r}: expected 'twin' (lodac's batched twin, the default) or 'codac'")


# ----------------------------------------------------------------------------------- distributional


def quantile_huber(pred, target, tau_hat, weights, kappa):
    """``lodac_algos::distributional::quantile_huber_loss`` in CODAC's form (dsac.py
    ``quantile_regression_loss``, smooth-L1 with beta = kappa): pred [K, B, N], target [B, N'], tau_hat
    [B, N], weights [B, N'] -> [K] (sum over j, mean over b, i)."""
    x, y = torch.broadcast_tensors(pred.unsqueeze(-1), target.detach().unsqueeze(-2).unsqueeze(0))
    huber = F.smooth_l1_loss(x, y, reduction="none", beta=kappa)
    sign = torch.sign(x - y).detach() / 2.0 + 0.5  # 1{target - pred < 0}, 1/2 at 0
    rho = torch.abs(tau_hat.unsqueeze(-1) - sign) * huber * weights.unsqueeze(-2)
    return rho.sum(-1).mean((1, 2))


def fractions(kind, b, n):
    """``quantile_fractions``: CODAC's random partition (codac.py:148-163) or i.i.d. uniform fractions;
    -> (tau_hat [b, n], p [b, n])."""
    if kind == "random_partition":
        presum = torch.rand(b, n) + 0.1
        presum = presum / presum.sum(-1, keepdim=True)
        tau = presum.cumsum(-1)
        tau_hat = torch.zeros_like(tau)
        tau_hat[:, :1] = tau[:, :1] / 2.0
        tau_hat[:, 1:] = (tau[:, 1:] + tau[:, :-1]) / 2.0
        return tau_hat, presum
    if kind == "uniform":
        return torch.rand(b, n).clamp(1e-6, 1.0 - 1e-6), torch.full((b, n), 1.0 / n)
    raise SpecError(f"fractions = {kind!r}: expected 'random_partition' or 'uniform'")


def check_risk(risk, section):
    if not isinstance(risk, dict) or "kind" not in risk:
        raise SpecError(f"config key {section}.risk must be an object with a 'kind'")
    kind = risk["kind"]
    need = {"neutral": [], "cvar": ["alpha"], "wang": ["eta"], "cpw": ["eta"]}
    if kind not in need:
        raise SpecError(f"{section}.risk.kind = {kind!r}: expected one of {sorted(need)}")
    for k in need[kind]:
        if k not in risk:
            raise SpecError(f"config key {section}.risk.{k} is missing from the SPEC")
    return risk


def risk_weight(risk, tau, section="lodac"):
    """``RiskMeasure::weight`` (lodac's return convention: small tau is a bad outcome), in f64."""
    kind, u = risk["kind"], tau.double()
    if kind == "neutral":
        w = torch.ones_like(u)
    elif kind == "cvar":
        a = float(risk["alpha"])
        w = (u < 1.0 - a).double() / (1.0 - a)
    elif kind == "wang":
        eta = float(risk["eta"])
        x = torch.special.ndtri(u.clamp(1e-12, 1.0 - 1e-12))
        w = torch.exp(eta * x - 0.5 * eta * eta)
    else:  # cpw: 1 / beta'(beta^{-1}(u)), beta^{-1} by bisection (as lodac_core::risk, 60 halvings here)
        eta = float(risk["eta"])
        u = u.clamp(1e-12, 1.0 - 1e-12)
        lo, hi = torch.zeros_like(u), torch.ones_like(u)
        for _ in range(60):
            mid = 0.5 * (lo + hi)
            below = _cpw(mid, eta) < u
            lo, hi = torch.where(below, mid, lo), torch.where(below, hi, mid)
        t = 0.5 * (lo + hi)
        s = t.pow(eta) + (1.0 - t).pow(eta)
        w = 1.0 / (_cpw(t, eta) * (eta / t - (t.pow(eta - 1.0) - (1.0 - t).pow(eta - 1.0)) / s))
    return w.to(tau.dtype)


def _cpw(t, eta):
    a = t.pow(eta)
    return a / (a + (1.0 - t).pow(eta)).pow(1.0 / eta)


def risk_distort(risk, u):
    """``RiskMeasure::distort`` (the fraction an IQN actor queries for a uniform u), in f64."""
    kind, x = risk["kind"], u.double()
    if kind == "neutral":
        t = x
    elif kind == "cvar":
        t = x * (1.0 - float(risk["alpha"]))
    elif kind == "wang":
        t = torch.special.ndtr(torch.special.ndtri(x) + float(risk["eta"]))
    else:
        t = _cpw(x, float(risk["eta"]))
    return t.to(u.dtype)


# -------------------------------------------------------------------------------------------- timing


def time_steps(step, reps, warmup):
    """``warmup`` untimed calls, then ``reps`` timed ones; -> per-step milliseconds."""
    for _ in range(warmup):
        step()
    ms = []
    for _ in range(reps):
        t0 = time.perf_counter()
        step()
        ms.append((time.perf_counter() - t0) * 1e3)
    return ms


def num_params(*modules):
    return sum(p.numel() for m in modules for p in m.parameters())
