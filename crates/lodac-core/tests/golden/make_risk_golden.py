#!/usr/bin/env python3
"""Writes risk_golden.json: reference values for lodac_core::risk and lodac_core::stats.

Independent implementations in numpy/scipy. Run from anywhere with
    /work/main/.venv/bin/python crates/lodac-core/tests/golden/make_risk_golden.py
Conventions (see risk.rs): values are returns (higher is better); CVaR_alpha of returns is the mean
of the worst (1 - alpha) fraction, i.e. -CVaR_alpha(Z) for the cost Z = -R of the paper's eq. 2.
"""

import json
import pathlib

import numpy as np
from scipy import optimize, stats

rng = np.random.default_rng(20240521)
ALPHAS = [0.0, 0.1, 0.25, 0.5, 0.7, 0.75, 0.9, 0.95, 0.99]


def cvar_sorted(returns, alpha):
    """Lower-tail mean with fractional tail mass m = (1 - alpha) n, written as the integral of the
    empirical quantile function over [0, 1 - alpha] (Acerbi, eq. 5)."""
    x = np.sort(np.asarray(returns, dtype=np.float64))
    n = len(x)
    edges = np.arange(n + 1) / n
    upper = 1.0 - alpha
    overlap = np.clip(np.minimum(edges[1:], upper) - edges[:-1], 0.0, None)
    return float(np.dot(x, overlap) / upper)


def cvar_rockafellar_uryasev(returns, alpha):
    """eq. 2 for the cost Z = -R: CVaR(Z) = min_t t + E[max(0, Z - t)]/(1 - alpha). The objective
    is convex and piecewise linear with kinks at the sample points, so the minimum over the sample
    points is exact; scipy's bounded scalar minimizer and a dense grid must agree. Returned on the return scale."""
    z = -np.asarray(returns, dtype=np.float64)

    def objective(t):
        return t + np.mean(np.maximum(0.0, z - t)) / (1.0 - alpha)

    exact = min(objective(t) for t in z)
    if z.max() > z.min():
        res = optimize.minimize_scalar(objective, bounds=(z.min(), z.max()), method="bounded",
                                       options={"xatol": 1e-12})
        assert res.fun >= exact - 1e-9 * max(1.0, abs(exact)), (res.fun, exact)
        # Brent's method on a kinked objective only gets close; a dense grid must too.
        assert res.fun - exact < 1e-4 * max(1.0, abs(exact)), (res.fun, exact)
        grid = min(objective(t) for t in np.linspace(z.min(), z.max(), 4001))
        assert exact - 1e-9 <= grid <= exact + (z.max() - z.min()) / 4000 / (1.0 - alpha) + 1e-9
    return float(-exact)


def wang_distort(tau, eta):
    return float(stats.norm.cdf(stats.norm.ppf(tau) + eta))


def wang_g(u, eta):
    return float(stats.norm.cdf(stats.norm.ppf(u) - eta))


def wang_weight(u, eta):
    x = stats.norm.ppf(u)
    return float(stats.norm.pdf(x - eta) / stats.norm.pdf(x))


def cpw_distort(tau, eta):
    return tau**eta / (tau**eta + (1.0 - tau) ** eta) ** (1.0 / eta)


def cpw_g(u, eta):
    if u <= 0.0 or u >= 1.0:
        return float(u)
    return float(optimize.brentq(lambda t: cpw_distort(t, eta) - u, 0.0, 1.0, xtol=1e-15, rtol=1e-15))


def cpw_weight(u, eta):
    """g'(u) = 1 / beta'(g(u)), with beta' by the complex-step derivative (exact to rounding)."""
    t = cpw_g(u, eta)
    h = 1e-30
    return float(h / np.imag(cpw_distort(complex(t, h), eta)))


def measure_g(measure, u):
    kind = measure["kind"]
    if kind == "neutral":
        return u
    if kind == "cvar":
        return min(u / (1.0 - measure["alpha"]), 1.0)
    if kind == "wang":
        return wang_g(u, measure["eta"])
    return cpw_g(u, measure["eta"])


def distorted_expectation(values_sorted, edges, measure):
    g = np.array([measure_g(measure, float(e)) for e in edges])
    return float(np.dot(values_sorted, np.diff(g)))


samples = []
for n in [1, 2, 3, 4, 5, 7, 10, 33, 100]:
    x = rng.normal(50.0, 20.0, size=n)
    if n >= 7:
        x[:2] = x[2]  # ties
    samples.append(np.round(x, 6))
samples.append(np.arange(1.0, 101.0))

cvar_cases = []
for x in samples:
    for alpha in ALPHAS:
        a = cvar_sorted(x, alpha)
        b = cvar_rockafellar_uryasev(x, alpha)
        assert abs(a - b) <= 1e-9 * max(1.0, abs(a)), (len(x), alpha, a, b)
        cvar_cases.append({"returns": x.tolist(), "alpha": alpha, "cvar": a})
# CVaR_0.7 of 1..=100 is the mean of the 30 worst.
assert abs(cvar_sorted(np.arange(1.0, 101.0), 0.7) - 15.5) < 1e-12

iqm_cases = []
for n in [1, 2, 3, 4, 5, 6, 7, 8, 9, 10, 11, 12, 40, 101]:
    x = np.round(rng.normal(0.0, 10.0, size=n), 6)
    iqm_cases.append({"values": x.tolist(), "iqm": float(stats.trim_mean(x, 0.25))})

trim_cases = []
for prop in [0.0, 0.1, 0.2, 0.3, 0.45]:
    x = np.round(rng.exponential(3.0, size=23), 6)
    trim_cases.append({"values": x.tolist(), "proportion": prop,
                       "trim_mean": float(stats.trim_mean(x, prop))})

