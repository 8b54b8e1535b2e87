//! Compares `lodac_core::risk` and `lodac_core::stats` with values computed independently in
//! numpy/scipy by `tests/golden/make_risk_golden.py` (committed as `risk_golden.json`, so this test
//! needs no Python). CVaR was cross-checked there against the Rockafellar-Uryasev form of eq. 2.

use lodac_core::risk::{self, RiskMeasure};
use lodac_core::stats;
use serde_json::Value;

fn golden() -> Value {
    let path = concat!(env!("CARGO_MANIFEST_DIR"), "/tests/golden/risk_golden.json");
    let text = std::fs::read_to_string(path).expect("read risk_golden.json");
    serde_json::from_str(&text).expect("parse risk_golden.json")
}

fn cases<'a>(g: &'a Value, key: &str) -> &'a [Value] {
    let cases = g[key].as_array().expect(key);
    assert!(!cases.is_empty(), "{key}");
    cases
}

fn num(v: &Value, key: &str) -> f64 {
    v[key].as_f64().unwrap_or_else(|| panic!("{key} in {v}"))
}

fn nums(v: &Value, key: &str) -> Vec<f64> {
    v[key]
        .as_array()
        .unwrap_or_else(|| panic!("{key} in {v}"))
        .iter()
        .map(|x| x.as_f64().expect("number"))
        .collect()
}

/// `|got - want| <= rel * max(1, |want|)`.
fn assert_close(got: f64, want: f64, rel: f64, what: &str) {
    assert!(
        (got - want).abs() <= rel * want.abs().max(1.0),
        "{what}: got {got}, want {want}"
    );
}

#[test]
fn cvar_of_samples() {
    let g = golden();
    for c in cases(&g, "cvar") {
        let (x, alpha) = (nums(c, "returns"), num(c, "alpha"));
        let want = num(c, "cvar");
        let what = format!("cvar n={} alpha={alpha}", x.len());
        assert_close(risk::cvar(&x, alpha).expect("cvar"), want, 1e-12, &what);
        let m = RiskMeasure::Cvar { alpha };
        assert_close(m.of_returns(&x).expect("of_returns"), want, 1e-12, &what);
    }
}

#[test]
fn cvar_of_quantile_vectors() {
    let g = golden();
    for c in cases(&g, "cvar_of_quantiles") {
        let (values, taus, alpha) = (nums(c, "values"), nums(c, "taus"), num(c, "alpha"));
        let got = risk::cvar_of_quantiles(&values, &taus, alpha).expect("cvar_of_quantiles");
        assert_close(got, num(c, "cvar"), 1e-12, "cvar_of_quantiles");
    }
    for c in cases(&g, "cvar_of_midpoint_quantiles") {
        let (values, alpha) = (nums(c, "values"), num(c, "alpha"));
        let got = risk::cvar_of_midpoint_quantiles(&values, alpha).expect("midpoints");
        assert_close(got, num(c, "cvar"), 1e-12, "cvar_of_midpoint_quantiles");
    }
}

#[test]
fn normal_cdf_and_quantile() {
    let g = golden();
    for c in cases(&g, "normal_cdf") {
        let (x, want) = (num(c, "x"), num(c, "cdf"));
        // Relative error, also deep in the lower tail.
        let got = risk::normal_cdf(x);
        assert!(
            (got - want).abs() <= 1e-13 * want,
            "cdf({x}): {got} vs {want}"
        );
    }
    for c in cases(&g, "normal_quantile") {
        let (p, want) = (num(c, "p"), num(c, "quantile"));
        assert_close(
            risk::normal_quantile(p),
            want,
            1e-12,
            &format!("quantile({p})"),
        );
    }
}

#[test]
fn distortions() {
    let g = golden();
    for c in cases(&g, "distortion") {
        let m: RiskMeasure = serde_json::from_value(c["measure"].clone()).expect("measure");
        let tau = num(c, "tau");
        let what = format!("{m:?} at {tau}");
        assert_close(
            m.distort(tau),
            num(c, "distort"),
            1e-12,
            &format!("distort {what}"),
        );
        assert_close(
            m.cumulative_weight(tau),
            num(c, "cumulative_weight"),
            1e-12,
            &format!("g {what}"),
        );
        let tol = num(c, "weight_tol").max(1e-12);
        assert_close(
            m.weight(tau),
            num(c, "weight"),
            tol,
            &format!("weight {what}"),
        );
    }
    for c in cases(&g, "measure_of_returns") {
        let m: RiskMeasure = serde_json::from_value(c["measure"].clone()).expect("measure");
        let got = m.of_returns(&nums(c, "returns")).expect("of_returns");
        assert_close(got, num(c, "value"), 1e-11, &format!("{m:?} of returns"));
    }
}

#[test]
fn iqm_trim_mean_quantile_std() {
    let g = golden();
    for c in cases(&g, "iqm") {
        let x = nums(c, "values");
        let what = format!("iqm n={}", x.len());
        assert_close(stats::iqm(&x).expect("iqm"), num(c, "iqm"), 1e-12, &what);
    }
    for c in cases(&g, "trim_mean") {
        let (x, p) = (nums(c, "values"), num(c, "proportion"));
        let got = stats::trim_mean(&x, p).expect("trim_mean");
        assert_close(got, num(c, "trim_mean"), 1e-12, &format!("trim_mean {p}"));
    }
    for c in cases(&g, "quantile") {
        let (x, p) = (nums(c, "values"), num(c, "p"));
        let got = stats::quantile(&x, p).expect("quantile");
        assert_close(got, num(c, "quantile"), 1e-12, &format!("quantile {p}"));
    }
    for c in cases(&g, "std") {
        let ddof = c["ddof"].as_u64().expect("ddof") as usize;
        let got = stats::std(&nums(c, "values"), ddof).expect("std");
        assert_close(got, num(c, "std"), 1e-12, "std");
    }
    for c in cases(&g, "normalized_score") {
        let got = stats::normalized_score(num(c, "score"), num(c, "random"), num(c, "expert"))
            .expect("normalized");
        assert_close(got, num(c, "normalized"), 1e-12, "normalized_score");
    }
}