qx = np.round(rng.normal(size=17), 6)
quantile_cases = [{"values": qx.tolist(), "p": p, "quantile": float(np.quantile(qx, p))}
                  for p in [0.0, 0.025, 0.1, 0.25, 0.5, 0.77, 0.975, 1.0]]

std_cases = [{"values": qx.tolist(), "ddof": d, "std": float(np.std(qx, ddof=d))} for d in [0, 1]]

normal_points = [-30.0, -12.0, -8.0, -5.0, -3.0, -2.5, -1.0, -0.3, 0.0, 0.2, 1.7, 3.3, 6.0, 9.0]
normal_cdf = [{"x": x, "cdf": float(stats.norm.cdf(x))} for x in normal_points]
normal_probs = [1e-300, 1e-100, 1e-20, 1e-10, 1e-5, 0.001, 0.02425, 0.1, 0.3, 0.5, 0.6,
                0.9, 0.97575, 0.999, 1 - 1e-9]
normal_quantile = [{"p": p, "quantile": float(stats.norm.ppf(p))} for p in normal_probs]

taus = [1e-6, 0.001, 0.01, 0.05, 0.1, 0.2, 0.29, 0.31, 0.5, 0.7, 0.9, 0.99, 0.999999]
distortion_cases = []
for measure in [{"kind": "neutral"}, {"kind": "cvar", "alpha": 0.7}, {"kind": "cvar", "alpha": 0.9},
                {"kind": "wang", "eta": -0.75}, {"kind": "wang", "eta": 0.5},
                {"kind": "cpw", "eta": 0.71}, {"kind": "cpw", "eta": 1.5}]:
    for tau in taus:
        kind = measure["kind"]
        if kind == "neutral":
            d, g, w, tol_w = tau, tau, 1.0, 0.0
        elif kind == "cvar":
            alpha = measure["alpha"]
            d, g = tau * (1.0 - alpha), min(tau / (1.0 - alpha), 1.0)
            w, tol_w = (1.0 / (1.0 - alpha) if tau < 1.0 - alpha else 0.0), 1e-12
        elif kind == "wang":
            eta = measure["eta"]
            d, g, w, tol_w = wang_distort(tau, eta), wang_g(tau, eta), wang_weight(tau, eta), 1e-9
        else:
            eta = measure["eta"]
            d, g, w, tol_w = cpw_distort(tau, eta), cpw_g(tau, eta), cpw_weight(tau, eta), 1e-9
        distortion_cases.append({"measure": measure, "tau": tau, "distort": float(d),
                                 "cumulative_weight": float(g), "weight": float(w),
                                 "weight_tol": tol_w})

# Distorted expectations of empirical samples: sum_i x_(i) [g(i/n) - g((i-1)/n)].
measure_sample_cases = []
for measure in [{"kind": "neutral"}, {"kind": "cvar", "alpha": 0.7},
                {"kind": "wang", "eta": -0.75}, {"kind": "cpw", "eta": 0.71}]:
    for x in samples[3:6]:
        xs = np.sort(x)
        measure_sample_cases.append({"measure": measure, "returns": x.tolist(),
                                     "value": distorted_expectation(xs, np.arange(len(xs) + 1) / len(xs), measure)})

# CVaR of quantile vectors at non-uniform, unsorted fractions: piecewise-constant quantile function
# with cells bounded by midpoints between neighbouring fractions.
quantile_cvar_cases = []
for n in [1, 2, 5, 32]:
    tau = np.round(rng.uniform(0.001, 0.999, size=n), 6)
    values = np.round(stats.norm.ppf(tau) * 3.0 + 1.0 + rng.normal(0.0, 0.1, size=n), 6)
    order = np.argsort(tau, kind="stable")
    ts, vs = tau[order], values[order]
    edges = np.concatenate([[0.0], 0.5 * (ts[1:] + ts[:-1]), [1.0]])
    for alpha in [0.0, 0.5, 0.7, 0.9]:
        cv = distorted_expectation(vs, edges, {"kind": "cvar", "alpha": alpha})
        quantile_cvar_cases.append({"values": values.tolist(), "taus": tau.tolist(),
                                    "alpha": alpha, "cvar": cv})
# Midpoints: the quantile function of N(2, 1.5^2) at (i + 0.5)/N vs the analytic CVaR.
mid_n = 64
mid_tau = (np.arange(mid_n) + 0.5) / mid_n
mid_values = 2.0 + 1.5 * stats.norm.ppf(mid_tau)
midpoint_cases = [{"values": mid_values.tolist(), "alpha": alpha,
                   "cvar": cvar_sorted(mid_values, alpha)} for alpha in [0.0, 0.3, 0.7, 0.95]]

normalized_cases = [{"score": s, "random": r, "expert": e, "normalized": 100.0 * (s - r) / (e - r)}
                    for s, r, e in [(500.0, 20.0, 950.0), (10.0, 20.0, 950.0), (-3.0, -10.0, -1.0)]]

out = {
    "generator": "make_risk_golden.py (numpy %s, scipy %s)" % (np.__version__, __import__("scipy").__version__),
    "cvar": cvar_cases,
    "iqm": iqm_cases,
    "trim_mean": trim_cases,
    "quantile": quantile_cases,
    "std": std_cases,
    "normal_cdf": normal_cdf,
    "normal_quantile": normal_quantile,
    "distortion": distortion_cases,
    "measure_of_returns": measure_sample_cases,
    "cvar_of_quantiles": quantile_cvar_cases,
    "cvar_of_midpoint_quantiles": midpoint_cases,
    "normalized_score": normalized_cases,
}
path = pathlib.Path(__file__).with_name("risk_golden.json")
path.write_text(json.dumps(out, indent=1) + "\n")
print("wrote", path, {k: len(v) for k, v in out.items() if isinstance(v, list)})
